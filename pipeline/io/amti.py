"""AMTI ASCII export reader.

No header; comma-separated ``time, Fx, Fy, Fz, Mx, My, Mz``. **Units assumption**: N and
N*m (the SI export of AMTI NetForce/BioAnalysis, which writes no unit anywhere; a lab
exporting in lbf/in-lb must convert first). Axes are the plate's (AMTI: z into the plate,
Fz positive under load); the sign is normalised so Fz is compression positive, moments
are taken about the surface centre (the file carries no origin offset) and x, y are kept
as in the file.
"""

from __future__ import annotations

import os
from pathlib import Path

from .plate_csv import float_table, rate_from_time, read_rows
from .recording import DEFAULT_COP_MIN_FZ_N, Recording, input_error, plate_series


def read_amti_ascii(path: str | os.PathLike, /, *,
                    cop_min_fz_n: float = DEFAULT_COP_MIN_FZ_N) -> Recording:
    """Read an AMTI ASCII export (headerless ``time, Fx, Fy, Fz, Mx, My, Mz``).

    Units are **assumed** N and N*m (AMTI's SI export; the file states none); see the module
    docstring for the axes.

    Raises
    ------
    InputError
        If a row does not have 7 numeric columns or the time step is not uniform.
    """
    path = Path(path)
    src = str(path)
    rows = read_rows(path)
    if not rows:
        raise input_error("bad_csv", "empty file", file=src)
    bad = [i for i, r in enumerate(rows) if len([c for c in r if c.strip()]) != 7]
    if bad:
        raise input_error("bad_csv", f"line {bad[0] + 1}: expected 7 columns (time, Fx, Fy, "
                          f"Fz, Mx, My, Mz), got {len(rows[bad[0]])}", file=src)
    names = ["time", "Fx", "Fy", "Fz", "Mx", "My", "Mz"]
    vals = float_table(rows, start_line=1, names=names, src=src)
    rate = rate_from_time(vals[:, 0], src=src)
    ts, notes = plate_series(vals[:, 1:4], vals[:, 4:7], rate=rate, cop_min_fz_n=cop_min_fz_n)
    info = {"analog_rate_hz": rate, "n_analog_channels": 6,
            "applied": ["units assumed N and N*m (AMTI ASCII has no units)"] + notes,
            "warnings": ["units assumed N and N*m: AMTI ASCII files state none"] + notes}
    return Recording(src, "amti_ascii", [ts], {}, None, info)


__all__ = ["read_amti_ascii"]

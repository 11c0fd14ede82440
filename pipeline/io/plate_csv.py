"""Plate-only text formats: the package's plain plate CSV and OpenSim GRF tables.

AMTI ASCII is in :mod:`pipeline.io.amti`.

Plain plate CSV (``schemas/plate_csv.md``)
------------------------------------------
A header row ``time_s,Fx_N,Fy_N,Fz_N,Mx_Nm,My_Nm,Mz_Nm`` then one row per sample, uniform
time step, SI units, lab axes with z up, ``Fz_N`` compression positive, moments about the
centre of the plate's top surface (so the centre of pressure relative to that centre is
``(-My/Fz, Mx/Fz)``). Optional extra columns ``COPx_m,COPy_m`` override the computed
centre of pressure. Empty cells are gaps (NaN).

OpenSim GRF (:func:`read_opensim_grf`)
--------------------------------------
Columns ``ground_force<k>_v{x,y,z}`` (N), ``ground_force<k>_p{x,y,z}`` (centre of
pressure, m) and ``ground_torque<k>_{x,y,z}`` (free torque about the COP, N*m) per plate
``k``, with Y vertical. Converted to the lab frame z up by ``(x, y, z)_lab = (x, -z, y)``
(a proper rotation); moments are recomputed about the lab origin from COP and torque.
"""

from __future__ import annotations

import csv
import os
import re
from pathlib import Path

import numpy as np

from .recording import DEFAULT_COP_MIN_FZ_N, Recording, input_error, plate_series

PLAIN_COLUMNS = ("time_s", "Fx_N", "Fy_N", "Fz_N", "Mx_Nm", "My_Nm", "Mz_Nm")
OPTIONAL_COLUMNS = ("COPx_m", "COPy_m")


def rate_from_time(t: np.ndarray, /, *, src: str) -> float:
    """Sampling rate (Hz) of a time column (s), which must step uniformly.

    Raises
    ------
    InputError
        Fewer than 2 samples, time not increasing, or a step off by more than 1 %.
    """
    if t.size < 2:
        raise input_error("bad_csv", f"need at least 2 samples to know the rate, got {t.size}",
                          file=src, field="time")
    dt = np.diff(t)
    step = float(np.median(dt))
    if not step > 0:
        raise input_error("bad_rate", "time column is not increasing", file=src, field="time")
    # text exports round the time column: allow 1 % jitter, not missing or repeated rows
    if np.any(np.abs(dt - step) > 0.01 * step + 1e-9):
        k = int(np.flatnonzero(np.abs(dt - step) > 0.01 * step + 1e-9)[0])
        raise input_error("bad_rate", f"time step not uniform: {dt[k]:.6g} s after t = "
                          f"{t[k]:.6g} s, expected {step:.6g} s", file=src, field="time")
    rate = 1.0 / step
    # text exports print rounded times: snap a rate within 1e-6 of an integer (200 Hz, not
    # 199.99999999999983 Hz) so that rate comparisons stay exact
    return float(round(rate)) if abs(rate - round(rate)) < 1e-6 * rate else rate


def float_table(rows: list[list[str]], /, *, start_line: int, names: list[str],
                src: str) -> np.ndarray:
    """Cells as floats (empty cell -> NaN), one column per name.

    Raises
    ------
    InputError
        Naming the line and column of the first cell that is not a number.
    """
    out = np.full((len(rows), len(names)), np.nan)
    for r, row in enumerate(rows):
        for k in range(len(names)):
            cell = row[k].strip() if k < len(row) else ""
            if cell:
                try:
                    out[r, k] = float(cell)
                except ValueError:
                    raise input_error("bad_csv", f"line {start_line + r}: {cell!r} is not a "
                                      "number", file=src, field=names[k]) from None
    return out


def read_rows(path: Path, /) -> list[list[str]]:
    """Non-blank CSV rows of ``path``. Raises InputError if the file is missing."""
    if not path.exists():
        raise input_error("missing_file", "file not found", file=str(path))
    with open(path, newline="", encoding="utf-8-sig", errors="replace") as fh:
        return [r for r in csv.reader(fh) if r and any(c.strip() for c in r)]


def read_plate_csv(path: str | os.PathLike, /, *,
                   cop_min_fz_n: float = DEFAULT_COP_MIN_FZ_N) -> Recording:
    """Read the package's plain plate CSV (one plate, SI, documented in the module).

    Raises
    ------
    InputError
        If a required column is missing, a cell is not a number or the time step is not
        uniform.
    """
    path = Path(path)
    src = str(path)
    rows = read_rows(path)
    if not rows:
        raise input_error("bad_csv", "empty file", file=src)
    header = [c.strip() for c in rows[0]]
    missing = [c for c in PLAIN_COLUMNS if c not in header]
    if missing:
        raise input_error("missing_channels", f"missing column(s) {', '.join(missing)} "
                          f"(expected header {','.join(PLAIN_COLUMNS)})", file=src,
                          field=missing[0])
    names = list(PLAIN_COLUMNS) + [c for c in OPTIONAL_COLUMNS if c in header]
    idx = [header.index(c) for c in names]
    cells = [[r[k] if k < len(r) else "" for k in idx] for r in rows[1:]]
    vals = float_table(cells, start_line=2, names=names, src=src)
    rate = rate_from_time(vals[:, 0], src=src)
    cop = vals[:, 7:9] if vals.shape[1] == 9 else None
    ts, notes = plate_series(vals[:, 1:4], vals[:, 4:7], rate=rate, cop_m=cop,
                             cop_min_fz_n=cop_min_fz_n)
    info = {"analog_rate_hz": rate, "n_analog_channels": len(names) - 1, "applied": notes,
            "start_time_s": float(vals[0, 0]), "warnings": list(notes)}
    return Recording(src, "plate_csv", [ts], {}, None, info)


# ground_force1_vx, ground_torque1_z, optionally with a numeric prefix (1_ground_force_vx)
_OS = re.compile(r"^(?:(?P<pre>\d*)_)?ground_(?P<kind>force|torque)(?P<k>\d*)_"
                 r"(?P<c>v[xyz]|p[xyz]|[xyz])$")


def read_opensim_grf(path: str | os.PathLike, /, *,
                     cop_min_fz_n: float = DEFAULT_COP_MIN_FZ_N) -> Recording:
    """Read an OpenSim-style GRF table (CSV, Y vertical), one plate per ``ground_force<k>``.

    Raises
    ------
    InputError
        If a plate lacks one of its 9 columns, a cell is not numeric or time is not uniform.
    """
    path = Path(path)
    src = str(path)
    rows = read_rows(path)
    header = [c.strip() for c in rows[0]]
    if "time" not in header:
        raise input_error("missing_channels", "no 'time' column", file=src, field="time")
    cols: dict[str, dict[str, int]] = {}
    for k, name in enumerate(header):
        m = _OS.match(name)
        if m:
            key = (m.group("pre") or "") + m.group("k")
            comp = ("t" + m.group("c")) if m.group("kind") == "torque" else m.group("c")
            cols.setdefault(key, {})[comp] = k
    if not cols:
        raise input_error("missing_channels", "no ground_force<k>_v{x,y,z} columns", file=src)
    t_idx = header.index("time")
    t = float_table([[r[t_idx]] for r in rows[1:]], start_line=2, names=["time"], src=src)[:, 0]
    rate = rate_from_time(t, src=src)
    need = ["vx", "vy", "vz", "px", "py", "pz", "tx", "ty", "tz"]
    plates, errors, pinfo = [], {}, []
    for i, key in enumerate(sorted(cols, key=lambda s: (len(s), s))):
        miss = [c for c in need if c not in cols[key]]
        if miss:
            errors[i] = input_error("missing_channels", f"plate {i + 1} (ground_force{key}): "
                                    f"missing column(s) {', '.join(miss)}", file=src)
            plates.append(None)
            pinfo.append({"name": f"ground_force{key}", "error": errors[i].detail})
            continue
        idx = [cols[key][c] for c in need]
        cells = [[r[k] if k < len(r) else "" for k in idx] for r in rows[1:]]
        v = float_table(cells, start_line=2, names=need, src=src)

        def lab(a: np.ndarray) -> np.ndarray:  # OpenSim (x fwd, y up, z right) -> lab z up
            return np.column_stack([a[:, 0], -a[:, 2], a[:, 1]])

        f, p, tq = lab(v[:, 0:3]), lab(v[:, 3:6]), lab(v[:, 6:9])
        m = np.cross(p, f) + tq  # moment about the lab origin
        ts, notes = plate_series(f, m, rate=rate, cop_m=p[:, :2], cop_min_fz_n=cop_min_fz_n)
        plates.append(ts)
        pinfo.append({"name": f"ground_force{key}", "applied": ["Y-up -> Z-up"] + notes,
                      "warnings": list(notes)})
    info = {"analog_rate_hz": rate, "n_analog_channels": len(header) - 1, "plates": pinfo,
            "start_time_s": float(t[0]),
            "warnings": ["OpenSim GRF columns are y up: turned to the z-up lab frame"]}
    return Recording(src, "opensim_grf", plates, errors, None, info)


__all__ = ["read_plate_csv", "read_opensim_grf", "PLAIN_COLUMNS"]

"""Pick the reader for a file and make the trial of one manifest row.

Every reader returns a :class:`~pipeline.io.recording.Recording`; :func:`read_recording`
chooses it from the file's extension and first bytes, so a session may hold any mix of
C3D files and CSV pairs.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable

from .amti import read_amti_ascii
from .c3d import read_c3d
from .nexus_csv import read_nexus_csv
from .plate_csv import read_opensim_grf, read_plate_csv
from .recording import DEFAULT_COP_MIN_FZ_N, Recording, input_error

READERS: dict[str, Callable[..., Recording]] = {
    "c3d": read_c3d,
    "nexus_csv": read_nexus_csv,
    "plate_csv": read_plate_csv,
    "amti_ascii": read_amti_ascii,
    "opensim_grf": read_opensim_grf,
}


def sniff(path: str | os.PathLike, /) -> str:
    """The format of ``path``: one of :data:`READERS`' keys.

    Raises
    ------
    InputError
        If the file is missing or its format is not recognised.
    """
    path = Path(path)
    if not path.exists():
        raise input_error("missing_file", "file not found", file=str(path))
    if path.suffix.lower() == ".c3d":
        return "c3d"
    with open(path, "rb") as fh:
        head = fh.read(4096)
    try:
        text = head.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise input_error("unknown_format", "binary file that is not a .c3d; expected C3D or "
                          "a CSV export", file=str(path)) from None
    first = text.splitlines()[0] if text.strip() else ""
    cells = [c.strip() for c in first.split(",")]
    if cells and cells[0] in ("Devices", "Trajectories", "Model Outputs"):
        return "nexus_csv"
    if "time_s" in cells and "Fz_N" in cells:
        return "plate_csv"
    if any(c.startswith("ground_force") for c in cells):
        return "opensim_grf"
    nums = [c for c in cells if c]
    try:
        [float(c) for c in nums]
        if len(nums) == 7:
            return "amti_ascii"
    except ValueError:
        pass
    raise input_error("unknown_format", "format not recognised (expected C3D, Vicon Nexus CSV, "
                      "plain plate CSV with time_s,Fx_N,..., AMTI ASCII or OpenSim GRF)",
                      file=str(path))


def read_recording(path: str | os.PathLike, /, *, kind: str | None = None,
                   vertical_axis: str | None = None, lab_vertical_axis: str | None = None,
                   cop_min_fz_n: float = DEFAULT_COP_MIN_FZ_N) -> Recording:
    """Read any supported file into a :class:`Recording`.

    Parameters
    ----------
    path : path-like
        The file (never written).
    kind : str, optional
        Force a reader (a key of :data:`READERS`) instead of sniffing.
    vertical_axis : {'z', '-z'}, optional
        Declared plate z direction (C3D only; other formats have no plate geometry).
    lab_vertical_axis : {'x', '-x', 'y', '-y', 'z', '-z'}, optional
        The file's up axis (session.toml ``[lab] vertical_axis``). C3D files are rotated
        to z up; the CSV formats have fixed frames (Vicon Nexus and the plain plate CSV z
        up; OpenSim y up, turned by its reader), so only 'z' (or None) is accepted there.
    cop_min_fz_n : float
        Centre of pressure is NaN where ``|Fz|`` is below this, N.

    Raises
    ------
    InputError
        Unknown format, missing or malformed file, or a lab vertical axis declared for a
        format whose frame is fixed.
    """
    kind = kind or sniff(path)
    if kind not in READERS:
        raise input_error("unknown_format", f"unknown reader {kind!r} (known: "
                          f"{', '.join(READERS)})", file=str(path))
    kw: dict[str, Any] = {"cop_min_fz_n": cop_min_fz_n}
    if kind == "c3d":
        kw["vertical_axis"] = vertical_axis
        kw["lab_vertical_axis"] = lab_vertical_axis
    elif lab_vertical_axis not in (None, "z", "+z"):
        raise input_error("bad_config", f"[lab] vertical_axis = {lab_vertical_axis!r} applies "
                          f"to C3D files only: a {kind} file has a fixed frame (z up, or y up "
                          "turned by its reader); remove the key or give C3D files",
                          file=str(path), field="lab.vertical_axis")
    return READERS[kind](path, **kw)


__all__ = ["READERS", "sniff", "read_recording"]

"""C3D reader (through ezc3d) for force plates of TYPE 1, 2, 3 and 4, and markers.

What it handles, and how (all checked on real files in ``tests/test_real_data.py``):

* **Before ezc3d**: :func:`pipeline.io.c3d_layout.scan` reads the header and walks the
  parameter section in Python, so a malformed parameter section, an SGI/MIPS file (which
  ezc3d cannot read) and a cut data section are refused by name before the native parser
  sees them. (ezc3d may still crash on damage this walk cannot see: ingest parses in an
  isolated worker process, :mod:`pipeline.io.isolated`.)
* **Frame count**: POINT:FRAMES, as ezc3d takes it (the header's first/last-frame words
  only when the parameter is absent or saturated at 65535); a header that disagrees is
  noted in ``info['warnings']``. Fewer frames than promised is a truncated file.
* **ANALOG SCALE/OFFSET/GEN_SCALE**: ezc3d already returns analog values as
  ``(raw - OFFSET) * SCALE * GEN_SCALE`` (verified: the int16 Motion Analysis file's values
  are exact multiples of ``|SCALE|``; ezc3d's writer un-applies them so a written file
  reads back unchanged). They are therefore **not** applied again here.
* **FORCE_PLATFORM:CHANNEL** maps the plate signals to analog channels (1-based); channels
  beyond the file's analog channels make that plate unreadable with an error naming the
  plate and the missing channels, while the other plates and markers stay readable. A
  file with no analog samples (ANALOG:RATE 0) keeps its markers; its plates are errors.
* **TYPE 1**: Fx Fy Fz, COPx COPy (plate axes, from the plate centre), Tz; the moment about
  the surface centre is ``COP x F + Tz``. **TYPE 2**: Fx Fy Fz Mx My Mz in the units of
  ANALOG:UNITS (an empty unit string falls back to POINT:FORCE_UNITS / MOMENT_UNITS, then
  to N and N*<POINT:UNITS>). **TYPE 3** (Kistler, 8 channels fx12 fx34 fy14 fy23 fz1..fz4):
  ORIGIN holds the sensor offsets a, b and the surface offset az0 (C3D manual); forces
  are sums of the channels, moments ``Mx = b (fz1+fz2-fz3-fz4)``, ``My = a (-fz1+fz2+fz3
  -fz4)``, ``Mz = b (fx34-fx12) + a (fy14-fy23)``, then moved to the surface; a Kistler
  FORCE_PLATFORM:FPCOPPOLY correction of the COP is applied when present. **TYPE 4**:
  calibrated voltages; forces and moments are ``CAL_MATRIX @ v`` (6 x 6 per plate).
  Other types are an error for that plate.
* **Units**: POINT:UNITS and ANALOG:UNITS as labs write them ('mm', 'm', 'mete', 'meters';
  'N', 'nt', 'Newtons'; 'N.mm', 'Nmm', 'ntmm'; case-insensitive), anything else refused
  with the field named. TYPE 3 channels labelled 'ADC' or with no unit are taken as N
  after ANALOG:SCALE (as ezc3d does), with a warning.
* **Lab frame** (:mod:`pipeline.io.labframe`): the file's vertical axis comes from the
  session's ``[lab] vertical_axis`` or from the plates' CORNERS (their normal); markers
  and plates are rotated together into the package's z-up frame. Then a plate whose
  horizontal force exceeds its vertical force is an error naming the axis and the fix
  (checked by :class:`~pipeline.io.recording.Recording`, for every reader).
* **Plate geometry**: the plate axes come from FORCE_PLATFORM:CORNERS (corner 1 in the
  plate's (+x, +y) quadrant, 2 in (-x, +y), 3 in (-x, -y), 4 in (+x, -y)); a declared
  ``[plate] vertical_axis`` ('z' plate z up, '-z' plate z down, in the z-up lab)
  overrides them and is required if the corners are degenerate. Real Vicon files have the
  plate z axis pointing down and record Fz negative when loaded (the ground reaction);
  rotating it into the lab gives ``Fz`` compression positive. Vicon Workstation records
  the action on the plate instead; see :func:`pipeline.io.recording.plate_series` for how
  the sign is fixed. FORCE_PLATFORM:ORIGIN is, per the C3D manual, the vector from the
  sensor origin to the centre of the top surface in plate axes, with negative z. Vicon
  writes the opposite vector (positive z); like BTK and ezc3d, an ORIGIN with positive z
  is negated. The centre of pressure is computed from forces and moments about the
  sensor origin and expressed in the lab frame (m), NaN where ``|Fz| < cop_min_fz_n``.
* **Markers**: POINT:UNITS -> m. Gaps (ezc3d NaN where the residual is negative, or a
  point at exactly (0, 0, 0)) -> NaN. Model outputs listed in POINT:ANGLES/FORCES/MOMENTS/
  POWERS/SCALARS/REACTIONS are not markers and are left out. Subject prefixes are
  stripped (``Name:LFHD`` -> ``LFHD``); duplicate labels get ``_2``... (listed in
  ``info['renamed_markers']``). A plate-only file (no points, POINT:RATE 0) has none.
* **First frame != 1** and any point/analog rate ratio (e.g. 120/1080 Hz): both streams
  start at t = 0 s (the first frame's instant); ``info['first_frame']`` (1-based) and
  ``info['start_time_s']`` keep where the recording started.

``info['warnings']`` (the file) and ``info['plates'][i]['warnings']`` (each plate) list
every decision a user should know about (axis inferred, sign flipped, unit assumed, header
disagreeing); ``info['applied']`` every conversion.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..trial import TimeSeries
from .c3d_layout import Layout, scan
from .labframe import lab_rotation, vertical_from_normals
from .recording import (DEFAULT_COP_MIN_FZ_N, Recording, force_factor, input_error,
                        is_unit, length_factor, moment_factor, plate_series,
                        rotation_from_corners, rotation_from_vertical_axis, strip_prefix,
                        unique_names)

SUPPORTED_TYPES = (1, 2, 3, 4)
#: Analog channels of each plate type, in FORCE_PLATFORM:CHANNEL order.
N_CHANNELS = {1: 6, 2: 6, 3: 8, 4: 6}
_NOT_MARKERS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")
#: TYPE 3 channel units that carry no physical unit: the values after ANALOG:SCALE are
#: taken as N (ezc3d's rule), with a warning.
_UNITLESS = ("", "adc", "counts", "d.u.", "du")


def _param(params: dict, group: str, name: str, default: Any = None) -> Any:
    try:
        val = params[group][name]["value"]
    except (KeyError, TypeError):
        return default
    if isinstance(val, np.ndarray) and val.size == 0:
        return default
    if isinstance(val, list) and len(val) == 0:
        return default
    return val


def _first_str(val: Any, default: str) -> str:
    if val is None:
        return default
    if isinstance(val, (list, tuple)):
        return str(val[0]).strip() if val and str(val[0]).strip() else default
    return str(val).strip() or default


def _text(value: Any) -> str:
    """A label or unit as text: bytes that were not UTF-8 (ezc3d passes them on as lone
    surrogates, which no file format can store) are read as Latin-1, as old writers meant."""
    s = str(value)
    try:
        s.encode("utf-8")
        return s
    except UnicodeEncodeError:
        return s.encode("utf-8", "surrogateescape").decode("latin-1")


def _texts(value: Any) -> list[str]:
    return [_text(x) for x in (value or [])]


def _first_num(val: Any, default: float) -> float:
    if val is None:
        return float(default)
    try:
        arr = np.asarray(val, dtype=float).ravel()
    except (TypeError, ValueError):
        return float(default)
    return float(arr[0]) if arr.size else float(default)


def _open(path: Path) -> tuple[Any, Layout, list[str]]:
    """Check the layout, parse with ezc3d, check the frame count. Returns (c3d, layout,
    warnings)."""
    import ezc3d

    if not path.exists():
        raise input_error("missing_file", "file not found", file=str(path))
    if not path.is_file():
        raise input_error("not_c3d", "not a regular file (a directory, FIFO or device?)",
                          file=str(path))
    lay = scan(path)
    warnings: list[str] = []
    claimed = _claimed_frames(path, lay, warnings)
    try:
        c = ezc3d.c3d(str(path))
    except RuntimeError as exc:
        if "bad_alloc" in str(exc):  # a damaged size field: the allocation was refused
            raise MemoryError(f"ezc3d: {exc}") from None
        raise input_error("bad_c3d", f"the C3D parser (ezc3d) cannot read it: "
                          f"{type(exc).__name__}: {exc}", file=str(path)) from None
    except Exception as exc:  # ezc3d raises RuntimeError/ValueError/IOError on bad files
        raise input_error("bad_c3d", f"the C3D parser (ezc3d) cannot read it: "
                          f"{type(exc).__name__}: {exc}", file=str(path)) from None
    n_frames = _n_frames(c)
    # ezc3d silently returns fewer frames for a cut file: compare with the promise
    if claimed > 0 and n_frames < claimed:
        raise input_error("truncated", f"truncated C3D: POINT:FRAMES promises {claimed} "
                          f"frames, the file holds {n_frames}", file=str(path),
                          field="POINT:FRAMES")
    return c, lay, warnings


def _claimed_frames(path: Path, lay: Layout, warnings: list[str]) -> int:
    """Frames the file promises, taken the way ezc3d takes them (POINT:FRAMES first)."""
    with open(path, "rb") as fh:
        raw = fh.read((lay.param_block + 300) * 512)
    header = lay.last_frame - lay.first_frame + 1 if lay.last_frame >= lay.first_frame else 0
    val = lay.value("POINT", "FRAMES", raw)
    frames = int(val[0]) & 0xFFFF if val is not None and len(val) and np.isfinite(val[0]) \
        else 0
    if not 0 < frames < 65535:
        frames = header
    elif header and header != frames:
        warnings.append(f"the C3D header's frame words give {header} frames, POINT:FRAMES "
                        f"{frames}: read {frames} frames, as ezc3d does")
    # the data section's frame size as ezc3d takes it: POINT:USED points and ANALOG:USED x
    # the rate ratio analog samples (some writers put the channel count in the header's
    # word; the parameters win), the header's words where the parameters are unusable
    used, ar, pr, npt = (lay.value("ANALOG", "USED", raw), lay.value("ANALOG", "RATE", raw),
                         lay.value("POINT", "RATE", raw), lay.value("POINT", "USED", raw))
    apf = lay.analog_per_frame
    if used is not None and len(used):  # counts are unsigned 16-bit words
        used = np.array([float(int(used[0]) & 0xFFFF)])
    if all(v is not None and len(v) and np.isfinite(v[0]) and v[0] > 0 for v in (used, ar, pr)):
        apf = int(used[0]) * max(1, int(round(ar[0] / pr[0])))
    n_points = int(npt[0]) & 0xFFFF if npt is not None and len(npt) else lay.n_points
    fit = lay.frames_that_fit(apf, n_points=n_points)
    if frames > 0 and fit < frames:
        raise input_error("truncated", f"truncated C3D: POINT:FRAMES promises {frames} frames, "
                          f"the file holds data for {fit} ({lay.size} bytes)", file=str(path),
                          field="POINT:FRAMES")
    return frames


def _n_frames(c: Any) -> int:
    pts = c["data"]["points"]
    if pts.size and pts.shape[1] > 0:
        return int(pts.shape[2])
    return int(c["data"]["analogs"].shape[2] // max(1, _ratio(c)))


def _ratio(c: Any) -> int:
    pr = float(c["header"]["points"]["frame_rate"]) or 1.0
    ar = float(c["header"]["analogs"]["frame_rate"]) or pr
    return max(1, int(round(ar / pr)))


@dataclass(frozen=True)
class _Lab:
    """The rotation into the package's lab frame and how it was chosen."""

    rotation: np.ndarray
    source: str
    axis: str


def _lab_frame(p: dict, n_plates: int, lf: float, lab_vertical_axis: str | None,
               src: str, warnings: list[str]) -> _Lab:
    if lab_vertical_axis is not None:
        rot = lab_rotation(lab_vertical_axis, file=src)
        return _Lab(rot, f"session.toml [lab] vertical_axis = '{lab_vertical_axis}'",
                    str(lab_vertical_axis))
    normals = []
    for i in range(n_plates):
        cm = _corners(p, i, lf)
        r = rotation_from_corners(cm) if cm is not None else None
        if r is not None:
            normals.append(r[:, 2])
    axis = vertical_from_normals(normals, file=src)
    if axis is None:
        if n_plates:
            warnings.append("no plate geometry and no [lab] vertical_axis: the file's +Z is "
                            "taken as up")
        return _Lab(np.eye(3), "the default (+Z up)", "z")
    if axis != "z":
        warnings.append(f"the lab's vertical is the file's +{axis.upper()} axis (from the "
                        "plates' FORCE_PLATFORM:CORNERS, whose normal lies along it): "
                        "markers and plates were rotated to z up. Declare [lab] "
                        f"vertical_axis = '-{axis}' in session.toml if that axis points down")
    return _Lab(lab_rotation(axis), f"the plate geometry (the normal of FORCE_PLATFORM:CORNERS "
                f"lies along the file's {axis.upper()} axis)", axis)


def read_c3d(path: str | os.PathLike, /, *, vertical_axis: str | None = None,
             lab_vertical_axis: str | None = None,
             cop_min_fz_n: float = DEFAULT_COP_MIN_FZ_N) -> Recording:
    """Read a C3D file into a :class:`Recording` (all plates, markers), SI units, z up.

    Parameters
    ----------
    path : path-like
        The C3D file (never written).
    vertical_axis : {'z', '-z'}, optional
        Declared direction of the plates' z axis in the (z-up) lab (session.toml
        ``[plate] vertical_axis``); overrides FORCE_PLATFORM:CORNERS.
    lab_vertical_axis : {'x', '-x', 'y', '-y', 'z', '-z'}, optional
        The file's axis that points up (session.toml ``[lab] vertical_axis``); when
        absent it is read from the plates' geometry.
    cop_min_fz_n : float
        Centre of pressure is NaN where ``|Fz|`` is below this, N.

    Returns
    -------
    Recording
        Plates ``Fx..Mz`` in N and N*m, COP in m; markers in m; all in the package's lab
        frame (z up). ``info['warnings']`` lists what a user should know.

    Raises
    ------
    InputError
        If the file is missing, not a C3D, truncated, malformed, in a processor format
        that cannot be read, or its rates/units are unusable. A single unreadable plate
        does not raise: its error is stored in ``Recording.plate_errors`` and raised by
        ``Recording.plate(i)``.
    """
    path = Path(path)
    src = str(path)
    c, lay, warnings = _open(path)
    p = c["parameters"]
    header = c["header"]
    point_rate = _first_num(_param(p, "POINT", "RATE"), header["points"]["frame_rate"])
    analog_rate = _first_num(_param(p, "ANALOG", "RATE"), header["analogs"]["frame_rate"])
    analogs = np.asarray(c["data"]["analogs"], dtype=float)
    analogs = analogs[0] if analogs.ndim == 3 else analogs.reshape(0, 0)
    n_analog = analogs.shape[0] if analogs.shape[-1] > 0 else 0
    applied: list[str] = []

    length_unit = _text(_first_str(_param(p, "POINT", "UNITS"), "mm"))
    lf = length_factor(length_unit, file=src, field="POINT:UNITS")
    if length_unit.lower() != "m":
        applied.append(f"points {length_unit} -> m")
    n_plates = int(_first_num(_param(p, "FORCE_PLATFORM", "USED"), 0))
    if not 0 <= n_plates <= 64:
        raise input_error("bad_c3d", f"FORCE_PLATFORM:USED is {n_plates}; expected 0 to 64",
                          file=src, field="FORCE_PLATFORM:USED")
    lab = _lab_frame(p, n_plates, lf, lab_vertical_axis, src, warnings)
    if lab.axis != "z":
        applied.append(f"lab frame: the file's {lab.axis.upper()} axis is up "
                       f"(from {lab.source}); markers and plates rotated to z up")

    markers, marker_info = _markers(c, p, lf, point_rate, lab.rotation, src)
    if n_analog and not (np.isfinite(analog_rate) and analog_rate > 0):
        raise input_error("bad_rate", f"ANALOG:RATE must be positive, got {analog_rate}",
                          file=src, field="ANALOG:RATE")

    plates: list[TimeSeries | None] = []
    errors: dict[int, Any] = {}
    plate_info: list[dict[str, Any]] = []
    for i in range(n_plates):
        try:
            ts, pinfo = _plate(i, p, analogs, analog_rate, lf, length_unit, vertical_axis,
                               lab, cop_min_fz_n, src)
            plates.append(ts)
            plate_info.append(pinfo)
        except InputError as exc:  # this plate is unreadable; the others still read
            plates.append(None)
            errors[i] = exc
            plate_info.append({"error": str(exc.detail)})

    first_frame = int(header["points"]["first_frame"]) + 1  # ezc3d's header is 0-based
    rate0 = point_rate if point_rate > 0 else analog_rate
    labels = _texts(_param(p, "ANALOG", "LABELS", []))
    info = {
        "analog_rate_hz": analog_rate, "point_rate_hz": point_rate,
        "n_analog_channels": n_analog, "analog_labels": labels,
        "n_points": int(c["data"]["points"].shape[1]) if c["data"]["points"].size else 0,
        "first_frame": first_frame,
        "start_time_s": (first_frame - 1) / rate0 if rate0 > 0 else 0.0,
        "point_units": length_unit, "plates": plate_info, "applied": applied,
        "processor": lay.processor_name, "lab_vertical": lab.axis,
        "lab_vertical_from": lab.source, "lab_rotation": lab.rotation.tolist(),
        "warnings": warnings, **marker_info,
    }
    return Recording(src, "c3d", plates, errors, markers, info)


def _markers(c: Any, p: dict, lf: float, rate: float, lab: np.ndarray,
             src: str) -> tuple[TimeSeries | None, dict[str, Any]]:
    pts = np.asarray(c["data"]["points"], dtype=float)
    if pts.size == 0 or pts.shape[1] == 0:
        return None, {"n_markers": 0}
    if not (np.isfinite(rate) and rate > 0):
        raise input_error("bad_rate", f"POINT:RATE must be positive, got {rate}", file=src,
                          field="POINT:RATE")
    labels = _texts(_param(p, "POINT", "LABELS", []))
    # long label lists continue in LABELS2, LABELS3, ... (C3D's 255-entry limit)
    k = 2
    while len(labels) < pts.shape[1] and _param(p, "POINT", f"LABELS{k}") is not None:
        labels += _texts(_param(p, "POINT", f"LABELS{k}"))
        k += 1
    labels += [f"point{j + 1}" for j in range(len(labels), pts.shape[1])]
    not_markers = set()
    for grp in _NOT_MARKERS:
        for lab_ in _texts(_param(p, "POINT", grp, [])):
            not_markers.add(lab_.strip())
    resid = np.asarray(c["data"]["meta_points"]["residuals"], dtype=float)
    keep = [j for j, lab_ in enumerate(labels[: pts.shape[1]])
            if lab_.strip() not in not_markers]
    names, renamed = unique_names([strip_prefix(labels[j]) for j in keep])
    data = {}
    n_gaps = 0
    for name, j in zip(names, keep):
        xyz = pts[:3, j, :].T * lf
        gap = (resid[0, j, :] < 0) | np.all(xyz == 0.0, axis=1) | ~np.all(np.isfinite(xyz), axis=1)
        xyz = xyz @ lab.T
        xyz[gap] = np.nan
        n_gaps += int(gap.sum())
        data[name] = xyz
    n = pts.shape[2]
    ts = TimeSeries(np.arange(n) / rate, data, {k: "m" for k in data}, rate)
    return ts, {"n_markers": len(data), "renamed_markers": renamed,
                "excluded_model_outputs": len(labels[: pts.shape[1]]) - len(keep),
                "marker_gap_samples": n_gaps}


def _corners(p: dict, i: int, lf: float) -> np.ndarray | None:
    """Plate ``i``'s corners (4, 3) in m, file coordinates, or None."""
    corners = _param(p, "FORCE_PLATFORM", "CORNERS")
    if corners is None:
        return None
    corners = np.asarray(corners, dtype=float)
    if corners.ndim == 2:
        corners = corners[:, :, None]
    if corners.ndim != 3 or corners.shape[:2] != (3, 4) or corners.shape[2] <= i:
        return None
    cm = corners[:, :, i].T * lf
    return cm if np.all(np.isfinite(cm)) else None


def _plate(i: int, p: dict, analogs: np.ndarray, rate: float, lf: float, length_unit: str,
           vertical_axis: str | None, lab: _Lab, cop_min_fz_n: float,
           src: str) -> tuple[TimeSeries, dict[str, Any]]:
    plate_no = i + 1
    where = f"FORCE_PLATFORM plate {plate_no}"
    try:
        types = np.asarray(_param(p, "FORCE_PLATFORM", "TYPE", []), dtype=float).ravel()
    except (TypeError, ValueError):
        types = np.zeros(0)
    if types.size <= i:
        raise input_error("missing_parameter", f"plate {plate_no}: FORCE_PLATFORM:TYPE has no "
                          "entry for it", file=src, field="FORCE_PLATFORM:TYPE")
    ptype = int(types[i]) if np.isfinite(types[i]) else -1
    if ptype not in SUPPORTED_TYPES:
        raise input_error("unsupported", f"plate {plate_no}: FORCE_PLATFORM:TYPE {ptype} is not "
                          f"supported (supported: {', '.join(map(str, SUPPORTED_TYPES))})",
                          file=src, field="FORCE_PLATFORM:TYPE")
    n_ch = N_CHANNELS[ptype]
    n_analog = analogs.shape[0] if analogs.size else 0
    if n_analog == 0:
        raise input_error("no_analog_data", f"plate {plate_no} (TYPE {ptype}): the file holds "
                          f"no analog samples (ANALOG:RATE {_first_num(_param(p, 'ANALOG', 'RATE'), 0):g}"
                          f", {n_analog} analog channels recorded), so the plate's channels "
                          "cannot be read; the markers can", file=src, field="ANALOG")
    chan = _param(p, "FORCE_PLATFORM", "CHANNEL")
    if chan is None:
        raise input_error("missing_parameter", f"plate {plate_no}: no FORCE_PLATFORM:CHANNEL",
                          file=src, field="FORCE_PLATFORM:CHANNEL")
    chan = np.asarray(chan, dtype=float)
    chan = chan.reshape(chan.shape[0], -1) if chan.ndim else chan.reshape(1, 1)
    if chan.shape[1] <= i or chan.shape[0] < n_ch:
        raise input_error("missing_channels", f"plate {plate_no}: FORCE_PLATFORM:CHANNEL lists "
                          f"no {n_ch} channels for it (TYPE {ptype}; shape {chan.shape})",
                          file=src, field="FORCE_PLATFORM:CHANNEL")
    raw_idx = chan[:n_ch, i]
    missing = [k for k in raw_idx if not (np.isfinite(k) and 1 <= k <= n_analog)]
    if missing:
        shown = ", ".join(str(int(k)) if np.isfinite(k) else str(k) for k in missing)
        raise input_error("missing_channels", f"plate {plate_no}: FORCE_PLATFORM:CHANNEL names "
                          f"analog channel(s) {shown}, but the file has only {n_analog} analog "
                          "channel(s)", file=src, field="FORCE_PLATFORM:CHANNEL")
    idx = raw_idx.astype(int)
    if not (np.isfinite(rate) and rate > 0):
        raise input_error("bad_rate", f"plate {plate_no}: ANALOG:RATE not positive", file=src,
                          field="ANALOG:RATE")
    sig = analogs[idx - 1, :].T  # (n, n_ch)
    scales = np.asarray(_param(p, "ANALOG", "SCALE", []), dtype=float).ravel()
    gen = _first_num(_param(p, "ANALOG", "GEN_SCALE"), 1.0)
    zero = [int(k) for k in idx if k - 1 < scales.size and scales[k - 1] == 0]
    if gen == 0 or zero:
        what = "ANALOG:GEN_SCALE is 0" if gen == 0 else \
            f"ANALOG:SCALE is 0 for analog channel(s) {', '.join(map(str, zero))}"
        raise input_error("bad_parameter", f"plate {plate_no}: {what}, so every sample of "
                          "the plate's channels reads 0", file=src,
                          field="ANALOG:GEN_SCALE" if gen == 0 else "ANALOG:SCALE")
    units = [u.strip() for u in _texts(_param(p, "ANALOG", "UNITS", []))]
    labels = [u.strip() for u in _texts(_param(p, "ANALOG", "LABELS", []))]
    ch_units = [units[k - 1] if k - 1 < len(units) else "" for k in idx]
    ch_labels = [labels[k - 1] if k - 1 < len(labels) else f"channel{k}" for k in idx]
    ctx = _PlateContext(p, i, plate_no, where, ptype, sig, ch_units, ch_labels, lf,
                        length_unit, src)
    force, moment, origin_to_surface, cop_fix, applied, warnings = _TYPES[ptype](ctx)

    cm = _corners(p, i, lf)
    centre = np.zeros(3)
    rot_c = None
    if cm is not None:
        rot_c = rotation_from_corners(cm)
        centre = lab.rotation @ cm.mean(axis=0)
    if vertical_axis is not None:
        rot = rotation_from_vertical_axis(vertical_axis, file=src)
        axes_from = f"session.toml [plate] vertical_axis={vertical_axis}"
    elif rot_c is not None:
        rot = lab.rotation @ rot_c
        axes_from = "FORCE_PLATFORM:CORNERS"
    else:
        raise input_error("missing_parameter", f"plate {plate_no}: FORCE_PLATFORM:CORNERS absent "
                          "or degenerate; declare [plate] vertical_axis ('z' or '-z') in "
                          "session.toml", file=src, field="FORCE_PLATFORM:CORNERS")
    cop_lab = None
    if cop_fix is not None:
        cop_lab = _cop_lab(force, moment, origin_to_surface, cop_fix, rot, centre)
    ts, notes = plate_series(force, moment, rate=rate, rotation=rot, centre_m=centre,
                             origin_m=origin_to_surface, cop_m=cop_lab,
                             cop_min_fz_n=cop_min_fz_n)
    applied += notes
    if notes:
        warnings.append(notes[0])
    pinfo: dict[str, Any] = {} if cm is None else {"corners_m": (cm @ lab.rotation.T).tolist()}
    return ts, {**pinfo, "type": ptype, "channels": [int(k) for k in idx], "labels": ch_labels,
                "units": ch_units, **ctx.used, "axes_from": axes_from,
                "rotation": rot.tolist(), "centre_m": centre.tolist(),
                "origin_m": np.asarray(origin_to_surface).tolist(), "applied": applied,
                "warnings": warnings}


@dataclass(frozen=True)
class _PlateContext:
    """What a plate type's decoder needs: the parameters and the plate's own channels."""

    p: dict
    i: int
    plate_no: int
    where: str
    ptype: int
    sig: np.ndarray
    units: list[str]
    labels: list[str]
    lf: float
    length_unit: str
    src: str
    used: dict = field(default_factory=lambda: {"force_units": [], "moment_units": []})
    """The units each decoded channel was read in (for ``info['plates']``)."""

    def fallback_force(self) -> str:
        return _first_str(_param(self.p, "POINT", "FORCE_UNITS"), "N")

    def fallback_moment(self) -> str:
        return _first_str(_param(self.p, "POINT", "MOMENT_UNITS"), f"N{self.length_unit}")

    def force_factors(self, cols: range, *, unitless_ok: bool = False,
                      warnings: list[str] | None = None) -> np.ndarray:
        out = []
        for k in cols:
            u = self.units[k]
            if unitless_ok and u.strip().lower() in _UNITLESS:
                if warnings is not None:
                    warnings.append(f"channel {self.labels[k]} has unit {u!r}: its values "
                                    "(after ANALOG:SCALE) are taken as N")
                u = self.fallback_force()
            elif not u:
                u = self.fallback_force()
            self.used["force_units"].append(u)
            out.append(force_factor(u, file=self.src, field=f"{self.where} channel "
                                    f"{self.labels[k]} (ANALOG:UNITS)"))
        return np.array(out)

    def moment_factors(self, cols: range, units: list[str] | None = None) -> np.ndarray:
        units = [u or self.fallback_moment() for u in
                 (units if units is not None else [self.units[k] for k in cols])]
        self.used["moment_units"].extend(units)
        return np.array([moment_factor(u or self.fallback_moment(), file=self.src,
                                       field=f"{self.where} channel {self.labels[k]} "
                                       "(ANALOG:UNITS)") for u, k in zip(units, cols)])

    def origin(self) -> np.ndarray:
        """FORCE_PLATFORM:ORIGIN of this plate in m (zeros if absent)."""
        origin = _param(self.p, "FORCE_PLATFORM", "ORIGIN")
        if origin is None:
            return np.zeros(3)
        origin = np.asarray(origin, dtype=float)
        if origin.size < 3 * (self.i + 1):
            return np.zeros(3)
        o = origin.reshape(3, -1)[:, self.i] * self.lf if origin.ndim > 1 else \
            origin[3 * self.i:3 * self.i + 3] * self.lf
        if not np.all(np.isfinite(o)):
            raise input_error("bad_parameter", f"plate {self.plate_no}: FORCE_PLATFORM:ORIGIN "
                              f"is not finite ({o.tolist()})", file=self.src,
                              field="FORCE_PLATFORM:ORIGIN")
        return o


_Decoded = tuple[np.ndarray, np.ndarray, np.ndarray, Any, list, list]


def _type1(ctx: _PlateContext) -> _Decoded:
    """Fx Fy Fz, COPx COPy (plate axes, from the plate centre), Tz."""
    warnings: list[str] = []
    force = ctx.sig[:, :3] * ctx.force_factors(range(3))
    cop_units = [u or ctx.length_unit for u in ctx.units[3:5]]
    lfs = np.array([length_factor(u, file=ctx.src, field=f"{ctx.where} channel {lab} "
                                  "(ANALOG:UNITS)") for u, lab in zip(cop_units, ctx.labels[3:5])])
    cop = np.column_stack([ctx.sig[:, 3:5] * lfs, np.zeros(len(force))])
    tz = ctx.sig[:, 5] * ctx.moment_factors(range(5, 6))[0]
    # moment about the surface centre: COP x F plus the free moment about z
    moment = np.cross(cop, force)
    moment[:, 2] += tz
    o = ctx.origin()
    return force, moment, np.zeros(3), None, [f"TYPE 1: moments from COP x F + Tz "
                                             f"(ORIGIN z {o[2]:g} m not needed)"], warnings


def _type2(ctx: _PlateContext) -> _Decoded:
    force = ctx.sig[:, :3] * ctx.force_factors(range(3))
    mf = ctx.moment_factors(range(3, 6))
    applied = [f"moments {ctx.units[3] or ctx.fallback_moment()} -> N*m"] if np.any(mf != 1) \
        else []
    return force, ctx.sig[:, 3:6] * mf, _surface(ctx.origin()), None, applied, []


def _type4(ctx: _PlateContext) -> _Decoded:
    cal = _param(ctx.p, "FORCE_PLATFORM", "CAL_MATRIX")
    if cal is None:
        raise input_error("missing_parameter", f"plate {ctx.plate_no}: TYPE 4 needs "
                          "FORCE_PLATFORM:CAL_MATRIX, which is absent", file=ctx.src,
                          field="FORCE_PLATFORM:CAL_MATRIX")
    cal = np.asarray(cal, dtype=float)
    if cal.ndim == 2:
        cal = cal[:, :, None]
    if cal.ndim != 3 or cal.shape[:2] != (6, 6) or cal.shape[2] <= ctx.i:
        raise input_error("missing_parameter", f"plate {ctx.plate_no}: FORCE_PLATFORM:CAL_MATRIX "
                          f"has shape {cal.shape}, expected (6, 6, n_plates)", file=ctx.src,
                          field="FORCE_PLATFORM:CAL_MATRIX")
    if not np.all(np.isfinite(cal[:, :, ctx.i])):
        raise input_error("bad_parameter", f"plate {ctx.plate_no}: FORCE_PLATFORM:CAL_MATRIX "
                          "holds non-finite values", file=ctx.src,
                          field="FORCE_PLATFORM:CAL_MATRIX")
    six = ctx.sig @ cal[:, :, ctx.i].T  # F = CAL @ v per sample
    ff = force_factor(ctx.fallback_force(), file=ctx.src, field="POINT:FORCE_UNITS")
    ctx.used["force_units"].extend([ctx.fallback_force()] * 3)
    m_units = [u if is_unit(u, "moment") else ctx.fallback_moment() for u in ctx.units[3:6]]
    mf = ctx.moment_factors(range(3, 6), m_units)
    applied = ["CAL_MATRIX applied (TYPE 4)"]
    if np.any(mf != 1):
        applied.append(f"moments {m_units[0]} -> N*m")
    return six[:, :3] * ff, six[:, 3:6] * mf, _surface(ctx.origin()), None, applied, []


def _type3(ctx: _PlateContext) -> _Decoded:
    """Kistler: fx12 fx34 fy14 fy23 fz1 fz2 fz3 fz4; ORIGIN = (a, b, az0)."""
    warnings: list[str] = []
    ch = ctx.sig * ctx.force_factors(range(8), unitless_ok=True, warnings=warnings)
    a, b, az0 = ctx.origin()
    if not (abs(a) > 0 and abs(b) > 0):
        warnings.append(f"FORCE_PLATFORM:ORIGIN gives Kistler sensor offsets a = {a:g} m, "
                        f"b = {b:g} m: moments and centre of pressure are then zero")
    fx12, fx34, fy14, fy23, fz1, fz2, fz3, fz4 = ch.T
    force = np.column_stack([fx12 + fx34, fy14 + fy23, fz1 + fz2 + fz3 + fz4])
    moment = np.column_stack([b * (fz1 + fz2 - fz3 - fz4),
                              a * (-fz1 + fz2 + fz3 - fz4),
                              b * (fx34 - fx12) + a * (fy14 - fy23)])
    poly = _param(ctx.p, "FORCE_PLATFORM", "FPCOPPOLY")
    fix = None
    applied = ["TYPE 3 (Kistler): forces and moments from the 8 channels, ORIGIN = a, b, az0"]
    if poly is not None:
        poly = np.asarray(poly, dtype=float).ravel()
        if poly.size >= 12 * (ctx.i + 1) and np.any(poly[12 * ctx.i:12 * ctx.i + 12] != 0):
            fix = poly[12 * ctx.i:12 * ctx.i + 12]
            applied.append("FPCOPPOLY centre-of-pressure correction applied")
    # az0 is negative (the surface above the sensors along a z-down axis); flip like ORIGIN
    return force, moment, np.array([0.0, 0.0, -abs(az0)]), fix, applied, warnings


def _surface(o: np.ndarray) -> np.ndarray:
    """Origin -> surface vector: C3D manual z negative; Vicon writes it positive (flip the
    whole vector, as BTK and ezc3d do)."""
    return o if o[2] <= 0 else -o


def _cop_lab(force: np.ndarray, moment: np.ndarray, o: np.ndarray, poly: np.ndarray,
             rot: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Kistler COP with the FPCOPPOLY correction (Kistler's documentation), lab x, y."""
    m_c = moment - np.cross(o, force)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = -m_c[:, 1] / force[:, 2]
        y = m_c[:, 0] / force[:, 2]
    dx = (poly[0] * y ** 4 + poly[1] * y ** 2 + poly[2]) * x ** 3 + \
        (poly[3] * y ** 4 + poly[4] * y ** 2 + poly[5]) * x
    dy = (poly[6] * x ** 4 + poly[7] * x ** 2 + poly[8]) * y ** 3 + \
        (poly[9] * x ** 4 + poly[10] * x ** 2 + poly[11]) * y
    cop_p = np.column_stack([x - dx, y - dy, np.zeros_like(x)])
    return (centre + cop_p @ rot.T)[:, :2]


_TYPES = {1: _type1, 2: _type2, 3: _type3, 4: _type4}


__all__ = ["read_c3d", "SUPPORTED_TYPES", "N_CHANNELS"]

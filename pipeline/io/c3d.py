"""C3D reader (through ezc3d) for force plates of TYPE 2 and TYPE 4, and markers.

What it handles, and how (all checked on real files in ``tests/test_real_data.py``):

* **ANALOG SCALE/OFFSET/GEN_SCALE**: ezc3d already returns analog values as
  ``(raw - OFFSET) * SCALE * GEN_SCALE`` (verified: the int16 Motion Analysis file's values
  are exact multiples of ``|SCALE|``; ezc3d's writer un-applies them so a written file
  reads back unchanged). They are therefore **not** applied again here.
* **FORCE_PLATFORM:CHANNEL** maps the six plate signals to analog channels (1-based);
  channels beyond ``ANALOG:USED`` make that plate unreadable with an error naming the plate
  and the missing channels, while the other plates and markers stay readable.
* **TYPE 2**: channels are Fx Fy Fz Mx My Mz in the units of ANALOG:UNITS (N or kN;
  N*mm or N*m; an empty unit string falls back to POINT:FORCE_UNITS / MOMENT_UNITS, then
  to N and N*<POINT:UNITS>). **TYPE 4**: channels are calibrated voltages; forces and
  moments are ``CAL_MATRIX @ v`` (6 x 6 per plate), in N and N*<POINT:UNITS> (or
  POINT:MOMENT_UNITS). Other types raise an error for that plate.
* **Plate geometry**: the plate axes come from FORCE_PLATFORM:CORNERS (corner 1 in the
  plate's (+x, +y) quadrant, 2 in (-x, +y), 3 in (-x, -y), 4 in (+x, -y)); a declared
  ``vertical_axis`` ('z' plate z up, '-z' plate z down; from session.toml) overrides them
  and is required if the corners are degenerate. Real Vicon files have the plate z axis
  pointing down and record Fz negative when loaded (the ground reaction); rotating it into
  the lab gives ``Fz`` compression positive. Vicon Workstation records the action on the
  plate instead; see :func:`pipeline.io.recording.plate_series` for how the sign is fixed.
  FORCE_PLATFORM:ORIGIN is, per the C3D manual, the vector from the sensor origin to the
  centre of the top surface in plate axes, with negative z (the surface lies above the
  sensor along a z-down axis). Vicon writes the opposite vector (positive z); like BTK and
  ezc3d, an ORIGIN with positive z is negated. The centre of pressure is computed from
  forces and moments about the sensor origin and expressed in the lab frame (m), NaN
  where ``|Fz| < cop_min_fz_n``.
* **POINT:UNITS** mm, cm or m -> m. Gaps (ezc3d NaN where the residual is negative, or a
  point at exactly (0, 0, 0)) -> NaN. Model outputs listed in POINT:ANGLES/FORCES/MOMENTS/
  POWERS/SCALARS/REACTIONS are not markers and are left out. Subject prefixes are
  stripped (``Name:LFHD`` -> ``LFHD``); duplicate labels get ``_2``... (listed in
  ``info['renamed_markers']``).
* **First frame != 1** and any point/analog rate ratio (e.g. 120/1080 Hz): both streams
  start at t = 0 s (the first frame's instant); ``info['first_frame']`` (1-based) and
  ``info['start_time_s']`` keep where the recording started.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..trial import TimeSeries
from .recording import (DEFAULT_COP_MIN_FZ_N, Recording, force_factor, input_error,
                        is_unit, length_factor, moment_factor, plate_series,
                        rotation_from_corners, rotation_from_vertical_axis, strip_prefix,
                        unique_names)

SUPPORTED_TYPES = (2, 4)
_NOT_MARKERS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")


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


def _open(path: Path) -> Any:
    import ezc3d

    if not path.exists():
        raise input_error("missing_file", "file not found", file=str(path))
    size = path.stat().st_size
    if size < 512:
        raise input_error("not_c3d", f"not a C3D file ({size} bytes; a C3D header alone is "
                          "512 bytes)", file=str(path))
    with open(path, "rb") as fh:
        head = fh.read(2)
    if head[1:2] != b"\x50":  # byte 2 of every C3D file is the key 0x50
        raise input_error("not_c3d", "not a C3D file (byte 2 is not the C3D key 0x50)",
                          file=str(path))
    try:
        c = ezc3d.c3d(str(path))
    except Exception as exc:  # ezc3d raises RuntimeError/ValueError/IOError on bad files
        raise input_error("not_c3d", f"cannot be read as C3D (truncated or corrupt?): "
                          f"{type(exc).__name__}: {exc}", file=str(path)) from None
    # ezc3d silently returns (and re-headers) fewer frames for a cut file: compare with
    # the frame count the file's own header and POINT:FRAMES promise.
    expected = _expected_frames(path)
    frames_param = _first_num(_param(c["parameters"], "POINT", "FRAMES"), 0)
    expected = max(expected, int(frames_param))
    n_frames = _n_frames(c)
    if expected > 0 and n_frames < expected:
        raise input_error("not_c3d", f"truncated C3D: the header promises {expected} frames, "
                          f"the file holds {n_frames}", file=str(path))
    return c


def _expected_frames(path: Path) -> int:
    """Frame count from the raw 512-byte header (words 4 and 5: first and last frame)."""
    with open(path, "rb") as fh:
        head = fh.read(512)
        fh.seek((head[0] - 1) * 512 if head[0] >= 1 else 512)
        phead = fh.read(4)
    big = len(phead) == 4 and phead[3] == 86  # processor type 86: MIPS, big-endian
    order = "big" if big else "little"
    first = int.from_bytes(head[6:8], order)
    last = int.from_bytes(head[8:10], order)
    return last - first + 1 if last >= first else 0


def _n_frames(c: Any) -> int:
    pts = c["data"]["points"]
    if pts.size and pts.shape[1] > 0:
        return int(pts.shape[2])
    return int(c["data"]["analogs"].shape[2] // max(1, _ratio(c)))


def _ratio(c: Any) -> int:
    pr = float(c["header"]["points"]["frame_rate"]) or 1.0
    ar = float(c["header"]["analogs"]["frame_rate"]) or pr
    return max(1, int(round(ar / pr)))


def read_c3d(path: str | os.PathLike, /, *, vertical_axis: str | None = None,
             cop_min_fz_n: float = DEFAULT_COP_MIN_FZ_N) -> Recording:
    """Read a C3D file into a :class:`Recording` (all plates, markers), SI units.

    Parameters
    ----------
    path : path-like
        The C3D file (never written).
    vertical_axis : {'z', '-z'}, optional
        Declared direction of the plates' z axis in the lab (session.toml ``[plate]
        vertical_axis``); overrides FORCE_PLATFORM:CORNERS.
    cop_min_fz_n : float
        Centre of pressure is NaN where ``|Fz|`` is below this, N.

    Returns
    -------
    Recording
        Plates ``Fx..Mz`` in N and N*m (converted from N*mm where the file says so), COP in
        m; markers in m (converted from POINT:UNITS).

    Raises
    ------
    InputError
        If the file is missing, not a C3D, truncated, or its rates/units are unusable.
        A single unreadable plate does not raise: its error is stored in
        ``Recording.plate_errors`` and raised by ``Recording.plate(i)``.
    """
    path = Path(path)
    src = str(path)
    c = _open(path)
    p = c["parameters"]
    header = c["header"]
    point_rate = float(_first_num(_param(p, "POINT", "RATE"), header["points"]["frame_rate"]))
    analog_rate = float(_first_num(_param(p, "ANALOG", "RATE"), header["analogs"]["frame_rate"]))
    analogs = np.asarray(c["data"]["analogs"], dtype=float)
    analogs = analogs[0] if analogs.ndim == 3 else analogs.reshape(0, 0)
    n_analog = analogs.shape[0]
    applied: list[str] = []

    length_unit = _first_str(_param(p, "POINT", "UNITS"), "mm")
    lf = length_factor(length_unit, file=src, field="POINT:UNITS")
    if lf != 1.0:
        applied.append(f"points {length_unit} -> m")

    markers, marker_info = _markers(c, p, lf, point_rate, src)
    if n_analog and not (analog_rate > 0):
        raise input_error("bad_rate", f"ANALOG:RATE must be positive, got {analog_rate}",
                          file=src, field="ANALOG:RATE")

    plates: list[TimeSeries | None] = []
    errors: dict[int, Any] = {}
    n_plates = int(_first_num(_param(p, "FORCE_PLATFORM", "USED"), 0))
    plate_info: list[dict[str, Any]] = []
    for i in range(n_plates):
        try:
            ts, pinfo = _plate(i, p, analogs, analog_rate, lf, length_unit, vertical_axis,
                               cop_min_fz_n, src)
            plates.append(ts)
            plate_info.append(pinfo)
        except InputError as exc:  # this plate is unreadable; the others still read
            plates.append(None)
            errors[i] = exc
            plate_info.append({"error": str(exc.detail)})

    first_frame = int(header["points"]["first_frame"]) + 1  # ezc3d's header is 0-based
    labels = [str(x) for x in (_param(p, "ANALOG", "LABELS", []) or [])]
    info = {
        "analog_rate_hz": analog_rate, "point_rate_hz": point_rate,
        "n_analog_channels": n_analog, "analog_labels": labels,
        "n_points": int(c["data"]["points"].shape[1]) if c["data"]["points"].size else 0,
        "first_frame": first_frame, "start_time_s": (first_frame - 1) / point_rate,
        "point_units": length_unit, "plates": plate_info, "applied": applied,
        **marker_info,
    }
    return Recording(src, "c3d", plates, errors, markers, info)


def _first_num(val: Any, default: float) -> float:
    if val is None:
        return float(default)
    arr = np.asarray(val, dtype=float).ravel()
    return float(arr[0]) if arr.size else float(default)


def _markers(c: Any, p: dict, lf: float, rate: float,
             src: str) -> tuple[TimeSeries | None, dict[str, Any]]:
    pts = np.asarray(c["data"]["points"], dtype=float)
    if pts.size == 0 or pts.shape[1] == 0:
        return None, {"n_markers": 0}
    if not rate > 0:
        raise input_error("bad_rate", f"POINT:RATE must be positive, got {rate}", file=src,
                          field="POINT:RATE")
    labels = [str(x) for x in (_param(p, "POINT", "LABELS", []) or [])]
    # long label lists continue in LABELS2, LABELS3, ... (C3D's 255-entry limit)
    k = 2
    while len(labels) < pts.shape[1] and _param(p, "POINT", f"LABELS{k}") is not None:
        labels += [str(x) for x in _param(p, "POINT", f"LABELS{k}")]
        k += 1
    labels += [f"point{j + 1}" for j in range(len(labels), pts.shape[1])]
    not_markers = set()
    for grp in _NOT_MARKERS:
        for lab in _param(p, "POINT", grp, []) or []:
            not_markers.add(str(lab).strip())
    resid = np.asarray(c["data"]["meta_points"]["residuals"], dtype=float)
    keep = [j for j, lab in enumerate(labels[: pts.shape[1]]) if lab.strip() not in not_markers]
    names, renamed = unique_names([strip_prefix(labels[j]) for j in keep])
    data = {}
    n_gaps = 0
    for name, j in zip(names, keep):
        xyz = pts[:3, j, :].T * lf
        gap = (resid[0, j, :] < 0) | np.all(xyz == 0.0, axis=1) | np.any(np.isnan(xyz), axis=1)
        xyz = xyz.copy()
        xyz[gap] = np.nan
        n_gaps += int(gap.sum())
        data[name] = xyz
    n = pts.shape[2]
    ts = TimeSeries(np.arange(n) / rate, data, {k: "m" for k in data}, rate)
    return ts, {"n_markers": len(data), "renamed_markers": renamed,
                "excluded_model_outputs": len(labels[: pts.shape[1]]) - len(keep),
                "marker_gap_samples": n_gaps}


def _plate(i: int, p: dict, analogs: np.ndarray, rate: float, lf: float, length_unit: str,
           vertical_axis: str | None, cop_min_fz_n: float,
           src: str) -> tuple[TimeSeries, dict[str, Any]]:
    plate_no = i + 1
    where = f"FORCE_PLATFORM plate {plate_no}"
    types = np.asarray(_param(p, "FORCE_PLATFORM", "TYPE", []), dtype=float).ravel()
    if types.size <= i:
        raise input_error("missing_parameter", f"plate {plate_no}: FORCE_PLATFORM:TYPE has no "
                          "entry for it", file=src, field="FORCE_PLATFORM:TYPE")
    ptype = int(types[i])
    if ptype not in SUPPORTED_TYPES:
        raise input_error("unsupported", f"plate {plate_no}: FORCE_PLATFORM:TYPE {ptype} is not "
                          f"supported (supported: {', '.join(map(str, SUPPORTED_TYPES))})",
                          file=src, field="FORCE_PLATFORM:TYPE")
    chan = _param(p, "FORCE_PLATFORM", "CHANNEL")
    if chan is None:
        raise input_error("missing_parameter", f"plate {plate_no}: no FORCE_PLATFORM:CHANNEL",
                          file=src, field="FORCE_PLATFORM:CHANNEL")
    chan = np.asarray(chan, dtype=float)
    chan = chan.reshape(chan.shape[0], -1)
    if chan.shape[1] <= i or chan.shape[0] < 6:
        raise input_error("missing_channels", f"plate {plate_no}: FORCE_PLATFORM:CHANNEL lists "
                          f"no 6 channels for it (shape {chan.shape})", file=src,
                          field="FORCE_PLATFORM:CHANNEL")
    idx = chan[:6, i].astype(int)
    n_analog = analogs.shape[0]
    missing = [int(k) for k in idx if not 1 <= k <= n_analog]
    if missing:
        raise input_error("missing_channels", f"plate {plate_no}: FORCE_PLATFORM:CHANNEL names "
                          f"analog channel(s) {', '.join(map(str, missing))}, but the file has "
                          f"only {n_analog} analog channel(s)", file=src,
                          field="FORCE_PLATFORM:CHANNEL")
    if not rate > 0:
        raise input_error("bad_rate", f"plate {plate_no}: ANALOG:RATE not positive", file=src,
                          field="ANALOG:RATE")
    sig = analogs[idx - 1, :].T  # (n, 6)
    units = [str(u).strip() for u in (_param(p, "ANALOG", "UNITS", []) or [])]
    labels = [str(u).strip() for u in (_param(p, "ANALOG", "LABELS", []) or [])]
    ch_units = [units[k - 1] if k - 1 < len(units) else "" for k in idx]
    ch_labels = [labels[k - 1] if k - 1 < len(labels) else f"channel{k}" for k in idx]
    fallback_f = _first_str(_param(p, "POINT", "FORCE_UNITS"), "N")
    fallback_m = _first_str(_param(p, "POINT", "MOMENT_UNITS"), f"N{length_unit}")
    applied = []
    if ptype == 4:
        cal = _param(p, "FORCE_PLATFORM", "CAL_MATRIX")
        if cal is None:
            raise input_error("missing_parameter", f"plate {plate_no}: TYPE 4 needs "
                              "FORCE_PLATFORM:CAL_MATRIX, which is absent", file=src,
                              field="FORCE_PLATFORM:CAL_MATRIX")
        cal = np.asarray(cal, dtype=float)
        if cal.ndim == 2:
            cal = cal[:, :, None]
        if cal.shape[:2] != (6, 6) or cal.shape[2] <= i:
            raise input_error("missing_parameter", f"plate {plate_no}: FORCE_PLATFORM:CAL_MATRIX "
                              f"has shape {cal.shape}, expected (6, 6, n_plates)", file=src,
                              field="FORCE_PLATFORM:CAL_MATRIX")
        sig = sig @ cal[:, :, i].T  # F = CAL @ v per sample
        applied.append("CAL_MATRIX applied (TYPE 4)")
        f_units = [fallback_f] * 3
        m_units = [u if is_unit(u, "moment") else fallback_m for u in ch_units[3:]]
    else:
        f_units = [u if u else fallback_f for u in ch_units[:3]]
        m_units = [u if u else fallback_m for u in ch_units[3:]]
    ff = np.array([force_factor(u, file=src, field=f"{where} channel {lab}")
                   for u, lab in zip(f_units, ch_labels[:3])])
    mf = np.array([moment_factor(u, file=src, field=f"{where} channel {lab}")
                   for u, lab in zip(m_units, ch_labels[3:])])
    force = sig[:, :3] * ff
    moment = sig[:, 3:6] * mf
    if np.any(mf != 1.0):
        applied.append(f"moments {m_units[0]} -> N*m")

    corners = _param(p, "FORCE_PLATFORM", "CORNERS")
    centre = np.zeros(3)
    rot_c = None
    if corners is not None:
        corners = np.asarray(corners, dtype=float)
        if corners.ndim == 2:
            corners = corners[:, :, None]
        if corners.shape[:2] == (3, 4) and corners.shape[2] > i:
            cm = corners[:, :, i].T * lf  # (4, 3) in m
            rot_c = rotation_from_corners(cm)
            centre = cm.mean(axis=0)
    if vertical_axis is not None:
        rot = rotation_from_vertical_axis(vertical_axis, file=src)
        axes_from = f"session.toml vertical_axis={vertical_axis}"
    elif rot_c is not None:
        rot = rot_c
        axes_from = "FORCE_PLATFORM:CORNERS"
    else:
        raise input_error("missing_parameter", f"plate {plate_no}: FORCE_PLATFORM:CORNERS absent "
                          "or degenerate; declare [plate] vertical_axis ('z' or '-z') in "
                          "session.toml", file=src, field="FORCE_PLATFORM:CORNERS")
    origin = _param(p, "FORCE_PLATFORM", "ORIGIN")
    o = np.zeros(3)
    if origin is not None:
        origin = np.asarray(origin, dtype=float)
        origin = origin.reshape(3, -1) if origin.size >= 3 else np.zeros((3, 1))
        if origin.shape[1] > i:
            o = origin[:, i] * lf
    # C3D manual: ORIGIN z is negative (surface above the sensor origin along a z-down
    # axis). Vicon writes it positive; flip the whole vector, as BTK and ezc3d do.
    origin_to_surface = o if o[2] <= 0 else -o
    ts, notes = plate_series(force, moment, rate=rate, rotation=rot, centre_m=centre,
                             origin_m=origin_to_surface, cop_min_fz_n=cop_min_fz_n)
    applied += notes
    return ts, {"type": ptype, "channels": [int(k) for k in idx], "labels": ch_labels,
                "force_units": f_units, "moment_units": m_units, "axes_from": axes_from,
                "rotation": rot.tolist(), "centre_m": centre.tolist(),
                "origin_m": origin_to_surface.tolist(), "applied": applied}


__all__ = ["read_c3d", "SUPPORTED_TYPES"]

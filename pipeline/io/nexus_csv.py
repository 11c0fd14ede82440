"""Vicon Nexus CSV export: ``Devices`` and/or ``Trajectories`` sections.

Layout of each section (as Nexus writes it)::

    Devices                      <- section name
    300                          <- rate in Hz
    ,,Plate #1 - Force,,,Plate #1 - Moment,,,Plate #1 - CoP,,,EMG - Voltage,,...
    Frame,Sub Frame,Fx,Fy,Fz,Mx,My,Mz,Cx,Cy,Cz,VL,RF,...
    ,,N,N,N,N.mm,N.mm,N.mm,mm,mm,mm,V,V,...
    1,0,...                      <- data: frame, sub frame, values
    (blank row)                  <- end of section

Quirks handled: rows padded with trailing commas (cut to the header's width), sub-frames
(device rows are placed at ``(frame - first) * n_sub + sub``; a missing row is a gap),
empty cells (gaps -> NaN), units row (N, kN; N.mm, N.m; mm, m -> SI), subject prefixes on
marker names (``Angelica:HV`` -> ``HV``).

Force plates are the device groups named ``<plate> - Force``, ``<plate> - Moment`` and
``<plate> - CoP``. Nexus exports them in the lab (global) frame with the CoP as lab
coordinates; the force's sign is normalised to the ground reaction (Fz compression
positive, see :func:`pipeline.io.recording.plate_series`); the moments are kept about the
point Nexus reports them at, and the CoP is taken from the file (masked where unloaded).
"""

from __future__ import annotations

import csv
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from ..trial import TimeSeries
from .recording import (DEFAULT_COP_MIN_FZ_N, Recording, force_factor, input_error,
                        length_factor, moment_factor, plate_series, strip_prefix,
                        unique_names)

SECTIONS = ("Devices", "Trajectories", "Model Outputs", "Joints", "Segments")
_PLATE_GROUP = re.compile(r"^(?P<plate>.*?)\s*-\s*(?P<part>Force|Moment|CoP)$", re.I)


def _is_blank(row: list[str]) -> bool:
    return all(not c.strip() for c in row)


def _sections(rows: list[list[str]], src: str) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    i = 0
    while i < len(rows):
        row = rows[i]
        name = row[0].strip() if row else ""
        if name in SECTIONS and all(not c.strip() for c in row[1:]):
            if i + 4 >= len(rows) + 1:
                raise input_error("bad_csv", f"section {name!r} is cut short", file=src,
                                  field=name)
            try:
                rate = float(rows[i + 1][0])
            except (IndexError, ValueError):
                raise input_error("bad_csv", f"section {name!r}: line {i + 2} should hold the "
                                  "rate in Hz", file=src, field=name) from None
            names, header, units = rows[i + 2], rows[i + 3], rows[i + 4]
            if len(header) < 2 or header[0].strip() != "Frame":
                raise input_error("bad_csv", f"section {name!r}: line {i + 4} should start "
                                  "with 'Frame,Sub Frame'", file=src, field=name)
            width = max(k for k, c in enumerate(header) if c.strip()) + 1
            j = i + 5
            data = []
            while j < len(rows) and not _is_blank(rows[j]):
                first = rows[j][0].strip()
                if first in SECTIONS:
                    break
                data.append((j + 1, rows[j][:width] + [""] * (width - len(rows[j]))))
                j += 1
            out[name] = {"rate": rate, "names": (names + [""] * width)[:width],
                         "header": [c.strip() for c in header[:width]],
                         "units": [c.strip() for c in (units + [""] * width)[:width]],
                         "rows": data, "line": i + 1}
            i = j
        else:
            i += 1
    return out


def _numeric(sec: dict[str, Any], src: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = len(sec["rows"])
    width = len(sec["header"])
    frames = np.empty(n, dtype=int)
    subs = np.zeros(n, dtype=int)
    vals = np.full((n, width - 2), np.nan)
    for r, (line, row) in enumerate(sec["rows"]):
        try:
            frames[r] = int(float(row[0]))
            subs[r] = int(float(row[1])) if row[1].strip() else 0
        except ValueError:
            raise input_error("bad_csv", f"line {line}: frame/sub frame {row[:2]!r} is not a "
                              "number", file=src, field="Frame") from None
        for k, cell in enumerate(row[2:]):
            cell = cell.strip()
            if cell:
                try:
                    vals[r, k] = float(cell)
                except ValueError:
                    raise input_error("bad_csv", f"line {line}: {cell!r} is not a number",
                                      file=src, field=sec["header"][k + 2]) from None
    return frames, subs, vals


def _groups(names: list[str]) -> list[tuple[str, list[int]]]:
    groups: list[tuple[str, list[int]]] = []
    for k, nm in enumerate(names):
        if k < 2:
            continue
        if nm.strip():
            groups.append((nm.strip(), [k]))
        elif groups:
            groups[-1][1].append(k)
    return groups


def read_nexus_csv(path: str | os.PathLike, /, *,
                   cop_min_fz_n: float = DEFAULT_COP_MIN_FZ_N) -> Recording:
    """Read a Vicon Nexus CSV export into a :class:`Recording`.

    Parameters
    ----------
    path : path-like
        The CSV file (never written).
    cop_min_fz_n : float
        Centre of pressure is NaN where ``|Fz|`` is below this, N.

    Returns
    -------
    Recording
        Plates from the Devices section (N, N*m from N.mm, CoP m from mm), markers from the
        Trajectories section ((n, 3) in m from mm, NaN for gaps).

    Raises
    ------
    InputError
        If the file is missing, has neither section, or a cell is not a number.
    """
    path = Path(path)
    src = str(path)
    if not path.exists():
        raise input_error("missing_file", "file not found", file=src)
    with open(path, newline="", encoding="utf-8-sig", errors="replace") as fh:
        rows = list(csv.reader(fh))
    secs = _sections(rows, src)
    if "Devices" not in secs and "Trajectories" not in secs:
        raise input_error("bad_csv", "not a Vicon Nexus CSV export (no 'Devices' or "
                          "'Trajectories' section)", file=src)
    info: dict[str, Any] = {"sections": list(secs), "applied": []}
    plates: list[TimeSeries | None] = []
    errors: dict[int, Any] = {}
    markers = None
    if "Devices" in secs:
        plates, errors, dinfo = _devices(secs["Devices"], secs.get("Trajectories"), src,
                                         cop_min_fz_n)
        info.update(dinfo)
    if "Trajectories" in secs:
        markers, tinfo = _trajectories(secs["Trajectories"], src)
        info.update(tinfo)
    return Recording(src, "nexus_csv", plates, errors, markers, info)


def _place(frames: np.ndarray, subs: np.ndarray, vals: np.ndarray, n_sub: int) -> np.ndarray:
    """Put each row at its (frame, sub frame) sample; missing samples stay NaN (gaps)."""
    idx = (frames - frames.min()) * n_sub + subs
    out = np.full((int(idx.max()) + 1 if idx.size else 0, vals.shape[1]), np.nan)
    out[idx] = vals
    return out


def _devices(sec: dict[str, Any], traj: dict[str, Any] | None, src: str,
             cop_min_fz_n: float) -> tuple[list, dict, dict[str, Any]]:
    frames, subs, vals = _numeric(sec, src)
    rate = sec["rate"]
    if not rate > 0:
        raise input_error("bad_rate", f"Devices rate must be positive, got {rate}", file=src,
                          field="Devices")
    n_sub = int(subs.max()) + 1 if subs.size else 1
    if traj is not None and traj["rate"] > 0:
        n_sub = max(n_sub, int(round(rate / traj["rate"])))
    data = _place(frames, subs, vals, n_sub) if len(frames) else vals
    groups = _groups(sec["names"])
    plates_parts: dict[str, dict[str, list[int]]] = {}
    order: list[str] = []
    n_other = 0
    for name, cols in groups:
        m = _PLATE_GROUP.match(name)
        if m:
            key = m.group("plate")
            if key not in plates_parts:
                plates_parts[key] = {}
                order.append(key)
            plates_parts[key][m.group("part").lower()] = cols
        else:
            n_other += len(cols)
    plates: list[TimeSeries | None] = []
    errors: dict[int, Any] = {}
    pinfo = []
    for i, key in enumerate(order):
        parts = plates_parts[key]
        missing = [p for p in ("force", "moment") if len(parts.get(p, [])) != 3]
        if missing:
            errors[i] = input_error("missing_channels", f"plate {i + 1} ({key}): missing or "
                                    f"incomplete {' and '.join(missing)} columns (need 3 "
                                    "each)", file=src, field="Devices")
            plates.append(None)
            pinfo.append({"name": key, "error": errors[i].detail})
            continue
        fcols, mcols = parts["force"], parts["moment"]
        ff = np.array([force_factor(sec["units"][k] or "N", file=src,
                                    field=f"{key} {sec['header'][k]}") for k in fcols])
        mf = np.array([moment_factor(sec["units"][k] or "N.mm", file=src,
                                     field=f"{key} {sec['header'][k]}") for k in mcols])
        force = data[:, [k - 2 for k in fcols]] * ff
        moment = data[:, [k - 2 for k in mcols]] * mf
        cop = None
        if len(parts.get("cop", [])) >= 2:
            ccols = parts["cop"]
            lf = np.array([length_factor(sec["units"][k] or "mm", file=src,
                                         field=f"{key} {sec['header'][k]}") for k in ccols[:2]])
            cop = data[:, [k - 2 for k in ccols[:2]]] * lf
        ts, notes = plate_series(force, moment, rate=rate, cop_m=cop, cop_min_fz_n=cop_min_fz_n)
        plates.append(ts)
        assumed = [f"{sec['header'][k]} has no unit: taken as "
                   f"{'N' if k in fcols else 'N.mm' if k in mcols else 'mm'}"
                   for k in list(fcols) + list(mcols) + list(parts.get("cop", [])[:2])
                   if not sec["units"][k]]
        pinfo.append({"name": key, "applied": notes, "cop_from": "file" if cop is not None
                      else "moments", "warnings": assumed + list(notes)})
    info = {"analog_rate_hz": rate, "n_analog_channels": len(sec["header"]) - 2,
            "n_other_device_channels": n_other, "plates": pinfo, "sub_frames": n_sub,
            "device_gap_samples": int(np.isnan(data).all(axis=1).sum()) if data.size else 0}
    return plates, errors, info


def _trajectories(sec: dict[str, Any], src: str) -> tuple[TimeSeries | None, dict[str, Any]]:
    frames, subs, vals = _numeric(sec, src)
    rate = sec["rate"]
    if not rate > 0:
        raise input_error("bad_rate", f"Trajectories rate must be positive, got {rate}",
                          file=src, field="Trajectories")
    data = _place(frames, subs * 0, vals, 1) if len(frames) else vals
    groups = _groups(sec["names"])
    names, renamed = unique_names([strip_prefix(nm) for nm, _ in groups])
    out = {}
    for name, (_, cols) in zip(names, groups):
        if len(cols) < 3:
            raise input_error("bad_csv", f"marker {name!r} has {len(cols)} columns, expected 3 "
                              "(X, Y, Z)", file=src, field=name)
        lf = length_factor(sec["units"][cols[0]] or "mm", file=src, field=f"{name} units")
        out[name] = data[:, [k - 2 for k in cols[:3]]] * lf
    n = data.shape[0]
    gaps = int(sum(np.isnan(v).any(axis=1).sum() for v in out.values()))
    ts = TimeSeries(np.arange(n) / rate, out, {k: "m" for k in out}, rate) if out else None
    return ts, {"point_rate_hz": rate, "n_markers": len(out), "n_points": len(out),
                "renamed_markers": renamed, "marker_gap_samples": gaps,
                "marker_empty_cells": int(np.isnan(vals).sum())}


__all__ = ["read_nexus_csv"]

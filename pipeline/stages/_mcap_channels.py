"""The raw-stream channels of the MCAP log: trials, plate, GRF arrow, frames, markers, events.

Message builders of :mod:`pipeline.stages.export` for what ingest, screen and peaks stored;
they only format and write (times in s on the log's axis, forces in N, positions in m).
The 3D channels use Foxglove's official protobuf schemas (:mod:`pipeline.io.mcaplog`):

* ``/tf`` (``foxglove.FrameTransform``): the plate frame ``plate`` in the lab frame
  ``lab`` (the package's z-up lab, the root frame), once per trial at its first sample,
  before anything drawn in ``plate``: translation the centre of the plate's top surface,
  rotation the plate axes (ingest's ``info['plates'][i]`` ``centre_m`` and ``rotation``,
  from FORCE_PLATFORM:CORNERS or ``[plate] vertical_axis``).
* ``/plate/scene`` (``foxglove.SceneUpdate``): entity ``plate_outline`` (frame ``plate``,
  a closed line around the top surface, for the trial's span) and entity ``grf`` (frame
  ``lab``), the ground reaction on the body as an arrow from the centre of pressure along
  (Fx, Fy, Fz), total length (shaft + head) ``|F| * GRF_SCALE_M_PER_N``, one per loaded
  plate sample (where the CoP is defined), living ``ARROW_LIFETIME_SAMPLES`` samples.
* ``/markers/scene`` (``foxglove.SceneUpdate``): entity ``markers`` (frame ``lab``), one
  sphere per visible marker per frame, living ``MARKER_LIFETIME_FRAMES`` frames, so that
  nothing stays on screen after a trial or across a gap.
* ``/events`` (``foxglove.Log``): an ingest failure (ERROR), screen's verdict at the
  trial's first sample (INFO accepted, WARNING otherwise, with its reasons), screen's
  impact instant and the points A-D of peaks (INFO), each at its own instant.

The archive does not keep the plates' CORNERS (only their centre and axes), so the
outline's size is the plate model's (``[plate] model`` of session.toml: AMTI names
BP/OPT models by their size in mm, ``BP400600`` is 400 x 600 mm, taken along the plate's
x and y) or, for any other model, :data:`DEFAULT_PLATE_SIZE_M` (the paper's BP400600);
corners stored by ingest as ``info['plates'][i]['corners_m']`` (lab, m) are used when
present. The outline entity's metadata says which (``size_from``).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from ..errors import ArchiveError
from ..io import mcaplog

PLATE_FIELDS = ("Fx", "Fy", "Fz", "Mx", "My", "Mz", "COPx", "COPy")
#: Arrow length per newton of ground reaction, m/N (1 kN is drawn 0.5 m long).
GRF_SCALE_M_PER_N = 5e-4
#: A GRF arrow lives this many plate samples (then the next replaces it, or none).
ARROW_LIFETIME_SAMPLES = 2
#: A marker sphere lives this many motion-capture frames.
MARKER_LIFETIME_FRAMES = 2
#: Outline size when the plate model is unknown: the paper's AMTI BP400600, m.
DEFAULT_PLATE_SIZE_M = (0.4, 0.6)
MARKER_DIAMETER_M = 0.014
#: Sphere colours of the 3D view: head, shoulders, pelvis, hands, feet (RGB 0-1).
_MARKER_COLOURS = {"FHD": (0.9, 0.2, 0.2), "SHO": (0.2, 0.5, 0.9), "ASI": (0.2, 0.7, 0.3),
                   "FIN": (0.9, 0.6, 0.1), "TOE": (0.6, 0.3, 0.8)}
_LEVEL = {"accepted": Log.INFO}  # any other verdict is a WARNING


def finite(v: Any) -> float | None:
    """``v`` as a float, or None if it is missing, not a number or not finite."""
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def declare(log: mcaplog.McapLog, /, *, markers: bool) -> None:
    """Register the raw-stream channels (the models' are registered as they come)."""
    log.channel("/trial", schema="pipeline.TrialInfo")
    log.channel("/plate", schema="pipeline.PlateSample")
    log.channel("/peaks", schema="pipeline.TrialPeaks")
    log.channel("/events", schema="foxglove.Log")
    log.channel("/tf", schema="foxglove.FrameTransform")
    log.channel("/plate/scene", schema="foxglove.SceneUpdate")
    if markers:
        log.channel("/markers", schema="pipeline.MarkerFrame")
        log.channel("/markers/scene", schema="foxglove.SceneUpdate")


# --------------------------------------------------------------------------- geometry
@dataclass(frozen=True)
class PlateGeometry:
    """The trial's plate in the lab (m): top-surface centre, axes (columns), outline."""

    centre: np.ndarray
    rotation: np.ndarray
    outline: np.ndarray
    """Corners of the top surface in the plate frame, (4, 3), m."""
    axes_from: str
    size_from: str


def plate_size_m(model: str, /) -> tuple[tuple[float, float], str]:
    """Top-surface size of a plate model along the plate's x and y, m, and its source.

    AMTI BP/OPT models name their size in mm (``BP400600`` is 400 x 600 mm); anything
    else is :data:`DEFAULT_PLATE_SIZE_M`.
    """
    m = re.search(r"\b(?:BP|OPT)(\d{3,4})(\d{3,4})\b", model)
    if m and len(m.group(1)) == len(m.group(2)):
        return (int(m.group(1)) / 1000, int(m.group(2)) / 1000), f"plate model {model}"
    return DEFAULT_PLATE_SIZE_M, (f"default {DEFAULT_PLATE_SIZE_M[0]} x "
                                  f"{DEFAULT_PLATE_SIZE_M[1]} m (plate model "
                                  f"{model or 'not given'} has no known size)")


def plate_geometry(trial: Any, session: Mapping[str, Any], /, *, file: str) -> PlateGeometry:
    """The plate a trial was recorded on, from ingest's plate info and session.toml.

    Without plate info (a reader that gives none) the plate frame is the lab's axes at
    (0, 0, ``[plate] surface_z_m`` or 0), where those readers place the centre of pressure.

    Raises
    ------
    ArchiveError
        If the stored axes are not a rotation, or stored corners are not 4 x 3 numbers.
    """
    plates = trial.info.get("plates") or []
    idx = int(trial.info.get("plate_index", 0) or 0)
    p = plates[idx] if isinstance(plates, list) and idx < len(plates) and isinstance(
        plates[idx], dict) else {}
    field = f"trials/{trial.trial_id}/info/plates/{idx}"
    sess = session.get("plate", {}) if isinstance(session.get("plate"), dict) else {}
    if "rotation" in p and "centre_m" in p:
        rot, centre = np.asarray(p["rotation"], float), np.asarray(p["centre_m"], float)
        axes_from = str(p.get("axes_from", "ingest"))
    else:
        rot = np.eye(3)
        centre = np.array([0.0, 0.0, finite(sess.get("surface_z_m")) or 0.0])
        axes_from = "default: lab axes (no plate geometry stored)"
    if rot.shape != (3, 3) or centre.shape != (3,) or not np.allclose(
            rot.T @ rot, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
        raise ArchiveError("the plate axes are not a rotation (orthonormal, det +1)",
                           file=file, trial=trial.trial_id, field=f"{field}/rotation")
    if "corners_m" in p:
        corners = np.asarray(p["corners_m"], float)
        if corners.shape != (4, 3) or not np.all(np.isfinite(corners)):
            raise ArchiveError(f"corners_m must be 4 x 3 finite numbers (m), got shape "
                               f"{corners.shape}", file=file, trial=trial.trial_id,
                               field=f"{field}/corners_m")
        outline, size_from = (corners - centre) @ rot, "FORCE_PLATFORM:CORNERS"
    else:
        (sx, sy), size_from = plate_size_m(str(sess.get("model", "")))
        outline = np.array([[sx / 2, sy / 2, 0], [-sx / 2, sy / 2, 0], [-sx / 2, -sy / 2, 0],
                            [sx / 2, -sy / 2, 0]])
    return PlateGeometry(centre, rot, outline, axes_from, size_from)


def quaternion(rot: np.ndarray, /) -> tuple[float, float, float, float]:
    """Unit quaternion ``(x, y, z, w)`` of a rotation matrix (Shepperd's method)."""
    r = np.asarray(rot, float)
    tr = np.trace(r)
    if tr > 0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = ((r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4)
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        v = [0.0, 0.0, 0.0]
        v[i], v[j], v[k] = s / 4, (r[j, i] + r[i, j]) / s, (r[k, i] + r[i, k]) / s
        q = (*v, (r[k, j] - r[j, k]) / s)
    n = math.sqrt(sum(c * c for c in q))
    return tuple(float(c / n) for c in q)  # type: ignore[return-value]


def arrow_quaternions(d: np.ndarray, /) -> np.ndarray:
    """Quaternions ``(x, y, z, w)`` turning +x onto each unit vector of ``d`` (n, 3)."""
    d = np.asarray(d, float)
    q = np.column_stack([np.zeros(len(d)), -d[:, 2], d[:, 1], 1.0 + d[:, 0]])
    back = q[:, 3] < 1e-9  # pointing along -x: half a turn about z
    q[back] = (0.0, 0.0, 1.0, 0.0)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


# --------------------------------------------------------------------------- writers
def write_trial(log: mcaplog.McapLog, tid: str, t_ns: int, /, *, row: Mapping[str, Any],
                status: str, reason: str, source: str, screen: Mapping[str, Any],
                representative_of: str | None, log_offset_s: float) -> None:
    """``/trial`` at the trial's first sample; a failed trial also gets an ERROR log."""
    log.write("/trial", log_time_ns=t_ns, message={
        "trial_id": tid, "test": str(row.get("test", "")),
        "drop_height_m": finite(row.get("drop_height_m")), "status": status,
        "reason": reason, "verdict": screen.get("verdict"),
        "reasons": [str(r) for r in screen.get("reasons", [])],
        "angle_deg": screen.get("angle_deg"), "representative_of": representative_of,
        "log_offset_s": log_offset_s, "source": source})
    if status != "read":
        _log(log, t_ns, Log.ERROR, "pipeline.ingest", f"{tid}: ingest failed: {reason}",
             source)


def _log(log: mcaplog.McapLog, t_ns: int, level: int, name: str, text: str, file: str) -> None:
    msg = Log(level=level, message=text, name=name, file=file)
    msg.timestamp.FromNanoseconds(t_ns)
    log.write("/events", log_time_ns=t_ns, message=msg)


def write_frame(log: mcaplog.McapLog, tid: str, t_ns: int, geo: PlateGeometry, /, *,
                lifetime_ns: int) -> None:
    """``/tf`` lab -> plate, then the plate outline (frame ``plate``) for ``lifetime_ns``."""
    tf = FrameTransform(parent_frame_id="lab", child_frame_id="plate")
    tf.timestamp.FromNanoseconds(t_ns)
    tf.translation.x, tf.translation.y, tf.translation.z = (float(c) for c in geo.centre)
    r = tf.rotation
    r.x, r.y, r.z, r.w = quaternion(geo.rotation)
    log.write("/tf", log_time_ns=t_ns, message=tf)
    up = SceneUpdate()
    e = up.entities.add(frame_id="plate", id="plate_outline")
    e.timestamp.FromNanoseconds(t_ns)
    e.lifetime.FromNanoseconds(max(int(lifetime_ns), 1))
    for k, v in (("trial_id", tid), ("axes_from", geo.axes_from), ("size_from", geo.size_from)):
        e.metadata.add(key=k, value=v)
    line = e.lines.add(type=LinePrimitive.LINE_LOOP, thickness=0.004, scale_invariant=False)
    line.pose.orientation.w = 1.0
    line.color.r, line.color.g, line.color.b, line.color.a = 0.2, 0.2, 0.2, 1.0
    for c in geo.outline:
        line.points.add(x=float(c[0]), y=float(c[1]), z=float(c[2]))
    log.write("/plate/scene", log_time_ns=t_ns, message=up)


def write_plate(log: mcaplog.McapLog, trial: Any, origin: float, test: str,
                geo: PlateGeometry) -> None:
    """``/plate`` per sample (N, N*m, m) and the ``grf`` arrow per loaded sample."""
    t = trial.plate.time
    t_ns = np.round((origin + t) * 1e9).astype(np.int64).tolist()
    cols = {k: np.asarray(trial.plate.data[k], float) for k in PLATE_FIELDS
            if k in trial.plate.data}
    lists = {k: [x if math.isfinite(x) else None for x in col.tolist()]
             for k, col in cols.items()}
    tid, tt = trial.trial_id, t.tolist()
    for i, tn in enumerate(t_ns):
        msg: dict[str, Any] = {"trial_id": tid, "test": test, "t": tt[i]}
        for k, col in lists.items():
            msg[k] = col[i]
        log.write("/plate", log_time_ns=tn, message=msg, ready=True)
    if not {"Fx", "Fy", "Fz", "COPx", "COPy"} <= set(cols):
        return
    f = np.column_stack([cols["Fx"], cols["Fy"], cols["Fz"]])
    mag = np.linalg.norm(f, axis=1)
    ok = np.isfinite(cols["COPx"]) & np.isfinite(cols["COPy"]) & np.isfinite(mag) & (mag > 0)
    if not ok.any():
        return
    idx = np.flatnonzero(ok)
    q = arrow_quaternions(f[idx] / mag[idx, None])
    length = mag[idx] * GRF_SCALE_M_PER_N
    head = np.minimum(0.25 * length, 0.04)
    up = SceneUpdate()  # one message reused: only the numbers change from sample to sample
    e = up.entities.add(frame_id="lab", id="grf")
    e.lifetime.FromNanoseconds(int(round(ARROW_LIFETIME_SAMPLES / trial.plate.rate * 1e9)))
    e.metadata.add(key="trial_id", value=tid)
    e.metadata.add(key="scale_m_per_N", value=repr(GRF_SCALE_M_PER_N))
    force_kv = e.metadata.add(key="force_N")
    a = e.arrows.add(shaft_diameter=0.008, head_diameter=0.02)
    a.color.r, a.color.g, a.color.b, a.color.a = 0.85, 0.1, 0.1, 0.9
    pos, ori, ts = a.pose.position, a.pose.orientation, e.timestamp
    z = float(geo.centre[2])  # the CoP lies on the top surface
    for k, i in enumerate(idx.tolist()):
        ts.FromNanoseconds(t_ns[i])
        pos.x, pos.y, pos.z = float(cols["COPx"][i]), float(cols["COPy"][i]), z
        ori.x, ori.y, ori.z, ori.w = (float(c) for c in q[k])
        a.shaft_length = float(length[k] - head[k])
        a.head_length = float(head[k])
        force_kv.value = f"{mag[i]:.3f}"
        log.write("/plate/scene", log_time_ns=t_ns[i], message=up)


def write_markers(log: mcaplog.McapLog, trial: Any, origin: float) -> None:
    """One ``/markers`` (JSON) and one ``/markers/scene`` message per frame (m, lab)."""
    t = trial.markers.time
    names = list(trial.markers.data)
    data = np.stack([np.asarray(trial.markers.data[k], float) for k in names], axis=1)
    seen = np.all(np.isfinite(data), axis=2)  # (frames, markers)
    t_ns = np.round((origin + t) * 1e9).astype(np.int64).tolist()
    up = SceneUpdate()
    e = up.entities.add(frame_id="lab", id="markers")
    e.lifetime.FromNanoseconds(int(round(MARKER_LIFETIME_FRAMES / trial.markers.rate * 1e9)))
    e.metadata.add(key="trial_id", value=trial.trial_id)
    shown: tuple[bool, ...] | None = None
    positions: list[Any] = []
    for i, tn in enumerate(t_ns):
        row = data[i].tolist()
        vis = tuple(seen[i].tolist())
        markers = {n: ({"x": p[0], "y": p[1], "z": p[2]} if v else None)
                   for n, p, v in zip(names, row, vis)}
        log.write("/markers", log_time_ns=tn,
                  message={"trial_id": trial.trial_id, "t": float(t[i]), "markers": markers})
        if vis != shown:  # the set of visible markers changed: rebuild the spheres
            del e.spheres[:]
            positions = []
            for n, v in zip(names, vis):
                if v:
                    s = e.spheres.add()
                    s.pose.orientation.w = 1.0
                    s.size.x = s.size.y = s.size.z = MARKER_DIAMETER_M
                    s.color.r, s.color.g, s.color.b = _MARKER_COLOURS.get(n[-3:], (.5, .5, .5))
                    s.color.a = 1.0
                    positions.append(s.pose.position)
            shown = vis
        e.timestamp.FromNanoseconds(tn)
        for p, (x, y, zz) in zip(positions, (r for r, v in zip(row, vis) if v)):
            p.x, p.y, p.z = x, y, zz
        log.write("/markers/scene", log_time_ns=tn, message=up)


def write_results(log: mcaplog.McapLog, tid: str, origin: float, t0: float, /, *,
                  row: Mapping[str, Any], screen: Mapping[str, Any], peaks: Mapping[str, Any],
                  source: str) -> None:
    """What screen and peaks found for a read trial: :func:`write_events`, and
    :func:`write_peaks` if peaks measured it."""
    write_events(log, tid, origin, t0, screen=screen, peaks=peaks, source=source)
    if peaks:
        write_peaks(log, tid, origin, test=str(row.get("test", "")),
                    height=finite(row.get("drop_height_m")), screen=screen, peaks=peaks)


def write_events(log: mcaplog.McapLog, tid: str, origin: float, t0: float, /, *,
                 screen: Mapping[str, Any], peaks: Mapping[str, Any], source: str) -> None:
    """``/events`` (foxglove.Log): the verdict at ``t0``, the impact and A-D at theirs."""
    ns = mcaplog.seconds_to_ns
    if screen.get("verdict") is not None:
        verdict = str(screen["verdict"])
        text = f"{tid}: {verdict}"
        if finite(screen.get("angle_deg")) is not None:
            text += f" (angle {float(screen['angle_deg']):.1f} deg)"
        if screen.get("reasons"):
            text += ": " + "; ".join(str(r) for r in screen["reasons"])
        _log(log, ns(origin + t0), _LEVEL.get(verdict, Log.WARNING), "pipeline.screen", text,
             source)
    events = []
    if finite(screen.get("impact_time_s")) is not None:
        events.append(("impact", float(screen["impact_time_s"]), None, "pipeline.screen"))
    for p in "ABCD":
        if finite(peaks.get(f"t_{p}")) is not None:
            events.append((p, float(peaks[f"t_{p}"]), finite(peaks.get(f"F_{p}")),
                           "pipeline.peaks"))
    for name, t, value, who in sorted(events, key=lambda ev: ev[1]):
        text = f"{tid} {name} at t = {t:.6f} s" + ("" if value is None else
                                                    f", F = {value:.1f} N")
        _log(log, ns(origin + t), Log.INFO, who, text, source)


def write_peaks(log: mcaplog.McapLog, tid: str, origin: float, /, *, test: str,
                height: float | None, screen: Mapping[str, Any],
                peaks: Mapping[str, Any]) -> None:
    """``/peaks``: one flat message per measured trial at its impact instant (plot it
    across trials): peaks' forces ``F_*`` (N) and times ``t_*`` (s since the recording's
    start), screen's angle and impact instant."""
    t_imp = finite(screen.get("impact_time_s"))
    msg: dict[str, Any] = {"trial_id": tid, "test": test, "drop_height_m": height,
                           "angle_deg": finite(screen.get("angle_deg")),
                           "impact_time_s": t_imp}
    for k, v in peaks.items():
        if k[:2] in ("F_", "t_") and isinstance(v, (int, float, np.number)) \
                and not isinstance(v, (bool, np.bool_)):
            msg[k] = finite(v)
    t = t_imp if t_imp is not None else finite(peaks.get("t_A")) or 0.0
    log.write("/peaks", log_time_ns=mcaplog.seconds_to_ns(origin + t), message=msg)

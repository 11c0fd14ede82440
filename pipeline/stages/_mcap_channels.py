"""The raw-stream channels of the MCAP log (plate, markers, 3D scene, events).

Message builders of :mod:`pipeline.stages.export` for what ingest, screen and peaks stored;
they only format and write (times in s on the log's axis, forces in N, positions in m).
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from ..io import mcaplog

PLATE_FIELDS = ("Fx", "Fy", "Fz", "Mx", "My", "Mz", "COPx", "COPy")


def finite(v: Any) -> float | None:
    """``v`` as a float, or None if it is missing, not a number or not finite."""
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def write_plate(log: mcaplog.McapLog, trial: Any, origin: float, test: str) -> None:
    """One ``/plate`` message per plate sample (N, N*m, m), at ``origin + t`` s."""
    t = trial.plate.time
    cols = {k: np.asarray(trial.plate.data[k], float) for k in PLATE_FIELDS
            if k in trial.plate.data}
    for i in range(t.shape[0]):
        msg: dict[str, Any] = {"trial_id": trial.trial_id, "test": test, "t": float(t[i])}
        for k, col in cols.items():
            msg[k] = float(col[i])
        log.write("/plate", log_time_ns=mcaplog.seconds_to_ns(origin + t[i]), message=msg)


#: Sphere colours of the 3D view: head, shoulders, pelvis, hands, feet (RGBA 0-1).
_MARKER_COLOURS = {"FHD": (0.9, 0.2, 0.2), "SHO": (0.2, 0.5, 0.9), "ASI": (0.2, 0.7, 0.3),
                   "FIN": (0.9, 0.6, 0.1), "TOE": (0.6, 0.3, 0.8)}
MARKER_DIAMETER_M = 0.014


def _scene(trial_id: str, t_ns: int, markers: Mapping[str, Any]) -> dict[str, Any]:
    """A foxglove.SceneUpdate with one sphere per visible marker (frame 'lab', m)."""
    spheres = []
    for name, p in markers.items():
        if p is None:
            continue
        r, g, b = _MARKER_COLOURS.get(name[-3:], (0.5, 0.5, 0.5))
        spheres.append({"pose": {"position": p, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0,
                                                               "w": 1.0}},
                        "size": {"x": MARKER_DIAMETER_M, "y": MARKER_DIAMETER_M,
                                 "z": MARKER_DIAMETER_M},
                        "color": {"r": r, "g": g, "b": b, "a": 1.0}})
    entity = {"timestamp": mcaplog.stamp(t_ns), "frame_id": "lab", "id": "dummy",
              "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False,
              "metadata": [{"key": "trial_id", "value": trial_id}], "arrows": [], "cubes": [],
              "spheres": spheres, "cylinders": [], "lines": [], "triangles": [], "texts": [],
              "models": []}
    return {"deletions": [], "entities": [entity]}


def write_markers(log: mcaplog.McapLog, trial: Any, origin: float) -> None:
    """One ``/markers`` and one ``/markers/scene`` message per frame (m, lab frame)."""
    t = trial.markers.time
    data = {k: np.asarray(v, float) for k, v in trial.markers.data.items()}
    for i in range(t.shape[0]):
        markers = {}
        for k, arr in data.items():
            p = arr[i]
            markers[k] = (None if not np.all(np.isfinite(p))
                          else {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])})
        t_ns = mcaplog.seconds_to_ns(origin + t[i])
        log.write("/markers", log_time_ns=t_ns,
                  message={"trial_id": trial.trial_id, "t": float(t[i]), "markers": markers})
        log.write("/markers/scene", log_time_ns=t_ns,
                  message=_scene(trial.trial_id, t_ns, markers))


def write_events(log: mcaplog.McapLog, tid: str, origin: float, screen: Mapping[str, Any],
                  peaks: Mapping[str, Any]) -> None:
    """``/events``: screen's impact instant and the points A-D of peaks, in time order."""
    events = []
    if finite(screen.get("impact_time_s")) is not None:
        events.append(("impact", float(screen["impact_time_s"]), None))
    for p in "ABCD":
        if finite(peaks.get(f"t_{p}")) is not None:
            events.append((p, float(peaks[f"t_{p}"]), finite(peaks.get(f"F_{p}"))))
    for name, t, value in sorted(events, key=lambda e: e[1]):
        log.write("/events", log_time_ns=mcaplog.seconds_to_ns(origin + t),
                  message={"trial_id": tid, "name": name, "t": t, "value": value})

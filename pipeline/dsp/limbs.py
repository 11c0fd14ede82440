"""Marker geometry and plate evidence of a limb landing (screen stage; no I/O).

* **Markers**: a marker's position at an instant (:func:`interp_point`), the tilt of the
  head-pelvis line from the vertical (:func:`tilt_deg`) and a marker's lowest height in a
  time window (:func:`min_height_in_window`).
* **Plate limb evidence**: a second sustained load after the head pulse
  (:func:`second_rise`) and a jump of the low-passed centre of pressure away from the
  head's (:func:`cop_jump`).

Arrays are in SI units (s, N, m; angles in degrees).
"""

from __future__ import annotations

import numpy as np

from .phases import Phases


# --------------------------------------------------------------------------- markers
def interp_point(time: np.ndarray, xyz: np.ndarray, /, *, at: float) -> np.ndarray:
    """Marker position (3,) at instant ``at`` (s), linear between the two bracketing frames.

    NaN if ``at`` is outside the recording or either bracketing frame is a gap.
    """
    t = np.asarray(time, dtype=float)
    p = np.asarray(xyz, dtype=float)
    if not (t[0] <= at <= t[-1]):
        return np.full(3, np.nan)
    j = int(np.clip(np.searchsorted(t, at, side="right") - 1, 0, t.size - 2))
    w = (at - t[j]) / (t[j + 1] - t[j])
    return (1 - w) * p[j] + w * p[j + 1]


def tilt_deg(head: np.ndarray, pelvis: np.ndarray, /) -> float:
    """Angle (degrees) between the vertical (+z) and the line from mid-head up to mid-pelvis.

    A head-first dummy standing on its head gives 0; one lying flat gives 90.
    """
    d = np.asarray(pelvis, dtype=float) - np.asarray(head, dtype=float)
    norm = float(np.linalg.norm(d))
    if not np.isfinite(norm) or norm == 0.0:
        return float("nan")
    return float(np.degrees(np.arccos(np.clip(d[2] / norm, -1.0, 1.0))))


def min_height_in_window(time: np.ndarray, z: np.ndarray, /, *, start: float, stop: float
                         ) -> tuple[float, float]:
    """Lowest height (m) of a marker over ``[start, stop]`` (s) and when it occurs.

    Uses the frames inside the window plus the heights interpolated at both ends. NaN if the
    window holds no finite value.
    """
    t = np.asarray(time, dtype=float)
    z = np.asarray(z, dtype=float)
    inside = (t >= start) & (t <= stop)
    ts = np.concatenate([[start, stop], t[inside]])
    zs = np.concatenate([np.interp([start, stop], t, z, left=np.nan, right=np.nan), z[inside]])
    ok = np.isfinite(zs)
    if not ok.any():
        return float("nan"), float("nan")
    k = int(np.argmin(np.where(ok, zs, np.inf)))
    return float(zs[k]), float(ts[k])


# --------------------------------------------------------------------------- plate limb evidence
def second_rise(time: np.ndarray, force: np.ndarray, /, *, phases: Phases, level: float,
                threshold: float, stop: float) -> tuple[bool, float]:
    """Plate evidence of a second body part landing: a new sustained load after the head.

    After D the head has left and the top plate rings freely about zero, so its mean over
    a plate period is near zero. A second contact adds a positive mean. The force is
    smoothed with a moving mean over ``w`` samples (about one ringing period of a few ms) and
    the evidence fires if, between D and ``stop`` (s), the smoothed force exceeds
    ``threshold`` (N above ``level``).

    Returns
    -------
    fired, time : bool, float
        Whether it fired and the first instant (s; NaN if not).
    """
    t = np.asarray(time, dtype=float)
    y = np.asarray(force, dtype=float) - level
    if phases.iD < 0:
        return False, float("nan")
    dt = float(np.median(np.diff(t)))
    w = max(int(round(0.003 / dt)), 1)
    sm = _moving_mean(y, w)
    sel = np.nonzero((t >= phases.tD) & (t <= stop) & (sm > threshold))[0]
    sel = sel[sel >= phases.iD + w // 2 + 1] if sel.size else sel
    if sel.size == 0:
        return False, float("nan")
    return True, float(t[sel[0]])


def _moving_mean(x: np.ndarray, w: int) -> np.ndarray:
    return np.convolve(x, np.ones(w) / w, mode="same")


def cop_jump(time: np.ndarray, cop_x: np.ndarray, cop_y: np.ndarray, force: np.ndarray, /,
             *, phases: Phases, level: float, min_force: float, stop: float,
             distance: float) -> tuple[bool, float, float]:
    """Plate evidence: the centre of pressure of the load after D lies away from the head.

    The head's COP is the force-weighted mean COP over the samples from A to D. After D the
    head has left and the top plate rings; the ringing is the top plate's own inertia (it
    acts near the plate's centre, not at the head) and averages out over a few ms. So the
    COP of the *low-passed* load is used: the first moments ``Fz*COPx``, ``Fz*COPy`` and
    ``Fz`` are smoothed with the same 3 ms moving mean as :func:`second_rise`, and the COP
    is their ratio where the smoothed force exceeds ``min_force`` (N). The evidence fires if
    such a COP between D and ``stop`` (s) lies farther than ``distance`` (m) from the
    head's COP.

    Returns
    -------
    fired, max_distance, time : bool, float, float
        max_distance (m) over the loaded smoothed samples after D (0 if none); time of the
        first jump (s; NaN if none).
    """
    t = np.asarray(time, dtype=float)
    y = np.asarray(force, dtype=float) - level
    cx, cy = np.asarray(cop_x, dtype=float), np.asarray(cop_y, dtype=float)
    iA, iD = phases.iA, phases.iD
    if iD < 0:
        return False, float("nan"), float("nan")
    head = np.arange(iA, iD)
    ok = head[np.isfinite(cx[head]) & np.isfinite(cy[head]) & (y[head] > min_force)]
    if ok.size == 0:
        return False, float("nan"), float("nan")
    wgt = y[ok]
    hx, hy = float(np.sum(wgt * cx[ok]) / wgt.sum()), float(np.sum(wgt * cy[ok]) / wgt.sum())
    dt = float(np.median(np.diff(t)))
    w = max(int(round(0.003 / dt)), 1)
    valid = np.isfinite(cx) & np.isfinite(cy)
    fz = _moving_mean(np.where(valid, y, 0.0), w)
    mx = _moving_mean(np.where(valid, y * np.where(valid, cx, 0.0), 0.0), w)
    my = _moving_mean(np.where(valid, y * np.where(valid, cy, 0.0), 0.0), w)
    win = np.nonzero((t > t[iD - 1]) & (t <= stop) & (fz > min_force))[0]
    win = win[win >= iD + w // 2]  # smoothing windows that no longer reach into the head pulse
    if win.size == 0:
        return False, 0.0, float("nan")
    d = np.hypot(mx[win] / fz[win] - hx, my[win] / fz[win] - hy)
    far = np.nonzero(d > distance)[0]
    return bool(far.size), float(np.max(d)), float(t[win[far[0]]]) if far.size else float("nan")

"""Marker kinematics around the impact: the head's speed when it reaches the plate.

Pure functions on arrays (s, m, m/s); nothing here reads an archive.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError

#: Default stretch before the impact fitted by free fall, s relative to the impact: late
#: enough to be the last part of the fall, early enough that the head has not touched.
HEAD_FIT_START_S = -0.08
HEAD_FIT_STOP_S = -0.01


def head_speed(time: np.ndarray, height: np.ndarray, /, *, impact_time: float, g: float,
               start: float = HEAD_FIT_START_S, stop: float = HEAD_FIT_STOP_S) -> float:
    """Downward head speed at impact (m/s) from the head's height, NaN if not measurable.

    The height samples in ``[impact_time + start, impact_time + stop]`` are fitted by
    free fall ``z = a - v (t - t_imp) - g (t - t_imp)^2 / 2`` (least squares in ``a`` and
    ``v``; gravity known), so ``v`` is the speed the head has when it reaches the plate.

    Parameters
    ----------
    time : ndarray, shape (n,)
        Marker sample instants, s.
    height : ndarray, shape (n,)
        Head height (lab z up), m; NaN where the marker was not seen.
    impact_time : float, keyword-only
        Impact instant on the same clock, s.
    g : float, keyword-only
        Gravitational acceleration, m/s^2.
    start, stop : float, keyword-only
        The fitted stretch relative to the impact, s (``start < stop``).

    Returns
    -------
    float
        ``v`` in m/s (downward positive), NaN with fewer than 3 finite samples in the
        stretch.

    Raises
    ------
    InputError
        If ``time`` and ``height`` are not 1-D of equal length or ``start >= stop``.
    """
    t = np.asarray(time, dtype=float)
    z = np.asarray(height, dtype=float)
    if t.ndim != 1 or t.shape != z.shape:
        raise InputError(f"time and height must be 1-D of equal length, got {t.shape} and "
                         f"{z.shape}", field="markers")
    if not start < stop:
        raise InputError(f"the fitted stretch needs start < stop, got {start!r}, {stop!r}",
                         field="start")
    rel = t - float(impact_time)
    m = (rel >= start) & (rel <= stop) & np.isfinite(z)
    if np.sum(m) < 3:
        return float("nan")
    tt = rel[m]
    A = np.column_stack([np.ones(tt.size), -tt])
    coef, *_ = np.linalg.lstsq(A, z[m] + 0.5 * g * tt ** 2, rcond=None)
    return float(coef[1])


__all__ = ["head_speed", "HEAD_FIT_START_S", "HEAD_FIT_STOP_S"]

"""Impact onset on the vertical plate force (paper §2, Fig. 1; no I/O).

* **Onset** (:func:`find_onset`): the pre-impact baseline is a window of ``baseline_s``
  just before the rise that leads to the main peak; its level is the median and its noise
  the robust standard deviation (1.4826 x MAD, :func:`pipeline.dsp.noise.robust_noise`).
  The onset sample is the first sample of that rise above ``level + k_sigma * sigma``
  (found walking back from the peak, so isolated noise spikes in the baseline do not
  trigger it). The window first ends where the force is last below 10 % of its pre-peak
  range and is moved earlier, to end just before the onset found, until the onset no
  longer falls inside it. A first sub-sample instant comes from a fit of the rising edge,
  ``F(t) = level + sum_j a_j (t - t0)^j`` (j = 1..order) to the first samples above the
  band, solved for ``t0`` (variable projection: linear in ``a``, a bounded 1-D search in
  ``t0``), i.e. a back-extrapolation of the edge to the baseline. A drop on a force plate
  rises to its peak in one or two 1 kHz samples, too few for an edge fit; there the screen
  stage takes ``t0`` of the pulse fit (:func:`pipeline.dsp.pulse.fit_pulse`), which uses
  the whole A-D shape.

Arrays are in SI units (s, N).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .noise import robust_noise


@dataclass(frozen=True)
class Onset:
    """Impact onset found on the vertical plate force.

    Attributes
    ----------
    index : int
        First sample of the rise above the noise band.
    time : float
        Sub-sample onset instant in s (edge back-extrapolated to the baseline level).
    level, sigma, threshold : float
        Baseline level, its robust noise and the band's upper edge, N.
    baseline : tuple of float
        Start and end of the baseline window, s.
    peak_index : int
        Index of the peak the rise leads to.
    edge_order : int
        Order of the edge polynomial actually used: reduced to (samples on the edge - 1);
        0 means the edge was a single sample and ``time`` is the threshold crossing of the
        line between the last in-band and the first above-band sample.
    sigma_floored : bool
        True if the baseline had no measurable noise (e.g. a zeroed flight phase) and a
        floor of 1e-6 of the peak height was used as sigma.
    """

    index: int
    time: float
    level: float
    sigma: float
    threshold: float
    baseline: tuple[float, float]
    peak_index: int
    edge_order: int
    sigma_floored: bool


def _edge_t0(t: np.ndarray, y: np.ndarray, *, order: int, lo: float, hi: float) -> float:
    """``t0`` minimising ||y - sum_j a_j (t - t0)^j||, with ``t0`` in [lo, hi]."""

    def cost(t0: float) -> float:
        tau = t - t0
        X = np.column_stack([tau ** j for j in range(1, order + 1)])
        coef, *_ = np.linalg.lstsq(X, y, rcond=None)
        r = y - X @ coef
        return float(r @ r)

    grid = np.linspace(lo, hi, 201)
    # all grid points at once: normal equations of the small (order x order) problems
    tau = t[None, :] - grid[:, None]
    X = np.stack([tau ** j for j in range(1, order + 1)], axis=2)  # (G, m, order)
    A = np.einsum("gmi,gmj->gij", X, X)
    b = np.einsum("gmi,m->gi", X, y)
    with np.errstate(all="ignore"):
        coef = np.linalg.solve(A + 1e-300 * np.eye(order), b[..., None])[..., 0]
    r = y[None, :] - np.einsum("gmi,gi->gm", X, coef)
    costs = np.where(np.isfinite(r).all(axis=1), np.sum(r * r, axis=1), np.inf)
    k = int(np.argmin(costs))
    a, b = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
    if b <= a:
        return float(grid[k])
    # imported here: scipy.optimize is ~0.3 s of the start of every stage that imports dsp
    from scipy import optimize

    res = optimize.minimize_scalar(cost, bounds=(a, b), method="bounded",
                                   options={"xatol": 1e-9 * (hi - lo) + 1e-12})
    return float(res.x if res.fun <= costs[k] else grid[k])


def foot_span(edge: np.ndarray, dt: float, /, *, order: int) -> float:
    """How long before the first sample above the noise band the contact may lie, s.

    ``edge`` holds the rising edge relative to the baseline level, from that first sample
    on (N), at the sample interval ``dt`` (s). For an edge ``F = a tau^m`` the secant
    through its first two samples meets the baseline about ``tau / m`` after the contact,
    so the contact lies within ``(order + 1)`` times that distance (``m <= order``, one
    more for margin). At 1 kHz a plate drop crosses the band within a sample and this is
    below ``dt``; at 20 kHz a soft foot can take many samples to rise through the band,
    so a bound of a fixed number of samples would cut the true contact off.
    """
    e = np.asarray(edge, dtype=float)
    if e.size < 2 or not e[1] > e[0] or not e[0] > 0:
        return 0.0
    return float((order + 1) * e[0] / ((e[1] - e[0]) / dt))


def find_onset(time: np.ndarray, force: np.ndarray, /, *, k_sigma: float = 6.0,
               baseline_s: float = 0.1, edge_order: int = 2, edge_samples: int = 3,
               peak_index: int | None = None, max_iter: int = 6) -> Onset:
    """Impact onset: where the force leaves the pre-impact noise band, below one sample.

    Parameters
    ----------
    time : ndarray, shape (n,)
        Uniform sample instants, s.
    force : ndarray, shape (n,)
        Vertical force, compression positive, N.
    k_sigma : float
        Band half-width in baseline noise standard deviations.
    baseline_s : float
        Length of the baseline window, s.
    edge_order : int
        Order of the polynomial back-extrapolated to the baseline (1 linear, 2 quadratic).
    edge_samples : int
        Samples above the band used for the edge fit (at least ``edge_order``); samples at
        or after the peak are never used. The fitted ``t0`` lies at most
        ``max(2 dt, foot_span)`` before the first of them (:func:`foot_span`).
    peak_index : int, optional
        The peak the rise leads to (default: the largest sample).

    Returns
    -------
    Onset

    Raises
    ------
    InputError
        If the signal has NaN, no rise above the band, or too short a baseline.
    """
    t = np.asarray(time, dtype=float)
    f = np.asarray(force, dtype=float)
    if t.shape != f.shape or t.ndim != 1 or t.size < 10:
        raise InputError(f"expected matching 1-D time and force of >= 10 samples, got "
                         f"{t.shape} and {f.shape}", field="Fz")
    if not np.all(np.isfinite(f)):
        raise InputError(f"vertical force has {int(np.sum(~np.isfinite(f)))} non-finite "
                         "samples", field="Fz")
    if edge_order < 1 or edge_samples < 1:
        raise InputError("edge_order and edge_samples must be >= 1", field="edge_order")
    dt = float(np.median(np.diff(t)))
    p = int(np.argmax(f)) if peak_index is None else int(peak_index)
    nb = max(int(round(baseline_s / dt)), 5)
    # coarse start: last sample before the peak below 10 % of the pre-peak range; it only
    # places the first baseline window, the threshold itself comes from the noise
    fmin = float(np.min(f[: p + 1]))
    below = np.nonzero(f[: p + 1] <= fmin + 0.1 * (f[p] - fmin))[0]
    if below.size == 0:
        raise InputError("the force never rests below its peak before the peak; no "
                         "pre-impact baseline", field="Fz")
    end = int(below[-1])
    for _ in range(max_iter):
        start = max(end - nb, 0)
        if end - start < 5:
            raise InputError(f"only {end - start} samples before the impact for the "
                             f"baseline; expected about {nb} ({baseline_s} s)", field="Fz")
        level, sigma = robust_noise(f[start:end])
        floored = sigma <= 1e-12 * max(abs(f[p]), 1.0)
        if floored:
            sigma = 1e-6 * (f[p] - level)
        thr = level + k_sigma * sigma
        if f[p] <= thr:
            raise InputError(f"the peak ({f[p]:.4g} N) does not leave the noise band "
                             f"(threshold {thr:.4g} N)", field="Fz")
        in_band = np.nonzero(f[:p] <= thr)[0]
        i1 = int(in_band[-1]) + 1 if in_band.size else 0
        if i1 - 1 >= end:
            break
        # the rise started inside the window: move the window before it (only ever earlier,
        # so this converges)
        end = i1 - 1
    # edge fit on the first samples above the band, before the peak. A count, not a
    # duration, on purpose: the back-extrapolation needs the samples nearest the contact,
    # and on the factory's drops at 20 kHz a duration-based foot (every sample below half
    # the peak) biased t0 by +1.4 samples against +0.2 for the first 3. What must follow
    # the rate is how far back t0 may lie (foot_span).
    idx = np.arange(i1, min(i1 + edge_samples, p))
    order = int(min(edge_order, idx.size - 1))
    if order >= 1:
        lo = t[i1] - max(2 * dt, foot_span(f[i1:p + 1] - level, dt, order=order))
        t0 = _edge_t0(t[idx], f[idx] - level, order=order, lo=lo, hi=t[i1] - 1e-9 * dt)
    else:
        # the edge is one sample wide: no slope to extrapolate; take where the straight
        # line between the last in-band and the first above-band sample crosses the
        # threshold (for a steep edge this is near the last in-band sample: early by up to
        # one sample; see README)
        order = 0
        fa, fb = f[i1 - 1] if i1 else level, f[i1]
        frac = (thr - fa) / (fb - fa) if fb > fa else 1.0
        t0 = float(t[i1] - dt * (1.0 - np.clip(frac, 0.0, 1.0)))
    return Onset(index=i1, time=t0, level=level, sigma=sigma, threshold=thr,
                 baseline=(float(t[start]), float(t[end - 1])), peak_index=p,
                 edge_order=order, sigma_floored=bool(floored))

"""Pure signal processing used by the screen, peaks and represent stages (no I/O).

Nothing here touches the archive or the file system: every function takes arrays (SI
units: s, N, m) and returns new objects, so the methods can be tested on analytic signals.

Methods (paper §2, Fig. 1, Fig. 2)
-----------------------------------
* **Onset** (:func:`find_onset`): the pre-impact baseline is a window of ``baseline_s``
  just before the rise that leads to the main peak; its level is the median and its noise
  the robust standard deviation (1.4826 x MAD). The onset sample is the first sample of that
  rise above ``level + k_sigma * sigma`` (found walking back from the peak, so isolated noise
  spikes in the baseline do not trigger it). The window first ends where the force is
  last below 10 % of its pre-peak range and is moved earlier, to end just before the onset
  found, until the onset no longer falls inside it. A first sub-sample instant comes from
  a fit of the rising edge, ``F(t) = level + sum_j a_j (t - t0)^j`` (j = 1..order) to the
  first samples above the band, solved for ``t0`` (variable projection: linear in ``a``, a
  bounded 1-D search in ``t0``), i.e. a back-extrapolation of the edge to the baseline.
  A drop on a force plate rises to its peak in one or two 1 kHz samples, too few for an
  edge fit; there the screen stage takes ``t0`` of the pulse fit below, which uses the
  whole A-D shape.
* **Phases** (:func:`impact_phases`): A is the onset, B the largest sample of the impulse,
  D the first crossing below the baseline level after B (the plate goes into tension;
  interpolated linearly between the two samples), C the highest other local maximum between
  A and D.
* **Polynomial peak** (:func:`poly_peak`, the paper's estimate): a polynomial of order
  ``order`` (paper: 6) fitted by least squares to the samples from the last in-band sample
  before the rise (index of A) to the first sample in tension (index of D), both included.
  ``samples="upper"`` drops the interior local minima (the literal "maxima of the impulse
  curve"). F_max is the polynomial's maximum between those two samples.
* **Pulse fit** (:func:`fit_pulse`, the second estimate): a Kelvin-Voigt impact pulse
  (mass-spring-damper hitting a rigid stop, tensionless: it ends when its force returns to
  zero) passed through the force plate's SDOF transfer function
  ``H(s) = (2 zeta w s + w^2) / (s^2 + 2 zeta w s + w^2)`` and sampled at the recorded
  instants. Free: onset ``t0``, amplitude, body frequency and damping ratio, plate
  frequency and damping ratio (the datasheet values as a start). Fitted samples: from 3
  before A to 2 ms after D. F_max is the maximum of the continuous model plate force.
  The model neglects the plate's motion under the body, gravity during the contact and any
  nonlinearity of the body, so on data from a nonlinear body it has a shape bias (see the
  README for the value measured on the sample session).
* **Uncertainties**: both estimates give a 1-sigma statistical uncertainty by linear
  propagation of the parameter covariance ``s^2 (J^T J)^-1``, with ``s`` the larger of the
  baseline noise and the fit's residual RMS (dof-corrected). They do not contain the
  model-shape error; that is measured as bias against known truth in the tests.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import optimize, signal as sps
from scipy.interpolate import CubicSpline

from ..errors import InputError

MAD_TO_SIGMA = 1.482602218505602  # 1/Phi^-1(3/4): MAD of a normal variable -> its sigma


# --------------------------------------------------------------------------- baseline
def robust_noise(x: np.ndarray, /) -> tuple[float, float]:
    """Level and noise of a baseline segment.

    Parameters
    ----------
    x : ndarray
        Baseline samples (N). NaN samples are ignored.

    Returns
    -------
    level, sigma : float
        Median and robust standard deviation (1.4826 x MAD; the plain standard deviation if
        the MAD is zero, e.g. for a coarsely quantised signal, the 75th percentile of the
        absolute deviation / 1.15), in the unit of ``x``.

    Raises
    ------
    InputError
        If fewer than 5 finite samples are given.
    """
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size < 5:
        raise InputError(f"baseline has {x.size} finite samples, at least 5 are needed",
                         field="Fz")
    level = float(np.median(x))
    dev = np.abs(x - level)
    sigma = MAD_TO_SIGMA * float(np.median(dev))
    if sigma == 0.0:
        # more than half the samples sit exactly on the level (coarse quantisation or a
        # zeroed flight phase): the 75th percentile of |x - level| of a normal variable is
        # 1.15 sigma, and stays in the clean part with up to 25 % of outliers
        sigma = float(np.quantile(dev, 0.75)) / 1.1503493803760079
    return level, sigma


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
    res = optimize.minimize_scalar(cost, bounds=(a, b), method="bounded",
                                   options={"xatol": 1e-9 * (hi - lo) + 1e-12})
    return float(res.x if res.fun <= costs[k] else grid[k])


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
        or after the peak are never used.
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
    # edge fit on the first samples above the band, before the peak
    idx = np.arange(i1, min(i1 + edge_samples, p))
    order = int(min(edge_order, idx.size - 1))
    if order >= 1:
        t0 = _edge_t0(t[idx], f[idx] - level, order=order, lo=t[i1] - 2 * dt,
                      hi=t[i1] - 1e-9 * dt)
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


# --------------------------------------------------------------------------- phases
@dataclass(frozen=True)
class Phases:
    """Points A-D of paper Fig. 1 on the sampled force.

    Indices are sample indices (-1 if absent); times in s; forces in N relative to the
    baseline level. ``iA`` is the last in-band sample before the rise, ``tA`` the sub-sample
    onset. ``tD`` is interpolated where the force crosses the level; NaN if it never does.
    """

    iA: int
    iB: int
    iC: int
    iD: int
    tA: float
    tB: float
    tC: float
    tD: float
    FB: float
    FC: float
    notes: tuple[str, ...] = ()


def impact_phases(time: np.ndarray, force: np.ndarray, /, *, onset: Onset) -> Phases:
    """Find A (start), B (main peak), C (secondary peak) and D (into tension) after an onset.

    Parameters
    ----------
    time, force : ndarray
        Samples (s, N, compression positive).
    onset : Onset
        From :func:`find_onset` on the same samples.

    Returns
    -------
    Phases
        D is the first sample after B below the baseline level (``tD`` interpolated between
        it and the previous sample); B the largest sample between the onset and D; C the
        highest local maximum in (A, D) other than B (-1/NaN if there is none).
    """
    t = np.asarray(time, dtype=float)
    y = np.asarray(force, dtype=float) - onset.level
    i1 = onset.index
    notes: list[str] = []
    neg = np.nonzero(y[i1:] < 0.0)[0]
    iD = int(i1 + neg[0]) if neg.size else -1
    stop = iD if iD > 0 else y.size
    iB = int(i1 + np.argmax(y[i1:stop]))
    if iD > 0:
        tD = float(t[iD - 1] + (t[iD] - t[iD - 1]) * y[iD - 1] / (y[iD - 1] - y[iD]))
    else:
        tD = float("nan")
        notes.append("the force never falls below the baseline level after B (no D)")
    inner = np.arange(max(i1, 1), min(stop, y.size - 1))
    cands = [int(i) for i in inner if i != iB and y[i] > y[i - 1] and y[i] >= y[i + 1]]
    if cands:
        iC = max(cands, key=lambda i: y[i])
        tC, FC = float(t[iC]), float(y[iC])
    else:
        iC, tC, FC = -1, float("nan"), float("nan")
        notes.append("no secondary local maximum between A and D")
    return Phases(iA=max(i1 - 1, 0), iB=iB, iC=iC, iD=iD, tA=float(onset.time),
                  tB=float(t[iB]), tC=tC, tD=tD, FB=float(y[iB]), FC=FC, notes=tuple(notes))


# --------------------------------------------------------------------------- peak estimates
@dataclass(frozen=True)
class PeakEstimate:
    """A peak-force estimate: value (N, above the baseline level), its instant (s) and 1-sigma
    statistical uncertainty (N); ``fit_time``/``fit_force`` are the samples fitted and
    ``curve_time``/``curve_force`` the fitted curve (for figures)."""

    value: float
    time: float
    sigma: float
    fit_time: np.ndarray
    fit_force: np.ndarray
    curve_time: np.ndarray
    curve_force: np.ndarray
    residual_rms: float
    params: dict[str, Any] = field(default_factory=dict)


def poly_peak(time: np.ndarray, force: np.ndarray, /, *, phases: Phases, level: float,
              noise_sigma: float, order: int = 6, samples: str = "all") -> PeakEstimate:
    """The paper's estimate: maximum of a polynomial fitted to the sampled impulse.

    Parameters
    ----------
    time, force : ndarray
        Samples (s, N).
    phases : Phases
        Points A-D; the samples with index ``iA .. iD`` (both included) are fitted.
    level : float
        Baseline level (N), subtracted first.
    noise_sigma : float
        Baseline noise (N), the floor of the uncertainty's noise scale.
    order : int
        Polynomial order (paper: 6).
    samples : {'all', 'upper'}
        'all': every sample from iA to iD; 'upper': interior local minima dropped.

    Returns
    -------
    PeakEstimate
        NaN value with ``params['reason']`` if there are fewer samples than coefficients or no D.
    """
    if samples not in ("all", "upper"):
        raise InputError(f"poly samples must be 'all' or 'upper', got {samples!r}",
                         field="poly_samples")
    t = np.asarray(time, dtype=float)
    y = np.asarray(force, dtype=float) - level
    empty = np.array([])
    if phases.iD < 0:
        return PeakEstimate(float("nan"), float("nan"), float("nan"), empty, empty, empty,
                            empty, float("nan"), {"reason": "no point D"})
    idx = np.arange(phases.iA, phases.iD + 1)
    if samples == "upper":
        keep = [i for i in idx if i in (idx[0], idx[-1]) or not (y[i] < y[i - 1] and
                                                                  y[i] < y[i + 1])]
        idx = np.asarray(keep)
    if idx.size < order + 1:
        return PeakEstimate(float("nan"), float("nan"), float("nan"), t[idx], y[idx], empty,
                            empty, float("nan"),
                            {"reason": f"{idx.size} samples for {order + 1} coefficients"})
    t0, span = t[idx[0]], t[idx[-1]] - t[idx[0]]
    u = (t[idx] - t0) / span  # scaled to [0, 1] for conditioning
    X = np.vander(u, order + 1, increasing=True)
    coef, *_ = np.linalg.lstsq(X, y[idx], rcond=None)
    r = y[idx] - X @ coef
    dof = idx.size - (order + 1)
    rms = float(np.sqrt(r @ r / dof)) if dof > 0 else float("nan")
    s = max(noise_sigma, rms) if np.isfinite(rms) else noise_sigma
    uu = np.linspace(0.0, 1.0, 2001)
    P = np.polynomial.Polynomial(coef)
    # refine the grid maximum with the derivative's roots inside [0, 1]
    cand = np.concatenate([uu, [x.real for x in P.deriv().roots()
                                if abs(x.imag) < 1e-9 and 0 <= x.real <= 1]])
    vals = P(cand)
    k = int(np.argmax(vals))
    us = float(cand[k])
    xs = us ** np.arange(order + 1)
    cov = s ** 2 * np.linalg.pinv(X.T @ X)
    sigma = float(np.sqrt(xs @ cov @ xs))
    return PeakEstimate(float(vals[k]), float(t0 + us * span), sigma, t[idx], y[idx],
                        t0 + uu * span, P(uu), rms,
                        {"order": order, "samples": samples, "n_fitted": int(idx.size),
                         "coef_scaled": coef.tolist(), "t_ref": float(t0),
                         "t_span": float(span)})


def kv_pulse(tau: np.ndarray, /, *, amplitude: float, freq_hz: float, zeta: float
             ) -> np.ndarray:
    """Force of a linear mass-spring-damper striking a rigid stop at ``tau = 0``.

    ``F = amplitude * exp(-zeta w tau) [(w/wd) sin(wd tau) + 2 zeta (cos(wd tau) -
    (zeta w / wd) sin(wd tau))]`` with ``amplitude = m v w``; zero before contact and after the
    force first returns to zero (a tensionless contact separates there).

    Parameters
    ----------
    tau : ndarray
        Time since contact, s (increasing).
    amplitude : float
        ``m v w`` in N.
    freq_hz : float
        Undamped natural frequency of the body on its contact spring, Hz.
    zeta : float
        Damping ratio, 0 <= zeta < 1.
    """
    tau = np.asarray(tau, dtype=float)
    w = 2 * np.pi * freq_hz
    wd = w * np.sqrt(max(1.0 - zeta ** 2, 1e-12))
    tp = np.clip(tau, 0.0, None)
    F = amplitude * np.exp(-zeta * w * tp) * ((w / wd) * np.sin(wd * tp) + 2 * zeta * (
        np.cos(wd * tp) - (zeta * w / wd) * np.sin(wd * tp)))
    F = np.where(tau >= 0.0, F, 0.0)
    # separation: first sign change after contact (the half period bounds it)
    after = np.nonzero((tau > 0) & (F <= 0.0))[0]
    if after.size:
        F[after[0]:] = 0.0
    return F


def plate_filter(force: np.ndarray, /, *, dt: float, freq_hz: float, zeta: float
                 ) -> np.ndarray:
    """Force transmitted by an SDOF top plate to its load cells for a load on the top plate.

    ``H(s) = (2 zeta w s + w^2) / (s^2 + 2 zeta w s + w^2)`` discretised with the bilinear
    (Tustin) transform at step ``dt`` (s); the plate starts at rest.
    """
    w = 2 * np.pi * freq_hz
    b1, b0, a1, a0 = 2 * zeta * w, w ** 2, 2 * zeta * w, w ** 2
    K = 2.0 / dt  # s -> K (1 - 1/z) / (1 + 1/z)
    b = [b1 * K + b0, 2 * b0, b0 - b1 * K]
    a = [K * K + a1 * K + a0, 2 * a0 - 2 * K * K, K * K - a1 * K + a0]
    return sps.lfilter(b, a, force)


def pulse_model(t: np.ndarray, /, *, t0: float, amplitude: float, freq_hz: float,
                zeta: float, plate_hz: float, plate_zeta: float, h: float = 1e-5
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plate force of the pulse model at instants ``t`` (s).

    Returns the model at ``t`` and the fine-grid time and plate force (step ``h``, s) from
    contact to ``max(t)``.
    """
    t = np.asarray(t, dtype=float)
    span = max(float(np.max(t)) - t0, 10 * h)
    tf = np.arange(0.0, span + 2 * h, h)
    fp = plate_filter(kv_pulse(tf, amplitude=amplitude, freq_hz=freq_hz, zeta=zeta), dt=h,
                      freq_hz=plate_hz, zeta=plate_zeta)
    out = np.interp(t - t0, tf, fp, left=0.0, right=fp[-1])
    return out, tf + t0, fp


def fit_pulse(time: np.ndarray, force: np.ndarray, /, *, phases: Phases, level: float,
              noise_sigma: float, plate_hz: float, plate_zeta: float, pre_samples: int = 3,
              post_s: float = 0.002, fit_plate: bool = True, fit_plate_zeta: bool = True,
              h: float = 1e-5) -> PeakEstimate:
    """Second peak estimate: fit the pulse model (see the module docstring) to the samples.

    Parameters
    ----------
    time, force : ndarray
        Samples (s, N).
    phases : Phases
        The fit uses samples from ``iA - pre_samples`` to ``tD + post_s``.
    level, noise_sigma : float
        Baseline level and noise, N.
    plate_hz, plate_zeta : float
        Plate natural frequency (Hz) and damping ratio: start values of the fit when
        ``fit_plate`` / ``fit_plate_zeta``, fixed values otherwise.
    post_s : float
        Signal after D included, s (the plate's ringing constrains its frequency, but the
        longer it is the more the fit weighs the ringing against the pulse).
    h : float
        Fine time step of the model, s.

    Returns
    -------
    PeakEstimate
        ``params`` holds the fitted ``t0, amplitude, freq_hz, zeta, plate_hz, plate_zeta``
        and the standard errors of the free ones (``*_se``). NaN value with
        ``params['reason']`` if there is no D.
    """
    t = np.asarray(time, dtype=float)
    y = np.asarray(force, dtype=float) - level
    empty = np.array([])
    if phases.iD < 0 or not np.isfinite(phases.tD):
        return PeakEstimate(float("nan"), float("nan"), float("nan"), empty, empty, empty,
                            empty, float("nan"), {"reason": "no point D"})
    dt = float(np.median(np.diff(t)))
    i0 = max(phases.iA - pre_samples, 0)
    i1 = min(int(np.searchsorted(t, phases.tD + post_s)) + 1, t.size)
    tt, yy = t[i0:i1], y[i0:i1]
    T = max(phases.tD - t[phases.iA], 2 * dt)
    names = ["t0", "amplitude", "freq_hz", "zeta"] + ["plate_hz"] * fit_plate \
        + ["plate_zeta"] * fit_plate_zeta
    fixed = {"plate_hz": plate_hz, "plate_zeta": plate_zeta}

    def unpack(x: np.ndarray) -> dict[str, float]:
        d = dict(fixed)
        d.update(zip(names, x))
        return d

    def model(x: np.ndarray) -> np.ndarray:
        return pulse_model(tt, h=h, **unpack(x))[0]

    # the onset lies between the last in-band sample (minus one, for a slow edge) and the
    # first sample above the band
    bounds = {"t0": (t[phases.iA] - dt, t[min(phases.iA + 1, t.size - 1)]),
              "amplitude": (0.0, 10 * max(phases.FB, 1e-9)),
              "freq_hz": (1.0 / (8 * T), 4.0 / T), "zeta": (0.0, 0.95),
              "plate_hz": (0.5 * plate_hz, 1.5 * plate_hz), "plate_zeta": (0.0, 0.2)}
    lo_a = np.array([bounds[n][0] for n in names])
    hi_a = np.array([bounds[n][1] for n in names])
    scale = np.array([{"t0": dt, "amplitude": max(phases.FB, 1.0), "freq_hz": 1.0 / T,
                       "zeta": 0.1, "plate_hz": plate_hz, "plate_zeta": 0.01}[n]
                      for n in names])
    best = None
    # a few starts: the cost has local minima in (t0, frequency)
    for f0 in (1.0 / (2 * T), 1.0 / (3 * T)):
        for s0 in (0.25, 0.75):
            start = {"t0": t[phases.iA] + s0 * dt, "amplitude": phases.FB, "freq_hz": f0,
                     "zeta": 0.3, "plate_hz": plate_hz, "plate_zeta": max(plate_zeta, 1e-3)}
            x0 = np.clip([start[n] for n in names], lo_a + 1e-9 * scale, hi_a - 1e-9 * scale)
            res = optimize.least_squares(lambda x: model(x) - yy, x0, bounds=(lo_a, hi_a),
                                         x_scale=scale, diff_step=1e-6)
            if best is None or res.cost < best.cost:
                best = res
    x = best.x
    n, k = yy.size, x.size
    rms = float(np.sqrt(2 * best.cost / (n - k))) if n > k else float("nan")
    s = max(noise_sigma, rms) if np.isfinite(rms) else noise_sigma
    J = best.jac
    cov = s ** 2 * np.linalg.pinv(J.T @ J)

    def peak_of(xv: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
        _, tf, fp = pulse_model(np.array([tt[-1]]), h=h, **unpack(xv))
        j = int(np.argmax(fp))
        return float(fp[j]), float(tf[j]), tf, fp

    value, tpk, tf, fp = peak_of(x)
    grad = np.zeros(k)
    for j in range(k):
        step = 1e-3 * scale[j]
        xp, xm = x.copy(), x.copy()
        xp[j] += step
        xm[j] -= step
        grad[j] = (peak_of(xp)[0] - peak_of(xm)[0]) / (2 * step)
    sigma = float(np.sqrt(max(grad @ cov @ grad, 0.0)))
    se = np.sqrt(np.clip(np.diag(cov), 0, None))
    params: dict[str, Any] = {k_: float(v) for k_, v in unpack(x).items()}
    params.update({f"{nm}_se": float(v) for nm, v in zip(names, se)})
    params["free"] = list(names)
    params["n_fitted"] = int(n)
    params["child_peak"] = float(np.max(kv_pulse(tf - x[0], amplitude=x[1], freq_hz=x[2],
                                                 zeta=x[3])))
    keep = tf <= phases.tD + post_s
    return PeakEstimate(value, tpk, sigma, tt, yy, tf[keep], fp[keep], rms, params)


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


# --------------------------------------------------------------------------- alignment
def resample_at(time: np.ndarray, force: np.ndarray, /, *, at: np.ndarray,
                method: str = "cubic") -> np.ndarray:
    """Values of a uniformly sampled signal at arbitrary instants ``at`` (s).

    Parameters
    ----------
    method : {'cubic', 'sinc', 'linear'}
        'cubic': not-a-knot cubic spline; 'sinc': band-limited (Whittaker-Shannon)
        interpolation with a Hann-windowed sinc kernel of 16 samples each side; 'linear'.
        NaN outside the recording.

    Raises
    ------
    InputError
        On an unknown method.
    """
    t = np.asarray(time, dtype=float)
    y = np.asarray(force, dtype=float)
    at = np.asarray(at, dtype=float)
    outside = (at < t[0]) | (at > t[-1])
    if method == "cubic":
        out = CubicSpline(t, y)(at)
    elif method == "linear":
        out = np.interp(at, t, y)
    elif method == "sinc":
        dt = (t[-1] - t[0]) / (t.size - 1)
        half = 16
        u = (at - t[0]) / dt
        base = np.floor(u).astype(int)
        ks = np.arange(-half + 1, half + 1)
        idx = base[:, None] + ks[None, :]
        x = u[:, None] - idx
        kern = np.sinc(x) * np.where(np.abs(x) < half, 0.5 * (1 + np.cos(np.pi * x / half)),
                                     0.0)
        valid = (idx >= 0) & (idx < y.size)
        vals = np.where(valid, y[np.clip(idx, 0, y.size - 1)], 0.0)
        out = np.sum(kern * vals, axis=1) / np.maximum(np.sum(kern * valid, axis=1), 1e-12)
    else:
        raise InputError(f"unknown interpolation method {method!r}; expected 'cubic', "
                         "'sinc' or 'linear'", field="method")
    return np.where(outside, np.nan, out)


@dataclass(frozen=True)
class Ensemble:
    """Aligned trials of one test height: grid (s, relative to impact), mean, lower/upper
    envelope (N), per-trial squared distance to the mean (N^2) and the representative index."""

    t: np.ndarray
    traces: np.ndarray
    mean: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    distances: np.ndarray
    representative: int


def ensemble(traces: np.ndarray, /, *, t: np.ndarray) -> Ensemble:
    """Average aligned traces, form the min/max envelope and pick the representative.

    Parameters
    ----------
    traces : ndarray, shape (n_trials, n_t)
        Forces on the common grid ``t`` (N); NaN-free columns only are used.
    t : ndarray, shape (n_t,)
        Grid relative to impact, s.

    Returns
    -------
    Ensemble
        ``distances[i] = sum_t (traces[i] - mean)^2`` (N^2); the representative is the
        trial with the least distance (paper §2: least squared error to the average).

    Raises
    ------
    InputError
        If there are no traces.
    """
    X = np.asarray(traces, dtype=float)
    if X.ndim != 2 or X.shape[0] == 0:
        raise InputError("no aligned traces to average", field="traces")
    mean = np.mean(X, axis=0)
    d = np.sum((X - mean) ** 2, axis=1)
    return Ensemble(np.asarray(t, float), X, mean, X.min(axis=0), X.max(axis=0), d,
                    int(np.argmin(d)))


def poly_sampling_spread(pulse: PeakEstimate, /, *, dt: float, noise_sigma: float,
                         order: int = 6, samples: str = "all", k_sigma: float = 6.0,
                         n: int = 32, seed: int = 0) -> tuple[float, float]:
    """Spread and bias of the polynomial estimate caused by where the samples fall.

    The paper's estimate depends on the (random) phase of the 1 kHz samples relative to the
    impact. Given a fitted continuous pulse (``pulse.curve_time``/``curve_force``, from
    :func:`fit_pulse`), it is re-sampled ``n`` times at random phases with Gaussian noise of
    ``noise_sigma`` (N), each run through onset, phases and :func:`poly_peak` exactly as the
    data were, and compared with the curve's maximum (a parametric bootstrap).

    Returns
    -------
    sd, bias : float
        Standard deviation and mean of (polynomial estimate - curve maximum), N. NaN if the
        pulse fit has no curve.
    """
    tc, fc = np.asarray(pulse.curve_time), np.asarray(pulse.curve_force)
    if tc.size < 2 or not np.isfinite(pulse.value):
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    true = float(np.max(fc))
    npre = 30
    errs = []
    for _ in range(n):
        ph = rng.uniform(0.0, 1.0)
        ts = tc[0] + (np.arange(-npre, int((tc[-1] - tc[0]) / dt)) + ph) * dt
        ys = np.interp(ts, tc, fc, left=0.0, right=0.0) + rng.normal(0.0, noise_sigma,
                                                                      ts.size)
        try:
            on = find_onset(ts, ys, k_sigma=k_sigma, baseline_s=npre * dt)
            phs = impact_phases(ts, ys, onset=on)
            est = poly_peak(ts, ys, phases=phs, level=on.level, noise_sigma=noise_sigma,
                            order=order, samples=samples)
        except InputError:
            continue
        if np.isfinite(est.value):
            errs.append(est.value + on.level - true)
    if len(errs) < 3:
        return float("nan"), float("nan")
    e = np.asarray(errs)
    return float(np.std(e, ddof=1)), float(np.mean(e))

"""The paper's polynomial peak-force estimate and its sampling spread (paper §2, Fig. 2).

* **Polynomial peak** (:func:`poly_peak`, the paper's estimate): a polynomial of order
  ``order`` (paper: 6) fitted by least squares to the samples from the last in-band sample
  before the rise (index of A) to the first sample in tension (index of D), both included.
  ``samples="upper"`` drops the interior local minima (the literal "maxima of the impulse
  curve"). F_max is the polynomial's maximum between those two samples.
* **Sampling spread** (:func:`poly_sampling_spread`): spread and bias of that estimate
  caused by the random phase of the samples, by a parametric bootstrap of a fitted
  continuous pulse (:func:`pipeline.dsp.pulse.fit_pulse`).
* **Uncertainties**: the estimates (:class:`PeakEstimate`, also returned by
  :func:`pipeline.dsp.pulse.fit_pulse`) give a 1-sigma statistical uncertainty by linear
  propagation of the parameter covariance ``s^2 (J^T J)^-1``, with ``s`` the larger of the
  baseline noise and the fit's residual RMS (dof-corrected). They do not contain the
  model-shape error; that is measured as bias against known truth in the tests.

Arrays are in SI units (s, N).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import InputError
from .onset import find_onset
from .phases import Phases, impact_phases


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

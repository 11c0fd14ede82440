"""The pulse-model peak-force estimate (paper §2, Fig. 2; no I/O).

* **Pulse fit** (:func:`fit_pulse`, the second estimate): a Kelvin-Voigt impact pulse
  (mass-spring-damper hitting a rigid stop, tensionless: it ends when its force returns to
  zero; :func:`kv_pulse`) passed through the force plate's SDOF transfer function
  ``H(s) = (2 zeta w s + w^2) / (s^2 + 2 zeta w s + w^2)`` (:func:`plate_filter`) and
  sampled at the recorded instants (:func:`pulse_model`). Free: onset ``t0``, amplitude,
  body frequency and damping ratio, plate frequency and damping ratio (the datasheet values
  as a start; the plate frequency within 0.5-1.5x the datasheet, or up to 10x it, and a
  second set of starts there, where a quarter of the sample rate allows: a rig stiffer
  than its datasheet, or a load cell with no plate at all, at 20 kHz). Fitted samples:
  from 3 before A (or before the earliest possible contact, if the edge's foot spans more
  samples) to 2 ms after D; ``t0`` lies between that
  earliest contact and the first sample above the noise band. F_max is the maximum of the
  continuous model plate force. The model neglects the plate's motion under the body,
  gravity during the contact and any nonlinearity of the body, so on data from a nonlinear
  body it has a shape bias (see the README for the value measured on the sample session).
* **Uncertainty**: a 1-sigma statistical uncertainty by linear propagation of the
  parameter covariance ``s^2 (J^T J)^-1``, with ``s`` the larger of the baseline noise and
  the fit's residual RMS (dof-corrected). It does not contain the model-shape error; that
  is measured as bias against known truth in the tests.

Arrays are in SI units (s, N).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .onset import foot_span
from .peaks import PeakEstimate
from .phases import Phases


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
    from scipy import signal as sps  # here: its import is ~0.8 s of every stage's start

    return sps.lfilter(b, a, force)


def pulse_model(t: np.ndarray, /, *, t0: float, amplitude: float, freq_hz: float,
                zeta: float, plate_hz: float, plate_zeta: float, h: float = 1e-5
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plate force of the pulse model at instants ``t`` (s).

    :func:`kv_pulse` on the grid ``j h`` from contact to ``max(t)`` through
    :func:`plate_filter` (:func:`_fine`), interpolated linearly at ``t`` (0 before
    contact). Returns the model at ``t`` and the fine-grid time and plate force (step
    ``h``, s).
    """
    t = np.asarray(t, dtype=float)
    # the grid np.arange(0, span + 2 h, h), span at least 10 h
    n = int(math.ceil((max(float(np.max(t)) - t0, 10 * h) + 2 * h) / h))
    fp = _fine(n, amplitude=amplitude, freq_hz=freq_hz, zeta=zeta, plate_hz=plate_hz,
               plate_zeta=plate_zeta, h=h)
    tf = np.arange(n) * h
    out = np.interp(t - t0, tf, fp, left=0.0, right=fp[-1])
    return out, tf + t0, fp


def _fine(n: int, /, *, amplitude: float, freq_hz: float, zeta: float, plate_hz: float,
          plate_zeta: float, h: float) -> np.ndarray:
    """``plate_filter(kv_pulse(j h))`` for ``j < n`` (N), the pulse evaluated only up to
    one step past its half period (:func:`_kv_fine`). The fit's residual calls this ~100
    times a fit; the trigonometry on the whole grid was most of its time."""
    return plate_filter(_kv_fine(n, amplitude=amplitude, freq_hz=freq_hz, zeta=zeta, h=h),
                        dt=h, freq_hz=plate_hz, zeta=plate_zeta)


def _kv_fine(n: int, /, *, amplitude: float, freq_hz: float, zeta: float, h: float
             ) -> np.ndarray:
    """``kv_pulse(j h)`` for ``j < n`` (N): its first zero lies before ``pi / wd`` for
    every ``zeta < 1``, so :func:`kv_pulse` separates within one step past that and is
    zero after it."""
    wd = 2 * np.pi * freq_hz * math.sqrt(max(1.0 - zeta ** 2, 1e-12))
    m = min(n, int(math.pi / (wd * h)) + 2)
    x = np.zeros(n)
    x[:m] = kv_pulse(np.arange(m) * h, amplitude=amplitude, freq_hz=freq_hz, zeta=zeta)
    return x


_EPS_2POINT = float(np.finfo(float).eps) ** 0.5


def _fd_steps(x: np.ndarray, /, *, lo: np.ndarray, hi: np.ndarray, rel_step: float
              ) -> np.ndarray:
    """The forward-difference steps ``least_squares(..., diff_step=rel_step)`` takes at
    ``x`` within the bounds: scipy's ``'2-point'`` rule (``rel_step * |x|``, where that
    is no step ``sqrt(eps) * max(1, |x|)``; backward where a forward step leaves the box;
    the longer side's distance where neither fits)."""
    sign = np.where(x >= 0, 1.0, -1.0)
    step = rel_step * sign * np.abs(x)
    step = np.where((x + step) - x == 0, _EPS_2POINT * sign * np.maximum(1.0, np.abs(x)),
                    step)
    lower, upper = x - lo, hi - x
    fits = np.abs(step) <= np.maximum(lower, upper)
    leaves = ((x + step) < lo) | ((x + step) > hi)
    step = np.where(leaves & fits, -step, step)
    return np.where(fits, step, np.where(upper >= lower, upper, -lower))


def _pulse_jacobian(t: np.ndarray, x: np.ndarray, /, *, names: list[str],
                    fixed: dict[str, float], lo: np.ndarray, hi: np.ndarray, h: float,
                    rel_step: float) -> np.ndarray:
    """Forward-difference Jacobian of :func:`pulse_model` at ``t`` in the free parameters
    ``names`` (values ``x``), ``(t.size, len(names))``: the differences
    ``least_squares`` takes one evaluation at a time (steps: :func:`_fd_steps`), with
    what they share computed once.

    A step in ``t0`` moves the samples along the same fine curve; a step in the plate's
    parameters filters the same pulse; a step in the body's parameters filters its pulse
    through the same plate (one :func:`scipy.signal.lfilter` call for those rows). Each
    column is therefore the very difference of two :func:`pulse_model` values (the grid
    is long enough for the earliest onset: a longer grid changes no value at ``t``, the
    filter being causal)."""
    step = _fd_steps(x, lo=lo, hi=hi, rel_step=rel_step)
    base = dict(fixed)
    base.update(zip(names, map(float, x)))
    moved = []
    for j, nm in enumerate(names):
        p = dict(base)
        p[nm] = float(x[j] + step[j])
        moved.append(p)
    t_max = float(np.max(t))
    n = max(int(math.ceil((max(t_max - p["t0"], 10 * h) + 2 * h) / h))
            for p in [base] + moved)
    tf = np.arange(n) * h
    body = ("amplitude", "freq_hz", "zeta")

    def kv(p: dict[str, float]) -> np.ndarray:
        return _kv_fine(n, amplitude=p["amplitude"], freq_hz=p["freq_hz"], zeta=p["zeta"],
                        h=h)

    def filt(x_: np.ndarray, p: dict[str, float]) -> np.ndarray:
        return plate_filter(x_, dt=h, freq_hz=p["plate_hz"], zeta=p["plate_zeta"])

    x0 = kv(base)
    same_plate = [j for j, nm in enumerate(names) if nm in body]
    rows = filt(np.vstack([x0] + [kv(moved[j]) for j in same_plate]), base)
    fine = {j: rows[i + 1] for i, j in enumerate(same_plate)}
    for j, nm in enumerate(names):
        if nm in ("plate_hz", "plate_zeta"):
            fine[j] = filt(x0, moved[j])
        elif nm == "t0":
            fine[j] = rows[0]

    def at(fp: np.ndarray, t0: float) -> np.ndarray:
        return np.interp(t - t0, tf, fp, left=0.0, right=fp[-1])

    f0 = at(rows[0], base["t0"])
    J = np.empty((t.size, len(names)))
    for j in range(len(names)):
        dx = (x[j] + step[j]) - x[j]
        J[:, j] = (at(fine[j], moved[j]["t0"]) - f0) / dx
    return J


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
        The fit uses samples from ``iA - pre_samples`` (earlier if the earliest possible
        contact is earlier) to ``tD + post_s``.
    level, noise_sigma : float
        Baseline level and noise, N.
    plate_hz, plate_zeta : float
        Plate natural frequency (Hz) and damping ratio: start values of the fit when
        ``fit_plate`` / ``fit_plate_zeta``, fixed values otherwise.
    post_s : float
        Signal after D included, s (the plate's ringing constrains its frequency, but the
        longer it is the more the fit weighs the ringing against the pulse).
    h : float
        Fine time step of the model, s (at most a quarter of the sample interval is used).

    Returns
    -------
    PeakEstimate
        ``params`` holds the fitted ``t0, amplitude, freq_hz, zeta, plate_hz, plate_zeta``
        and the standard errors of the free ones (``*_se``), ``n_fitted`` (samples
        fitted), ``n_pulse`` (samples strictly between A and D) and ``h``. NaN value with
        ``params['reason']`` if there is no D.
    """
    t = np.asarray(time, dtype=float)
    y = np.asarray(force, dtype=float) - level
    empty = np.array([])
    if phases.iD < 0 or not np.isfinite(phases.tD):
        return PeakEstimate(float("nan"), float("nan"), float("nan"), empty, empty, empty,
                            empty, float("nan"), {"reason": "no point D"})
    dt = float(np.median(np.diff(t)))
    # the model is evaluated on a fine grid and interpolated linearly at the samples: the
    # grid must stay well inside a sample interval (10 us is 1/5 of one at 20 kHz)
    h = min(h, dt / 4)
    T = max(phases.tD - t[phases.iA], 2 * dt)
    # earliest contact: one sample before the last in-band one, or, where the edge needs
    # longer to rise through the noise band (a soft foot at a high rate), as far back as
    # its first two samples above the band point (see onset.foot_span; the KV pulse
    # through the plate rises at most like tau^2)
    ia1 = min(phases.iA + 1, t.size - 1)
    back = max(dt, foot_span(y[ia1:phases.iB + 1], dt, order=2))
    t0_lo = t[phases.iA] - back
    # fitted from pre_samples before A (and before the earliest contact) to post_s after D
    i0 = max(min(phases.iA - pre_samples, int(np.searchsorted(t, t0_lo)) - 1), 0)
    i1 = min(int(np.searchsorted(t, phases.tD + post_s)) + 1, t.size)
    tt, yy = t[i0:i1], y[i0:i1]
    names = ["t0", "amplitude", "freq_hz", "zeta"] + ["plate_hz"] * fit_plate \
        + ["plate_zeta"] * fit_plate_zeta
    fixed = {"plate_hz": plate_hz, "plate_zeta": plate_zeta}

    def unpack(x: np.ndarray) -> dict[str, float]:
        d = dict(fixed)
        d.update(zip(names, x))
        return d

    def model(x: np.ndarray) -> np.ndarray:
        return pulse_model(tt, h=h, **unpack(x))[0]

    # the plate may be stiffer than its datasheet says (or absent: a load cell under a
    # headform): where the samples can show it (a quarter of the rate), its frequency may
    # go up to 10x the datasheet; at 1 kHz this leaves the datasheet's +-50 %
    plate_hi = max(1.5 * plate_hz, min(0.25 / dt, 10.0 * plate_hz))
    # the onset lies between the last in-band sample (minus one, for a slow edge) and the
    # first sample above the band
    bounds = {"t0": (t0_lo, t[ia1]),
              "amplitude": (0.0, 10 * max(phases.FB, 1e-9)),
              "freq_hz": (1.0 / (8 * T), 4.0 / T), "zeta": (0.0, 0.95),
              "plate_hz": (0.5 * plate_hz, plate_hi), "plate_zeta": (0.0, 0.2)}
    lo_a = np.array([bounds[n][0] for n in names])
    hi_a = np.array([bounds[n][1] for n in names])
    scale = np.array([{"t0": dt, "amplitude": max(phases.FB, 1.0), "freq_hz": 1.0 / T,
                       "zeta": 0.1, "plate_hz": plate_hz, "plate_zeta": 0.01}[n]
                      for n in names])
    def jac(x: np.ndarray) -> np.ndarray:
        # the forward differences (relative step 1e-6), what they share computed once
        return _pulse_jacobian(tt, x, names=names, fixed=fixed, lo=lo_a, hi=hi_a, h=h,
                               rel_step=1e-6)

    best = None
    # a few starts: the cost has local minima in (t0, frequency); where the plate may be
    # much stiffer than the datasheet, also from a stiff plate (the other minimum)
    plate_starts = [plate_hz] + ([plate_hi] if fit_plate and plate_hi > 1.5 * plate_hz
                                 else [])
    from scipy import optimize  # here, as in onset.py: not at every stage's start

    for p0 in plate_starts:
        for f0 in (1.0 / (2 * T), 1.0 / (3 * T)):
            for s0 in (0.25, 0.75):
                start = {"t0": t[phases.iA] + s0 * dt, "amplitude": phases.FB,
                         "freq_hz": f0, "zeta": 0.3, "plate_hz": p0,
                         "plate_zeta": max(plate_zeta, 1e-3)}
                x0 = np.clip([start[n] for n in names], lo_a + 1e-9 * scale,
                             hi_a - 1e-9 * scale)
                res = optimize.least_squares(lambda x: model(x) - yy, x0, jac=jac,
                                             bounds=(lo_a, hi_a), x_scale=scale)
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
    # samples strictly inside the impulse (between A and D): what constrains the body's
    # pulse; fewer than its 4 parameters (t0, amplitude, frequency, damping) and the peak
    # is not resolved whatever the covariance says (at 100 Hz a 5 ms pulse has 0-1)
    params["n_pulse"] = int(max(phases.iD - phases.iA - 1, 0))
    params["h"] = float(h)
    params["child_peak"] = float(np.max(kv_pulse(tf - x[0], amplitude=x[1], freq_hz=x[2],
                                                 zeta=x[3])))
    keep = tf <= phases.tD + post_s
    return PeakEstimate(value, tpk, sigma, tt, yy, tf[keep], fp[keep], rms, params)

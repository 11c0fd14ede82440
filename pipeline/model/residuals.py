"""Pure residual analysis for the sim-to-real gap diagnosis (no I/O).

A residual is ``r(t) = measured - simulated`` plate force (N) at the measured sample instants.
The functions here say *where* a residual lies (impact phase, frequency band, drop height),
whether it is larger than the sensor's noise at all, how a model compares with a measured
curve in the ISO/TS 18571 manner, and whether the residual is white.

All inputs are SI (N, s, Hz); all functions return new objects and never modify their inputs.

The significance rules used by the diagnosis' forward selection are here too
(:func:`noise_explains_shrink`, :func:`gap_exceeds_noise`), so that they can be tested on
their own against simulated pure noise.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
from scipy import stats

from ..errors import ModelError

PHASES = ("before_A", "compression", "restitution", "plate_oscillation")
"""Impact phases of paper Fig. 1: before A, A-B, B-D, after D."""


def _as_1d(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim != 1:
        raise ModelError(f"{name} must be one-dimensional, got shape {a.shape}", field=name)
    if not np.all(np.isfinite(a)):
        raise ModelError(f"{name} has NaN or infinite values", field=name)
    return a


# --------------------------------------------------------------------------- phases
def phase_labels(t, /, *, t_A: float, t_B: float, t_D: float) -> np.ndarray:
    """Phase index (0..3, see :data:`PHASES`) of every sample instant.

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample instants in s (any origin, the same as the events').
    t_A, t_B, t_D : float
        Start of impact, maximum deformation and end of restitution in s (peaks stage).

    Returns
    -------
    ndarray of int, shape (n,)

    Raises
    ------
    ModelError
        If the events are not ordered ``t_A <= t_B <= t_D``.
    """
    t = _as_1d(t, "t")
    if not (t_A <= t_B <= t_D):
        raise ModelError(f"impact events must be ordered A <= B <= D, got A={t_A}, B={t_B}, "
                         f"D={t_D}", field="t_A,t_B,t_D")
    return np.searchsorted(np.array([t_A, t_B, t_D]), t, side="right")


def phase_energy(residual, t, /, *, t_A: float, t_B: float, t_D: float) -> dict[str, float]:
    """Residual energy (sum of r^2, N^2) per impact phase.

    Raises
    ------
    ModelError
        If ``residual`` and ``t`` differ in length or the events are not ordered.
    """
    r = _as_1d(residual, "residual")
    lab = phase_labels(t, t_A=t_A, t_B=t_B, t_D=t_D)
    if lab.shape != r.shape:
        raise ModelError(f"residual has {r.size} samples, t has {lab.size}", field="residual")
    return {name: float(np.sum(r[lab == i] ** 2)) for i, name in enumerate(PHASES)}


# --------------------------------------------------------------------------- bands
def default_bands(*, body_hz: float, plate_hz: float | None, nyquist_hz: float,
                  body_factor: float = 2.0, plate_factor: float = 1.25) -> dict[str, tuple]:
    """Frequency bands 'body', 'plate' and 'rest' as lists of (lo, hi) intervals in Hz.

    The body band is ``[body_hz / body_factor, body_hz * body_factor]``, the plate band
    ``[plate_hz / plate_factor, plate_hz * plate_factor]``, both clipped to ``[0, nyquist]``;
    where they would overlap they are split at the geometric mean of the two frequencies.
    'rest' is everything else up to Nyquist. ``plate_hz=None`` (rigid ground) gives no plate
    band.

    Raises
    ------
    ModelError
        If a frequency or factor is not positive.
    """
    for name, v in (("body_hz", body_hz), ("nyquist_hz", nyquist_hz),
                    ("body_factor", body_factor), ("plate_factor", plate_factor)):
        if not (v > 0 and np.isfinite(v)):
            raise ModelError(f"{name} must be positive, got {v!r}", field=name)
    b_lo, b_hi = body_hz / body_factor, min(body_hz * body_factor, nyquist_hz)
    bands: dict[str, tuple] = {}
    if plate_hz is not None and plate_hz > 0:
        p_lo, p_hi = plate_hz / plate_factor, min(plate_hz * plate_factor, nyquist_hz)
        split = float(np.sqrt(body_hz * plate_hz))
        if b_hi > p_lo:  # overlap: split at the geometric mean
            if body_hz <= plate_hz:
                b_hi, p_lo = min(b_hi, split), max(p_lo, split)
            else:
                p_hi, b_lo = min(p_hi, split), max(b_lo, split)
        bands["plate"] = ((p_lo, p_hi),) if p_hi > p_lo else ()
    bands["body"] = ((b_lo, b_hi),) if b_hi > b_lo else ()
    # the rest: complement of the named bands on [0, nyquist]
    named = sorted(iv for k in bands for iv in bands[k])
    rest, lo = [], 0.0
    for a, b in named:
        if a > lo:
            rest.append((lo, a))
        lo = max(lo, b)
    if lo < nyquist_hz:
        rest.append((lo, nyquist_hz))
    return {"body": bands["body"], "plate": bands.get("plate", ()), "rest": tuple(rest)}


def band_energy(residual, /, *, rate: float, bands: Mapping[str, Sequence[tuple]],
                nfft: int | None = None) -> dict[str, float]:
    """Residual energy (N^2, Parseval-normalised so that the bands sum to sum r^2) per band.

    The one-sided periodogram of the zero-padded residual is summed over the bins whose
    frequency falls in each band (a bin on a band edge goes to the first band listed).
    Zero padding interpolates the spectrum only; the total is exact by Parseval.

    Raises
    ------
    ModelError
        If the rate is not positive or the residual is empty.
    """
    r = _as_1d(residual, "residual")
    if r.size == 0:
        raise ModelError("residual is empty", field="residual")
    if not (rate > 0):
        raise ModelError(f"rate must be positive, got {rate!r}", field="rate")
    n = r.size
    nfft = int(nfft or max(256, 1 << int(np.ceil(np.log2(n)))))
    X = np.fft.rfft(r, n=nfft)
    f = np.fft.rfftfreq(nfft, 1.0 / rate)
    w = np.full(f.size, 2.0)  # one-sided weights: DC and Nyquist once
    w[0] = 1.0
    if nfft % 2 == 0:
        w[-1] = 1.0
    p = w * np.abs(X) ** 2 / nfft  # sum(p) == sum(r**2) (Parseval with zero padding)
    taken = np.zeros(f.size, dtype=bool)
    out = {}
    for name, ivs in bands.items():
        m = np.zeros(f.size, dtype=bool)
        for lo, hi in ivs:
            m |= (f >= lo) & (f <= hi)
        m &= ~taken
        taken |= m
        out[name] = float(np.sum(p[m]))
    if not np.all(taken):  # bins outside every band (bands not covering [0, Nyquist])
        out["unassigned"] = float(np.sum(p[~taken]))
    return out


def shares(energy: Mapping[str, float]) -> dict[str, float]:
    """Normalise energies to shares summing to 1 (all zero if the total is zero)."""
    tot = float(sum(energy.values()))
    return {k: (float(v) / tot if tot > 0 else 0.0) for k, v in energy.items()}


# --------------------------------------------------------------------------- noise
@dataclass(frozen=True)
class NoiseFloor:
    """The sensor noise measured before impact.

    Attributes
    ----------
    sigma : float
        Pooled standard deviation of the tared pre-impact force, N.
    tau : float
        Integrated autocorrelation time in samples (1 for white noise); the effective number
        of independent samples in ``n`` correlated ones is ``n / tau``.
    n : int
        Number of pre-impact samples the estimate uses.
    """

    sigma: float
    tau: float
    n: int


def noise_floor(segments: Sequence, /, *, max_lag: int = 20) -> NoiseFloor:
    """Pool the pre-impact segments of several trials into one noise floor.

    Each segment is de-meaned on its own (the offset is not noise). ``tau`` is
    ``1 + 2 * sum(rho_k)`` over lags 1.. up to the first non-positive autocorrelation
    (at most ``max_lag``), the usual initial-positive-sequence truncation.

    Raises
    ------
    ModelError
        If no segment has at least 4 samples.
    """
    segs = [_as_1d(s, "segment") for s in segments]
    segs = [s - s.mean() for s in segs if s.size >= 4]
    if not segs:
        raise ModelError("no pre-impact segment with at least 4 samples to measure noise",
                         field="segments")
    n = int(sum(s.size for s in segs))
    ss = float(sum(np.sum(s ** 2) for s in segs))
    dof = n - len(segs)
    sigma = float(np.sqrt(ss / max(dof, 1)))
    tau = 1.0
    if ss > 0:
        for k in range(1, max_lag + 1):
            num = sum(float(np.sum(s[k:] * s[:-k])) for s in segs if s.size > k)
            rho = num / ss
            if rho <= 0:
                break
            tau += 2.0 * rho
    return NoiseFloor(sigma=sigma, tau=float(tau), n=n)


def gap_exceeds_noise(sse: float, n: int, /, *, noise: NoiseFloor, z: float = 3.0) -> bool:
    """Is a residual energy ``sse`` (N^2 over ``n`` samples) larger than noise alone gives?

    For pure noise ``sse / sigma^2`` has mean ``n`` and, for correlated noise, a standard
    deviation close to ``sqrt(2 n tau)``; the gap exceeds noise if
    ``sse > sigma^2 (n + z sqrt(2 n tau))``.
    """
    s2 = noise.sigma ** 2
    return bool(sse > s2 * (n + z * np.sqrt(2.0 * n * noise.tau)))


def shrink_threshold(delta_norm2: float, /, *, noise: NoiseFloor, z: float = 3.0) -> float:
    """The held-out SSE reduction that noise alone can produce, N^2.

    A model change ``delta`` (simulated after - before, at the held-out samples) changes the
    held-out SSE by ``2 r.delta - |delta|^2``; its noise part ``2 n.delta`` has a standard
    deviation of ``2 sigma |delta| sqrt(tau)``. A reduction larger than ``z`` times that is
    not explained by noise.

    Parameters
    ----------
    delta_norm2 : float
        ``sum(delta**2)`` over the held-out samples, N^2.
    """
    return float(2.0 * z * noise.sigma * np.sqrt(max(delta_norm2, 0.0) * noise.tau))


def noise_explains_shrink(sse_before: float, sse_after: float, delta_norm2: float, /, *,
                          noise: NoiseFloor, z: float = 3.0) -> bool:
    """True if the held-out SSE reduction is within what noise explains (see
    :func:`shrink_threshold`)."""
    return bool((sse_before - sse_after) <= shrink_threshold(delta_norm2, noise=noise, z=z))


# --------------------------------------------------------------------------- whiteness
def ljung_box(residual, /, *, lags: int | None = None) -> dict[str, float]:
    """Ljung-Box portmanteau test of whiteness of one residual.

    ``Q = n (n + 2) sum_{k=1..h} rho_k^2 / (n - k)``, chi-square with ``h`` degrees of
    freedom under whiteness. ``lags`` defaults to ``min(10, n // 4)``.

    Returns
    -------
    dict
        ``Q``, ``lags``, ``p_value`` (small: the residual is not white, i.e. structure is
        left that a model could explain).

    Raises
    ------
    ModelError
        If fewer than 8 samples or ``lags`` out of ``1..n-1``.
    """
    r = _as_1d(residual, "residual")
    n = r.size
    if n < 8:
        raise ModelError(f"Ljung-Box needs at least 8 samples, got {n}", field="residual")
    h = int(lags if lags is not None else min(10, n // 4))
    if not (1 <= h < n):
        raise ModelError(f"lags must be in 1..{n - 1}, got {h}", field="lags")
    x = r - r.mean()
    den = float(np.sum(x * x))
    if den == 0:
        return {"Q": 0.0, "lags": h, "p_value": 1.0}
    k = np.arange(1, h + 1)
    rho = np.array([np.sum(x[j:] * x[:-j]) for j in k]) / den
    q = float(n * (n + 2) * np.sum(rho ** 2 / (n - k)))
    return {"Q": q, "lags": h, "p_value": float(stats.chi2.sf(q, h))}


def combine_ljung_box(results: Sequence[Mapping[str, float]]) -> dict[str, float]:
    """Pool independent Ljung-Box tests (of several trials): Q and the dof add up."""
    if not results:
        raise ModelError("no Ljung-Box results to combine", field="results")
    q = float(sum(r["Q"] for r in results))
    h = int(sum(r["lags"] for r in results))
    return {"Q": q, "lags": h, "p_value": float(stats.chi2.sf(q, h)),
            "trials": len(results)}


# --------------------------------------------------------------------------- ISO/TS 18571
def _moving_average(x: np.ndarray, w: int) -> np.ndarray:
    if x.size < w:
        return x.copy()
    k = np.ones(w) / w
    y = np.convolve(x, k, mode="same")
    h = w // 2  # edges: shrink the window instead of padding with zeros
    for i in range(h):
        y[i] = x[: i + h + 1].mean()
        y[-1 - i] = x[-(i + h + 1):].mean()
    return y


def iso18571(reference, comparison, /, *, dt: float, a0: float = 0.05, b0: float = 0.5,
             kz: float = 2.0, max_shift: float = 0.2, eps_mag: float = 0.5,
             eps_slope: float = 2.0) -> dict[str, float]:
    """ISO/TS 18571-style objective rating of a model curve against a measured one.

    Scores in [0, 1] (1 = identical):

    * ``corridor``: mean over samples of 1 inside the inner corridor ``a0 * max|ref|``,
      0 outside the outer ``b0 * max|ref|``, ``((outer - |d|) / (outer - inner))**kz`` between;
    * ``phase``: the lag ``n`` maximising the cross-correlation within ``max_shift`` of the
      length; score ``1 - |n| / (max_shift * N)``;
    * ``magnitude``: on the lag-aligned overlap, ``eps = |c - r| / |r|``, score
      ``1 - eps / eps_mag`` clipped at 0 (the standard's dynamic time warping is omitted,
      hence "-style");
    * ``slope``: the same with 9-sample moving-average-smoothed derivatives and ``eps_slope``;
    * ``overall = 0.4 corridor + 0.2 (phase + magnitude + slope)``.

    Raises
    ------
    ModelError
        If the curves differ in length, have fewer than 8 samples, or ``dt <= 0``.
    """
    ref = _as_1d(reference, "reference")
    cmp_ = _as_1d(comparison, "comparison")
    if ref.shape != cmp_.shape:
        raise ModelError(f"reference has {ref.size} samples, comparison {cmp_.size}",
                         field="comparison")
    n = ref.size
    if n < 8:
        raise ModelError(f"ISO 18571 rating needs at least 8 samples, got {n}",
                         field="reference")
    if not dt > 0:
        raise ModelError(f"dt must be positive, got {dt!r}", field="dt")
    tnorm = float(np.max(np.abs(ref)))
    d = np.abs(cmp_ - ref)
    inner, outer = a0 * tnorm, b0 * tnorm
    if outer <= 0:
        z = np.where(d == 0, 1.0, 0.0)
    else:
        z = np.clip((outer - d) / (outer - inner), 0.0, 1.0) ** kz
        z = np.where(d <= inner, 1.0, z)
    corridor = float(np.mean(z))
    nmax = max(1, int(np.floor(max_shift * n)))
    best, lag = -np.inf, 0
    for s in range(-nmax, nmax + 1):
        a = ref[max(0, s): n + min(0, s)]
        b = cmp_[max(0, -s): n + min(0, -s)]
        den = np.sqrt(np.sum(a * a) * np.sum(b * b))
        rho = float(np.sum(a * b) / den) if den > 0 else 0.0
        if rho > best + 1e-12 or (abs(rho - best) <= 1e-12 and abs(s) < abs(lag)):
            best, lag = rho, s
    phase = float(max(0.0, 1.0 - abs(lag) / nmax))
    a = ref[max(0, lag): n + min(0, lag)]
    b = cmp_[max(0, -lag): n + min(0, -lag)]
    na = float(np.linalg.norm(a))
    emag = float(np.linalg.norm(b - a) / na) if na > 0 else (0.0 if not b.any() else np.inf)
    magnitude = float(np.clip(1.0 - emag / eps_mag, 0.0, 1.0))
    da = _moving_average(np.diff(a) / dt, 9)
    db = _moving_average(np.diff(b) / dt, 9)
    nda = float(np.linalg.norm(da))
    eslope = float(np.linalg.norm(db - da) / nda) if nda > 0 else 0.0
    slope = float(np.clip(1.0 - eslope / eps_slope, 0.0, 1.0))
    return {"corridor": corridor, "phase": phase, "magnitude": magnitude, "slope": slope,
            "overall": 0.4 * corridor + 0.2 * (phase + magnitude + slope),
            "lag_s": float(lag * dt)}


# --------------------------------------------------------------------------- height trend
def height_trend(heights, values, /) -> dict[str, float]:
    """Least-squares trend of a per-trial value (e.g. relative gap) with drop height.

    Returns
    -------
    dict
        ``slope_per_m``, ``intercept``, ``r``, ``p_value`` (two-sided, slope = 0), ``n``.
        With fewer than 3 trials or a single height, slope and p are NaN.
    """
    h = _as_1d(heights, "heights")
    v = _as_1d(values, "values")
    if h.shape != v.shape:
        raise ModelError(f"{h.size} heights but {v.size} values", field="values")
    if h.size < 3 or np.ptp(h) == 0:
        return {"slope_per_m": float("nan"), "intercept": float("nan"), "r": float("nan"),
                "p_value": float("nan"), "n": int(h.size)}
    res = stats.linregress(h, v)
    return {"slope_per_m": float(res.slope), "intercept": float(res.intercept),
            "r": float(res.rvalue), "p_value": float(res.pvalue), "n": int(h.size)}


def information_criteria(rss: float, n: int, k: int, /) -> dict[str, float]:
    """Gaussian AIC and BIC of a least-squares fit: ``n ln(rss/n) + 2k`` and ``+ k ln n``.

    Raises
    ------
    ModelError
        If ``n < 1`` or ``rss < 0``.
    """
    if n < 1 or rss < 0:
        raise ModelError(f"need n >= 1 and rss >= 0, got n={n}, rss={rss}", field="rss")
    ll = n * np.log(max(rss, 1e-300) / n)
    return {"aic": float(ll + 2 * k), "bic": float(ll + k * np.log(n)), "n": int(n),
            "k": int(k)}


__all__ = [
    "PHASES", "phase_labels", "phase_energy", "default_bands", "band_energy", "shares",
    "NoiseFloor", "noise_floor", "gap_exceeds_noise", "shrink_threshold",
    "noise_explains_shrink", "ljung_box", "combine_ljung_box", "iso18571", "height_trend",
    "information_criteria",
]

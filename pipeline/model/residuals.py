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


# --------------------------------------------------------------------------- held-out floor
@dataclass(frozen=True)
class GapFloor:
    """What an exact baseline leaves on the held-out trials: the calibrated gap floor.

    Built by :func:`gap_floor` from the held-out residuals ``r_i`` of one model, grouped
    by drop height (repetitions of one drop). Within a height ``r_i = (mu - m) + e_i``:
    a part shared by every repetition (the model's systematic error at that height, what
    a better model can remove) and the repetition's own part ``e_i`` (sensor noise, hum,
    quantisation, the body's repetition scatter, sampling and impact-instant alignment),
    which no deterministic model of the height can remove. The split is the leave-one-out
    one: ``c_i = r_i . rbar_{-i}`` (the trial's residual against the mean of the other
    repetitions of its height, on the samples they share, each residual delayed onto one
    time grid by its sub-sample impact instant, :func:`gap_floor`) has
    expectation ``|mu - m|^2``; ``sse_i - c_i`` has expectation ``E|e_i|^2``.

    Attributes
    ----------
    sse : float
        The floor, N^2 over ``n`` held-out samples: ``repetition_sse + estimation_sse``.
    n : int
        Held-out samples.
    repetition_sse : float
        ``sum_i (sse_i - c_i)``: the repetition floor (noise + scatter), N^2.
    estimation_sse : float
        ``sum_h n_h max(tr S_h - sigma^2 K_h, 0) / n_ident``: the held-out gap an exact
        baseline fitted on ``n_ident`` repetitions still leaves through its own estimation
        error (the fit absorbs the identification repetitions' mean scatter; bound with
        leverage 1, the noise part not absorbed), N^2.
    white_sse : float
        ``sigma^2 n``: the white-noise floor, N^2.
    structured_sse : float
        ``sum_i c_i``: the observed shared (structured) gap, N^2.
    structured_sd : float
        Standard deviation of ``structured_sse`` for an exact baseline, N^2 (Gaussian
        U-statistic ``2 n_h tr(Sigma_h^2) / (n_h - 1)`` per height, plus the estimation
        error's, fully correlated over heights).
    z : float
        Significance used for :attr:`exceeds`.
    n_ident : int
    per_trial : dict of ndarray
        Held-out order: ``sse`` (N^2), ``shared`` (``c_i``), ``estimation`` (N^2, the
        trial's share of ``estimation_sse``), ``group`` (height index), ``offset``
        (sub-sample position of its samples, samples).
    groups : tuple of dict
        Per height: ``height``, ``members`` (indices), ``keys`` (shared sample indices),
        ``dev`` (deviations from the height's mean residual, ``n_h x K_h``), ``n``,
        ``tr_s`` and ``tr_s2`` (``tr Sigma``, ``tr Sigma^2`` estimates, N^2 and N^4),
        ``grid`` (first key and length of the padded time grid the residuals and a
        model change are compared on).
    noise : NoiseFloor
    """

    sse: float
    n: int
    repetition_sse: float
    estimation_sse: float
    white_sse: float
    structured_sse: float
    structured_sd: float
    z: float
    n_ident: int
    per_trial: dict
    groups: tuple
    noise: NoiseFloor

    @property
    def rms(self) -> float:
        """The floor as an rms residual, N."""
        return float(np.sqrt(self.sse / self.n)) if self.n else float("nan")

    @property
    def excess(self) -> float:
        """Structured gap beyond an exact baseline's estimation error, N^2."""
        return float(self.structured_sse - self.estimation_sse)

    @property
    def exceeds(self) -> bool:
        """Rule 1: does the gap exceed the floor (excess > ``z`` standard deviations)?"""
        return bool(self.excess > self.z * self.structured_sd)

    def variances(self, deltas: Sequence, keys: Sequence, /) -> tuple[np.ndarray, np.ndarray]:
        """Variance of the floor's part of the SSE change per held-out trial.

        A model change ``delta_i`` (after - before at trial i's samples) changes the SSE
        by ``2 r_i . delta_i - |delta_i|^2``; the floor's part ``2 e_i . delta_i`` has
        variance ``4 v_i`` with ``v_i = delta_i' Sigma_h delta_i``, estimated by the
        height's residual deviations (``|D_h delta|^2 / (n_h - 1)``) and never below the
        white noise's ``sigma^2 tau |delta_i|^2``.

        Parameters
        ----------
        deltas, keys : sequences of ndarray
            Per held-out trial (held-out order) the change at its evaluation samples and
            their sample indices (``round(t * rate)``).

        Returns
        -------
        v, v_scatter : ndarray
            ``v_i`` and its repetition-scatter part (``v_i`` minus the white part,
            clipped at 0), N^4.

        Raises
        ------
        ModelError
            If the number of trials differs from the floor's.
        """
        if len(deltas) != len(self.per_trial["sse"]) or len(keys) != len(deltas):
            raise ModelError(f"{len(deltas)} changes for {len(self.per_trial['sse'])} "
                             "held-out trials", field="deltas")
        s2t = self.noise.sigma ** 2 * self.noise.tau
        v = np.zeros(len(deltas))
        vs = np.zeros(len(deltas))
        grp = self.per_trial["group"]
        for i, (d, k) in enumerate(zip(deltas, keys)):
            d = np.asarray(d, float)
            white = s2t * float(np.sum(d ** 2))
            g = self.groups[int(grp[i])]
            q = white
            if g["n"] >= 2:
                dc = _on_grid(d, np.asarray(k), float(self.per_trial["offset"][i]), g)
                q_struct = float(np.sum((g["dev"] @ dc) ** 2)) / (g["n"] - 1)
                wc = s2t * float(np.sum(dc ** 2))
                vs[i] = max(q_struct - wc, 0.0)
                q = max(q_struct + (white - wc), white)
            v[i] = q
        return v, vs

    def threshold(self, v: np.ndarray, v_scatter: np.ndarray, /) -> float:
        """Rule 2's threshold, N^2: ``2 z sqrt(sum v_i + (sum sqrt(v_scatter_i))^2 /
        n_ident)`` (the repetitions' own parts, independent, plus the exact baseline's
        estimation error, shared by every held-out trial)."""
        return shrink_threshold_floor(v, v_scatter, n_ident=self.n_ident, z=self.z)

    def summary(self) -> dict:
        """The JSON form (``verdict.floor``): rms values in N, energies in N^2."""
        n = max(self.n, 1)
        per_h = {}
        for g in self.groups:
            m = np.asarray(g["members"], int)
            ss = float(np.sum(self.per_trial["sse"][m]))
            sh = float(np.sum(self.per_trial["shared"][m]))
            nn = int(np.sum(self.per_trial["n"][m]))
            per_h[f"{g['height']:g}"] = {
                "height_m": float(g["height"]), "n_trials": int(g["n"]),
                "floor_rms_n": float(np.sqrt(max(ss - sh, 0.0) / nn)) if nn else None,
                "structured_rms_n": float(np.sqrt(max(sh, 0.0) / nn)) if nn else None}
        return {"rms_n": self.rms, "white_rms_n": float(np.sqrt(self.white_sse / n)),
                "repetition_rms_n": float(np.sqrt(max(self.repetition_sse, 0.0) / n)),
                "estimation_rms_n": float(np.sqrt(max(self.estimation_sse, 0.0) / n)),
                "structured_rms_n": float(np.sqrt(max(self.structured_sse, 0.0) / n)),
                "method": "leave-one-out repetition floor per drop height + the exact "
                          "baseline's estimation error (1/n_ident of the repetition scatter)",
                "sse_N2": self.sse, "n_samples": self.n, "structured_sse_N2":
                self.structured_sse, "estimation_sse_N2": self.estimation_sse,
                "excess_N2": self.excess, "sd_N2": self.structured_sd, "z": self.z,
                "n_ident": self.n_ident, "exceeds": self.exceeds, "per_height": per_h}


def shrink_threshold_floor(v, v_scatter, /, *, n_ident: int, z: float = 3.0) -> float:
    """The held-out SSE reduction the gap floor alone can produce, N^2.

    ``2 z sqrt(sum_i v_i + (sum_i sqrt(vs_i))^2 / n_ident)``: ``v_i`` the variance of the
    floor's part ``e_i . delta_i`` of trial i (:meth:`GapFloor.variances`), independent
    over trials; ``vs_i`` its repetition-scatter part, of which the exact baseline's
    estimation error carries ``1 / n_ident`` into every held-out trial alike (fully
    correlated). With white noise only it is :func:`shrink_threshold`.

    Raises
    ------
    ModelError
        If ``n_ident < 1`` or a variance is negative.
    """
    v = np.asarray(v, float)
    vs = np.asarray(v_scatter, float)
    if n_ident < 1:
        raise ModelError(f"n_ident must be >= 1, got {n_ident}", field="n_ident")
    if np.any(v < 0) or np.any(vs < 0):
        raise ModelError("variances must be >= 0", field="v")
    return float(2.0 * z * np.sqrt(np.sum(v) + np.sum(np.sqrt(vs)) ** 2 / n_ident))


_PAD = 32
"""Zero samples either side of a height's key range for the band-limited delay (its
kernel's tails decay as 1/n: the circular wrap stays negligible)."""


def _delay(x: np.ndarray, shift: float, /) -> np.ndarray:
    """``x`` delayed by ``shift`` samples, band-limited (``len(x)`` odd: no Nyquist bin, so
    the all-pass is exactly unitary and the energy is kept)."""
    if shift == 0.0:
        return x
    w = 2.0 * np.pi * np.fft.rfftfreq(x.size)
    return np.fft.irfft(np.fft.rfft(x) * np.exp(-1j * w * shift), x.size)


def _on_grid(values: np.ndarray, keys: np.ndarray, offset: float, group: dict, /
             ) -> np.ndarray:
    """A trial's ``values`` at ``keys`` on its height's common time grid: placed on the
    padded key range, delayed by its sub-sample ``offset`` (sample ``k`` is at
    ``k + offset``), read at the height's shared keys."""
    lo, n = group["grid"]
    x = np.zeros(n)
    x[np.asarray(keys) - lo] = values
    return _delay(x, offset)[np.asarray(group["keys"]) - lo]


def _tr_sigma2(dev: np.ndarray) -> float:
    """Unbiased (Gaussian) estimate of tr(Sigma^2) from ``n >= 3`` centred rows, N^4."""
    n = dev.shape[0]
    gram = dev @ dev.T / (n - 1)
    tr_s, tr_s2 = float(np.trace(gram)), float(np.sum(gram ** 2))
    return max((n - 1) ** 2 / ((n - 2) * (n + 1)) * (tr_s2 - tr_s ** 2 / (n - 1)), 0.0)


def gap_floor(residuals: Sequence, keys: Sequence, groups: Sequence, /, *,
              noise: NoiseFloor, n_ident: int, z: float = 3.0,
              offsets: Sequence[float] | None = None) -> GapFloor:
    """The calibrated held-out gap floor of one model (see :class:`GapFloor`).

    Parameters
    ----------
    residuals : sequence of array_like
        Per held-out trial, measured - model at its evaluation samples, N.
    keys : sequence of array_like of int
        Their sample indices ``round(t * rate)`` relative to the impact.
    groups : sequence
        Per trial its group (the drop height, m).
    noise : NoiseFloor, keyword-only
        The tare's noise floor: the lower bound of every variance.
    n_ident : int, keyword-only
        Identification repetitions the model was fitted on.
    z : float, keyword-only
    offsets : sequence of float, keyword-only
        Per trial, where its samples lie between the key grid's points: sample ``k`` is at
        ``(k + offset) / rate`` after the impact, ``|offset| <= 0.5``. The repetitions of
        a height are compared on one time grid: each residual is delayed by its offset
        (band-limited, an all-pass on a zero-padded grid, so its energy is kept) before
        the leave-one-out split. Matched by index instead, a model's misfit at high
        frequency (the plate's ringing) differs between repetitions by the impacts'
        sub-sample instants and would count as repetition scatter. None: all 0.

    Raises
    ------
    ModelError
        If the sequences differ in length, a residual and its keys differ in length, there
        is no trial, or ``n_ident < 1``.
    """
    if not (len(residuals) == len(keys) == len(groups)) or not residuals:
        raise ModelError(f"need one residual, key array and group per held-out trial, got "
                         f"{len(residuals)}, {len(keys)}, {len(groups)}", field="residuals")
    if n_ident < 1:
        raise ModelError(f"n_ident must be >= 1, got {n_ident}", field="n_ident")
    rs = [_as_1d(r, "residual") for r in residuals]
    ks = [np.asarray(k, dtype=np.int64) for k in keys]
    for i, (r, k) in enumerate(zip(rs, ks)):
        if r.shape != k.shape:
            raise ModelError(f"trial {i}: residual has {r.size} samples, keys {k.size}",
                             field="keys")
    offs = np.zeros(len(rs)) if offsets is None else np.asarray(offsets, dtype=float)
    if offs.shape != (len(rs),) or not np.all(np.abs(offs) <= 0.5 + 1e-9):
        raise ModelError(f"need one offset in [-0.5, 0.5] samples per trial, got "
                         f"{np.ravel(offs)[:4]!r}", field="offsets")
    s2 = noise.sigma ** 2
    nt = len(rs)
    sse = np.array([float(np.sum(r ** 2)) for r in rs])
    nn = np.array([r.size for r in rs])
    shared = np.zeros(nt)
    est = np.zeros(nt)
    gid = np.zeros(nt, dtype=np.int64)
    levels = sorted(set(groups))
    out_groups, small = [], []
    for j, h in enumerate(levels):
        mem = [i for i, g in enumerate(groups) if g == h]
        gid[mem] = j
        common = ks[mem[0]]
        for i in mem[1:]:
            common = np.intersect1d(common, ks[i])
        spans = [(int(ks[i].min()), int(ks[i].max())) for i in mem if ks[i].size]
        lo = min((a for a, _ in spans), default=0)
        hi = max((b for _, b in spans), default=0)
        g = {"height": h, "members": tuple(mem), "keys": common, "n": len(mem),
             "dev": np.zeros((len(mem), common.size)), "tr_s": float("nan"),
             "tr_s2": float("nan"), "grid": (lo - _PAD, (hi - lo + 2 * _PAD) | 1)}
        if len(mem) >= 2 and common.size:
            R = np.array([_on_grid(rs[i], ks[i], float(offs[i]), g) for i in mem])
            tot = R.sum(axis=0)
            n = len(mem)
            for a, i in enumerate(mem):
                shared[i] = float(R[a] @ ((tot - R[a]) / (n - 1)))
            dev = R - tot / n
            g["dev"] = dev
            g["tr_s"] = float(np.sum(dev ** 2)) / (n - 1)
            if n >= 3:
                g["tr_s2"] = _tr_sigma2(dev)
            else:
                small.append(j)
        out_groups.append(g)
    # a height with two repetitions: tr(Sigma^2) per sample pooled from the others
    white2 = s2 ** 2 * noise.tau
    big = [g for g in out_groups if g["n"] >= 3 and g["keys"].size]
    per_k = (sum(g["tr_s2"] for g in big) / sum(g["keys"].size for g in big)) if big else 0.0
    var_u, sd_est = 0.0, 0.0
    for j, g in enumerate(out_groups):
        K = g["keys"].size
        if g["n"] < 2 or not K:
            continue
        t2 = max(g["tr_s2"] if j not in small else per_k * K, white2 * K)
        var_u += 2.0 * g["n"] * t2 / (g["n"] - 1)
        scat = max(g["tr_s"] - s2 * K, 0.0)  # repetition scatter beyond the noise
        t2s = max(t2 - 2.0 * s2 * noise.tau * scat - white2 * K, 0.0)
        est[list(g["members"])] = scat / n_ident
        sd_est += g["n"] * np.sqrt(2.0 * t2s) / n_ident
    rep = float(np.sum(sse - shared))
    es = float(np.sum(est))
    return GapFloor(sse=rep + es, n=int(nn.sum()), repetition_sse=rep, estimation_sse=es,
                    white_sse=float(s2 * nn.sum()), structured_sse=float(np.sum(shared)),
                    structured_sd=float(np.sqrt(var_u + sd_est ** 2)), z=float(z),
                    n_ident=int(n_ident),
                    per_trial={"sse": sse, "shared": shared, "estimation": est,
                               "group": gid, "n": nn, "offset": offs},
                    groups=tuple(out_groups), noise=noise)


def residual_signature(residuals: Sequence, t: Sequence, events: Sequence, /, *,
                       rate: float, sigma: float, z: float = 3.0) -> dict:
    """The shape of a residual left unexplained: what a missing effect looks like.

    Parameters
    ----------
    residuals, t : sequences of array_like
        Per trial, measured - model (N) and the sample instants (s).
    events : sequence of (t_A, t_B, t_D)
        Per trial, the impact phases' instants (s).
    rate : float, keyword-only
        Sample rate, Hz (the frequency axis).
    sigma : float, keyword-only
        Sensor noise, N (for the statement's scale only).

    Returns
    -------
    dict
        ``mean_by_phase_n`` (mean residual per phase over the trials, N), ``t_by_phase``
        (its t statistic over the trials' phase means), ``sign_after_D`` (``"negative"``:
        the measured force is below the model after D, tension the model lacks;
        ``"positive"``; ``"none"`` within ``z``), ``tension_after_D`` (bool),
        ``dominant_hz`` (peak of the trials' mean periodogram, DC excluded),
        ``ljung_box_p`` (pooled).

    Raises
    ------
    ModelError
        If the sequences differ in length or are empty.
    """
    if not residuals or not (len(residuals) == len(t) == len(events)):
        raise ModelError("need one residual, time axis and event triple per trial",
                         field="residuals")
    means = {p: [] for p in PHASES}
    lb, spec, nfft = [], None, 256
    for r, tt, (a, b, d) in zip(residuals, t, events):
        r = _as_1d(r, "residual")
        lab = phase_labels(tt, t_A=a, t_B=b, t_D=d)
        for i, p in enumerate(PHASES):
            if np.any(lab == i):
                means[p].append(float(np.mean(r[lab == i])))
        if r.size >= 8:
            lb.append(ljung_box(r))
        nfft = max(nfft, 1 << int(np.ceil(np.log2(max(r.size, 2)))))
    for r in residuals:
        p = np.abs(np.fft.rfft(np.asarray(r, float) - np.mean(r), n=nfft)) ** 2
        spec = p if spec is None else spec + p
    f = np.fft.rfftfreq(nfft, 1.0 / rate)
    dom = float(f[1 + int(np.argmax(spec[1:]))]) if spec is not None and spec.size > 1 \
        else float("nan")
    mean_by, t_by = {}, {}
    for p, v in means.items():
        v = np.asarray(v)
        mean_by[p] = float(v.mean()) if v.size else None
        sd = float(v.std(ddof=1)) if v.size > 1 else 0.0
        t_by[p] = (float(v.mean() / (sd / np.sqrt(v.size))) if sd > 0 else
                   (0.0 if not v.size or v.mean() == 0 else float(np.sign(v.mean()) * np.inf)))
    ta = t_by["plate_oscillation"]
    sign = "negative" if ta < -z else ("positive" if ta > z else "none")
    return {"mean_by_phase_n": mean_by, "t_by_phase": t_by, "sign_after_D": sign,
            "tension_after_D": sign == "negative", "dominant_hz": dom,
            "ljung_box_p": combine_ljung_box(lb)["p_value"] if lb else None,
            "noise_sigma_n": float(sigma)}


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
    "noise_explains_shrink", "GapFloor", "gap_floor", "shrink_threshold_floor",
    "residual_signature", "ljung_box", "combine_ljung_box", "iso18571", "height_trend",
    "information_criteria",
]

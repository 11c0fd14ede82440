"""Statistics of the diagnosis' proof (``pipeline diagnose-check``): detection limits from a
psychometric (logistic) fit, the null-grid design, the reliability (calibration) table.

Pure numerics, no I/O. Used by :mod:`pipeline.workflows.diagnose_check`.

Detection limit
---------------
For one effect, every session of its strength sweep is a Bernoulli outcome ``y`` (named
first, or detected by the oracle) at strength ``s``. The model is the psychometric curve
``P(y = 1 | s) = 1 / (1 + exp(-b (log s - log s90) - logit(0.9)))``: logistic in log
strength, parametrised directly by the strength ``s90`` at which the probability is 0.9
and the slope ``b > 0`` (per unit of log strength). It is fitted by maximum likelihood over
all sessions of the effect (not read off a grid point); the interval of ``s90`` is the
profile-likelihood interval (``2 (l_max - l_profile) <= chi2_1(level)``, the slope
re-optimised at every ``s90``). Outcomes that never (or always) succeed give an open
interval: the limit is above (below) the swept strengths, reported as such.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
from scipy import optimize, stats
from scipy.stats import qmc

from ..errors import ConfigError

P_TARGET = 0.9
"""The detection probability whose strength is the detection limit."""
LOGIT_TARGET = math.log(P_TARGET / (1.0 - P_TARGET))
SLOPE_BOUNDS = (1e-2, 40.0)
"""Bounds of the psychometric slope b (per unit of natural log strength). The upper bound
keeps a perfectly separated sweep finite (a step between two strengths)."""
SPAN = 3.0
"""The profile is searched this far (natural log units) beyond the swept strengths."""


def _nll(log_s90: float, b: float, ls: np.ndarray, y: np.ndarray) -> float:
    eta = b * (ls - log_s90) + LOGIT_TARGET
    # -log-likelihood of Bernoulli(sigmoid(eta)), stable for large |eta|
    return float(np.sum(np.logaddexp(0.0, eta) - y * eta))


def _profile(log_s90: float, ls: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Minimum over the slope of the negative log-likelihood at ``log_s90``; (nll, b)."""
    r = optimize.minimize_scalar(lambda lb: _nll(log_s90, math.exp(lb), ls, y),
                                 bounds=tuple(math.log(v) for v in SLOPE_BOUNDS),
                                 method="bounded", options={"xatol": 1e-6})
    return float(r.fun), float(math.exp(r.x))


def detection_limit(strengths: Sequence[float], outcomes: Sequence[bool], /, *,
                    level: float = 0.95) -> dict[str, Any]:
    """The strength at which the outcome succeeds with probability 0.9, with its interval.

    Parameters
    ----------
    strengths : sequence of float
        Strength of each session (> 0).
    outcomes : sequence of bool
        Whether the effect was found (named first / detected) in that session.
    level : float, keyword-only
        Confidence level of the profile-likelihood interval.

    Returns
    -------
    dict
        ``s90`` (None if not finite within the searched span), ``lo``, ``hi`` (None when
        the interval is open on that side), ``slope``, ``n``, ``successes``, ``status``:
        ``"fitted"``, ``"above"`` (no success: the limit lies above the swept strengths,
        ``lo`` is the largest strength swept), ``"below"`` (every session succeeded: the
        limit is at most the smallest strength, ``hi`` = it) or ``"empty"``.

    Raises
    ------
    ConfigError
        If the sequences differ in length, a strength is not positive and finite, or
        ``level`` is not in (0, 1).
    """
    s = np.asarray(strengths, dtype=float)
    y = np.asarray(outcomes, dtype=float)
    if s.shape != y.shape or s.ndim != 1:
        raise ConfigError(f"need one outcome per strength, got {s.size} strengths and "
                          f"{y.size} outcomes", field="outcomes")
    if s.size and not (np.all(np.isfinite(s)) and np.all(s > 0)):
        raise ConfigError(f"strengths must be positive and finite, got {s.tolist()}",
                          field="strengths")
    if not 0.0 < level < 1.0:
        raise ConfigError(f"level must be in (0, 1), got {level!r}", field="level")
    n, k = int(s.size), int(y.sum())
    base = {"n": n, "successes": k, "level": level, "p_target": P_TARGET,
            "strengths": sorted(set(s.tolist()))}
    if n == 0:
        return {**base, "status": "empty", "s90": None, "lo": None, "hi": None,
                "slope": None}
    if k == 0:
        return {**base, "status": "above", "s90": None, "lo": float(s.max()), "hi": None,
                "slope": None}
    if k == n:
        return {**base, "status": "below", "s90": None, "lo": None, "hi": float(s.min()),
                "slope": None}
    ls = np.log(s)
    a, b_ = float(ls.min()) - SPAN, float(ls.max()) + SPAN
    grid = np.linspace(a, b_, 121)
    prof = np.array([_profile(g, ls, y)[0] for g in grid])
    i = int(np.argmin(prof))
    lo_b, hi_b = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    r = optimize.minimize_scalar(lambda g: _profile(g, ls, y)[0], bounds=(lo_b, hi_b),
                                 method="bounded", options={"xatol": 1e-7})
    best = float(r.x) if r.fun <= prof[i] else float(grid[i])
    nll_min, slope = _profile(best, ls, y)
    crit = 0.5 * float(stats.chi2.ppf(level, 1))

    def excess(g: float) -> float:
        return _profile(g, ls, y)[0] - nll_min - crit

    def edge(outer: float) -> float | None:
        if excess(outer) <= 0:
            return None  # open: the likelihood does not exclude the end of the span
        return float(optimize.brentq(excess, min(best, outer), max(best, outer),
                                     xtol=1e-7))

    lo, hi = edge(a), edge(b_)
    inside = a + 1e-6 < best < b_ - 1e-6
    return {**base, "status": "fitted",
            "s90": math.exp(best) if inside else None,
            "lo": math.exp(lo) if lo is not None else None,
            "hi": math.exp(hi) if hi is not None else None, "slope": slope,
            "log_likelihood": -nll_min}


def probability(s: float | np.ndarray, /, *, s90: float, slope: float) -> np.ndarray:
    """The psychometric curve: detection probability at strength ``s``."""
    eta = slope * (np.log(np.asarray(s, float)) - math.log(s90)) + LOGIT_TARGET
    return 1.0 / (1.0 + np.exp(-eta))


# --------------------------------------------------------------------------- null grid
NULL_RANGES: dict[str, tuple[float, float, str]] = {
    "head_mass_frac": (0.25, 1.0, "lin"),
    "head_frequency_hz": (5.0, 200.0, "log"),
    "head_damping_ratio": (0.01, 0.70, "log"),
    "plate_frequency_hz": (250.0, 500.0, "lin"),
    "plate_damping_ratio": (0.005, 0.05, "log"),
    "plate_top_mass_kg": (10.0, 25.0, "lin"),
    "force_noise_n": (0.1, 0.8, "log"),
}
"""The null grid's space: the paper's child range (head mass 25-100 % of the dummy, 5-200
Hz, zeta 1-70 %, the ``[identify]`` search ranges), datasheet plates around the AMTI
BP400600's 370 Hz / 1 % / 15 kg, and the vertical-force noise sd (N; the sample lab has
0.25 N). ``"log"`` dimensions are spread uniformly in log."""


def null_design(n: int, /, *, seed: int, dummy_mass_kg: float = 0.35,
                ranges: Mapping[str, tuple[float, float, str]] | None = None
                ) -> list[dict[str, Any]]:
    """A seeded Latin-hypercube design of ``n`` null sessions: :class:`pipeline.synth.
    session.SynthConfig` field values, one dict per session.

    ``head_mass_frac`` becomes ``head_mass_kg = frac * dummy_mass_kg``; ``force_noise_n``
    sets the vertical channel (the horizontal ones at 0.6 of it, as in the lab's
    0.15/0.25 N).

    Raises
    ------
    ConfigError
        If ``n < 1`` or a range is empty or not positive on a log axis.
    """
    if n < 1:
        raise ConfigError(f"the null grid needs at least one session, got {n}",
                          field="null_grid")
    rg = dict(NULL_RANGES if ranges is None else ranges)
    for name, (lo, hi, scale) in rg.items():
        if not lo < hi or (scale == "log" and lo <= 0):
            raise ConfigError(f"bad range {lo}..{hi} ({scale})", field=f"null_grid.{name}")
    u = qmc.LatinHypercube(d=len(rg), seed=np.random.default_rng(seed)).random(n)
    out = []
    for row in u:
        vals = {}
        for (name, (lo, hi, scale)), q in zip(rg.items(), map(float, row)):
            vals[name] = (math.exp(math.log(lo) + q * (math.log(hi) - math.log(lo)))
                          if scale == "log" else lo + q * (hi - lo))
        fields: dict[str, Any] = {}
        for name, v in vals.items():
            if name == "head_mass_frac":
                fields["head_mass_kg"] = round(v * dummy_mass_kg, 6)
            elif name == "force_noise_n":
                fields["force_noise_n"] = (round(0.6 * v, 6), round(0.6 * v, 6), round(v, 6))
            else:
                fields[name] = round(v, 6)
        out.append(fields)
    return out


# --------------------------------------------------------------------------- calibration
CONFIDENCE_BINS = (0.0, 0.5, 0.7, 0.9, 1.0)
"""Edges of the reliability table's confidence bins (the last bin includes 1)."""


def calibration(entries: Iterable[Mapping[str, Any]], /,
                bins: Sequence[float] = CONFIDENCE_BINS) -> dict[str, Any]:
    """The reliability table: named effects binned by confidence, the fraction right.

    Parameters
    ----------
    entries : iterable of mappings
        ``{"confidence": float | None, "right": bool}`` per named effect.
    bins : sequence of float
        Increasing bin edges in [0, 1].

    Returns
    -------
    dict
        ``bins``: per bin ``lo``, ``hi``, ``n``, ``right``, ``fraction_right`` (None if
        empty), ``mean_confidence``; ``no_confidence``: entries without a confidence
        (``n``, ``right``).

    Raises
    ------
    ConfigError
        If the edges are not increasing within [0, 1], or a confidence is outside [0, 1].
    """
    e = [float(b) for b in bins]
    if len(e) < 2 or any(b <= a for a, b in zip(e, e[1:])) or e[0] < 0 or e[-1] > 1:
        raise ConfigError(f"confidence bins must increase within [0, 1], got {e}",
                          field="bins")
    rows = [{"lo": a, "hi": b, "n": 0, "right": 0, "_c": 0.0} for a, b in zip(e, e[1:])]
    none = {"n": 0, "right": 0}
    for it in entries:
        c = it.get("confidence")
        if c is None or not math.isfinite(float(c)):
            none["n"] += 1
            none["right"] += int(bool(it["right"]))
            continue
        c = float(c)
        if not 0.0 <= c <= 1.0:
            raise ConfigError(f"confidence must be in [0, 1], got {c}", field="confidence")
        j = next((i for i, r in enumerate(rows) if r["lo"] <= c < r["hi"]),
                 len(rows) - 1 if c == e[-1] else None)
        if j is None:
            none["n"] += 1
            none["right"] += int(bool(it["right"]))
            continue
        rows[j]["n"] += 1
        rows[j]["right"] += int(bool(it["right"]))
        rows[j]["_c"] += c
    out = []
    for r in rows:
        out.append({"lo": r["lo"], "hi": r["hi"], "n": r["n"], "right": r["right"],
                    "fraction_right": r["right"] / r["n"] if r["n"] else None,
                    "mean_confidence": r["_c"] / r["n"] if r["n"] else None})
    return {"bins": out, "no_confidence": none}


def critical_value(values: Sequence[float], /, *, alpha: float = 0.05) -> float | None:
    """The ``1 - alpha`` empirical quantile of a null statistic (None without values).

    Non-finite values count as +inf (a failed fit can never make the null look quieter).
    """
    v = np.asarray([x if x is not None else np.inf for x in values], dtype=float)
    if v.size == 0:
        return None
    v = np.where(np.isfinite(v), v, np.inf)
    q = float(np.quantile(v, 1.0 - alpha, method="higher"))
    return q


__all__ = ["detection_limit", "probability", "null_design", "NULL_RANGES", "calibration",
           "CONFIDENCE_BINS", "critical_value", "P_TARGET"]

"""The oracle of the diagnosis' proof: a test that knows the true model family.

On the same identification and held-out data the diagnosis used (the stage's problem,
:func:`pipeline.stages.diagnose.load_problem`), the oracle refits the baseline and the
baseline plus the one true effect (:func:`pipeline.model.diagnosis.fit`) and compares
them on the held-out trials (:meth:`pipeline.model.diagnosis.Simulator.predict`, with the
diagnosis' alignment). It does not choose among candidates and has no minimum shrink:
it is the best a test of "this effect is present" can do with these data, the yardstick of
the diagnosis' detection limit.

The statistic (:func:`paired_statistic`): per held-out trial ``j`` the reduction of the sum
of squared residuals over the evaluation window, ``d_j = SSE_base,j - SSE_true,j``; the
statistic is their paired t, ``mean(d) / (sd(d) / sqrt(n))``. Why not the Gaussian
likelihood ratio ``(SSE_base - SSE_true) / (sigma^2 tau)`` with the sensor noise: the
held-out residuals are dominated by trial-to-trial (repetition) scatter of the body, far
above the 0.25 N sensor noise, and they are correlated over the whole window, so that
likelihood overstates the evidence by orders of magnitude and its null distribution moves
with every session's scatter; the paired t estimates the scatter from the held-out trials
themselves and is scale-free, so one null distribution serves sessions with different
bodies, plates and noise. The Gaussian ratio is reported beside it (``lr_gauss``). Neither
is assumed chi-square: the critical value is the 95th percentile of the statistic over the
null grid (:func:`pipeline.workflows.diagnose_stats.critical_value`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..config import DiagnoseConfig, IdentifyConfig
from ..errors import ModelError
from ..io import archive as arc
from ..model import diagnosis as dg
from ..model import effects as fx
from ..stages import diagnose

ORACLE_RESTARTS = 1
"""Differential-evolution runs per oracle fit. One suffices: every oracle fit also starts
from the diagnosis' own optimum of the same model (baseline, round-1 candidate), so it is
never worse than the diagnosis' fit on the identification data."""


def paired_statistic(trials: Sequence[dg.TrialData], base: Sequence[np.ndarray],
                     true: Sequence[np.ndarray], /, *, masks: Sequence[np.ndarray],
                     sigma: float, tau: float) -> dict[str, Any]:
    """The oracle's statistics of the true model against the baseline on held-out trials.

    Parameters
    ----------
    trials : sequence of TrialData
        The held-out trials (``measured`` in N).
    base, true : sequences of ndarray
        The baseline's and the true model's predictions at each trial's samples (N).
    masks : sequence of ndarray
        The evaluation window of each trial (boolean over its samples).
    sigma, tau : float, keyword-only
        Noise floor sd (N) and integrated autocorrelation time (samples).

    Returns
    -------
    dict
        ``t`` (paired t of the per-trial SSE reductions; +inf if all equal and positive),
        ``lr_gauss`` (SSE reduction / (sigma^2 tau)), ``sse_base``, ``sse_true`` (N^2),
        ``n_trials``, ``trials_improved``.

    Raises
    ------
    ModelError
        If fewer than two trials are given, the lengths differ, or sigma/tau are not
        positive.
    """
    if not (len(trials) == len(base) == len(true) == len(masks)):
        raise ModelError(f"need one prediction of each model and one mask per trial, got "
                         f"{len(trials)} trials, {len(base)}, {len(true)}, {len(masks)}",
                         field="predictions")
    if len(trials) < 2:
        raise ModelError(f"the paired statistic needs at least 2 held-out trials, got "
                         f"{len(trials)}", field="heldout")
    if not (sigma > 0 and tau > 0):
        raise ModelError(f"noise sigma and tau must be positive, got {sigma}, {tau}",
                         field="noise")
    sb = np.array([float(np.sum((tr.measured - b)[m] ** 2))
                   for tr, b, m in zip(trials, base, masks)])
    st = np.array([float(np.sum((tr.measured - p)[m] ** 2))
                   for tr, p, m in zip(trials, true, masks)])
    d = sb - st
    sd = float(np.std(d, ddof=1))
    mean = float(np.mean(d))
    if sd > 0:
        t = mean / (sd / math.sqrt(d.size))
    else:
        t = math.inf if mean > 0 else (0.0 if mean == 0 else -math.inf)
    return {"t": t, "lr_gauss": float(d.sum() / (sigma ** 2 * tau)),
            "sse_base": float(sb.sum()), "sse_true": float(st.sum()),
            "n_trials": int(d.size), "trials_improved": int(np.sum(d > 0))}


def _start(summary: Mapping[str, Any], effect: str) -> list[dict[str, float]]:
    """The diagnosis' round-1 optimum of baseline + ``effect`` (if it was fitted)."""
    for e in summary.get("ranking", []):
        if e.get("effect") == effect and e.get("status") == "fitted" and e.get("params"):
            return [{k: float(v) for k, v in e["params"].items()}]
    return []


def run(archive: str | Path, /, *, effects: Sequence[str], baseline: str,
        summary: Mapping[str, Any], config: DiagnoseConfig,
        identify: IdentifyConfig) -> dict[str, Any]:
    """Oracle statistics of ``baseline + effect`` against ``baseline`` for each effect,
    on a case's archive (:func:`statistics` on the stage's own problem).

    Parameters
    ----------
    archive : path
        The case's archive after ``diagnose`` (its problem is rebuilt by the stage's own
        loader: the same identification and held-out trials, tare and noise floor).
    effects : sequence of str
        True effects to test one by one.
    baseline : str
    summary : mapping
        The diagnosis' document of this archive: its scales (``x_max``, ``v_max``) and
        optima (start points of the oracle's fits).
    config, identify : keyword-only
        The sections the diagnosis ran with.

    Raises
    ------
    ArchiveError
        If the archive lacks the stages the diagnosis needs.
    ModelError
        From the fits.
    """
    t0 = time.perf_counter()
    with arc.open_read(archive) as f:
        prob, rate, *_ = diagnose.load_problem(f, config=config, identify=identify)
    st = dataclasses.replace(dg.settings(config, identify, rate_hz=rate),
                             restarts=ORACLE_RESTARTS, jobs=1)
    sc = summary["scales"]
    starts = {e: _start(summary, e) for e in effects}
    out = statistics(prob, effects=effects, baseline=baseline, settings=st,
                     scales=(sc["x_max_m"], sc["v_max_m_s"]),
                     base_start=[{k: float(v) for k, v in
                                  summary["baseline_fit"]["params"].items()}],
                     starts=starts)
    out["seconds"] = time.perf_counter() - t0
    return out


def statistics(prob: dg.Problem, /, *, effects: Sequence[str], baseline: str,
               settings: dg.Settings, scales: tuple[float, float],
               base_start: Sequence[Mapping[str, float]] = (),
               starts: Mapping[str, Sequence[Mapping[str, float]]] | None = None
               ) -> dict[str, Any]:
    """Refit ``baseline`` and ``baseline + effect`` on ``prob.ident``; compare on
    ``prob.heldout`` (:func:`paired_statistic`), for each effect.

    Parameters
    ----------
    prob : Problem
    effects : sequence of str, keyword-only
    baseline : str, keyword-only
    settings : Settings, keyword-only
    scales : (float, float), keyword-only
        ``x_max`` (m) and ``v_max`` (m/s): the diagnosis' scales of the bilinear break
        points and the Hunt-Crossley reference.
    base_start, starts : keyword-only
        Extra start points of the baseline fit and, per effect, of its fit.

    Returns
    -------
    dict
        ``{effect: {"status": "fitted", "t", "lr_gauss", ..., "ident_rss_base_N2",
        "ident_rss_true_N2", "baseline_moved", "params"}}``, or ``{"status": "not
        applicable", "reason"}`` for an effect the baseline cannot take.

    Raises
    ------
    ModelError
        From the fits, or fewer than 2 held-out trials.
    """
    st = settings
    # the diagnosis' context: marker evidence (impact_velocity's bounds) and the scales
    kin = dg.kinematic_evidence(prob.trials, g=st.g, z=st.z)
    ctx = prob.ctx.with_kinematics(kin, z=st.z).with_scales(x_max=scales[0],
                                                            v_max=scales[1])
    prob = dataclasses.replace(prob, ctx=ctx)
    spec0 = fx.ModelSpec.baseline(baseline)
    f0 = dg.fit(spec0, prob.ident, ctx=ctx, settings=st, starts=list(base_start))
    masks = dg.eval_masks(prob.heldout, st)
    sim0 = dg.Simulator(spec0, ctx, st)
    p0 = sim0.predict(f0.x_model, prob.heldout)
    out: dict[str, Any] = {}
    for e in effects:
        why = fx.get(e).applicable(spec0.effects)
        if why:
            out[e] = {"status": "not applicable", "reason": why}
            continue
        spec1 = spec0.plus(e)
        f1 = dg.fit(spec1, prob.ident, ctx=ctx, settings=st,
                    starts=[f0.values] + list((starts or {}).get(e, ())))
        p1 = dg.Simulator(spec1, ctx, st).predict(f1.x_model, prob.heldout)
        # a better optimum of the baseline found by the augmented fit is the baseline
        cur, cur_p = f0, p0
        moved = dg.better_incumbent(prob, f0, [f1], settings=st)
        if moved is not None:
            cur = moved[0]
            cur_p = sim0.predict(cur.x_model, prob.heldout)
        s = paired_statistic(prob.heldout, cur_p, p1, masks=masks, sigma=prob.noise.sigma,
                             tau=prob.noise.tau)
        own = [p.name for p in fx.get(e).parameters(ctx)]
        out[e] = {"status": "fitted", **s, "ident_rss_base_N2": cur.cost,
                  "ident_rss_true_N2": f1.cost, "baseline_moved": moved is not None,
                  "params": {k: f1.values[k] for k in own if k in f1.values}}
    return out


__all__ = ["paired_statistic", "run", "statistics", "ORACLE_RESTARTS"]

"""Stage ``diagnose``: where the sim-to-real gap lies, which named effect causes it, how far
it shrinks (``pipeline diagnose ARCHIVE --baseline rigid|linear|bilinear``).

Inputs (read through :class:`pipeline.stages._common.ArchiveView`): ``/session``, every
accepted trial's ``raw/plate`` and ``raw/markers``, ``screen`` (sub-sample impact instant,
tare definition) and ``peaks`` (A, B, D), the identification and joint tests' ``represent``
(representative trial, distances to the average) and, if present, ``/identify/<model>``
(only as a cross-check of the baseline search, ``baseline_fit.start_check``; never a start
point, so the result does not depend on whether identify ran). Output:
``/diagnose/<baseline>`` (attrs ``summary__json``: the ``--json`` document;
``curves/<height>``: one trial per height, measured vs baseline vs augmented model) and the
stage record ``/stages/diagnose_<baseline>``. Text and figures are
:mod:`pipeline.reporting.diagnose`.

Data (all SI; times relative to each trial's impact instant)
------------------------------------------------------------
* tare and noise floor: the package's one tare (mean and scatter of the vertical force
  over ``[screen] tare_s`` ending ``tare_guard_s`` before impact); the noise floor pools
  the tared tare stretches of every accepted trial
  (:func:`pipeline.model.residuals.noise_floor`);
* the plate's sample rate: the trials' own (one rate per session; mixed rates are an
  error), for the frequency bands and the ISO/TS 18571 time step;
* the search ranges and ``g``: the ``[identify]`` section;
* the gap: samples from ``-pre_s`` to ``eval_window_s`` after impact;
* identification data: ``ident_trials`` trials taken in turn from the identification test
  and each of ``joint_tests`` (default T04: a second drop height), each test's
  representative trial first, then its accepted repetitions closest to its average
  (represent stage); models are fitted on their samples in ``(0, fit_window_s]``;
* held-out data: up to ``heldout_per_test`` other accepted trials per drop height (a
  seeded draw), never an identification trial.

The computation is :func:`pipeline.model.diagnosis.diagnose`; the forward-selection rule
is documented there and in the README section.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Mapping

import h5py
import numpy as np

from .. import config as cfgmod
from ..config import DiagnoseConfig, IdentifyConfig
from ..dsp.kinematics import head_speed
from ..errors import ArchiveError, ConfigError, ModelError
from ..io import archive as arc
from ..model import diagnosis as dg
from ..model import effects as fx
from ..model import residuals as res
from ..progress import task
from ..trial import Trial
from . import _common

STAGE = "diagnose"
BASELINES = tuple(fx.BASELINES)
MIN_NOISE_SAMPLES = 8
"""Fewest samples in a trial's tare stretch for its noise to enter the noise floor."""


def _record(baseline: str) -> str:
    return f"{STAGE}_{baseline}"


def _ident_test(f: h5py.File, identify: IdentifyConfig) -> str:
    """The identification test identify recorded, else ``identify.identification_test``.

    Raises
    ------
    ArchiveError
        If identify's record exists but its config is not valid.
    """
    if arc.stage_record(f, _common.identify_record("linear")) is None:
        return identify.identification_test
    return _common.ArchiveView(f).identify_config("linear").identification_test


def inputs(f: h5py.File, /, *, identify: IdentifyConfig | None = None,
           config: DiagnoseConfig | None = None) -> list[str]:
    """Archive paths this stage reads (for the input hash)."""
    identify = identify or IdentifyConfig()
    paths = ["session"]
    if "trials" in f:
        for tid in arc.trial_ids(f, status="read"):
            paths.append(f"trials/{tid}/screen")
        if arc.stage_record(f, "screen") is not None:
            for tid in _common.accepted_ids(f):
                paths += [f"trials/{tid}/peaks", f"trials/{tid}/raw/plate",
                          f"trials/{tid}/raw/markers"]
    joint = (config or DiagnoseConfig()).joint_tests
    paths += [f"tests/{t}/represent" for t in dict.fromkeys([_ident_test(f, identify), *joint])]
    # the identify optima are a cross-check of the baseline search (start_check)
    paths += ["identify/linear", "identify/bilinear"]
    return paths


# --------------------------------------------------------------------------- loading
def context(view: _common.ArchiveView, /, *, identify: IdentifyConfig,
            dt: float) -> fx.ModelContext:
    """Session facts: dummy mass, the datasheet plate, ``g``, the ``[identify]`` ranges.

    Parameters
    ----------
    view : ArchiveView
    identify : IdentifyConfig, keyword-only
        Its search ranges and ``g`` are the models'.
    dt : float, keyword-only
        Kernel time step, s.

    Raises
    ------
    ArchiveError
        If a required session field is missing or not positive.
    """
    plate = view.plate
    return fx.ModelContext(dummy_mass=view.dummy_mass_kg, plate_mass=plate["top_mass_kg"],
                           plate_freq_hz=plate["natural_frequency_hz"],
                           plate_zeta=plate["damping_ratio"], g=identify.g, dt=dt,
                           search=identify)


def _head_speed(trial: Trial, impact_time: float, g: float) -> float:
    """The head markers' (mean of LFHD and RFHD) speed at impact, NaN without them."""
    mk = trial.markers
    if mk is None or "LFHD" not in mk.data or "RFHD" not in mk.data:
        return float("nan")
    z = 0.5 * (np.asarray(mk["LFHD"], float)[:, 2] + np.asarray(mk["RFHD"], float)[:, 2])
    return head_speed(mk.time, z, impact_time=impact_time, g=g)


def trial_data(view: _common.ArchiveView, trial_id: str, /, *, config: DiagnoseConfig,
               g: float) -> tuple[dg.TrialData, float]:
    """One accepted trial as model-ready data, and its plate rate (Hz).

    The force is the view's tared window from ``-pre_s`` to ``eval_window_s`` around the
    impact (the one tare of ``[screen] tare_s``); the noise sample is the tared tare
    stretch.

    Raises
    ------
    ArchiveError
        If the screen or peaks result is missing, or the plate force is unusable around
        the impact (message names the trial and field).
    """
    pk = view.peaks(trial_id)
    try:
        tA, tB, tD = (float(pk["t_A"]), float(pk["t_B"]), float(pk["t_D"]))
    except KeyError as exc:
        raise ArchiveError(f"peaks result lacks {exc.args[0]}", file=view.file,
                           trial=trial_id, field=f"peaks/{exc.args[0]}") from None
    if not all(map(math.isfinite, (tA, tB, tD))) or not (tA <= tB <= tD):
        raise ArchiveError(f"impact points not ordered A <= B <= D (A={tA}, B={tB}, D={tD})",
                           file=view.file, trial=trial_id, field="peaks/t_A,t_B,t_D")
    w = view.window(trial_id, start_s=-config.pre_s, stop_s=config.eval_window_s)
    if w.tare.n < MIN_NOISE_SAMPLES:
        raise ArchiveError(f"fewer than {MIN_NOISE_SAMPLES} pre-impact samples in the tare "
                           "stretch", file=view.file, trial=trial_id, field="raw/plate/Fz")
    if not np.any(w.t > 0):
        raise ArchiveError("no samples in the evaluation window after impact",
                           file=view.file, trial=trial_id, field="raw/plate/Fz")
    t_imp = w.impact_time_s
    return dg.TrialData(trial_id, w.test, w.drop_height_m, w.t, w.force, tA - t_imp,
                        tB - t_imp, tD - t_imp, w.baseline,
                        _head_speed(view.trial(trial_id), t_imp, g)), w.rate_hz


def _ident_ids(view: _common.ArchiveView, tests: list[str],
               by_id: Mapping[str, dg.TrialData], n: int, warnings: list[str]) -> list[str]:
    """``n`` identification trials taken in turn from ``tests`` (each test's representative
    first, then its repetitions closest to its average); a test after the first without
    a usable representative is left out with a warning."""
    queues = []
    for t in tests:
        rep = view.represent(t) if f"tests/{t}/represent" in view.f else {}
        r = str(rep.get("representative"))
        if r not in by_id:
            warnings.append(f"[diagnose] joint_tests: {t} has no usable represented trial "
                            "in this session; identified without it")
            continue
        near = sorted((d, tid) for tid, d in (rep.get("distances") or {}).items()
                      if tid in by_id and tid != r and by_id[tid].test == t)
        queues.append([r] + [tid for _, tid in near])
    return [q[k] for k in range(max(map(len, queues))) for q in queues if k < len(q)][:n]


def load_problem(f: h5py.File, /, *, config: DiagnoseConfig, identify: IdentifyConfig
                 ) -> tuple[dg.Problem, float, list[dict[str, str]], list[dict[str, float]],
                            list[str]]:
    """Read everything the diagnosis needs.

    Returns
    -------
    problem, rate_hz, excluded, starts, warnings
        ``rate_hz`` is the plate's sample rate of the usable trials; ``excluded`` lists
        accepted trials that could not be used, with the reason (every trial accounted
        for); ``starts`` are the ``/identify`` optima (a cross-check of the search, not
        start points); ``warnings`` what the user should know (a joint test left out).

    Raises
    ------
    ArchiveError
        If screen accepted no trial (the message says how many were excluded and why), an
        earlier stage has not run, too few trials are usable, or the usable trials were
        recorded at different plate rates.
    """
    view = _common.ArchiveView(f)
    if arc.stage_record(f, "screen") is None:
        # name every missing stage (screen, peaks, represent), not only the nearest
        _common.require_stage(f, "represent", file=view.file, first=True)
    # nothing accepted at screen: say so and why, before "represent has not run"
    view.require_accepted(stage="diagnose")
    ctx = context(view, identify=identify, dt=config.dt)
    test = _ident_test(f, identify)
    if f"tests/{test}/represent" not in f:
        _common.require_stage(f, "represent", file=view.file, first=True)
    view.require_accepted(test, stage="diagnose")
    rep_id = view.representative(test)
    trials, rates, excluded, warnings = [], {}, [], []
    for tid in view.accepted():
        try:
            tr, rate = trial_data(view, tid, config=config, g=identify.g)
        except ArchiveError as exc:
            excluded.append({"trial_id": tid, "reason": exc.detail})
            continue
        trials.append(tr)
        rates.setdefault(rate, []).append(tid)
    if len(rates) > 1:
        listing = "; ".join(f"{r:g} Hz: {', '.join(ids[:3])}{' ...' if len(ids) > 3 else ''}"
                            for r, ids in sorted(rates.items()))
        raise ArchiveError(f"the accepted trials have different plate rates ({listing}); "
                           "the diagnosis needs one rate", file=view.file,
                           field="raw/plate/rate")
    by_id = {t.trial_id: t for t in trials}
    if rep_id not in by_id:
        raise ArchiveError(f"representative trial {rep_id!r} of {test} is not usable",
                           file=f.filename, field=f"tests/{test}/represent/representative")
    ident_ids = _ident_ids(view, list(dict.fromkeys([test, *config.joint_tests])), by_id,
                           max(config.ident_trials, 1), warnings)
    rng = np.random.default_rng(config.seed)
    heldout = []
    for t_name in sorted({t.test for t in trials}):
        pool = [t for t in trials if t.test == t_name and t.trial_id not in ident_ids]
        if config.heldout_per_test > 0 and len(pool) > config.heldout_per_test:
            pick = sorted(rng.choice(len(pool), config.heldout_per_test, replace=False))
            pool = [pool[i] for i in pick]
        heldout += pool
    if not heldout:
        raise ArchiveError("no accepted trial left to hold out (need more than the "
                           "identification trials)", file=f.filename, field="trials")
    noise = res.noise_floor([t.noise for t in trials])
    starts = []
    for model in ("linear", "bilinear"):
        if "identify" in f and model in f["identify"]:
            p = arc.read_dict(f["identify"][model]).get("parameters", {})
            starts.append({k: float(v) for k, v in p.items() if not k.endswith("_si")})
    prob = dg.Problem(ctx, tuple(by_id[i] for i in ident_ids), tuple(heldout), tuple(trials),
                      noise)
    return prob, next(iter(rates)), excluded, starts, warnings


def _check(config: DiagnoseConfig, baseline: str) -> None:
    if baseline not in BASELINES:
        raise ConfigError(f"unknown baseline {baseline!r}: expected one of "
                          f"{', '.join(BASELINES)}", field="baseline")
    if config.coupling not in ("exact", "monolithic", "staggered"):
        raise ConfigError(f"coupling must be 'exact', 'monolithic' or 'staggered', got "
                          f"{config.coupling!r}", field="diagnose.coupling")
    for name in ("fit_window_s", "eval_window_s", "dt", "z"):
        if not getattr(config, name) > 0:
            raise ConfigError(f"must be positive, got {getattr(config, name)!r}",
                              field=f"diagnose.{name}")
    for name in ("pre_s", "min_shrink_pct", "max_shift_s"):
        if getattr(config, name) < 0:
            raise ConfigError(f"must be >= 0, got {getattr(config, name)!r}",
                              field=f"diagnose.{name}")
    if config.fit_window_s > config.eval_window_s:
        raise ConfigError("fit_window_s must not exceed eval_window_s",
                          field="diagnose.fit_window_s")
    for name in ("max_effects", "popsize", "maxiter", "ident_trials", "jobs", "restarts",
                 "confidence_resamples"):
        if getattr(config, name) < 1:
            raise ConfigError(f"must be >= 1, got {getattr(config, name)!r}",
                              field=f"diagnose.{name}")
    for name in config.candidates:
        fx.get(name)  # unknown names raise ConfigError with a "did you mean"
    if config.heldout_per_test < 0:
        raise ConfigError("must be >= 0", field="diagnose.heldout_per_test")


# --------------------------------------------------------------------------- run
def _public(result: Mapping[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in result.items() if not k.startswith("_")}


def _curves(prob: dg.Problem, result: Mapping[str, Any], st: dg.Settings
            ) -> dict[str, dict[str, np.ndarray]]:
    """One trial per height (the first held-out one; the identification trial at its own
    height): measured, baseline and augmented model at the samples."""
    ctx = result["_ctx"]
    base, final = result["_base_fit"], result["_final_fit"]
    pick: dict[float, dg.TrialData] = {}
    for tr in prob.ident[:1] + prob.heldout:
        pick.setdefault(tr.height, tr)
    trials = [pick[h] for h in sorted(pick)]
    pb = dg.Simulator(base.spec, ctx, st).predict(base.x_model, trials)
    pf = dg.Simulator(final.spec, ctx, st).predict(final.x_model, trials)
    return {f"{tr.height:g}": {"trial_id": tr.trial_id, "t": tr.t, "measured": tr.measured,
                               "baseline": a, "augmented": b}
            for tr, a, b in zip(trials, pb, pf)}


def run(archive_path: str | Path, /, *, config: DiagnoseConfig | None = None,
        identify: IdentifyConfig | None = None, baseline: str | None = None,
        force: bool = False) -> dict[str, Any]:
    """Diagnose the gap of ``baseline`` on the archive; store ``/diagnose/<baseline>``.

    Parameters
    ----------
    archive_path : path
        Archive after ingest, screen, peaks and represent (identify optional).
    config : DiagnoseConfig, keyword-only
        The ``[diagnose]`` section (default: its defaults).
    identify : IdentifyConfig, keyword-only
        The ``[identify]`` section (default: its defaults): the models' search ranges,
        ``g``, and the identification test if identify has not recorded one.
    baseline : {'rigid', 'linear', 'bilinear'}, keyword-only
        Default: ``config.baseline``.
    force : bool, keyword-only
        Re-run even if inputs and config are unchanged.

    Returns
    -------
    dict
        The summary (:func:`summary`), with ``skipped``. The figures are
        :func:`pipeline.reporting.diagnose.write_report`.

    Raises
    ------
    ConfigError
        Unknown baseline or invalid config values, unknown effect modules.
    ArchiveError
        Missing archive or earlier stage results, trials at mixed plate rates.
    """
    config = config or DiagnoseConfig()
    identify = identify or IdentifyConfig()
    baseline = baseline or config.baseline
    fx.load_modules(config.effect_modules)
    _check(config, baseline)
    # jobs is left out: the result does not depend on it
    record_cfg = {**{k: v for k, v in cfgmod.as_dict(config).items() if k != "jobs"},
                  "baseline": baseline, "effects": fx.names(),
                  "identify": {k: v for k, v in cfgmod.as_dict(identify).items()
                               if k in _IDENTIFY_KEYS}}
    with arc.open_read(archive_path) as f:
        ih = _common.hash_groups(f, inputs(f, identify=identify, config=config))
        if _common.skip_if_current(f, _record(baseline), config=record_cfg, input_hash=ih,
                                   force=force):
            return {**summary(archive_path, baseline=baseline), "skipped": True}
        prob, rate, excluded, starts, warnings = load_problem(f, config=config,
                                                              identify=identify)
    st = dg.settings(config, identify, rate_hz=rate)
    try:
        with task(f"diagnose {baseline}", unit="fits") as t:
            result = dg.diagnose(prob, baseline=baseline, settings=st, starts=starts,
                                 on_progress=t.update)
    except ModelError as exc:
        raise ArchiveError(f"diagnosis failed: {exc}", file=str(archive_path),
                           field="diagnose") from None
    curves = _curves(prob, result, st)
    pub = _public(result)
    pub["excluded_trials"] = excluded
    pub["n_accepted"] = len(prob.trials) + len(excluded)
    pub["warnings"] = warnings + dg.bound_warnings(result["rounds"])
    doc = json.loads(arc.dumps(pub))
    with arc.update(archive_path) as f:
        g = arc.replace_group(f.require_group(STAGE), baseline)
        g.attrs["summary__json"] = arc.dumps(doc)
        cg = g.create_group("curves")
        for h, c in curves.items():
            hg = cg.create_group(h)
            hg.attrs["trial_id"] = c["trial_id"]
            for k in ("t", "measured", "baseline", "augmented"):
                hg.create_dataset(k, data=np.asarray(c[k], float))
        arc.write_stage_record(f, _record(baseline), config=record_cfg, input_hash=ih,
                               extra={"seconds": result["seconds"]})
    return {**summary(archive_path, baseline=baseline), "skipped": False}


_IDENTIFY_KEYS = ("identification_test", "g", "mass_range_frac", "freq_range_hz",
                  "zeta_range", "x_bl_range_frac", "v_bl_range_frac", "alpha_k_range",
                  "alpha_c_range")
"""The ``[identify]`` options the diagnosis depends on (part of its stage record)."""


def load(archive_path: str | Path, /, *, baseline: str = "linear"
         ) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """The stored diagnosis document and curves. Raises ArchiveError if absent."""
    with arc.open_read(archive_path) as f:
        if STAGE not in f or baseline not in f[STAGE]:
            raise ArchiveError(f"no /{STAGE}/{baseline} (run `pipeline diagnose --baseline "
                               f"{baseline}` first)", file=str(archive_path),
                               field=f"{STAGE}/{baseline}")
        g = f[STAGE][baseline]
        doc = json.loads(g.attrs["summary__json"])
        curves = {h: {"trial_id": str(c.attrs["trial_id"]),
                      **{k: c[k][()] for k in c}} for h, c in g["curves"].items()}
    return doc, curves


def summary(archive_path: str | Path, /, *, baseline: str = "linear") -> dict[str, Any]:
    """The ``--json`` document of ``/diagnose/<baseline>`` (schemas/diagnose.schema.json)."""
    doc, _ = load(archive_path, baseline=baseline)
    return doc


__all__ = ["inputs", "run", "summary", "load", "load_problem", "context", "trial_data",
           "BASELINES", "STAGE"]

"""Stage ``diagnose``: where the sim-to-real gap lies, which named effect causes it, how far
it shrinks (``pipeline diagnose ARCHIVE --baseline rigid|linear|bilinear``).

Inputs: ``/session``, every accepted trial's ``raw/plate``, ``screen`` (sub-sample impact
instant) and ``peaks`` (A, B, D), the identification test's ``represent`` (its
representative trial and distances to the average) and, if present, ``/identify/<model>``
(only as a cross-check of the baseline search, ``baseline_fit.start_check``; never
a start point, so the result does not depend on whether identify ran). Output: ``/diagnose/<baseline>`` (attrs
``summary__json``: the ``--json`` document; ``curves/<height>``: one trial per height,
measured vs baseline vs augmented model) and the stage record ``/stages/diagnose_<baseline>``.

Data (all SI; times relative to each trial's impact instant)
------------------------------------------------------------
* tare and noise floor: the mean and the scatter of the vertical force over ``noise_s``
  ending ``noise_guard_s`` before impact; the noise floor pools every accepted trial
  (:func:`pipeline.model.residuals.noise_floor`);
* the gap: samples from ``-pre_s`` to ``eval_window_s`` after impact;
* identification data: the identification test's representative trial plus the
  ``ident_trials - 1`` accepted repetitions closest to its average (represent stage);
  models are fitted on their samples in ``(0, fit_window_s]``;
* held-out data: up to ``heldout_per_test`` other accepted trials per drop height (a
  seeded draw), never an identification trial.

The computation is :func:`pipeline.model.diagnosis.diagnose`; the forward-selection rule
is documented there and in the README section.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Mapping

import h5py
import numpy as np

from .. import config as cfgmod
from ..config import DiagnoseConfig, IdentifyConfig
from ..errors import ArchiveError, ConfigError, ModelError
from ..io import archive as arc
from ..model import diagnosis as dg
from ..model import effects as fx
from ..model import residuals as res
from . import _common

STAGE = "diagnose"
BASELINES = tuple(fx.BASELINES)


def _record(baseline: str) -> str:
    return f"{STAGE}_{baseline}"


def _ident_test(f: h5py.File, config: DiagnoseConfig) -> str:
    rec = arc.stage_record(f, "identify_linear")
    if rec and "config" in rec:
        try:
            return str(json.loads(rec["config"])["identification_test"])
        except (KeyError, ValueError, TypeError):
            pass
    return IdentifyConfig().identification_test


def inputs(f: h5py.File, /, *, config: DiagnoseConfig | None = None) -> list[str]:
    """Archive paths this stage reads (for the input hash)."""
    config = config or DiagnoseConfig()
    paths = ["session"]
    if "trials" in f:
        for tid in arc.trial_ids(f, status="read"):
            paths.append(f"trials/{tid}/screen")
        if arc.stage_record(f, "screen") is not None:
            for tid in _common.accepted_ids(f):
                paths += [f"trials/{tid}/peaks", f"trials/{tid}/raw/plate"]
    paths.append(f"tests/{_ident_test(f, config)}/represent")
    # the identify optima are a cross-check of the baseline search (start_check)
    paths += ["identify/linear", "identify/bilinear"]
    return paths


# --------------------------------------------------------------------------- loading
def _meta_float(meta: Mapping[str, Any], table: str, key: str, file: str) -> float:
    try:
        v = float(meta[table][key])
    except (KeyError, TypeError, ValueError):
        raise ArchiveError(f"session.toml has no [{table}] {key}", file=file,
                           field=f"{table}.{key}") from None
    if not (math.isfinite(v) and v > 0):
        raise ArchiveError(f"[{table}] {key} must be positive, got {v}", file=file,
                           field=f"{table}.{key}")
    return v


def context(f: h5py.File, /, *, dt: float = 1e-5) -> fx.ModelContext:
    """Session facts: dummy mass and the datasheet plate (session.toml).

    Raises
    ------
    ArchiveError
        If a required session field is missing or not positive.
    """
    meta = arc.session_meta(f)
    fn = f.filename
    return fx.ModelContext(dummy_mass=_meta_float(meta, "dummy", "mass_kg", fn),
                           plate_mass=_meta_float(meta, "plate", "top_mass_kg", fn),
                           plate_freq_hz=_meta_float(meta, "plate", "natural_frequency_hz", fn),
                           plate_zeta=_meta_float(meta, "plate", "damping_ratio", fn),
                           dt=dt)


def trial_data(f: h5py.File, trial_id: str, /, *, config: DiagnoseConfig) -> dg.TrialData:
    """One accepted trial as model-ready data (tared, times relative to its impact).

    Raises
    ------
    ArchiveError
        If the screen or peaks result is missing, or the plate force is unusable around
        the impact (message names the trial and field).
    """
    g = f["trials"][trial_id]
    fn = f.filename
    if "screen" not in g or "impact_time_s" not in g["screen"].attrs:
        raise ArchiveError("no screen impact_time_s (run `pipeline screen`)", file=fn,
                           trial=trial_id, field="screen/impact_time_s")
    if "peaks" not in g:
        raise ArchiveError("no peaks result (run `pipeline peaks`)", file=fn, trial=trial_id,
                           field="peaks")
    t_imp = float(g["screen"].attrs["impact_time_s"])
    pk = g["peaks"].attrs
    try:
        tA, tB, tD = (float(pk["t_A"]), float(pk["t_B"]), float(pk["t_D"]))
    except KeyError as exc:
        raise ArchiveError(f"peaks result lacks {exc.args[0]}", file=fn, trial=trial_id,
                           field=f"peaks/{exc.args[0]}") from None
    if not all(map(math.isfinite, (tA, tB, tD))) or not (tA <= tB <= tD):
        raise ArchiveError(f"impact points not ordered A <= B <= D (A={tA}, B={tB}, D={tD})",
                           file=fn, trial=trial_id, field="peaks/t_A,t_B,t_D")
    tr = arc.read_trial(f, trial_id)
    try:
        height = float(tr.info["manifest"]["drop_height_m"])
    except (KeyError, TypeError, ValueError):
        raise ArchiveError("manifest row has no drop_height_m", file=fn, trial=trial_id,
                           field="drop_height_m") from None
    time = np.asarray(tr.plate.time, float)
    fz = np.asarray(tr.plate["Fz"], float)
    rel = time - t_imp
    base = (rel >= -config.noise_guard_s - config.noise_s) & (rel <= -config.noise_guard_s)
    if np.sum(base) < 8 or not np.all(np.isfinite(fz[base])):
        raise ArchiveError(f"fewer than 8 finite pre-impact samples in the {config.noise_s} s "
                           "noise stretch", file=fn, trial=trial_id, field="Fz")
    tare = float(np.mean(fz[base]))
    win = (rel >= -config.pre_s - 1e-9) & (rel <= config.eval_window_s + 1e-9)
    if not np.any(win & (rel > 0)) or not np.all(np.isfinite(fz[win])):
        raise ArchiveError("no finite samples in the evaluation window after impact", file=fn,
                           trial=trial_id, field="Fz")
    return dg.TrialData(trial_id, str(tr.info["manifest"].get("test", "")), height,
                        rel[win], fz[win] - tare, tA - t_imp, tB - t_imp, tD - t_imp,
                        fz[base] - tare, head_speed(tr, t_imp))


def head_speed(trial: Any, impact_time: float, /, *, start: float = -0.08,
               stop: float = -0.01, g: float = 9.81) -> float:
    """Downward head speed at impact (m/s) from the head markers, NaN if not measurable.

    The mean of LFHD and RFHD (lab z up, m) in ``[impact + start, impact + stop]`` (s) is
    fitted by free fall ``z = a - v (t - t_imp) - g (t - t_imp)^2 / 2`` (least squares in a
    and v; gravity known), so v is the speed the head has when it reaches the plate.
    """
    mk = trial.markers
    if mk is None or "LFHD" not in mk.data or "RFHD" not in mk.data:
        return float("nan")
    t = np.asarray(mk.time, float) - impact_time
    z = 0.5 * (np.asarray(mk["LFHD"], float)[:, 2] + np.asarray(mk["RFHD"], float)[:, 2])
    m = (t >= start) & (t <= stop) & np.isfinite(z)
    if np.sum(m) < 3:
        return float("nan")
    tt = t[m]
    A = np.column_stack([np.ones(tt.size), -tt])
    coef, *_ = np.linalg.lstsq(A, z[m] + 0.5 * g * tt ** 2, rcond=None)
    return float(coef[1])


def load_problem(f: h5py.File, /, *, config: DiagnoseConfig
                 ) -> tuple[dg.Problem, list[dict[str, str]], list[dict[str, float]]]:
    """Read everything the diagnosis needs.

    Returns
    -------
    problem, excluded, starts
        ``excluded`` lists accepted trials that could not be used, with the reason (every
        trial accounted for); ``starts`` are the ``/identify`` optima (a cross-check of
        the search, not start points).

    Raises
    ------
    ArchiveError
        If an earlier stage has not run or too few trials are usable.
    """
    ctx = context(f, dt=config.dt)
    test = _ident_test(f, config)
    rp = f"tests/{test}/represent"
    if rp not in f:
        raise ArchiveError(f"no /{rp} (run `pipeline represent` first)", file=f.filename,
                           field=rp)
    rg = arc.read_dict(f[rp])
    rep_id = str(rg.get("representative"))
    dist = rg.get("distances") or {}
    trials, excluded = [], []
    for tid in _common.accepted_ids(f):
        try:
            trials.append(trial_data(f, tid, config=config))
        except ArchiveError as exc:
            excluded.append({"trial_id": tid, "reason": exc.detail})
    by_id = {t.trial_id: t for t in trials}
    if rep_id not in by_id:
        raise ArchiveError(f"representative trial {rep_id!r} of {test} is not usable",
                           file=f.filename, field=f"{rp}/representative")
    others = sorted((d, tid) for tid, d in dist.items()
                    if tid in by_id and tid != rep_id and by_id[tid].test == test)
    ident_ids = [rep_id] + [tid for _, tid in others[: max(config.ident_trials, 1) - 1]]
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
    return prob, excluded, starts


def settings(config: DiagnoseConfig, *, rate: float = 1000.0) -> dg.Settings:
    """The diagnosis' numerical settings from the config section."""
    return dg.Settings(fit_window=config.fit_window_s, eval_window=config.eval_window_s,
                       pre=config.pre_s, dt=config.dt, coupling=config.coupling, z=config.z,
                       min_shrink_pct=config.min_shrink_pct, popsize=config.popsize,
                       maxiter=config.maxiter, refine_maxiter=config.refine_maxiter,
                       seed=config.seed, max_effects=config.max_effects, rate=rate,
                       max_shift=config.max_shift_s,
                       candidates=tuple(config.candidates), jobs=config.jobs,
                       max_population=config.max_population, de_tol=config.de_tol,
                       effect_modules=tuple(config.effect_modules))


def _check(config: DiagnoseConfig, baseline: str) -> None:
    if baseline not in BASELINES:
        raise ConfigError(f"unknown baseline {baseline!r}: expected one of "
                          f"{', '.join(BASELINES)}", field="baseline")
    if config.coupling not in ("monolithic", "staggered"):
        raise ConfigError(f"coupling must be 'monolithic' or 'staggered', got "
                          f"{config.coupling!r}", field="diagnose.coupling")
    for name in ("fit_window_s", "eval_window_s", "noise_s", "dt", "z"):
        if not getattr(config, name) > 0:
            raise ConfigError(f"must be positive, got {getattr(config, name)!r}",
                              field=f"diagnose.{name}")
    for name in ("pre_s", "noise_guard_s", "min_shrink_pct", "max_shift_s"):
        if getattr(config, name) < 0:
            raise ConfigError(f"must be >= 0, got {getattr(config, name)!r}",
                              field=f"diagnose.{name}")
    if config.fit_window_s > config.eval_window_s:
        raise ConfigError("fit_window_s must not exceed eval_window_s",
                          field="diagnose.fit_window_s")
    for name in ("max_effects", "popsize", "maxiter", "ident_trials", "jobs"):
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
        baseline: str | None = None, force: bool = False,
        report: str | Path | None = None) -> dict[str, Any]:
    """Diagnose the gap of ``baseline`` on the archive; store ``/diagnose/<baseline>``.

    Parameters
    ----------
    archive_path : path
        Archive after ingest, screen, peaks and represent (identify optional).
    config : DiagnoseConfig, keyword-only
    baseline : {'rigid', 'linear', 'bilinear'}, keyword-only
        Default: ``config.baseline``.
    force : bool, keyword-only
        Re-run even if inputs and config are unchanged.
    report : path, keyword-only
        Also write the figures (PNG) to this folder.

    Returns
    -------
    dict
        The summary (:func:`summary`), with ``skipped``.

    Raises
    ------
    ConfigError
        Unknown baseline or invalid config values, unknown effect modules.
    ArchiveError
        Missing archive or earlier stage results.
    """
    config = config or DiagnoseConfig()
    baseline = baseline or config.baseline
    fx.load_modules(config.effect_modules)
    _check(config, baseline)
    # jobs is left out: the result does not depend on it
    record_cfg = {**{k: v for k, v in cfgmod.as_dict(config).items() if k != "jobs"},
                  "baseline": baseline,
                  "effects": fx.names()}
    with arc.open_read(archive_path) as f:
        ih = _common.hash_groups(f, inputs(f, config=config))
        if _common.skip_if_current(f, _record(baseline), config=record_cfg, input_hash=ih,
                                   force=force):
            out = {**summary(archive_path, baseline=baseline), "skipped": True}
            if report is not None:
                write_report(archive_path, report, baseline=baseline)
            return out
        prob, excluded, starts = load_problem(f, config=config)
    st = settings(config)
    try:
        result = dg.diagnose(prob, baseline=baseline, settings=st, starts=starts)
    except ModelError as exc:
        raise ArchiveError(f"diagnosis failed: {exc}", file=str(archive_path),
                           field="diagnose") from None
    curves = _curves(prob, result, st)
    pub = _public(result)
    pub["excluded_trials"] = excluded
    pub["n_accepted"] = len(prob.trials) + len(excluded)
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
    if report is not None:
        write_report(archive_path, report, baseline=baseline)
    return {**summary(archive_path, baseline=baseline), "skipped": False}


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


# --------------------------------------------------------------------------- text
def _f(v: Any, fmt: str = ".3g") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) \
        else format(v, fmt)


def format_verdict(summary: Mapping[str, Any], /) -> str:
    """A short human-readable table of the diagnosis (what ``make run`` prints)."""
    v = summary["verdict"]
    gap = summary["gap"]
    loc = summary["located"]
    lines = [f"diagnosis against the {summary['baseline']} baseline "
             f"(held-out gap, {gap['metric']}):",
             f"  gap {_f(gap['value'])} N = {_f(gap['ratio_to_noise'], '.1f')} x noise floor "
             f"{_f(gap['noise_floor'])} N on {gap['n_trials']} held-out trials",
             f"  where: {v['where']['phase']} ({100 * v['where']['phase_share']:.0f} % of "
             f"the residual energy), {v['where']['band']} band "
             f"({100 * v['where']['band_share']:.0f} %), amplitude-dependent: "
             f"{'yes' if loc['height_trend']['amplitude_dependent'] else 'no'}",
             "",
             f"  {'effect':<20} {'gap before':>10} {'gap after':>10} {'shrink':>8}  note"]
    for e in summary["ranking"]:
        note = "selected" if (e["effect"] == (v["effects"][0] if v["effects"] else None)) \
            else ("" if e.get("status") == "fitted" else e.get("reason", ""))
        lines.append(f"  {e['effect']:<20} {_f(e['gap_before']):>10} {_f(e['gap_after']):>10} "
                     f"{(_f(e['shrink_pct'], '.1f') + ' %') if e.get('shrink_pct') is not None else '-':>8}"
                     f"  {note}".rstrip())
    lines.append("")
    if v["effects"]:
        lines.append("  verdict (forward selection):")
        for i, s in enumerate(v["steps"], 1):
            basis = s.get("basis", "held_out_gap")
            lines.append(f"    {i}. + {s['effect']:<20} gap -> {_f(s['gap_after'])} N "
                         f"({_f(s['gap_to_noise'], '.1f')} x noise)"
                         + ("" if basis == "held_out_gap" else f", by {basis}"))
    else:
        lines.append("  verdict: no named effect explains the gap "
                     f"(it lies mostly in {v['where']['phase']}, {v['where']['band']} band)")
    for ev in v.get("evidence", []):
        if ev["effect"] in v["effects"]:
            continue  # already in the verdict, established by the measurement
        lines.append(f"  evidence without a gap change: {ev['effect']} (impact speed "
                     f"{100 * ev['speed_ratio']:.1f} +- {100 * ev['sem']:.1f} % of sqrt(2gh), "
                     f"{ev['source']})")
    lines.append(f"  remaining gap {_f(v['remaining_gap'])} N = "
                 f"{_f(v['remaining_gap_to_noise'], '.1f')} x noise; stopped: "
                 f"{v['stopped_because']}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- figures
def _save(fig: Any, path: Path) -> None:
    with arc.atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=110)
        os.chmod(tmp, 0o644)  # a figure, not a secret (mkstemp creates 0600)


def write_report(archive_path: str | Path, out: str | Path, /, *,
                 baseline: str = "linear") -> list[str]:
    """Write the diagnosis figures (PNG) into ``out``; return their paths.

    ``diagnose_<baseline>_curves.png`` (measured vs baseline vs augmented model per
    height), ``diagnose_<baseline>_residual_map.png`` (share of residual energy per phase
    within each height), ``diagnose_<baseline>_ranking.png`` (held-out shrink per
    candidate).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    doc, curves = load(archive_path, baseline=baseline)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    final = " + ".join(doc["final_fit"]["effects"]) or baseline
    hs = sorted(curves, key=float)
    fig, axes = plt.subplots(1, max(len(hs), 1), figsize=(3.2 * max(len(hs), 1), 3.2),
                             sharey=False, squeeze=False)
    for ax, h in zip(axes[0], hs):
        c = curves[h]
        t = 1e3 * np.asarray(c["t"])
        ax.plot(t, c["measured"], "k.", ms=4, label="measured")
        ax.plot(t, c["baseline"], "-", color="tab:red", label=f"baseline ({baseline})")
        ax.plot(t, c["augmented"], "-", color="tab:blue", label=f"augmented ({final})")
        ax.set_title(f"{h} m ({c['trial_id']})", fontsize=9)
        ax.set_xlabel("time after impact (ms)")
        ax.axhline(0, color="0.8", lw=0.5)
    axes[0][0].set_ylabel("plate force (N)")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    p = out / f"diagnose_{baseline}_curves.png"
    _save(fig, p)
    plt.close(fig)
    paths.append(str(p))

    pbh = doc["located"]["phase_by_height"]
    hk = sorted(pbh, key=float)
    phases = list(res.PHASES)
    M = np.array([[pbh[h][ph] for ph in phases] for h in hk]) if hk else np.zeros((0, 4))
    share = [doc["located"]["height"][h]["energy_share"] for h in hk]
    fig, ax = plt.subplots(figsize=(6, 0.6 * len(hk) + 1.6))
    im = ax.imshow(M, aspect="auto", cmap="viridis", vmin=0, vmax=1)
    ax.set_xticks(range(len(phases)), phases, fontsize=8)
    ax.set_yticks(range(len(hk)), [f"{h} m ({100 * s:.0f} %)" for h, s in zip(hk, share)],
                  fontsize=8)
    for i in range(M.shape[0]):
        for j in range(M.shape[1]):
            ax.text(j, i, f"{100 * M[i, j]:.0f}", ha="center", va="center", fontsize=7,
                    color="w" if M[i, j] < 0.6 else "k")
    ax.set_title(f"residual energy share per phase, {baseline} baseline\n"
                 "(rows: drop height, its share of all residual energy)", fontsize=9)
    fig.colorbar(im, ax=ax, label="share within height")
    fig.tight_layout()
    p = out / f"diagnose_{baseline}_residual_map.png"
    _save(fig, p)
    plt.close(fig)
    paths.append(str(p))

    rk = [e for e in doc["ranking"] if e.get("status") == "fitted"]
    fig, ax = plt.subplots(figsize=(6, 0.4 * len(rk) + 1.4))
    first = doc["verdict"]["effects"][0] if doc["verdict"]["effects"] else None
    vals = [e["shrink_pct"] for e in rk]
    colors = ["tab:green" if e["effect"] == first else "tab:gray" for e in rk]
    ax.barh(range(len(rk)), vals, color=colors)
    ax.set_yticks(range(len(rk)), [e["effect"] for e in rk], fontsize=8)
    ax.invert_yaxis()
    ax.axvline(doc["settings"]["min_shrink_pct"], color="k", ls=":", lw=0.8)
    ax.set_xlabel("held-out gap shrink (%)")
    ax.set_title(f"candidates on the {baseline} baseline (green: selected first)", fontsize=9)
    fig.tight_layout()
    p = out / f"diagnose_{baseline}_ranking.png"
    _save(fig, p)
    plt.close(fig)
    paths.append(str(p))
    return paths


__all__ = ["inputs", "run", "summary", "load", "load_problem", "context", "trial_data",
           "settings", "format_verdict", "write_report", "BASELINES"]

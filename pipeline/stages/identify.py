"""identify: the child model's parameters from the identification test (paper §4, eq. 7).

What it does
------------
Reads the problem through the archive view, solves it with
:func:`pipeline.model.identification.identify_problem`, and writes ``/identify/<model>``
(stage record ``/stages/identify_<model>``).

* **Cost** (eq. 7): the residual sum of squares (N^2) between the measured vertical plate
  force and the model's plate force at the measured samples in the first ``window_s``
  (10 ms, i.e. ten 1 kHz samples) after the impact, at the trial's own rate. The measured
  force is tared by the archive view (the one tare, ``[screen] tare_s`` ending
  ``tare_guard_s`` before screen's impact instant); the model is evaluated *exactly* at
  the sample instants ``t_k - t_imp``. The tare stretch's standard deviation is the noise
  floor a good fit's residual should approach.
* **Linear** then **bilinear** (which needs the linear result: x_max, v_max): grid or
  population search, local refinement, impact-shift study, repetitions and uncertainty;
  see :mod:`pipeline.model.identification.problem`; then the posterior (MCMC) of the
  parameters on the representative trial: intervals, not-identifiable flags, warnings.
* **Distribution**: ``scheduler`` is any of :func:`pipeline.parallel.mapper`'s
  (``None``/'inprocess', 'processes', 'local', 'tcp://HOST:PORT'). The units of work are
  the same fixed chunks, restarts and repetitions whatever runs them, reduced in the same
  order, so the result is identical.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


from .. import config as cfgmod
from .. import parallel
from ..config import IdentifyConfig
from ..errors import ArchiveError, ConfigError
from ..io import archive as arc
from ..model import identification as ident
from ..model.identification import MODELS, MeasuredTrial, Problem
from ..model.identification.problem import progress_units
from ..progress import task
from ._common import (ArchiveView, hash_groups, identify_record, require_stage,
                      skip_if_current, warning)

__all__ = ["MODELS", "inputs", "measured_trial", "load_problem", "run", "load_result",
           "summary", "bound_warnings", "posterior_warnings", "text"]


# --------------------------------------------------------------------------- reading inputs
def inputs(f: Any, /, *, model: str, config: IdentifyConfig) -> list[str]:
    """Archive paths this stage reads for ``model`` (used for the input hash).

    Raises
    ------
    ArchiveError
        If screen has not run.
    """
    test = config.identification_test
    paths = ["session", f"tests/{test}/represent"]
    for tid in ArchiveView(f).accepted(test) if "trials" in f else []:
        paths += [f"trials/{tid}/screen", f"trials/{tid}/raw/plate"]
    if model == "bilinear":
        paths.append("identify/linear")
    return paths


def measured_trial(view: ArchiveView, trial_id: str, /, *, window_s: float) -> MeasuredTrial:
    """The cost samples of one trial: the tared force in ``(impact, impact + window_s]``.

    Raises
    ------
    ArchiveError
        If the trial, its impact instant, tare or window is unusable (names the trial).
    """
    w = view.window(trial_id, start_s=0.0, stop_s=window_s, open_start=True)
    return MeasuredTrial(trial_id, w.impact_time_s, w.drop_height_m, w.t, w.force,
                         w.tare.level, w.tare.noise_sd)


def load_problem(f: Any, /, *, config: IdentifyConfig, model: str) -> Problem:
    """Everything the identification of ``model`` needs, read from an open archive.

    Raises
    ------
    ArchiveError
        If a required stage has not run (names the missing group), screen accepted no
        trial of the identification test (says how many were excluded and why), the cost
        window holds fewer samples than the model has parameters, or inputs are unusable.
    """
    view = ArchiveView(f)
    test = config.identification_test
    if arc.stage_record(f, "screen") is None:
        # name every missing stage (screen, peaks, represent), not only the nearest
        require_stage(f, "represent", file=view.file, first=True)
    # no accepted trial of the identification test: say why (screen's verdicts), not
    # "represent has not run"
    view.require_accepted(test, stage="identify")
    if f"tests/{test}/represent" not in f:
        require_stage(f, "represent", file=view.file, first=True)
    rep_id = view.representative(test)
    rep = measured_trial(view, rep_id, window_s=config.window_s)
    n_par = len(ident.LINEAR_NAMES if model == "linear" else ident.BILINEAR_NAMES)
    if rep.sample_times.size < n_par:
        # the cost window is in seconds; at a low plate rate it can hold fewer samples
        # than the model has parameters (10 ms at 100 Hz is one sample)
        raise ArchiveError(
            f"the {config.window_s:g} s cost window holds {rep.sample_times.size} samples at "
            f"{view.trial(rep_id).plate.rate:g} Hz, fewer than the {n_par} parameters of "
            f"the {model} model: lengthen [identify] window_s", file=view.file,
            trial=rep_id, field="identify.window_s")
    reps: list[MeasuredTrial] = []
    if config.repetitions:
        reps = [rep if tid == rep_id else measured_trial(view, tid, window_s=config.window_s)
                for tid in view.accepted(test)]
    linear = None
    if model == "bilinear":
        if "identify" not in f or "linear" not in f["identify"]:
            raise ArchiveError("bilinear identification needs /identify/linear (run "
                               "`pipeline identify --model linear` first)",
                               file=view.file, field="identify/linear")
        linear = arc.read_dict(f["identify/linear"])
    return Problem(test, rep, tuple(reps), view.dummy_mass_kg, view.surface, linear)


# --------------------------------------------------------------------------- the stage
def _check(config: IdentifyConfig, model: str) -> None:
    if model not in MODELS:
        raise ConfigError(f"unknown model {model!r}: expected 'linear' or 'bilinear'",
                          field="model")
    if config.coupling not in ("staggered", "monolithic"):
        raise ConfigError(f"coupling must be 'staggered' or 'monolithic', got "
                          f"{config.coupling!r}", field="identify.coupling")
    if not config.dt > 0:
        raise ConfigError(f"dt must be positive, got {config.dt}", field="identify.dt")


def run(archive_path: str | Path, /, *, config: IdentifyConfig | None = None,
        model: str = "linear", force: bool = False, scheduler: Any = None,
        jobs: int | None = None) -> dict[str, Any]:
    """Identify ``model`` on the archive and store ``/identify/<model>``.

    Parameters
    ----------
    archive_path : path
        The session archive (after screen and represent).
    config : IdentifyConfig, keyword-only
    model : {'linear', 'bilinear'}, keyword-only
    force : bool, keyword-only
        Re-run even if inputs and config are unchanged.
    scheduler : keyword-only
        Any scheduler of :func:`pipeline.parallel.mapper`. Not part of the stage's config
        hash: the result does not depend on it.
    jobs : int, keyword-only
        Worker processes for 'processes' and 'local' (default: one per core).

    Returns
    -------
    dict
        The summary (:func:`summary`) and ``skipped``.

    Raises
    ------
    ConfigError
        Unknown model, coupling, scheduler, or an unreachable scheduler.
    ArchiveError
        Missing archive or a required earlier stage.
    """
    config = config or IdentifyConfig()
    _check(config, model)
    record_cfg = {**cfgmod.as_dict(config), "model": model}
    with arc.open_read(archive_path) as f:
        if arc.stage_record(f, "screen") is None:
            # name every missing stage (screen, peaks, represent), not only the nearest
            require_stage(f, "represent", file=str(archive_path), first=True)
        ih = hash_groups(f, inputs(f, model=model, config=config))
        if skip_if_current(f, identify_record(model), config=record_cfg, input_hash=ih,
                           force=force):
            return {**summary(archive_path, model=model), "skipped": True}
        problem = load_problem(f, config=config, model=model)
    with parallel.mapper(scheduler, jobs=jobs) as m, \
            task(f"identify {model}", progress_units(problem, config=config, model=model),
                 unit="steps") as t:
        result = ident.identify_problem(problem, config=config, model=model, mapper=m,
                                        on_progress=t.update)
        result["scheduler"] = m.name
    result["warnings"] = (bound_warnings(result, config=config)
                          + posterior_warnings(result))
    with arc.update(archive_path) as f:
        g = arc.replace_group(f.require_group("identify"), model)
        arc.write_dict(g, result)
        arc.write_stage_record(f, identify_record(model), config=record_cfg, input_hash=ih,
                               extra={"seconds": result["seconds"]})
    return {**summary(archive_path, model=model), "skipped": False}


#: The ``[identify]`` option holding each coordinate's search range, and the linear grid
#: step of the coordinates searched on a grid.
_RANGE_OPTION = {"mass_frac": "mass_range_frac", "freq_hz": "freq_range_hz",
                 "zeta": "zeta_range", "x_bl_frac": "x_bl_range_frac",
                 "v_bl_frac": "v_bl_range_frac", "alpha_k": "alpha_k_range",
                 "alpha_c": "alpha_c_range"}
_STEP_OPTION = {"mass_frac": "mass_step_frac", "freq_hz": "freq_step_hz",
                "zeta": "zeta_step"}


def bound_warnings(result: dict[str, Any], /, *, config: IdentifyConfig) -> list[dict]:
    """A warning per identified parameter that sits at a limit of its search range.

    "At a limit" is within half a grid step (``[identify] mass_step_frac``,
    ``freq_step_hz``, ``zeta_step``) of the range's end, or within 0.5 % of the range
    for the coordinates searched without a grid (the bilinear break points and ratios).
    The optimum may then lie outside the range: the value is a bound, not an estimate.
    The fitted impact-time shift at its bound counts too when it is used
    (``fit_time_offset``).

    Parameters
    ----------
    result : dict
        An identification result (``names``, ``parameters``, ``model``; as stored in
        ``/identify/<model>``).
    config : IdentifyConfig, keyword-only
        The config the result was identified with (its ranges and steps).

    Returns
    -------
    list of dict
        ``{"code": "parameter_at_bound", "message", "model", "parameter", "value",
        "bound", "side", "field"}`` per parameter (``field``: the ``[identify]`` option
        of the range).
    """
    out = []
    model = str(result.get("model", ""))
    params = result.get("parameters", {})
    for name in result.get("names", []):
        option = _RANGE_OPTION.get(name)
        if option is None or name not in params:
            continue
        lo, hi = (float(v) for v in getattr(config, option))
        value = float(params[name])
        step = _STEP_OPTION.get(name)
        tol = (0.5 * float(getattr(config, step)) if step is not None
               else ident.AT_BOUND_FRAC * (hi - lo))
        for side, bound in (("lower", lo), ("upper", hi)):
            if abs(value - bound) <= tol + 1e-12 * max(1.0, abs(bound)):
                out.append(warning(
                    "parameter_at_bound",
                    f"{model} {name} = {value:.4g} is at the {side} bound {bound:g} of its "
                    f"search range ([identify] {option} = [{lo:g}, {hi:g}]): the best value "
                    f"may lie outside it", model=model, parameter=name, value=value,
                    bound=bound, side=side, field=f"identify.{option}"))
                break
    if result.get("time_offset_fitted") and result.get("offset_at_bound"):
        b = float(config.time_offset_bound_s)
        out.append(warning(
            "parameter_at_bound",
            f"{model} fitted impact-time shift {float(result['time_offset_s']):.3g} s is at "
            f"its bound +-{b:g} s ([identify] time_offset_bound_s)", model=model,
            parameter="time_offset_s", value=float(result["time_offset_s"]), bound=b,
            side="lower" if float(result["time_offset_s"]) < 0 else "upper",
            field="identify.time_offset_bound_s"))
    return out


def posterior_warnings(result: dict[str, Any], /) -> list[dict]:
    """A warning per parameter the posterior flags as not identifiable, and one if the
    chain did not converge (``result["posterior"]``; none without a posterior).

    Returns
    -------
    list of dict
        ``{"code": "parameter_not_identifiable", "message", "model", "parameter", "lo",
        "hi", "range_frac", "field"}`` per flagged parameter, then
        ``{"code": "posterior_not_converged", "message", "model", "steps_per_autocorr",
        "acceptance_mean", "field"}``.
    """
    po = result.get("posterior")
    if not po:
        return []
    model = str(result.get("model", ""))
    out = []
    for name in po["names"]:
        if not po["identifiable"][name]:
            iv = po["intervals"][name]
            out.append(warning(
                "parameter_not_identifiable",
                f"{model} {name} is not identifiable: its {100 * iv['level']:.0f} % interval "
                f"[{iv['lo']:.4g}, {iv['hi']:.4g}] spans {100 * iv['range_frac']:.0f} % of its "
                f"search range", model=model, parameter=name, lo=iv["lo"], hi=iv["hi"],
                range_frac=iv["range_frac"], field=f"identify.{_RANGE_OPTION.get(name, name)}"))
    d = po["diagnostics"]
    if not d["converged"]:
        out.append(warning(
            "posterior_not_converged",
            f"{model} posterior: the chain is {d['steps_per_autocorr']:.0f} autocorrelation "
            f"times long (reliable from 50), acceptance {d['acceptance_mean']:.2f}, "
            f"{d['stuck_walkers']} stuck walkers: the intervals are indicative",
            model=model, steps_per_autocorr=d["steps_per_autocorr"],
            acceptance_mean=d["acceptance_mean"], field="identify.posterior_steps"))
    return out


def load_result(archive_path: str | Path, /, *, model: str) -> dict[str, Any]:
    """The stored ``/identify/<model>`` as a dict.

    Raises
    ------
    ArchiveError
        If identify has not run for ``model``.
    """
    with arc.open_read(archive_path) as f:
        if "identify" not in f or model not in f["identify"]:
            raise ArchiveError(f"no /identify/{model} (run `pipeline identify --model "
                               f"{model}` first)", file=str(archive_path),
                               field=f"identify/{model}")
        return arc.read_dict(f["identify"][model])


def summary(archive_path: str | Path, /, *, model: str = "linear") -> dict[str, Any]:
    """JSON-ready summary of ``/identify/<model>`` (parameters, cost, evidence).

    Raises
    ------
    ArchiveError
        If identify has not run for ``model``.
    """
    r = load_result(archive_path, model=model)
    out: dict[str, Any] = {
        "model": model, "test": r["test"], "trial": r["trial"],
        "parameters": {n: r["parameters"][n] for n in r["names"]},
        "parameters_si": {k[:-3]: v for k, v in r["parameters"].items() if k.endswith("_si")},
        "cost_n2": r["cost"], "n_samples": r["n_samples"],
        "time_offset_fitted": bool(r["time_offset_fitted"]),
        "time_offset_s": r["time_offset_s"], "offset_study": r["offset_study"],
        "x_max_m": r["x_max"], "v_max_m_s": r["v_max"], "seconds": r["seconds"],
        "rms_residual_n": r["rms_residual_n"], "noise_sd_n": r["noise_sd_n"],
        "at_bounds": list(r["at_bounds"]), "offset_at_bound": bool(r["offset_at_bound"]),
        "scheduler": r.get("scheduler"), "warnings": _stored_warnings(archive_path, r, model)}
    if "grid" in r:
        out["grid"] = {"n_evaluations": int(r["grid"]["n_evaluations"]),
                       "best_cost_n2": r["grid"]["best_cost"],
                       "seconds": r["grid"]["seconds"]}
    if "global" in r:
        gl = r["global"]
        out["global"] = {"restart_costs_n2": [x["cost"] for x in gl["restarts"]],
                         "cost_spread_rel": gl["cost_spread_rel"],
                         "max_param_spread_scaled": gl["max_param_spread_scaled"],
                         "n_evaluations": gl["n_evaluations"]}
    if "uncertainty" in r and r["uncertainty"]:
        u = r["uncertainty"]
        out["uncertainty"] = {"n_repetitions": int(u["n"]),
                              "method": r["repetitions"]["method"],
                              **{n: {"mean": u["parameters"][n]["mean"],
                                     "std": u["parameters"][n]["std"]} for n in r["names"]},
                              "correlation": u["correlation"]}
        if "n_above_representative_optimum" in r["repetitions"]:
            out["uncertainty"]["n_above_representative_optimum"] = int(
                r["repetitions"]["n_above_representative_optimum"])
    if "posterior" in r:
        po, d = r["posterior"], r["posterior"]["diagnostics"]
        out["posterior"] = {
            "method": po["method"], "sigma_n": po["noise"]["sigma_n"],
            "noise_source": po["noise"]["source"],
            "intervals": {n: {k: po["intervals"][n][k] for k in
                              ("lo", "hi", "median", "level", "range_frac")}
                          for n in r["names"]},
            "identifiable": {n: bool(po["identifiable"][n]) for n in r["names"]},
            "n_samples": int(len(po["samples"])), "converged": bool(d["converged"]),
            "steps": int(d["steps"]), "steps_per_autocorr": d["steps_per_autocorr"],
            "acceptance_mean": d["acceptance_mean"], "seconds": d.get("seconds"),
            "improves_optimum": bool(po["improves_optimum"])}
    return json.loads(arc.dumps(out))


def _stored_warnings(archive_path: str | Path, r: dict[str, Any], model: str, /) -> list[dict]:
    """The result's stored warnings; for an archive written before they were stored, the
    same check with the config identify recorded."""
    if "warnings" in r:
        return list(r["warnings"])
    with arc.open_read(archive_path) as f:
        cfg = ArchiveView(f).identify_config(model)
    return bound_warnings(r, config=cfg)


def _fmt(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def text(summary: dict[str, Any], /) -> str:
    """The short human summary ``pipeline identify`` prints (warnings included)."""
    s = summary
    params = ", ".join(f"{k} {_fmt(v)}" for k, v in s["parameters"].items())
    lines = [f"identify {s['model']} on {s['test']} (representative trial {s['trial']}): "
             f"{params}",
             f"  cost {s['cost_n2']:.4g} N^2 over {s['n_samples']} samples; rms residual "
             f"{s['rms_residual_n']:.3g} N (noise {s['noise_sd_n']:.3g} N); "
             f"{s['seconds']:.1f} s"]
    u = s.get("uncertainty")
    if u:
        lines.append(f"  spread over {u['n_repetitions']} repetitions: " + ", ".join(
            f"{n} {_fmt(u[n]['mean'])} +- {_fmt(u[n]['std'])}" for n in s["parameters"]))
    p = s.get("posterior")
    if p:
        level = next(iter(p["intervals"].values()))["level"] if p["intervals"] else 0.9
        lines.append(f"  {100 * level:.0f} % intervals (posterior, sigma {p['sigma_n']:.3g} N "
                     f"from the {p['noise_source']}; "
                     f"{'converged' if p['converged'] else 'NOT converged'}): " + ", ".join(
                         f"{n} [{_fmt(iv['lo'])}, {_fmt(iv['hi'])}]"
                         + ("" if p["identifiable"][n] else " (not identifiable)")
                         for n, iv in p["intervals"].items()))
    lines += [f"  warning: {w['message']}" for w in s.get("warnings", [])]
    return "\n".join(lines)

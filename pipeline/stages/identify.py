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
  see :mod:`pipeline.model.identification.problem`.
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
from ._common import ArchiveView, hash_groups, identify_record, skip_if_current

__all__ = ["MODELS", "inputs", "measured_trial", "load_problem", "run", "load_result",
           "summary"]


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
    # no accepted trial of the identification test: say why (screen's verdicts), not
    # "represent has not run"
    view.require_accepted(test, stage="identify")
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
        ih = hash_groups(f, inputs(f, model=model, config=config))
        if skip_if_current(f, identify_record(model), config=record_cfg, input_hash=ih,
                           force=force):
            return {**summary(archive_path, model=model), "skipped": True}
        problem = load_problem(f, config=config, model=model)
    with parallel.mapper(scheduler, jobs=jobs) as m:
        result = ident.identify_problem(problem, config=config, model=model, mapper=m)
        result["scheduler"] = m.name
    with arc.update(archive_path) as f:
        g = arc.replace_group(f.require_group("identify"), model)
        arc.write_dict(g, result)
        arc.write_stage_record(f, identify_record(model), config=record_cfg, input_hash=ih,
                               extra={"seconds": result["seconds"]})
    return {**summary(archive_path, model=model), "skipped": False}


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
        "scheduler": r.get("scheduler")}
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
    return json.loads(arc.dumps(out))

"""validate: the identified child models on every drop height (paper §4, Figs. 5-8).

For every test height with a representative trial (T01-T05, the identification test
included as the reference) and every identified model (``/identify/linear``,
``/identify/bilinear``), the single-path engine simulates the drop with that height's own
impact velocity sqrt(2 g h), under **both** coupling schemes (staggered = the paper's ABM,
monolithic = coupled Newmark), at the identification time step:

* plate (total) force against the representative trial: peak error in % against the
  paper's peak estimate (the peaks stage's ``F_max_poly`` of the representative trial;
  Fig. 6), against the sampled maximum (model sampled at the same instants), and against
  the test's mean ``F_max_poly`` over all accepted trials (Table 1 style);
* NRMSE over ``window_s`` after impact at the measured samples (tared by the archive
  view, at the trial's own rate);
* interaction (Fig. 7), displacements (Fig. 8) and the coupling schemes' differences;
* the same with the **paper's identified parameters** for the reproduction report.

``g``, ``dt``, the coupling scheme, the ranges and the identification test are those
identify **recorded** (``/stages/identify_<model>``), not today's defaults. The numerics
are :mod:`pipeline.model.identification.validation`; figures and the reproduction text
are :mod:`pipeline.reporting.validate`. Results go to ``/validate``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
from pathlib import Path
from typing import Any, Callable, ContextManager

import numpy as np

from .. import config as cfgmod
from ..config import IdentifyConfig, ValidateConfig
from ..errors import ArchiveError, ConfigError
from ..io import archive as arc
from ..model import identification as ident
from ..model.identification import COUPLINGS, MODELS, PAPER
from ._common import ArchiveView, hash_groups, identify_record, skip_if_current

__all__ = ["COUPLINGS", "PAPER", "inputs", "validate_archive", "run",
           "load", "summary"]

#: The identify settings validate must share with every identified model.
_SHARED = ("identification_test", "g", "dt", "coupling")


# --------------------------------------------------------------------------- inputs
def _tests(f: Any) -> list[str]:
    return sorted(t for t in f["tests"] if "represent" in f["tests"][t]) if "tests" in f else []


def _models(f: Any) -> list[str]:
    return [m for m in MODELS if "identify" in f and m in f["identify"]]


def inputs(f: Any, /) -> list[str]:
    """Archive paths this stage reads (used for the input hash).

    Raises
    ------
    ArchiveError
        If screen has not run but represent has.
    """
    view = ArchiveView(f)
    paths = ["session"]
    for t in _tests(f):
        paths.append(f"tests/{t}/represent")
        rep = view.representative(t)
        for sub in ("screen", "peaks", "raw/plate"):
            paths.append(f"trials/{rep}/{sub}")
        for tid in view.accepted(t):
            paths.append(f"trials/{tid}/peaks")
    paths += [f"identify/{m}" for m in MODELS]
    return paths


def _peaks(view: ArchiveView, tid: str) -> dict[str, float]:
    if "peaks" not in view.f["trials"][tid]:
        return {}
    p = view.peaks(tid)
    out = {k: float(p[k]) for k in ("F_max_poly", "F_B", "F_max_pulse") if k in p}
    out["poly_trusted"] = bool(p.get("F_max_poly_trusted", True))
    return out


def validate_archive(f: Any, /, *, config: ValidateConfig) -> dict[str, Any]:
    """Compute the whole validation from an open archive (no writes).

    Raises
    ------
    ArchiveError
        If screen accepted no trial (the message says how many were excluded and why),
        identify or represent has not run, the identified models were made with
        different ``identification_test``, ``g``, ``dt`` or ``coupling``, or a trial is
        unusable.
    """
    view = ArchiveView(f)
    # nothing accepted at screen: say so and why, before "identify has not run"
    view.require_accepted(stage="validate")
    surface, dummy = view.surface, view.dummy_mass_kg
    models = _models(f)
    if not models:
        raise ArchiveError("no /identify/<model> (run `pipeline identify` first)",
                           file=view.file, field="identify")
    tests = _tests(f)
    if not tests:
        raise ArchiveError("no /tests/<T>/represent (run `pipeline represent` first)",
                           file=view.file, field="tests")
    ids = {m: arc.read_dict(f["identify"][m]) for m in models}
    cfgs = {m: view.identify_config(m) for m in models}
    idc = cfgs[models[0]]
    for m in models[1:]:
        for k in _SHARED:
            if getattr(cfgs[m], k) != getattr(idc, k):
                raise ArchiveError(
                    f"identify {models[0]} and {m} were run with different {k} "
                    f"({getattr(idc, k)!r} vs {getattr(cfgs[m], k)!r}): rerun `pipeline "
                    f"identify --model {m} --force` with the same config",
                    file=view.file, field=f"stages/{identify_record(m)}")
    first = ids[models[0]]
    primary = idc.coupling
    si = {m: {k[:-3]: float(v) for k, v in ids[m]["parameters"].items() if k.endswith("_si")}
          for m in models}
    paper = ident.paper_si(dummy, surface, config=idc,
                           impact_velocity=float(first["impact_velocity"]))
    out: dict[str, Any] = {"models": models, "tests": tests, "dt": idc.dt,
                           "surface_mass": surface["surface_mass"],
                           "child_mass": si[models[0]]["mass"],
                           "primary_coupling": primary, "window_s": config.window_s,
                           "g": idc.g, "identification_test": idc.identification_test,
                           "paper_x_max": paper["x_max"], "paper_v_max": paper["v_max"],
                           "per_test": {}}
    cases = [(m, si[m]) for m in models] + [(f"paper_{m}", paper[m]) for m in MODELS]
    for t in tests:
        rep = view.representative(t)
        mt = view.window(rep, start_s=0.0, stop_s=config.window_s, open_start=True)
        shown = view.window(rep, start_s=-0.005, stop_s=config.duration_s)
        pk = _peaks(view, rep)
        # as in the peaks summary: an estimate peaks flagged (it disagrees with the sampled
        # maximum beyond its uncertainty) is left out of the Table 1 mean
        all_peaks = [p for p in (_peaks(view, x) for x in view.accepted(t)) if "F_max_poly" in p]
        polys = [p["F_max_poly"] for p in all_peaks if p["poly_trusted"]]
        v = math.sqrt(2 * idc.g * mt.drop_height_m)
        entry: dict[str, Any] = {
            "trial": rep, "drop_height_m": mt.drop_height_m, "impact_velocity": v,
            "impact_time_s": mt.impact_time_s,
            "measured_peak_poly": pk.get("F_max_poly", float("nan")),
            "measured_peak_sampled": float(np.max(mt.force)),
            "table1_mean": float(np.mean(polys)) if polys else float("nan"),
            "table1_std": float(np.std(polys, ddof=1)) if len(polys) > 1 else float("nan"),
            "table1_n": len(polys), "table1_n_untrusted": len(all_peaks) - len(polys),
            "measured_peak_poly_trusted": pk.get("poly_trusted", True),
            "measured_t": shown.t, "measured_f": shown.force,
            "samples_t": mt.t, "samples_f": mt.force}
        entry["models"] = ident.compare_models(
            cases, surface, impact_velocity=v, sample_times=mt.t, measured=mt.force,
            measured_peak_poly=entry["measured_peak_poly"], table1_mean=entry["table1_mean"],
            primary=primary, identify=idc, config=config)
        out["per_test"][t] = entry
    out["ranges"] = ident.ranges(out, identification_test=idc.identification_test)
    if "linear" in si:
        ref = out["per_test"].get(idc.identification_test) or out["per_test"][tests[0]]
        out["interaction_study"] = ident.interaction_study(
            si["linear"], surface, impact_velocity=ref["impact_velocity"], dt=idc.dt,
            coupling=primary, duration=config.duration_s, g=idc.g)
    return out


# --------------------------------------------------------------------------- the stage
def run(archive_path: str | Path, /, *, config: ValidateConfig | None = None,
        force: bool = False,
        lock: Callable[[], ContextManager[Any]] = contextlib.nullcontext) -> dict[str, Any]:
    """Validate the identified models and store ``/validate``.

    Figures and the reproduction text are drawn from the stored result by
    :mod:`pipeline.reporting.validate` (``pipeline validate --figures/--reproduction``).

    Parameters
    ----------
    archive_path : path
    config : ValidateConfig, keyword-only
    force : bool, keyword-only
    lock : callable, keyword-only
        Returns the context manager held while the archive is rewritten (default none):
        ``pipeline run`` passes the archive writers' lock, so that this stage's
        computation can run beside another stage's without either losing the other's
        rewrite.

    Returns
    -------
    dict
        The summary (:func:`summary`) and ``skipped``.

    Raises
    ------
    ConfigError
        If not ``0 < window_s < duration_s``.
    ArchiveError
        Missing archive or earlier stages.
    """
    config = config or ValidateConfig()
    if not (config.window_s > 0 and config.duration_s > config.window_s):
        raise ConfigError("need 0 < window_s < duration_s", field="validate.window_s")
    cfg = cfgmod.as_dict(config)
    with arc.open_read(archive_path) as f:
        ih = hash_groups(f, inputs(f))
        skipped = skip_if_current(f, "validate", config=cfg, input_hash=ih, force=force)
        result = None if skipped else validate_archive(f, config=config)
    if result is not None:
        with lock(), arc.update(archive_path) as f:
            arc.write_dict(arc.replace_group(f, "validate"), result)
            arc.write_stage_record(f, "validate", config=cfg, input_hash=ih)
    return {**summary(archive_path), "skipped": skipped}


def load(archive_path: str | Path, /) -> dict[str, Any]:
    """The stored ``/validate`` as a dict.

    Raises
    ------
    ArchiveError
        If validate has not run.
    """
    with arc.open_read(archive_path) as f:
        if "validate" not in f:
            raise ArchiveError("no /validate (run `pipeline validate` first)",
                               file=str(archive_path), field="validate")
        return arc.read_dict(f["validate"])


def summary(archive_path: str | Path, /) -> dict[str, Any]:
    """JSON-ready summary: per test and model the headline numbers, and their ranges.

    Raises
    ------
    ArchiveError
        If validate has not run.
    """
    v = load(archive_path)
    prim = v["primary_coupling"]
    per = {}
    for t in v["tests"]:
        e = v["per_test"][t]
        row = {"trial": e["trial"], "drop_height_m": e["drop_height_m"],
               "measured_peak_poly_n": e["measured_peak_poly"],
               "table1_mean_n": e["table1_mean"], "models": {}}
        for m, d in e["models"].items():
            p = d[prim]
            row["models"][m] = {"peak_plate_n": p["peak_plate"], "peak_child_n": p["peak_child"],
                                "peak_child_rigid_n": p["peak_child_rigid"],
                                "peak_err_pct": p["peak_err_pct"],
                                "peak_err_sampled_pct": p["peak_err_sampled_pct"],
                                "nrmse": p["nrmse"], "interaction_pct": p["interaction_pct"],
                                "coupling_diff_pct": d["coupling_diff"]}
        per[t] = row
    return json.loads(arc.dumps({"models": list(v["models"]), "tests": list(v["tests"]),
                                 "primary_coupling": prim, "dt": v["dt"], "per_test": per,
                                 "ranges": v["ranges"]}))

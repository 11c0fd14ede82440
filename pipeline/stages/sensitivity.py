"""Stage ``sensitivity``: Sobol indices of the peak forces and of the floors IPE (issue 14).

Inputs: ``/session`` (the dummy mass and the datasheet plate the ranges refer to) and,
when ``[sensitivity] heights_m`` is empty, the drop heights of the read trials' manifest
rows. Output::

    /sensitivity                 attrs n_base, seed, conf_level, num_resamples, dt_s,
                                       coupling, heights_m__json, seconds
    /sensitivity/<analysis>      one per child model and height (``linear_0.5m``,
                                 ``bilinear_1.1m``) and ``floor_ipe``; attrs kind
                                 ('child' | 'floor'), model, height_m, n_evaluations,
                                 n_contact_not_ended, seconds, factors__json (name, low,
                                 high, unit, log of each factor, in index order)
    /sensitivity/<analysis>/<output>   peak_child_force, peak_plate_force (N) or ipe (%):
                                 datasets S1, S1_conf, ST, ST_conf (unit "", one value per
                                 factor; ``*_conf`` the half-widths of the conf_level
                                 bootstrap intervals), attrs unit, mean, sd (the output's
                                 mean and SD over the sample, in its unit)

The numerics (Saltelli sampling and Sobol indices by SALib, the batched simulations) are
:mod:`pipeline.model.sensitivity`; the figure and table are
:mod:`pipeline.reporting.sensitivity`.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any, Callable, ContextManager

import h5py
import numpy as np

from .. import config as cfgmod
from ..config import SensitivityConfig
from ..errors import ArchiveError, ConfigError
from ..io import archive as arc
from ..model import sensitivity as model
from ..progress import task
from . import _common
from ._needs import reading

STAGE = "sensitivity"
_INDEX_KEYS = ("S1", "S1_conf", "ST", "ST_conf")


def inputs(f: h5py.File, /) -> list[str]:
    """Archive paths this stage reads (the manifest heights are hashed separately)."""
    return ["session"]


def session_heights(f: h5py.File, /) -> list[float]:
    """The distinct drop heights (m) of the read trials' manifest rows, ascending.

    Raises
    ------
    ArchiveError
        If a row has no drop height, or no trial was read.
    """
    view = _common.ArchiveView(f)
    heights = sorted({round(view.drop_height_m(t), 9) for t in arc.trial_ids(f, status="read")})
    if not heights:
        raise ArchiveError("no read trial, so no drop height to analyse; set [sensitivity] "
                           "heights_m", file=str(f.filename), field="sensitivity.heights_m")
    return heights


def run(archive: str | Path, /, *, config: SensitivityConfig, force: bool = False,
        lock: Callable[[], ContextManager[Any]] = contextlib.nullcontext) -> dict[str, Any]:
    """Compute the Sobol indices of every analysis and store ``/sensitivity``.

    Parameters
    ----------
    archive : path
        Archive after ``pipeline ingest``.
    config : SensitivityConfig
    force : bool
        Re-run even if unchanged.
    lock : callable
        Returns the context manager held while the archive is rewritten (default none):
        ``pipeline run`` passes the archive writers' lock, so that this stage's
        computation can run beside another stage's without either losing the other's
        rewrite.

    Returns
    -------
    dict
        :func:`summary` plus ``skipped``.

    Raises
    ------
    ArchiveError
        If ingest has not run, or session.toml lacks the dummy mass or the plate.
    ConfigError
        On an invalid config.
    ModelError
        If a simulation refuses its parameters (a time step too coarse for the ranges).
    """
    if not isinstance(config, SensitivityConfig):
        raise ConfigError(f"expected a SensitivityConfig, got {type(config).__name__}",
                          field="sensitivity")
    model.validate(config)
    cfg = cfgmod.as_dict(config)
    with arc.open_read(archive) as f:
        _common.require_stage(f, "ingest", file=str(archive), first=True)
        heights = [float(h) for h in config.heights_m] or session_heights(f)
        h = arc.content_hash(_common.hash_groups(f, inputs(f)), heights)
        if _common.skip_if_current(f, STAGE, config=cfg, input_hash=h, force=force):
            return {**summary(archive), "skipped": True}
        view = _common.ArchiveView(f)
        dummy, plate = view.dummy_mass_kg, view.plate
    n_jobs = len(config.models) * len(heights) + int(config.ipe)
    with task("sensitivity", n_jobs, unit="analyses") as t:
        seen: list[str] = []

        def tick(key: str) -> None:
            if seen:
                t.advance()
            seen.append(key)

        res = model.study(config, dummy_mass_kg=dummy, plate=plate, heights_m=heights,
                          on_analysis=tick)
        t.advance()
    with lock(), arc.update(archive) as f:
        g = arc.replace_group(f, STAGE)
        g.attrs.update({"n_base": config.n_base, "seed": config.seed,
                        "conf_level": config.conf_level,
                        "num_resamples": config.num_resamples, "dt_s": config.dt,
                        "coupling": config.coupling, "seconds": float(res["seconds"])})
        g.attrs["heights_m__json"] = arc.dumps(heights)
        for key, a in res["analyses"].items():
            ga = g.create_group(key)
            ga.attrs.update({k: a[k] for k in ("kind", "model", "height_m", "n_evaluations",
                                               "n_contact_not_ended", "seconds")})
            ga.attrs["factors__json"] = arc.dumps(a["factors"])
            for name, d in a["outputs"].items():
                go = ga.create_group(name)
                go.attrs.update({"unit": d["unit"], "mean": d["mean"], "sd": d["sd"]})
                for k in _INDEX_KEYS:
                    ds = go.create_dataset(k, data=np.asarray(d[k], dtype=float))
                    ds.attrs["unit"] = ""
        arc.write_stage_record(f, STAGE, config=cfg, input_hash=h)
    return {**summary(archive), "skipped": False}


def _headline(analyses: dict[str, Any]) -> str:
    """The most influential factor (largest ST) of each output, in its first analysis."""
    parts = []
    for name, short in (("peak_child_force", "child F"), ("peak_plate_force", "plate F"),
                        ("ipe", "IPE")):
        for a in analyses.values():
            if name in a["outputs"]:
                st = a["outputs"][name]["ST"]
                j = int(np.argmax(st))
                parts.append(f"{short}: {a['factors'][j]['name']} ST {st[j]:.2f}")
                break
    return "; ".join(parts)


def summary(archive: str | Path, /) -> dict[str, Any]:
    """Every analysis's factors and indices as stored (JSON-ready).

    Raises
    ------
    ArchiveError
        If the stage has not run.
    """
    with arc.open_read(archive) as f:
        _common.require_stage(f, STAGE, file=str(archive))
        with reading(f, STAGE, STAGE) as g:
            top = arc.read_dict(g)
            analyses: dict[str, Any] = {}
            for key in g:
                d = arc.read_dict(g[key])
                outputs = {}
                for name in g[key]:
                    o = d[name]
                    outputs[name] = {"unit": str(o["unit"]), "mean": float(o["mean"]),
                                     "sd": float(o["sd"]),
                                     **{k: np.asarray(o[k], float).tolist()
                                        for k in _INDEX_KEYS}}
                analyses[key] = {"kind": str(d["kind"]), "model": str(d["model"]),
                                 "height_m": float(d["height_m"]),
                                 "n_evaluations": int(d["n_evaluations"]),
                                 "n_contact_not_ended": int(d["n_contact_not_ended"]),
                                 "seconds": float(d["seconds"]), "factors": d["factors"],
                                 "outputs": outputs}
    rank = {m: i for i, m in enumerate(model.MODELS)}
    order = sorted(analyses, key=lambda k: (analyses[k]["kind"] != "child",
                                            rank.get(analyses[k]["model"], len(rank)),
                                            analyses[k]["height_m"]))
    analyses = {k: analyses[k] for k in order}
    return {"stage": STAGE, "n_base": int(top["n_base"]), "seed": int(top["seed"]),
            "conf_level": float(top["conf_level"]), "dt_s": float(top["dt_s"]),
            "coupling": str(top["coupling"]), "heights_m": top["heights_m"],
            "seconds": float(top["seconds"]), "analyses": analyses,
            "headline": _headline(analyses)}


def text(s: dict[str, Any]) -> str:
    """The indices as a table for the CLI (one block per analysis and output)."""
    lines = [f"sensitivity: N = {s['n_base']} base samples, {len(s['analyses'])} analyses, "
             f"{s['seconds']:.1f} s" + (" (unchanged, skipped)" if s.get("skipped") else "")]
    pct = round(100 * s["conf_level"])
    for key, a in s["analyses"].items():
        for name, d in a["outputs"].items():
            lines.append(f"  {key} {name} (mean {d['mean']:.4g} {d['unit']}, sd "
                         f"{d['sd']:.4g}; +- {pct} % half-widths):")
            for j, fc in enumerate(a["factors"]):
                lines.append(f"    {fc['name']:16} S1 {d['S1'][j]:6.3f} +- {d['S1_conf'][j]:.3f}"
                             f"   ST {d['ST'][j]:6.3f} +- {d['ST_conf'][j]:.3f}")
    return "\n".join(lines)

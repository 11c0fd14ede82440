"""Stage ``represent``: average, envelope and representative trial per test (paper Fig. 2).

Inputs: ``/trials/<id>/screen`` of every trial and ``/trials/<id>/raw/plate`` of the
accepted ones. Output: ``/tests/<T>/represent`` per test with accepted trials: datasets
``t`` (s, relative to impact), ``mean``, ``lower``, ``upper`` (N, baseline removed),
``traces`` (n_trials x n_t), attrs ``representative`` (trial id), ``impact_time_s`` (its
sub-sample impact instant), ``distances__json`` ({id: sum of squared differences to the
mean, N^2}), ``trials__json`` (row order of ``traces``).

Method: each accepted trial's vertical force minus its tare (the one tare definition,
``[screen] tare_s``, read through :class:`~pipeline.stages._common.ArchiveView`) is resampled onto
the grid ``impact_time + t``, ``t = -pre_s .. window_s`` at the plate's sample interval
(``interpolation``: band-limited windowed sinc by default, cubic spline, or linear), so
trials are aligned at their sub-sample impact instants; the mean over trials at each grid
time is the average, min/max the envelope, and the trial with the least sum of squared
differences to the average is the representative (paper §2).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import h5py
import numpy as np

from .. import config as cfgmod
from ..config import RepresentConfig
from ..errors import ArchiveError, ConfigError
from ..io import archive as arc
from ..progress import progress
from . import _common
from .. import dsp as sig
from ._common import accepted_ids

STAGE = "represent"


def inputs(f: h5py.File) -> list[str]:
    """Archive paths this stage reads."""
    paths = [f"trials/{tid}/screen" for tid in arc.trial_ids(f, status="read")]
    return paths + [f"trials/{tid}/raw/plate" for tid in accepted_ids(f)]


def run(archive: str | Path, /, *, config: RepresentConfig, force: bool = False
        ) -> dict[str, Any]:
    """Align, average and pick the representative trial of every test.

    Parameters
    ----------
    archive : path
        Archive after ``pipeline screen``.
    config : RepresentConfig
    force : bool
        Re-run even if unchanged.

    Returns
    -------
    dict
        :func:`summary` plus ``skipped``.

    Raises
    ------
    ArchiveError
        If screen has not run.
    ConfigError
        On an invalid config.
    """
    if not isinstance(config, RepresentConfig):
        raise ConfigError(f"expected a RepresentConfig, got {type(config).__name__}",
                          field="represent")
    if config.interpolation not in ("cubic", "sinc", "linear"):
        raise ConfigError(f"interpolation must be 'cubic', 'sinc' or 'linear', got "
                          f"{config.interpolation!r}", field="represent.interpolation")
    if config.window_s <= 0 or config.pre_s < 0:
        raise ConfigError("window_s must be positive and pre_s >= 0", field="represent")
    cfg = cfgmod.as_dict(config)
    with arc.open_read(archive) as f:
        h = _common.hash_groups(f, inputs(f))
        if _common.skip_if_current(f, STAGE, config=cfg, input_hash=h, force=force):
            return {**summary(archive), "skipped": True}
    with arc.update(archive) as f:
        view = _common.ArchiveView(f)
        groups = view.by_test()
        tests = f.require_group("tests")
        for test in list(tests):
            if STAGE in tests[test] and test not in groups:
                del tests[test][STAGE]  # no accepted trial any more
        for test, ids in progress(list(groups.items()), label="represent"):
            traces, impacts, grid = [], {}, None
            for tid in ids:
                t_imp = view.impact_time_s(tid)
                level = view.tare(tid).level
                trial = view.trial(tid)
                dt = 1.0 / trial.plate.rate
                if grid is None:
                    n_pre = int(round(config.pre_s / dt))
                    n_post = int(round(config.window_s / dt))
                    grid = np.arange(-n_pre, n_post + 1) * dt
                y = sig.resample_at(trial.plate.time, trial.plate["Fz"] - level, at=t_imp + grid,
                                    method=config.interpolation)
                if not np.all(np.isfinite(y)):
                    raise ArchiveError(f"the aligned window ({-config.pre_s:g} .. "
                                       f"{config.window_s:g} s around the impact at "
                                       f"{t_imp:.4f} s) leaves the recording",
                                       file=str(archive), trial=tid, field="raw/plate/Fz")
                traces.append(y)
                impacts[tid] = t_imp
            ens = sig.ensemble(np.vstack(traces), t=grid)
            rep = ids[ens.representative]
            g = arc.replace_group(tests.require_group(test), STAGE)
            arc.write_dict(g, {
                "t": ens.t, "mean": ens.mean, "lower": ens.lower, "upper": ens.upper,
                "traces": ens.traces, "representative": rep, "impact_time_s": impacts[rep],
                "trials": list(ids), "interpolation": config.interpolation,
                "n_trials": len(ids)})
            g.attrs["distances__json"] = arc.dumps(
                {tid: float(d) for tid, d in zip(ids, ens.distances)})
        arc.write_stage_record(f, STAGE, config=cfg, input_hash=h)
    return {**summary(archive), "skipped": False}


def summary(archive: str | Path, /) -> dict[str, Any]:
    """Per test: the representative, its distance, and every trial's distance (N^2).

    With no accepted trial the result has no tests and ``message`` says why
    (:func:`pipeline.stages._common.no_trials_message`).

    Raises
    ------
    ArchiveError
        If the stage has not run.
    """
    with arc.open_read(archive) as f:
        _common.require_stage(f, STAGE, file=str(archive))
        out = {}
        for test in sorted(f["tests"]) if "tests" in f else []:
            if STAGE not in f["tests"][test]:
                continue
            g = f["tests"][test][STAGE]
            d = arc.read_dict(g)["distances"]
            rep = str(g.attrs["representative"])
            mean = g["mean"][()]
            out[test] = {"n": len(d), "representative": rep,
                         "impact_time_s": float(g.attrs["impact_time_s"]),
                         "representative_distance_N2": d[rep],
                         "mean_peak_N": float(np.max(mean)),
                         "envelope_width_at_peak_N": float(
                             g["upper"][int(np.argmax(mean))] - g["lower"][int(np.argmax(mean))]),
                         "distances_N2": d}
        message = _common.no_trials_message(f) if not _common.accepted_ids(f) else None
    out_ = {"stage": STAGE, "tests": out}
    if message is not None:
        out_["message"] = message
    return out_


def text(s: dict[str, Any]) -> str:
    """Short text for the CLI (or why there is nothing to represent)."""
    lines = ["represent:" + (" (unchanged, skipped)" if s.get("skipped") else "")]
    if s.get("message"):
        lines.append(f"  {s['message']}")
    for test, r in s["tests"].items():
        lines.append(f"  {test}: {r['n']} trials, representative {r['representative']} "
                     f"(sum sq. distance {r['representative_distance_N2']:.4g} N^2), mean peak "
                     f"{r['mean_peak_N']:.1f} N, envelope width at peak "
                     f"{r['envelope_width_at_peak_N']:.1f} N")
    return "\n".join(lines)

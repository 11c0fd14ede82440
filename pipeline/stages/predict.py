"""predict: forecasts of a stated fall, and the held-out proof of their intervals.

Two entry points, both thin (the numerics are :mod:`pipeline.model.predict`):

* :func:`forecast` (``pipeline predict``): the identified model of ``/identify/<model>``
  with its parameter uncertainty (``/identify/<model>/posterior`` when the archive has
  one, plus the repetitions' trial-to-trial scatter; else the repetitions alone), a fall
  (height or speed) and a surface (rigid, the session plate, a named surface of
  :data:`pipeline.model.surfaces.NAMED`, or a floor mode given by its numbers): medians
  and 5-95 % intervals of the head and surface peaks, contact duration, head acceleration,
  HIC15, HIC36 and history bands, with the caveats (extrapolation beyond the session's
  tested heights, the dummy, the CFC class the plate's sampling rate supports: SAE J211-1
  via :func:`pipeline.dsp.cfc.class_support`). Nothing is written to the archive.
* :func:`run` (the ``predict`` stage, ``/predict``): identify each of ``[predict]
  models`` jointly on ``fit_tests`` (default T02 and T04), refit every accepted trial of
  those tests alone (the scatter), predict the peak plate force at ``heldout_tests``
  (T01, T03, T05) and report how often the measured peaks fall inside the 90 %
  intervals, the mean error, and, where the coverage misses, why (model inadequacy or
  underestimated uncertainty). The measured peak is ``[predict] peak_estimator``
  (default the pulse fit ``F_max_pulse``: it estimates the continuous peak the model
  predicts, while the paper's polynomial is biased low at 1 kHz) when the peaks stage
  trusts it, else the other estimate if trusted, else the trial is left out (counted).
"""

from __future__ import annotations

import contextlib
import json
import math
from pathlib import Path
from typing import Any, Callable, ContextManager

import numpy as np

from .. import config as cfgmod
from ..config import IdentifyConfig, PredictConfig
from ..dsp import cfc
from ..errors import ArchiveError, ConfigError, ModelError
from ..io import archive as arc
from ..model import identification as ident
from ..model import predict as pm
from ..progress import task
from ._common import ArchiveView, hash_groups, require_stage, skip_if_current
from ._needs import reading
from .identify import measured_trial

__all__ = ["STAGE", "inputs", "forecast", "forecast_text", "run", "summary", "text",
           "observed_peak", "rows"]

STAGE = "predict"
_ESTIMATORS = {"pulse": "F_max_pulse", "poly": "F_max_poly"}


# =========================================================================== forecast
def _identified_range(view: ArchiveView, g: float) -> tuple[float, float]:
    """Impact speeds of the session's accepted trials (their drop heights), m/s."""
    heights = sorted({view.drop_height_m(t) for t in view.accepted()})
    if not heights:
        raise ArchiveError("no accepted trial: the identified range is unknown",
                           file=view.file, field="trials")
    return math.sqrt(2 * g * heights[0]), math.sqrt(2 * g * heights[-1])


def _cfc_caveat(view: ArchiveView, trial_id: str) -> dict[str, Any]:
    rate = float(view.trial(trial_id).plate.rate)
    sup = cfc.class_support(rate)
    best = sup["highest"]
    head = cfc.CORRIDOR[1000]
    what = f"CFC {best} at most" if best is not None else "no channel frequency class"
    return {"code": "cfc_class", "rate_hz": rate, "highest_cfc": best, "message": (
        f"the plate was sampled at {rate:g} Hz: by SAE J211-1 (sample rate >= "
        f"{cfc.MIN_RATE_FACTOR:g} x F_H) that supports {what}; head accelerations are "
        f"CFC 1000 data (F_H {head.f_h:g} Hz, >= {cfc.MIN_RATE_FACTOR * head.f_h:g} Hz "
        f"sampling), so the model was identified without the content above "
        f"{cfc.CORRIDOR[best].f_h if best else rate / 2:g} Hz that such data would hold")}


def _user_inputs(height_m: float | None, speed_m_s: float | None, surface: str,
                 plate: dict[str, float] | None, mass: float | None, freq: float | None,
                 zeta: float | None, *, g: float = 9.81) -> tuple[float, float, pm.Surface]:
    """The fall and the surface from the command line's values; a bad value is a
    ConfigError naming its option (exit code 2)."""
    try:
        speed, height = pm.impact_speed(height_m=height_m, speed_m_s=speed_m_s, g=g)
        surf = pm.surface_choice(surface, plate=plate if plate is not None else
                                 {"surface_mass": 1.0, "surface_stiffness": 1.0,
                                  "surface_damping": 0.0},
                                 mass_kg=mass, frequency_hz=freq, damping_ratio=zeta)
    except ModelError as exc:
        raise ConfigError(exc.detail, field=f"--{(exc.field or 'surface').replace('_', '-')}"
                          ) from None
    if not surf.rigid and not surf.damping_ratio < 1.0:
        raise ConfigError(f"a surface mode is underdamped: the damping ratio must be < 1, "
                          f"got {surf.damping_ratio:.3g}", field="--surface-damping")
    return speed, height, surf


def forecast(archive_path: str | Path, /, *, model: str, height_m: float | None = None,
             speed_m_s: float | None = None, surface: str = "rigid",
             surface_mass_kg: float | None = None, surface_frequency_hz: float | None = None,
             surface_damping_ratio: float | None = None, head_mass_kg: float | None = None,
             draws: int | None = None, seed: int | None = None,
             config: PredictConfig | None = None) -> pm.Prediction:
    """Predict one fall from the archive's identified ``model`` (module docstring).

    Parameters
    ----------
    archive_path : path
    model : {'linear', 'bilinear'}, keyword-only
    height_m, speed_m_s : float, keyword-only
        Exactly one: drop height (m) or impact speed (m/s).
    surface : str, keyword-only
        'rigid', 'plate', 'floor' or a named surface.
    surface_mass_kg, surface_frequency_hz, surface_damping_ratio : float, keyword-only
        The floor mode ('floor' only).
    head_mass_kg : float, keyword-only
        Effective head mass for accelerations, kg (default: the identified mass).
    draws, seed : int, keyword-only
        Override ``[predict] draws`` and ``seed``.
    config : PredictConfig, keyword-only

    Returns
    -------
    pipeline.model.predict.Prediction

    Raises
    ------
    ArchiveError
        If identify has not run for ``model`` (or left no repetitions), or a stored
        posterior does not match the identified parameters.
    ModelError
        For a bad fall, surface, head mass or draw count.
    """
    c = config or PredictConfig()
    n = int(draws if draws is not None else c.draws)
    if n < 2:
        raise ConfigError(f"--draws must be at least 2, got {n}", field="--draws")
    if model not in ident.MODELS:
        raise ConfigError(f"unknown model {model!r}: expected 'linear' or 'bilinear'",
                          field="--model")
    if head_mass_kg is not None and not (math.isfinite(head_mass_kg) and head_mass_kg > 0):
        raise ConfigError(f"--head-mass must be a positive number of kg, got "
                          f"{head_mass_kg!r}", field="--head-mass")
    _user_inputs(height_m, speed_m_s, surface, None, surface_mass_kg, surface_frequency_hz,
                 surface_damping_ratio)
    with arc.open_read(archive_path) as f:
        view = ArchiveView(f)
        if "identify" not in f or model not in f["identify"]:
            require_stage(f, f"identify_{model}", file=view.file, first=True)
        r = arc.read_dict(f["identify"][model])
        icfg = view.identify_config(model)
        speed, height, surf = _user_inputs(height_m, speed_m_s, surface, view.surface,
                                           surface_mass_kg, surface_frequency_hz,
                                           surface_damping_ratio, g=icfg.g)
        speeds = _identified_range(view, icfg.g)
        caveat = _cfc_caveat(view, str(r["trial"]))
        dummy = view.dummy_mass_kg
    names = list(r["names"])
    reps = r.get("repetitions", {}).get("x")
    if reps is None or len(reps) < 2:
        raise ArchiveError(f"/identify/{model} has no repetitions to give the scatter (run "
                           f"identify with [identify] repetitions = true)",
                           file=str(archive_path), field=f"identify/{model}/repetitions")
    post = r.get("posterior")
    samples = None
    if isinstance(post, dict) and "samples" in post:
        pnames = [str(x.decode() if isinstance(x, bytes) else x) for x in post.get("names", [])]
        if pnames != names:
            raise ArchiveError(f"posterior names {pnames} differ from the identified "
                               f"parameters {names}", file=str(archive_path),
                               field=f"identify/{model}/posterior/names")
        samples = post["samples"]
    use_post = samples is not None
    x = pm.parameter_draws(reps, n=n, seed=int(seed if seed is not None else c.seed),
                           posterior=samples if use_post else None,
                           add_scatter=c.add_repetition_scatter)
    source = (f"posterior (/identify/{model}/posterior, {len(samples)} samples)"
              + (f" + scatter of {len(reps)} repetitions" if c.add_repetition_scatter else "")
              if use_post else f"repetitions (/identify/{model}/repetitions/x, {len(reps)} "
              "identified repetitions; no posterior in the archive)")
    space = ident.space_of(icfg, model, dummy_mass=dummy, x_max=float(r.get("x_max", math.nan)),
                           v_max=float(r.get("v_max", math.nan)))
    return pm.predict(space, x, model=model, speed_m_s=speed, height_m=height, surface=surf,
                      head_mass_kg=head_mass_kg, coupling=c.coupling, dt=c.dt,
                      duration_s=c.duration_s, history_step_s=c.history_step_s, g=icfg.g,
                      identified_speeds=speeds, source=source, caveats=[caveat])


def forecast_text(s: dict[str, Any], /) -> str:
    """The table ``pipeline predict`` prints (from :meth:`Prediction.summary`)."""
    sf = s["surface"]
    head = (f"{s['model']} model, fall {s['height_m']:.3g} m ({s['speed_m_s']:.3g} m/s) onto "
            f"{sf['name']}" + ("" if sf["rigid"] else
                               f" ({sf['mass_kg']:.4g} kg, {sf['frequency_hz']:.4g} Hz, "
                               f"{100 * sf['damping_ratio']:.3g} %)")
            + f"; {s['n_draws']} draws from {s['parameter_source']}")
    lines = [head, f"{'quantity':<26}{'median':>12}{'5 %':>12}{'95 %':>12}  unit",
             "-" * 68]
    for q in s["quantities"].values():
        scale, unit = (1e3, "ms") if q["unit"] == "s" else (1.0, q["unit"])
        lines.append(f"{q['label']:<26}" + "".join(
            f"{scale * q[k]:>12.4g}" for k in ("median", "p05", "p95")) + f"  {unit}")
    lines.append("caveats:")
    lines += [f"  - {c['message']}" for c in s["caveats"]]
    return "\n".join(lines)


# =========================================================================== the stage
def inputs(f: Any, /, *, config: PredictConfig) -> list[str]:
    """Archive paths the held-out proof reads (used for the input hash)."""
    view = ArchiveView(f)
    paths = ["session"] + [f"tests/{t}/represent" for t in config.fit_tests]
    tests = set(config.fit_tests) | set(config.heldout_tests)
    for tid in (view.accepted() if "trials" in f else []):
        if view.test_of(tid) in tests:
            paths += [f"trials/{tid}/screen", f"trials/{tid}/peaks", f"trials/{tid}/raw/plate"]
    return paths


def _spaced(ids: list[str], n: int, /) -> list[str]:
    """At most ``n`` of ``ids``, evenly spaced (all of them when ``n`` is 0 or enough)."""
    if n <= 0 or len(ids) <= n:
        return list(ids)
    return [ids[int(i)] for i in np.linspace(0, len(ids) - 1, n).round()]


def observed_peak(peaks: dict[str, Any], /, *, estimator: str) -> tuple[float, str] | None:
    """The measured peak (N) to compare and which estimate it is, or None if neither the
    chosen estimate nor the other one is trusted (module docstring)."""
    order = [estimator] + [e for e in _ESTIMATORS if e != estimator]
    for est in order:
        key = _ESTIMATORS[est]
        v = peaks.get(key)
        if v is not None and math.isfinite(float(v)) and bool(peaks.get(f"{key}_trusted",
                                                                          True)):
            return float(v), est
    return None


def _observations(view: ArchiveView, tests: list[str], estimator: str
                  ) -> tuple[list[pm.Observed], list[str]]:
    out, skipped = [], []
    for tid in view.accepted():
        if view.test_of(tid) not in tests:
            continue
        got = observed_peak(view.peaks(tid), estimator=estimator)
        if got is None:
            skipped.append(tid)
            continue
        out.append(pm.Observed(tid, view.test_of(tid), view.drop_height_m(tid), *got))
    return out, skipped


def run(archive_path: str | Path, /, *, config: PredictConfig | None = None,
        identify: IdentifyConfig | None = None, force: bool = False,
        lock: Callable[[], ContextManager[Any]] = contextlib.nullcontext) -> dict[str, Any]:
    """The held-out proof: write ``/predict`` (module docstring).

    Parameters
    ----------
    archive_path : path
        The session archive (after screen, peaks and represent).
    config : PredictConfig, keyword-only
    identify : IdentifyConfig, keyword-only
        The identification's settings (window, ranges, grid steps, dt, g).
    force : bool, keyword-only
    lock : callable, keyword-only
        Returns the context manager held while the archive is rewritten (default none):
        ``pipeline run`` passes the archive writers' lock, so that this stage's
        computation can run beside another stage's without either losing the other's
        rewrite.

    Returns
    -------
    dict
        :func:`summary` and ``skipped``.

    Raises
    ------
    ArchiveError
        If represent has not run, or a fit test has no accepted trial or representative.
    ModelError
        If there is nothing held out to check, or too few repetitions.
    """
    c = config or PredictConfig()
    ic = identify or IdentifyConfig()
    rec_cfg = {**cfgmod.as_dict(c), "identify": cfgmod.as_dict(ic)}
    with arc.open_read(archive_path) as f:
        require_stage(f, "represent", file=str(archive_path), first=True)
        ih = hash_groups(f, inputs(f, config=c))
        if skip_if_current(f, STAGE, config=rec_cfg, input_hash=ih, force=force):
            return {**summary(archive_path), "skipped": True}
        view = ArchiveView(f)
        fit, reps = [], []
        for test in c.fit_tests:
            view.require_accepted(test, stage=STAGE)
            rep_id = view.representative(test)
            fit.append(measured_trial(view, rep_id, window_s=ic.window_s))
            reps += [measured_trial(view, t, window_s=ic.window_s)
                     for t in _spaced(view.accepted(test), c.heldout_repetitions)]
        held, skipped = _observations(view, list(c.heldout_tests), c.peak_estimator)
        within, _ = _observations(view, list(c.fit_tests), c.peak_estimator)
        plate = view.surface
        dummy = view.dummy_mass_kg
    surf = pm.surface_choice("plate", plate=plate)
    heights = [t.drop_height for t in fit]
    out: dict[str, Any] = {"fit_tests": list(c.fit_tests), "heldout_tests": list(c.heldout_tests),
                           "peak_estimator": c.peak_estimator, "left_out": skipped,
                           "nominal_pct": c.nominal_pct, "models": {}}
    with task("predict (held-out)", len(c.models), unit="models") as t:
        # the linear joint fit starts both models' identifications: computed once
        linear = (pm.joint_linear(fit, surface=plate, dummy_mass=dummy, config=ic)
                  if c.models else None)
        for model in c.models:
            joint = pm.identify_joint(fit, reps, model=model, surface=plate,
                                      dummy_mass=dummy, config=ic,
                                      restarts=c.bilinear_restarts, linear=linear)
            kw = dict(surface=surf, n_draws=c.heldout_draws, seed=c.seed, dt=c.dt,
                      coupling=c.coupling, g=ic.g, fit_heights=heights,
                      nominal_pct=c.nominal_pct, tolerance_pct=c.tolerance_pct)
            res = pm.heldout(joint, held, **kw)
            res["in_sample"] = {k: v for k, v in pm.heldout(joint, within, **kw).items()
                                if k in ("coverage_pct", "mean_error_pct", "n", "tests")}
            res["joint"] = {"names": joint["names"], "cost_n2": joint["cost"],
                            "parameters": dict(zip(joint["names"], map(float, joint["x"]))),
                            "x_max_m": joint["x_max"], "v_max_m_s": joint["v_max"],
                            "repetitions": joint["repetitions"]["trials"],
                            "repetition_x": joint["repetitions"]["x"].tolist()}
            out["models"][model] = res
            t.update(len(out["models"]))
    with lock(), arc.update(archive_path) as f:
        g = arc.replace_group(f, STAGE)
        for model, res in out["models"].items():
            arc.write_dict(g.create_group(model), res)
        g.attrs["summary__json"] = arc.dumps({k: v for k, v in out.items() if k != "models"})
        arc.write_stage_record(f, STAGE, config=rec_cfg, input_hash=ih)
    return {**summary(archive_path), "skipped": False}


def summary(archive_path: str | Path, /) -> dict[str, Any]:
    """JSON-ready ``/predict``: per model the coverage, errors, verdict and per test rows.

    Raises
    ------
    ArchiveError
        If the predict stage has not run.
    """
    with arc.open_read(archive_path) as f:
        require_stage(f, STAGE, file=str(archive_path))
        with reading(f, STAGE, STAGE) as g:
            d = arc.read_dict(g)
    head = d.pop("summary")
    models = {}
    for m, r in d.items():
        models[m] = {"coverage_pct": r["coverage_pct"], "n": r["n"],
                     "mean_error_pct": r["mean_error_pct"],
                     "mean_abs_error_pct": r["mean_abs_error_pct"], "verdict": r["verdict"],
                     "tests": r["tests"], "in_sample": r["in_sample"],
                     "joint_parameters": r["joint"]["parameters"]}
    return json.loads(arc.dumps({**head, "models": models}))


def text(s: dict[str, Any], /) -> str:
    """One line per model: coverage, mean error, verdict."""
    lines = [f"held-out proof: identified on {', '.join(s['fit_tests'])}, predicted "
             f"{', '.join(s['heldout_tests'])} (measured peak: {s['peak_estimator']})"]
    for m, r in s["models"].items():
        v = r["verdict"]
        lines.append(f"  {m}: {r['coverage_pct']:.0f} % of {r['n']} held-out peaks inside "
                     f"the {s['nominal_pct']:g} % intervals; mean error {r['mean_error_pct']:+.1f} % "
                     f"(|error| {r['mean_abs_error_pct']:.1f} %); "
                     f"{'ok' if v['ok'] else 'FAILS'}: {v['why']}")
    return "\n".join(lines)


def rows(archive_path: str | Path, /) -> dict[str, list[dict[str, Any]]]:
    """Per model, the held-out proof's per-trial rows (``/predict/<model>`` ``rows``).

    Raises
    ------
    ArchiveError
        If the predict stage has not run.
    """
    with arc.open_read(archive_path) as f:
        require_stage(f, STAGE, file=str(archive_path))
        with reading(f, STAGE, STAGE) as g:
            return {m: list(arc.read_dict(sub).get("rows", [])) for m, sub in g.items()}

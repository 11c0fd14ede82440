"""The identification problem of paper §4 and its solution: pure numerics, no archive.

* **Linear child**: exhaustive grid over mass (fractions of the dummy mass), natural
  frequency and damping ratio on the batched kernel (default 1 %, 1 Hz, 1 %: 76 x 196 x 70
  = 1,042,720 simulations), then a bounded Nelder-Mead refinement from the grid optimum.
* **Bilinear child**: the paper's seven parameters. x_bl and v_bl are searched as
  fractions of ``x_max`` and ``v_max``: the largest |relative displacement| (m) and
  |relative velocity| (m/s) between the child and plate DOFs while in contact, simulated
  with the *identified linear model* at the identification test. Global search:
  ``bilinear_restarts`` independent differential-evolution runs (the first seeded with the
  linear optimum nested in the bilinear space, alpha_k = alpha_c = 1) of
  ``bilinear_generations`` generations, each polished by Nelder-Mead from the
  ``bilinear_polish_starts`` best distinct members of its last generation (the best
  polished kept); the spread of the restarts is the evidence of globality.
* **Impact-time shift**: the refinement with a fitted shift ``tau`` (model time
  ``t_k - t_imp + tau``, bounded by ``time_offset_bound_s``) always runs too; its result is
  reported under ``offset_study`` and used when ``fit_time_offset``.
* **Repetitions**: the same identification on every accepted repetition on a coarser grid
  (linear) or a small population from its own seed (bilinear), each refined locally and
  started independently of the representative's optimum, so that a flat valley shows as a
  spread: their spread and correlations. A local (Hessian) covariance is stored beside it.
* **Posterior** (``[identify] posterior``): MCMC of the coordinates on the
  identification trial (:mod:`.posterior`): 90 % intervals and not-identifiable flags.

Every unit of work (grid chunk, restart, polish, repetition) is a picklable callable run
through the mapper, so any scheduler gives the same result.
"""

from __future__ import annotations

import dataclasses
import math
import time as _time
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from ...config import IdentifyConfig
from ...errors import ModelError
from ...parallel import INPROCESS
from .cost import KernelCost, rss_across, scalar_cost
from .lockstep import refine_together
from .posterior import parameter_posterior
from .search import (Mapper, OnProgress, PopulationRun, RefineResult, distinct_best,
                     grid_search, map_progress, population_search, refine)
from .space import ParameterSpace, at_bounds, grid_axis, space_of
from .uncertainty import local_curvature, spread

MODELS = ("linear", "bilinear")
#: Relative convergence tolerance of the differential-evolution restarts.
DE_TOL = 1e-8
#: Simulated time after first contact for the fitted curves and x_max/v_max, s.
SIM_DURATION_S = 0.03
#: Spacing of the stored dense fitted curve, s.
CURVE_STEP_S = 1e-4
#: A repetition whose own optimum costs more than this fraction above the representative's
#: optimum evaluated on the repetition's data was not searched to its minimum (the local
#: refinement's own tolerance leaves ~1e-6).
ABOVE_REFERENCE_REL = 1e-3
#: Polish starts of a bilinear restart differ from each other by more than this fraction
#: of a coordinate's range in at least one coordinate (:func:`.search.distinct_best`).
POLISH_SEPARATION = 0.15


@dataclass(frozen=True)
class MeasuredTrial:
    """The measured samples of one trial entering eq. 7.

    Attributes
    ----------
    trial_id : str
    impact_time : float
        Screen's impact instant on the recording's clock, s.
    drop_height : float
        m.
    sample_times : ndarray
        Sample instants after the impact, relative to it, s.
    measured : ndarray
        Tared plate force at those instants, N.
    tare : float
        The subtracted tare level, N.
    noise_sd : float
        Standard deviation of the tare stretch, N (NaN if too short).
    """

    trial_id: str
    impact_time: float
    drop_height: float
    sample_times: np.ndarray
    measured: np.ndarray
    tare: float
    noise_sd: float


@dataclass(frozen=True)
class Problem:
    """Everything one identification needs.

    Attributes
    ----------
    test : str
        The identification test.
    representative : MeasuredTrial
    repetitions : tuple of MeasuredTrial
        Every accepted trial of the test (empty if repetitions are off).
    dummy_mass : float
        kg.
    surface : mapping
        The plate's kernel ``surface_*`` parameters (SI).
    linear : mapping or None
        The stored linear result (bilinear only: ``x_max``, ``v_max``, ``parameters``).
    """

    test: str
    representative: MeasuredTrial
    repetitions: tuple[MeasuredTrial, ...]
    dummy_mass: float
    surface: Mapping[str, float]
    linear: Mapping[str, Any] | None


# --------------------------------------------------------------------------- building blocks
def cost_for(trial: MeasuredTrial, /, *, body: str, surface: Mapping[str, float],
             config: IdentifyConfig) -> KernelCost:
    """Eq. 7 of ``trial`` for ``body`` on the plate, with the impact velocity sqrt(2 g h)."""
    v = math.sqrt(2.0 * config.g * trial.drop_height)
    return KernelCost(body, dict(surface), v, config.dt, config.coupling,
                      np.asarray(trial.sample_times), np.asarray(trial.measured), 0.0,
                      config.g, exact=config.exact_cost)


def linear_axes(config: IdentifyConfig, /, *, coarse: bool) -> tuple[np.ndarray, ...]:
    """The linear grid's axes: the fine grid, or the repetitions' coarse one."""
    ms, fs, zs = ((config.rep_mass_step_frac, config.rep_freq_step_hz, config.rep_zeta_step)
                  if coarse else (config.mass_step_frac, config.freq_step_hz,
                                  config.zeta_step))
    return (grid_axis(*config.mass_range_frac, ms), grid_axis(*config.freq_range_hz, fs),
            grid_axis(*config.zeta_range, zs))


def refine_both(space: ParameterSpace, x0: np.ndarray, cost: KernelCost, /, *,
                config: IdentifyConfig) -> tuple[RefineResult, RefineResult]:
    """Refinement without and with a fitted impact-time shift (bounded by the config)."""
    plain = refine(space, x0, scalar_cost(cost, space, with_offset=False))
    b = config.time_offset_bound_s
    shifted = refine(space, plain.x, scalar_cost(cost, space, with_offset=True),
                     extra_bounds=[(-b, b)], extra_x0=[0.0])
    return plain, shifted


@dataclass(frozen=True)
class LinearRepetition:
    """Coarse grid + refinement of one repetition (a unit of work).

    The grid does not depend on the representative's optimum: the start is independent.
    ``reference`` (the representative's optimum) is only evaluated on this repetition's
    data (``cost_at_reference``), never searched from. With ``refine=False`` the unit
    stops after the grid (``start``: its optimum), for :func:`refine_repetitions`.
    """

    trial: MeasuredTrial
    surface: Mapping[str, float]
    dummy_mass: float
    config: IdentifyConfig
    reference: tuple[float, ...] = ()
    refine: bool = True

    def space_and_cost(self) -> tuple[ParameterSpace, KernelCost]:
        """The search space and this repetition's eq. 7 (what its refinement uses)."""
        return (space_of(self.config, "linear", dummy_mass=self.dummy_mass),
                cost_for(self.trial, body="linear", surface=self.surface,
                         config=self.config))

    def __call__(self) -> dict[str, Any]:
        c = self.config
        space, cost = self.space_and_cost()
        g = grid_search(space, linear_axes(c, coarse=True), cost, chunk=c.chunk_size)
        start = {"trial": self.trial.trial_id, "start": g.best_x, "grid_cost": g.best_cost,
                 "cost_at_reference": _cost_at(cost, space, self.reference)}
        return _refined(start, space, cost) if self.refine else start


@dataclass(frozen=True)
class BilinearRepetition:
    """Independent small population + refinement of one repetition (a unit of work).

    The population is drawn from its own ``seed`` alone (scipy's Sobol initialisation),
    never seeded with the representative's optimum, so that repetitions landing apart in
    a flat valley show as a spread. ``reference`` (the representative's optimum) is only
    evaluated on this repetition's data (``cost_at_reference``): a repetition whose own
    optimum costs more than that was not searched to its minimum. With ``refine=False``
    the unit stops after the population, for :func:`refine_repetitions`.
    """

    trial: MeasuredTrial
    surface: Mapping[str, float]
    space: ParameterSpace
    config: IdentifyConfig
    seed: int
    reference: tuple[float, ...] = ()
    refine: bool = True

    def space_and_cost(self) -> tuple[ParameterSpace, KernelCost]:
        """The search space and this repetition's eq. 7 (what its refinement uses)."""
        return self.space, cost_for(self.trial, body="bilinear", surface=self.surface,
                                    config=self.config)

    def __call__(self) -> dict[str, Any]:
        c = self.config
        space, cost = self.space_and_cost()
        runs = population_search(space, cost, seeds=[self.seed],
                                 popsize=c.rep_bilinear_popsize,
                                 maxiter=c.rep_bilinear_maxiter, tol=DE_TOL)
        start = {"trial": self.trial.trial_id, "start": runs[0]["x"],
                 "population_cost": runs[0]["cost"],
                 "cost_at_reference": _cost_at(cost, space, self.reference)}
        return _refined(start, space, cost) if self.refine else start


Repetition = LinearRepetition | BilinearRepetition


def _refined(start: dict[str, Any], space: ParameterSpace, cost: KernelCost, /,
             r: RefineResult | None = None) -> dict[str, Any]:
    """A repetition's result: its start refined (``r``, or :func:`refine` here)."""
    if r is None:
        r = refine(space, start["start"], scalar_cost(cost, space, with_offset=False))
    out = {k: v for k, v in start.items() if k != "start"}
    out.update(x=r.x, cost=r.cost)
    return out


def refine_each(space: ParameterSpace, starts: Sequence[np.ndarray],
                costs: Sequence[KernelCost], /) -> list[RefineResult]:
    """:func:`refine` of ``starts[i]`` on ``costs[i]`` (each search on its own trial).

    When every cost is exact and unshifted the searches run side by side
    (:func:`~.lockstep.refine_together` on :func:`~.cost.rss_across`: one kernel call a
    round instead of one a step); the results are the ones refining one at a time gives
    (same values, same steps)."""
    if costs and all(cst.exact and cst.offset == 0.0 and len(cst.sample_times) >= 2
                     for cst in costs):
        across = rss_across(costs)
        return refine_together(space, starts,
                               lambda which, X: across(which, space.to_kernel(X)))
    return [refine(space, x0, scalar_cost(cst, space, with_offset=False))
            for x0, cst in zip(starts, costs)]


def refine_repetitions(tasks: Sequence[Repetition], starts: Sequence[dict[str, Any]], /
                       ) -> list[dict[str, Any]]:
    """The repetitions' refinements (:func:`refine_each`) from the ``starts`` their units
    returned with ``refine=False``: the results the units return refining alone."""
    pairs = [t.space_and_cost() for t in tasks]
    if not pairs:
        return []
    space = pairs[0][0]          # every repetition's: one config, one dummy
    costs = [cst for _, cst in pairs]
    done = refine_each(space, [s["start"] for s in starts], costs)
    return [_refined(s, space, cst, r) for s, cst, r in zip(starts, costs, done)]


def _cost_at(cost: KernelCost, space: ParameterSpace, x: tuple[float, ...], /) -> float:
    """Eq. 7 of ``cost`` at one coordinate vector (NaN for an empty one), N^2."""
    if not x:
        return float("nan")
    return float(cost(space.to_kernel(np.asarray(x, dtype=float)[None, :]))[0])


@dataclass(frozen=True)
class Polish:
    """Nelder-Mead from each of several starts, the best kept (a unit of work).

    Returns the best :class:`RefineResult` (its ``n_evaluations``: every start's) and the
    polished cost of each start (N^2), in the order of ``starts``.
    """

    space: ParameterSpace
    cost: KernelCost
    starts: tuple[tuple[float, ...], ...]

    def __call__(self) -> tuple[RefineResult, list[float]]:
        f = scalar_cost(self.cost, self.space, with_offset=False)
        done = [refine(self.space, np.asarray(x), f) for x in self.starts]
        best = min(done, key=lambda r: r.cost)   # the first on ties
        n = sum(r.n_evaluations for r in done)
        return (RefineResult(best.x, best.cost, n, best.success, best.message, best.offset),
                [float(r.cost) for r in done])


def call(task: Any) -> Any:
    """Run a unit of work (module-level, so that it pickles)."""
    return task()


def make_body(model: str, si: Mapping[str, float], /) -> Any:
    """A :mod:`pipeline.model.bodies` object from SI kernel parameters."""
    from .. import bodies

    if model == "linear":
        return bodies.LinearBody(si["mass"], si["stiffness"], si["damping"])
    return bodies.BilinearBody(si["mass"], si["stiffness"], si["damping"], si["x_bl"],
                               si["v_bl"], si["alpha_k"], si["alpha_c"])


def make_plate(surface: Mapping[str, float], /) -> Any:
    """The SDOF plate of :mod:`pipeline.model.surfaces` from its ``surface_*`` values."""
    from .. import surfaces

    return surfaces.SDOFSurface(surface["surface_mass"], surface["surface_stiffness"],
                                surface["surface_damping"])


def relative_maxima(body: Any, surface: Any, /, *, impact_velocity: float, dt: float,
                    coupling: str, duration: float, g: float) -> tuple[float, float, Any]:
    """x_max (m) and v_max (m/s): peak |x_child - x_plate| and |v_child - v_plate| in contact.

    Simulated with the single-path engine; these define the bilinear break-point ranges.

    Returns
    -------
    x_max, v_max : float
    result : pipeline.model.simulate.SimulationResult

    Raises
    ------
    ModelError
        If the model never touches the plate.
    """
    from ..simulate import simulate

    res = simulate(body, surface, impact_velocity=impact_velocity, dt=dt,
                   duration=duration, coupling=coupling, g=g)
    contact = np.asarray(res.contact, dtype=bool)
    rel_x = np.abs(np.asarray(res.x_child) - np.asarray(res.x_surface))[contact]
    rel_v = np.abs(np.asarray(res.v_child) - np.asarray(res.v_surface))[contact]
    if rel_x.size == 0:
        raise ModelError("linear model never in contact: cannot define x_max, v_max")
    return float(rel_x.max()), float(rel_v.max()), res


def fitted_curve(model: str, si: Mapping[str, float], surface: Mapping[str, float], /, *,
                 impact_velocity: float, dt: float, coupling: str, duration: float,
                 sample_times: np.ndarray, g: float,
                 step: float = CURVE_STEP_S) -> dict[str, np.ndarray]:
    """Single-path simulation of the fitted model: dense curve and values at the samples.

    Parameters
    ----------
    model : {'linear', 'bilinear'}
    si : mapping
        SI body parameters (``mass`` kg, ``stiffness`` N/m, ``damping`` N*s/m, ...).
    surface : mapping
        The plate's ``surface_*`` parameters.
    impact_velocity : float
        m/s.
    dt, duration : float
        Time step and simulated time after first contact, s.
    coupling : str
    sample_times : ndarray
        Instants after first contact where the plate force is interpolated, s.
    g : float
        m/s^2.
    step : float
        Spacing of the returned dense curve, s.

    Returns
    -------
    dict
        ``t`` (s), ``plate_force``, ``child_force`` (N, every ``step``), ``at_samples`` (N).
    """
    from ..simulate import simulate

    res = simulate(make_body(model, si), make_plate(surface), impact_velocity=impact_velocity,
                   dt=dt, duration=duration, coupling=coupling, g=g)
    t = np.asarray(res.t)
    pf = np.asarray(res.plate_force)
    stride = max(1, int(round(step / dt)))
    return {"t": t[::stride], "plate_force": pf[::stride],
            "child_force": np.asarray(res.child_force)[::stride],
            "at_samples": np.interp(sample_times, t, pf)}


# --------------------------------------------------------------------------- the solution
def posterior_settings(config: IdentifyConfig, /) -> dict[str, Any]:
    """Sampler settings of :func:`.posterior.parameter_posterior`: ``[identify] posterior_*``."""
    c = config
    return {"walkers": c.posterior_walkers, "steps": c.posterior_steps,
            "burn_in": c.posterior_burn_in, "thin": c.posterior_thin,
            "seed": c.posterior_seed, "level": c.posterior_level}


def progress_units(problem: Problem, /, *, config: IdentifyConfig, model: str) -> int:
    """How many units of work :func:`identify_problem` reports through ``on_progress``.

    Linear: one per grid chunk, one for the refinement, one per repetition. Bilinear:
    one per restart, one per polish, one for the refinement, one per repetition. Both:
    one for the posterior (``[identify] posterior``).
    """
    c = config
    reps = len(problem.repetitions) + (1 if c.posterior else 0)
    if model == "linear":
        n = int(np.prod([len(a) for a in linear_axes(c, coarse=False)]))
        return -(-n // max(int(c.chunk_size), 1)) + 1 + reps
    return 2 * int(c.bilinear_restarts) + 1 + reps


def identify_problem(problem: Problem, /, *, config: IdentifyConfig, model: str,
                     mapper: Mapper = INPROCESS,
                     on_progress: OnProgress | None = None) -> dict[str, Any]:
    """Run the identification of ``model`` on a problem; return the result dict.

    Parameters
    ----------
    problem : Problem
    config : IdentifyConfig, keyword-only
    model : {'linear', 'bilinear'}, keyword-only
    mapper : keyword-only
        Runs the units of work (a :class:`pipeline.parallel.Mapper`; default in this process);
        the result does not depend on it.
    on_progress : callable, optional, keyword-only
        ``on_progress(done, total)`` as the units of :func:`progress_units` finish (grid
        chunks, restarts, polishes, the refinement, repetitions); the result does not
        depend on it.

    Returns
    -------
    dict
        What the identify stage stores under ``/identify/<model>`` (see
        ``schemas/identify_validate.schema.json``).

    Raises
    ------
    ModelError
        For an unknown model, invalid ranges, or a bilinear problem without the linear
        result.
    """
    if model not in MODELS:
        raise ModelError(f"unknown model {model!r}: expected 'linear' or 'bilinear'",
                         field="model")
    t0 = _time.perf_counter()
    rep = problem.representative
    c = config
    out: dict[str, Any] = {"model": model, "test": problem.test,
                           "trial": rep.trial_id, "impact_time_s": rep.impact_time,
                           "drop_height_m": rep.drop_height,
                           "impact_velocity": math.sqrt(2 * c.g * rep.drop_height),
                           "dummy_mass_kg": problem.dummy_mass, "dt": c.dt,
                           "coupling": c.coupling, "window_s": c.window_s,
                           "n_samples": int(len(rep.sample_times)), "tare_n": rep.tare}
    cost = cost_for(rep, body=model, surface=problem.surface, config=c)
    total = progress_units(problem, config=c, model=model)
    done = 0
    if model == "linear":
        space = space_of(c, "linear", dummy_mass=problem.dummy_mass)
        axes = linear_axes(c, coarse=False)
        g = grid_search(space, axes, cost, chunk=c.chunk_size, mapper=mapper,
                        on_progress=on_progress, total=total)
        done = total - 1 - len(problem.repetitions) - (1 if c.posterior else 0)
        out["grid"] = {"best_x": g.best_x, "best_cost": g.best_cost,
                       "n_evaluations": g.n_evaluations,
                       "seconds": _time.perf_counter() - t0,
                       "shape": [len(a) for a in axes],
                       "steps": [c.mass_step_frac, c.freq_step_hz, c.zeta_step],
                       **{f"axis_{n}": a for n, a in zip(space.names, axes)},
                       **{f"profile_{n}": p for n, p in zip(space.names, g.profiles())}}
        x_start = g.best_x
        others: list[tuple[np.ndarray, float]] = []   # one optimum: the grid's
    else:
        lin = problem.linear
        if lin is None:
            raise ModelError("bilinear identification needs the linear result",
                             field="identify/linear")
        x_max, v_max = float(lin["x_max"]), float(lin["v_max"])
        space = space_of(c, "bilinear", dummy_mass=problem.dummy_mass, x_max=x_max,
                         v_max=v_max)
        lp = lin["parameters"]
        nested = (lp["mass_frac"], lp["freq_hz"], lp["zeta"], 0.5, 0.5, 1.0, 1.0)
        seeds = [c.seed + i for i in range(c.bilinear_restarts)]
        gens = min(c.bilinear_generations, c.bilinear_maxiter)
        tasks = [PopulationRun(space, cost, s, c.bilinear_popsize, gens,
                               DE_TOL, (tuple(float(v) for v in nested),) if i == 0
                               else ()) for i, s in enumerate(seeds)]
        runs = map_progress(mapper, call, tasks, on_progress=on_progress, total=total)
        done = len(runs)
        # Polish every restart locally too, from the best distinct members of its last
        # generation (the basin a restart ends in is settled within a few tens of
        # generations; its best member alone may sit in a worse basin than its runner-
        # up): agreement of the *refined* optima is the evidence of globality.
        starts = [distinct_best(r["population"], r["population_costs"], space.lower,
                                space.upper, k=c.bilinear_polish_starts,
                                separation=POLISH_SEPARATION) for r in runs]
        polished = map_progress(
            mapper, call, [Polish(space, cost, tuple(tuple(map(float, x)) for x in st))
                           for st in starts], on_progress=on_progress, done=done, total=total)
        done += len(polished)
        for r, (pr, pcosts) in zip(runs, polished):
            r["x_raw"], r["cost_raw"] = r["x"], r["cost"]
            r["x"], r["cost"] = pr.x, pr.cost
            r["polish_costs"], r["n_polish_evaluations"] = pcosts, pr.n_evaluations
        best = min(range(len(runs)), key=lambda i: (runs[i]["cost"], i))
        xs = np.array([r["x"] for r in runs])
        costs = np.array([r["cost"] for r in runs])
        scaled = (xs - space.lower) / (space.upper - space.lower)
        out["global"] = {
            "restarts": [{"seed": r["seed"], "cost": r["cost"], "cost_de": r["cost_raw"],
                          "x": dict(zip(space.names, map(float, r["x"]))),
                          "x_de": dict(zip(space.names, map(float, r["x_raw"]))),
                          "n_evaluations": r["n_evaluations"],
                          "n_generations": r["n_generations"], "converged": r["converged"],
                          "polish_costs": r["polish_costs"],
                          "n_polish_evaluations": r["n_polish_evaluations"],
                          "seeded_with_linear": i == 0} for i, r in enumerate(runs)],
            "best_restart": int(best),
            "cost_spread_rel": float((costs.max() - costs.min()) / costs.min())
            if costs.min() > 0 else float("nan"),
            "max_param_spread_scaled": float(np.max(scaled.max(0) - scaled.min(0))),
            "n_evaluations": int(sum(r["n_evaluations"] for r in runs)),
            "n_polish_evaluations": int(sum(r["n_polish_evaluations"] for r in runs)),
            "seconds": _time.perf_counter() - t0}
        out["x_max"], out["v_max"] = x_max, v_max
        x_start = runs[best]["x"]
        # the polished restarts start walkers too: an ensemble spanning the valley at once
        others = [(r["x"], r["cost"]) for r in runs]
    plain, shifted = refine_both(space, x_start, cost, config=c)
    chosen = shifted if c.fit_time_offset else plain
    out["parameters"] = space.as_dict(chosen.x)
    out["cost"] = chosen.cost
    out["time_offset_s"] = chosen.offset if c.fit_time_offset else 0.0
    out["time_offset_fitted"] = bool(c.fit_time_offset)
    # Evidence for model adequacy: residual per sample against the pre-impact noise, and
    # parameters (or the fitted shift) pinned at a search bound.
    out["rms_residual_n"] = math.sqrt(chosen.cost / max(len(rep.sample_times), 1))
    out["noise_sd_n"] = rep.noise_sd
    out["at_bounds"] = at_bounds(space, chosen.x)
    out["offset_at_bound"] = bool(abs(shifted.offset) > 0.995 * c.time_offset_bound_s)
    out["refine"] = {"n_evaluations": plain.n_evaluations, "success": plain.success,
                     "start_cost": float(cost(space.to_kernel(x_start[None, :]))[0])}
    out["offset_study"] = {
        "offset_s": shifted.offset, "cost_with_offset": shifted.cost,
        "cost_without_offset": plain.cost,
        "cost_reduction_pct": 100.0 * (plain.cost - shifted.cost) / plain.cost
        if plain.cost > 0 else 0.0,
        "parameters_with_offset": dict(zip(space.names, map(float, shifted.x))),
        "parameters_without_offset": dict(zip(space.names, map(float, plain.x)))}
    si = space.to_kernel(chosen.x[None, :])
    si = {k: float(v[0]) for k, v in si.items()}
    st = np.asarray(rep.sample_times) + out["time_offset_s"]
    curve = fitted_curve(model, si, problem.surface, impact_velocity=out["impact_velocity"],
                         dt=c.dt, coupling=c.coupling, duration=SIM_DURATION_S,
                         sample_times=st, g=c.g)
    chosen_cost = cost.with_offset(out["time_offset_s"])
    at = np.asarray(chosen_cost.samples(space.to_kernel(chosen.x[None, :]))[0])
    out["fit"] = {"sample_times": np.asarray(rep.sample_times), "measured": rep.measured,
                  "model": at, "residual": rep.measured - at,
                  "curve_t": curve["t"], "curve_plate_force": curve["plate_force"],
                  "curve_child_force": curve["child_force"],
                  "rss_single_path": float(np.sum((rep.measured - curve["at_samples"]) ** 2))}
    if model == "linear":
        x_max, v_max, _ = relative_maxima(make_body("linear", si), make_plate(problem.surface),
                                          impact_velocity=out["impact_velocity"], dt=c.dt,
                                          coupling=c.coupling, duration=SIM_DURATION_S,
                                          g=c.g)
        out["x_max"], out["v_max"] = x_max, v_max
    # Local (Hessian) covariance at the optimum: a second opinion on the uncertainty.
    out["local"] = local_curvature(scalar_cost(cost, space, with_offset=False), chosen.x,
                                   n_samples=len(rep.sample_times))
    done += 1
    if on_progress is not None:
        on_progress(done, total)
    # Posterior (MCMC) of the coordinates on the identification trial, the impact-time
    # shift held at its chosen value: the intervals and the not-identifiable flags.
    if c.posterior:
        out["posterior"] = parameter_posterior(
            lambda x: chosen_cost(space.to_kernel(x)), space.names, space.lower, space.upper,
            chosen.x, rss_min=chosen.cost, n_samples=len(rep.sample_times),
            tare_sd=rep.noise_sd, hessian=out["local"]["hessian"],
            settings=posterior_settings(c), other_starts=others)
        done += 1
        if on_progress is not None:
            on_progress(done, total)
    # Repetitions: spread and correlations.
    if problem.repetitions:
        ref = tuple(float(v) for v in chosen.x)
        if model == "linear":
            tasks = [LinearRepetition(t, dict(problem.surface), problem.dummy_mass, c, ref)
                     for t in problem.repetitions]
        else:
            tasks = [BilinearRepetition(t, dict(problem.surface), space, c, c.seed + 1000 + i,
                                        ref) for i, t in enumerate(problem.repetitions)]
        # in this process (and exact), the refinements run side by side after the units'
        # grids or populations: the same results, far fewer kernel calls
        together = c.exact_cost and getattr(mapper, "kind", None) == "inprocess"
        if together:
            tasks = [dataclasses.replace(t, refine=False) for t in tasks]
        reps = map_progress(mapper, call, tasks, on_progress=on_progress, done=done,
                            total=total)
        if together:
            reps = refine_repetitions(tasks, reps)
        xs = np.array([r["x"] for r in reps])
        costs = np.array([r["cost"] for r in reps])
        at_ref = np.array([r["cost_at_reference"] for r in reps])
        out["repetitions"] = {"trials": [r["trial"] for r in reps], "x": xs,
                              "cost": costs, "cost_at_representative_optimum": at_ref,
                              # own optimum above the representative's: search not converged
                              "n_above_representative_optimum":
                                  int(np.sum(costs > at_ref * (1 + ABOVE_REFERENCE_REL))),
                              "method": ("coarse grid %g/%g Hz/%g then Nelder-Mead" %
                                         (c.rep_mass_step_frac, c.rep_freq_step_hz,
                                          c.rep_zeta_step)) if model == "linear" else
                              ("DE popsize %d x %d gens from its own seed (independent of "
                               "the representative's optimum), then Nelder-Mead" %
                               (c.rep_bilinear_popsize, c.rep_bilinear_maxiter))}
        out["uncertainty"] = spread(xs, space.names) if len(xs) else {}
    out["names"] = list(space.names)
    out["seconds"] = _time.perf_counter() - t0
    return out

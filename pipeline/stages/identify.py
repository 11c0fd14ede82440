"""identify: the child model's parameters from the identification test (paper §4, eq. 7).

What it does
------------
* **Cost** (eq. 7): the residual sum of squares (N^2) between the measured vertical plate
  force, tared by the mean of a pre-impact stretch, and the model's (tared) plate force at
  the measured samples in the first ``window_s`` (10 ms, i.e. ten 1 kHz samples) after the
  impact start. The model is evaluated *exactly* at the sample instants: with the screen
  stage's sub-sample impact time ``t_imp`` the kernel is given
  ``sample_times = t_k - t_imp``. By default the impact time is not fitted; with
  ``fit_time_offset`` the local refinement also fits a shift ``tau`` (model time
  ``t_k - t_imp + tau``, bounded by ``time_offset_bound_s``). The refinement *with* the
  shift is always run too and its effect stored under ``offset_study``.
* **Linear child**: exhaustive grid over mass (fractions of the dummy mass), natural
  frequency and damping ratio on the batched kernel (default 1 %, 1 Hz, 1 %: 76 x 196 x 70 =
  1,042,720 simulations), then a bounded Nelder-Mead refinement from the grid optimum.
* **Bilinear child**: the paper's seven parameters. x_bl and v_bl are searched as fractions
  of ``x_max`` and ``v_max``: the largest |relative displacement| (m) and |relative
  velocity| (m/s) between the child and plate DOFs while in contact, simulated with the
  *identified linear model* at the identification test (so ``identify --model linear``
  must run first). Global search: ``bilinear_restarts`` independent differential-evolution
  runs with vectorised evaluation of whole generations on the kernel (the first seeded
  with the linear optimum nested in the bilinear space, alpha_k = alpha_c = 1, the others
  purely random), then Nelder-Mead from the best. The spread of the restarts' best costs
  and parameters is stored as the evidence of globality.
* **Repetitions**: the same identification on every accepted repetition of the test, on a
  coarser grid (linear: ``rep_*_step``) or a smaller population seeded with the
  representative's optimum (bilinear), each refined locally. Their spread is the
  parameters' uncertainty; their Pearson correlations are the parameter correlations. A
  local (Hessian) covariance at the representative optimum is stored beside it.
* **Distribution**: ``scheduler='local'`` (a dask LocalCluster) or ``'tcp://host:port'``
  runs the grid chunks, the restarts and the repetitions as dask tasks. The units of work
  are the same fixed chunks as in the single-machine run and are reduced in the same
  order, so the result is identical.

Results go to ``/identify/<model>``; the stage record is ``/stages/identify_<model>``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import threading
import time as _time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np

from .. import config as cfgmod
from ..config import IdentifyConfig
from ..errors import ArchiveError, ConfigError, ModelError
from ..io import archive as arc
from ..model import identification as ident
from ._common import hash_groups, skip_if_current

MODELS = ("linear", "bilinear")
_KERNEL_LOCK = threading.Lock()


# --------------------------------------------------------------------------- the cost on the kernel
@dataclass(frozen=True)
class KernelCost:
    """Eq. 7 on the batched kernel for one measured trial (picklable: runs on dask workers).

    Parameters
    ----------
    body : str
        'linear' or 'bilinear'.
    surface : dict
        The plate's ``surface_mass`` (kg), ``surface_stiffness`` (N/m), ``surface_damping``
        (N*s/m).
    impact_velocity : float
        sqrt(2 g h) in m/s.
    dt : float
        Kernel time step in s.
    coupling : str
        'staggered' or 'monolithic'.
    sample_times : ndarray
        Measured sample instants relative to first contact, in s.
    measured : ndarray
        Tared measured plate force at those instants, in N.
    offset : float
        Shift of the impact instant in s (model time = sample_times + offset).
    g : float
        Gravitational acceleration in m/s^2.
    """

    body: str
    surface: Mapping[str, float]
    impact_velocity: float
    dt: float
    coupling: str
    sample_times: np.ndarray
    measured: np.ndarray
    offset: float = 0.0
    g: float = 9.81

    def with_offset(self, offset: float, /) -> "KernelCost":
        return dataclasses.replace(self, offset=float(offset))

    def __call__(self, params: Mapping[str, np.ndarray], /) -> np.ndarray:
        return self.batch(params).rss

    def samples(self, params: Mapping[str, np.ndarray], /) -> np.ndarray:
        """The model's plate force at the sample instants, shape (n_sets, n_samples), N."""
        return self.batch(params, return_samples=True).samples

    def batch(self, params: Mapping[str, np.ndarray], /, *, return_samples: bool = False):
        """The kernel's :class:`~pipeline.model.kernel.BatchResult` for ``params``."""
        from ..model import kernel

        st = np.asarray(self.sample_times, dtype=float) + self.offset
        n = int(np.broadcast(*[np.asarray(v) for v in params.values()]).shape[0]) \
            if params else 1
        p = {k: np.broadcast_to(np.asarray(v, dtype=float), (n,)) for k, v in params.items()}
        p["impact_velocity"] = np.full(n, self.impact_velocity)
        for k, v in self.surface.items():
            p[k] = np.full(n, float(v))
        # Several threads of one process (a threaded dask worker) must not enter the
        # parallel kernel at once: numba's threading layers are not all re-entrant.
        # (Small batches run on one numba thread: kernel.SERIAL_BELOW.)
        with _KERNEL_LOCK:
            return kernel.simulate_batch(p, body=self.body, surface="plate",
                                         coupling=self.coupling, dt=self.dt,
                                         duration=float(st.max()) + 3 * self.dt,
                                         sample_times=st, measured=self.measured,
                                         return_samples=return_samples, g=self.g)


def _scalar_cost(cost: KernelCost, space: ident.ParameterSpace, *, with_offset: bool):
    """``f(x) -> float`` for the local refinement (x = body coords [+ offset])."""
    nd = len(space.names)

    def f(x: np.ndarray) -> float:
        c = cost.with_offset(float(x[nd])) if with_offset else cost
        return float(c(space.to_kernel(np.asarray(x[:nd])[None, :]))[0])

    return f


# --------------------------------------------------------------------------- scheduler
@contextlib.contextmanager
def mapper_for(scheduler: str | None, /) -> Iterator[tuple[ident.Mapper, str]]:
    """A mapper running units of work locally or on dask.distributed.

    Parameters
    ----------
    scheduler : str or None
        None: in this process. 'local': a dask LocalCluster (2 worker processes, 1 thread
        each). 'inprocess': a LocalCluster with one in-process worker (tests).
        'tcp://HOST:PORT': an existing scheduler.

    Raises
    ------
    ConfigError
        On any other value, or if the scheduler cannot be reached.
    """
    if scheduler is None or scheduler == "none":
        yield ident.local_map, "none"
        return
    from distributed import Client, LocalCluster

    if scheduler == "local":
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                               dashboard_address=None)
    elif scheduler == "inprocess":
        cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                               dashboard_address=None)
    elif scheduler.startswith("tcp://"):
        cluster = None
    else:
        raise ConfigError(f"unknown scheduler {scheduler!r}: expected 'local' or "
                          "'tcp://HOST:PORT'", field="scheduler")
    try:
        client = Client(cluster if cluster is not None else scheduler, timeout="20s")
    except OSError as exc:
        if cluster is not None:
            cluster.close()
        raise ConfigError(f"cannot reach dask scheduler {scheduler}: {exc}",
                          field="scheduler") from None

    def dmap(fn, items):
        futures = client.map(fn, list(items), pure=False)
        return client.gather(futures)

    try:
        yield dmap, scheduler
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# --------------------------------------------------------------------------- reading inputs
@dataclass(frozen=True)
class MeasuredTrial:
    trial_id: str
    impact_time: float
    drop_height: float
    sample_times: np.ndarray
    measured: np.ndarray
    tare: float
    noise_sd: float = float("nan")


def _json_attr(g: Any, name: str, default: Any = None) -> Any:
    if name in g.attrs:
        return g.attrs[name]
    if name + "__json" in g.attrs:
        return json.loads(g.attrs[name + "__json"])
    return default


def session_plate(meta: Mapping[str, Any], /, *, file: str = "") -> dict[str, float]:
    """The datasheet SDOF plate of the session as kernel surface parameters (SI).

    Raises
    ------
    ArchiveError
        If session.toml's ``[plate]`` lacks a field.
    """
    plate = meta.get("plate", {})
    try:
        m = float(plate["top_mass_kg"])
        f = float(plate["natural_frequency_hz"])
        z = float(plate["damping_ratio"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ArchiveError(f"session [plate] needs top_mass_kg, natural_frequency_hz, "
                           f"damping_ratio ({exc})", file=file, field="plate") from None
    k, c = ident.modal_to_physical(m, f, z)
    return {"surface_mass": m, "surface_stiffness": float(k), "surface_damping": float(c)}


def dummy_mass(meta: Mapping[str, Any], /, *, file: str = "") -> float:
    """session.toml ``[dummy] mass_kg`` in kg. Raises ArchiveError if absent."""
    try:
        m = float(meta["dummy"]["mass_kg"])
    except (KeyError, TypeError, ValueError):
        raise ArchiveError("session has no [dummy] mass_kg", file=file,
                           field="dummy.mass_kg") from None
    if not m > 0:
        raise ArchiveError(f"dummy mass must be positive, got {m}", file=file,
                           field="dummy.mass_kg")
    return m


def test_trials(f: Any, test: str, /) -> list[str]:
    """Ids of the ingested trials of ``test`` whose screen verdict is accepted."""
    out = []
    for tid in arc.trial_ids(f):
        g = f["trials"][tid]
        row = json.loads(g.attrs["manifest_row"])
        if str(row.get("test")) != test or "screen" not in g:
            continue
        if bool(g["screen"].attrs.get("accepted", False)):
            out.append(tid)
    return out


def measured_trial(f: Any, trial_id: str, /, *, impact_time: float, window: float,
                   baseline: float, guard: float) -> MeasuredTrial:
    """The cost samples of one trial (tared plate force after the impact).

    Raises
    ------
    ArchiveError
        If the trial or its plate force is unusable (message names the trial).
    """
    tr = arc.read_trial(f, trial_id)
    try:
        h = float(tr.info["manifest"]["drop_height_m"])
    except (KeyError, TypeError, ValueError):
        raise ArchiveError("manifest row has no drop_height_m", file=f.filename,
                           trial=trial_id, field="drop_height_m") from None
    try:
        st, meas, tare = ident.cost_samples(tr.plate.time, tr.plate["Fz"],
                                            impact_time=impact_time, window=window,
                                            baseline=baseline, guard=guard)
    except ModelError as exc:
        raise ArchiveError(exc.detail, file=f.filename, trial=trial_id, field="Fz") from None
    noise = ident.baseline_noise(tr.plate.time, tr.plate["Fz"], impact_time=impact_time,
                                 baseline=baseline, guard=guard)
    return MeasuredTrial(trial_id, float(impact_time), h, st, meas, tare, noise)


def _impact_time(f: Any, trial_id: str) -> float:
    g = f["trials"][trial_id]
    if "screen" not in g or "impact_time_s" not in g["screen"].attrs:
        raise ArchiveError("no screen impact_time_s (run `pipeline screen` first)",
                           file=f.filename, trial=trial_id, field="screen/impact_time_s")
    return float(g["screen"].attrs["impact_time_s"])


def inputs(f: Any, /, *, model: str = "linear",
           config: IdentifyConfig | None = None) -> list[str]:
    """Archive paths this stage reads for ``model`` (used for the input hash)."""
    config = config or IdentifyConfig()
    test = config.identification_test
    paths = ["session", f"tests/{test}/represent"]
    for tid in test_trials(f, test) if "trials" in f else []:
        paths += [f"trials/{tid}/screen", f"trials/{tid}/raw/plate"]
    if model == "bilinear":
        paths.append("identify/linear")
    return paths


@dataclass(frozen=True)
class Problem:
    test: str
    representative: MeasuredTrial
    repetitions: tuple[MeasuredTrial, ...]
    dummy_mass: float
    surface: Mapping[str, float]
    linear: Mapping[str, Any] | None


def load_problem(f: Any, /, *, config: IdentifyConfig, model: str) -> Problem:
    """Everything the identification needs, read from an open archive.

    Raises
    ------
    ArchiveError
        If a required stage has not run (names the missing group) or inputs are unusable.
    """
    meta = arc.session_meta(f)
    test = config.identification_test
    rep_path = f"tests/{test}/represent"
    if rep_path not in f:
        raise ArchiveError(f"no /{rep_path} (run `pipeline represent` first)",
                           file=f.filename, field=rep_path)
    rg = f[rep_path]
    rep_id = str(_json_attr(rg, "representative"))
    if "trials" not in f or rep_id not in f["trials"]:
        raise ArchiveError(f"representative trial {rep_id!r} of {test} not in archive",
                           file=f.filename, field=f"{rep_path}/representative")
    kw = dict(window=config.window_s, baseline=config.baseline_s,
              guard=config.baseline_guard_s)
    rep = measured_trial(f, rep_id, impact_time=_impact_time(f, rep_id), **kw)
    reps: list[MeasuredTrial] = []
    if config.repetitions:
        for tid in test_trials(f, test):
            reps.append(rep if tid == rep_id else
                        measured_trial(f, tid, impact_time=_impact_time(f, tid), **kw))
    linear = None
    if model == "bilinear":
        if "identify" not in f or "linear" not in f["identify"]:
            raise ArchiveError("bilinear identification needs /identify/linear (run "
                               "`pipeline identify --model linear` first)",
                               file=f.filename, field="identify/linear")
        linear = arc.read_dict(f["identify/linear"])
    return Problem(test, rep, tuple(reps), dummy_mass(meta, file=f.filename),
                   session_plate(meta, file=f.filename), linear)


# --------------------------------------------------------------------------- core search
def _cost_for(trial: MeasuredTrial, *, body: str, surface: Mapping[str, float],
              config: IdentifyConfig) -> KernelCost:
    v = math.sqrt(2.0 * config.g * trial.drop_height)
    return KernelCost(body, dict(surface), v, config.dt, config.coupling,
                      np.asarray(trial.sample_times), np.asarray(trial.measured), 0.0,
                      config.g)


def _linear_axes(config: IdentifyConfig, *, coarse: bool) -> tuple[np.ndarray, ...]:
    ms, fs, zs = ((config.rep_mass_step_frac, config.rep_freq_step_hz, config.rep_zeta_step)
                  if coarse else (config.mass_step_frac, config.freq_step_hz,
                                  config.zeta_step))
    return (ident.grid_axis(*config.mass_range_frac, ms),
            ident.grid_axis(*config.freq_range_hz, fs),
            ident.grid_axis(*config.zeta_range, zs))


def _refine_both(space: ident.ParameterSpace, x0: np.ndarray, cost: KernelCost, *,
                 config: IdentifyConfig) -> tuple[ident.RefineResult, ident.RefineResult]:
    """Refinement without and with a fitted impact-time shift."""
    plain = ident.refine(space, x0, _scalar_cost(cost, space, with_offset=False))
    b = config.time_offset_bound_s
    shifted = ident.refine(space, plain.x, _scalar_cost(cost, space, with_offset=True),
                           extra_bounds=[(-b, b)], extra_x0=[0.0])
    return plain, shifted


@dataclass(frozen=True)
class LinearRepetition:
    """Coarse grid + refinement of one repetition (a unit of work)."""

    trial: MeasuredTrial
    surface: Mapping[str, float]
    dummy_mass: float
    config: IdentifyConfig

    def __call__(self) -> dict[str, Any]:
        c = self.config
        space = ident.linear_space(dummy_mass=self.dummy_mass,
                                   mass_range_frac=c.mass_range_frac,
                                   freq_range_hz=c.freq_range_hz, zeta_range=c.zeta_range)
        cost = _cost_for(self.trial, body="linear", surface=self.surface, config=c)
        g = ident.grid_search(space, _linear_axes(c, coarse=True), cost, chunk=c.chunk_size)
        r = ident.refine(space, g.best_x, _scalar_cost(cost, space, with_offset=False))
        return {"trial": self.trial.trial_id, "x": r.x, "cost": r.cost,
                "grid_cost": g.best_cost}


@dataclass(frozen=True)
class BilinearRepetition:
    """Small seeded population + refinement of one repetition (a unit of work)."""

    trial: MeasuredTrial
    surface: Mapping[str, float]
    space: ident.ParameterSpace
    start: tuple[float, ...]
    config: IdentifyConfig
    seed: int

    def __call__(self) -> dict[str, Any]:
        c = self.config
        cost = _cost_for(self.trial, body="bilinear", surface=self.surface, config=c)
        runs = ident.population_search(self.space, cost, seeds=[self.seed],
                                       popsize=c.rep_bilinear_popsize,
                                       maxiter=c.rep_bilinear_maxiter,
                                       init_points=[self.start])
        r = ident.refine(self.space, runs[0]["x"],
                         _scalar_cost(cost, self.space, with_offset=False))
        return {"trial": self.trial.trial_id, "x": r.x, "cost": r.cost,
                "population_cost": runs[0]["cost"]}


def _call(task: Any) -> Any:
    return task()


@dataclass(frozen=True)
class _Polish:
    """Nelder-Mead from one start (a unit of work)."""

    space: ident.ParameterSpace
    cost: KernelCost
    start: tuple[float, ...]

    def __call__(self) -> ident.RefineResult:
        return ident.refine(self.space, np.asarray(self.start),
                            _scalar_cost(self.cost, self.space, with_offset=False))


def relative_maxima(body: Any, surface: Any, /, *, impact_velocity: float, dt: float,
                    coupling: str, duration: float = 0.03,
                    g: float = 9.81) -> tuple[float, float, Any]:
    """x_max (m) and v_max (m/s): peak |x_child - x_plate| and |v_child - v_plate| in contact.

    Simulated with the single-path engine; these define the bilinear break-point ranges.
    """
    from ..model.simulate import simulate

    res = simulate(body, surface, impact_velocity=impact_velocity, dt=dt,
                   duration=duration, coupling=coupling, g=g)
    contact = np.asarray(res.contact, dtype=bool)
    rel_x = np.abs(np.asarray(res.x_child) - np.asarray(res.x_surface))[contact]
    rel_v = np.abs(np.asarray(res.v_child) - np.asarray(res.v_surface))[contact]
    if rel_x.size == 0:
        raise ModelError("linear model never in contact: cannot define x_max, v_max")
    return float(rel_x.max()), float(rel_v.max()), res


def make_body(model: str, si: Mapping[str, float], /) -> Any:
    """A :mod:`pipeline.model.bodies` object from SI kernel parameters."""
    from ..model import bodies

    if model == "linear":
        return bodies.LinearBody(si["mass"], si["stiffness"], si["damping"])
    return bodies.BilinearBody(si["mass"], si["stiffness"], si["damping"], si["x_bl"],
                               si["v_bl"], si["alpha_k"], si["alpha_c"])


def make_plate(surface: Mapping[str, float], /) -> Any:
    from ..model import surfaces

    return surfaces.SDOFSurface(surface["surface_mass"], surface["surface_stiffness"],
                                surface["surface_damping"])


def fitted_curve(model: str, si: Mapping[str, float], surface: Mapping[str, float], /, *,
                 impact_velocity: float, dt: float, coupling: str, duration: float,
                 sample_times: np.ndarray, step: float = 1e-4,
                 g: float = 9.81) -> dict[str, np.ndarray]:
    """Single-path simulation of the fitted model: dense curve and values at the samples."""
    from ..model.simulate import simulate

    res = simulate(make_body(model, si), make_plate(surface), impact_velocity=impact_velocity,
                   dt=dt, duration=duration, coupling=coupling, g=g)
    t = np.asarray(res.t)
    pf = np.asarray(res.plate_force)
    stride = max(1, int(round(step / dt)))
    return {"t": t[::stride], "plate_force": pf[::stride],
            "child_force": np.asarray(res.child_force)[::stride],
            "at_samples": np.interp(sample_times, t, pf)}


def identify_problem(problem: Problem, /, *, config: IdentifyConfig, model: str,
                     mapper: ident.Mapper = ident.local_map) -> dict[str, Any]:
    """Run the identification of ``model`` on a loaded problem; return the result dict.

    Pure computation (no archive access): the stage and tests call it.
    """
    t0 = _time.perf_counter()
    rep = problem.representative
    c = config
    kw_ranges = dict(mass_range_frac=c.mass_range_frac, freq_range_hz=c.freq_range_hz,
                     zeta_range=c.zeta_range)
    out: dict[str, Any] = {"model": model, "test": problem.test,
                           "trial": rep.trial_id, "impact_time_s": rep.impact_time,
                           "drop_height_m": rep.drop_height,
                           "impact_velocity": math.sqrt(2 * c.g * rep.drop_height),
                           "dummy_mass_kg": problem.dummy_mass, "dt": c.dt,
                           "coupling": c.coupling, "window_s": c.window_s,
                           "n_samples": int(len(rep.sample_times)), "tare_n": rep.tare}
    cost = _cost_for(rep, body=model, surface=problem.surface, config=c)
    if model == "linear":
        space = ident.linear_space(dummy_mass=problem.dummy_mass, **kw_ranges)
        axes = _linear_axes(c, coarse=False)
        g = ident.grid_search(space, axes, cost, chunk=c.chunk_size, mapper=mapper)
        out["grid"] = {"best_x": g.best_x, "best_cost": g.best_cost,
                       "n_evaluations": g.n_evaluations,
                       "seconds": _time.perf_counter() - t0,
                       "shape": [len(a) for a in axes],
                       "steps": [c.mass_step_frac, c.freq_step_hz, c.zeta_step],
                       **{f"axis_{n}": a for n, a in zip(space.names, axes)},
                       **{f"profile_{n}": p for n, p in zip(space.names, g.profiles())}}
        x_start = g.best_x
    else:
        lin = problem.linear
        x_max, v_max = float(lin["x_max"]), float(lin["v_max"])
        space = ident.bilinear_space(dummy_mass=problem.dummy_mass, x_max=x_max, v_max=v_max,
                                     x_bl_range_frac=c.x_bl_range_frac,
                                     v_bl_range_frac=c.v_bl_range_frac,
                                     alpha_k_range=c.alpha_k_range,
                                     alpha_c_range=c.alpha_c_range, **kw_ranges)
        lp = lin["parameters"]
        nested = (lp["mass_frac"], lp["freq_hz"], lp["zeta"], 0.5, 0.5, 1.0, 1.0)
        seeds = [c.seed + i for i in range(c.bilinear_restarts)]
        runs = []
        tasks = [ident.PopulationRun(space, cost, s, c.bilinear_popsize, c.bilinear_maxiter,
                                     1e-8, (tuple(float(v) for v in nested),) if i == 0
                                     else ()) for i, s in enumerate(seeds)]
        runs = mapper(_call, tasks)
        # Polish every restart locally too: agreement of the *refined* optima is the
        # evidence of globality (raw DE costs also reflect how far each run converged).
        polished = mapper(_call, [_Polish(space, cost, tuple(map(float, r["x"])))
                                  for r in runs])
        for r, pr in zip(runs, polished):
            r["x_raw"], r["cost_raw"] = r["x"], r["cost"]
            r["x"], r["cost"] = pr.x, pr.cost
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
                          "seeded_with_linear": i == 0} for i, r in enumerate(runs)],
            "best_restart": int(best),
            "cost_spread_rel": float((costs.max() - costs.min()) / costs.min())
            if costs.min() > 0 else float("nan"),
            "max_param_spread_scaled": float(np.max(scaled.max(0) - scaled.min(0))),
            "n_evaluations": int(sum(r["n_evaluations"] for r in runs)),
            "seconds": _time.perf_counter() - t0}
        out["x_max"], out["v_max"] = x_max, v_max
        x_start = runs[best]["x"]
    plain, shifted = _refine_both(space, x_start, cost, config=c)
    chosen = shifted if c.fit_time_offset else plain
    out["parameters"] = space.as_dict(chosen.x)
    out["cost"] = chosen.cost
    out["time_offset_s"] = chosen.offset if c.fit_time_offset else 0.0
    out["time_offset_fitted"] = bool(c.fit_time_offset)
    # Evidence for model adequacy: residual per sample against the pre-impact noise, and
    # parameters (or the fitted shift) pinned at a search bound.
    out["rms_residual_n"] = math.sqrt(chosen.cost / max(len(rep.sample_times), 1))
    out["noise_sd_n"] = rep.noise_sd
    out["at_bounds"] = ident.at_bounds(space, chosen.x)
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
                         dt=c.dt, coupling=c.coupling, duration=0.03, sample_times=st, g=c.g)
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
                                          coupling=c.coupling, g=c.g)
        out["x_max"], out["v_max"] = x_max, v_max
    # Local (Hessian) covariance at the optimum: a second opinion on the uncertainty.
    out["local"] = ident.local_curvature(_scalar_cost(cost, space, with_offset=False),
                                         chosen.x, n_samples=len(rep.sample_times))
    # Repetitions: spread and correlations.
    if problem.repetitions:
        if model == "linear":
            tasks = [LinearRepetition(t, dict(problem.surface), problem.dummy_mass, c)
                     for t in problem.repetitions]
        else:
            tasks = [BilinearRepetition(t, dict(problem.surface), space,
                                        tuple(float(v) for v in chosen.x), c, c.seed + 1000 + i)
                     for i, t in enumerate(problem.repetitions)]
        reps = mapper(_call, tasks)
        xs = np.array([r["x"] for r in reps])
        out["repetitions"] = {"trials": [r["trial"] for r in reps], "x": xs,
                              "cost": np.array([r["cost"] for r in reps]),
                              "method": ("coarse grid %g/%g Hz/%g then Nelder-Mead" %
                                         (c.rep_mass_step_frac, c.rep_freq_step_hz,
                                          c.rep_zeta_step)) if model == "linear" else
                              ("DE popsize %d x %d gens seeded with the representative "
                               "optimum, then Nelder-Mead" % (c.rep_bilinear_popsize,
                                                              c.rep_bilinear_maxiter))}
        out["uncertainty"] = ident.spread(xs, space.names) if len(xs) else {}
    out["names"] = list(space.names)
    out["seconds"] = _time.perf_counter() - t0
    return out


# --------------------------------------------------------------------------- the stage
def _record_name(model: str) -> str:
    return f"identify_{model}"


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
        model: str = "linear", force: bool = False,
        scheduler: str | None = None) -> dict[str, Any]:
    """Identify ``model`` on the archive and store ``/identify/<model>``.

    Parameters
    ----------
    archive_path : path
        The session archive (after screen and represent).
    config : IdentifyConfig, keyword-only
    model : {'linear', 'bilinear'}, keyword-only
    force : bool, keyword-only
        Re-run even if inputs and config are unchanged.
    scheduler : str or None, keyword-only
        None (this process), 'local' or 'tcp://HOST:PORT' (dask.distributed). Not part
        of the stage's config hash: the result does not depend on it.

    Returns
    -------
    dict
        The summary (:func:`summary`).

    Raises
    ------
    ConfigError
        Unknown model, coupling, scheduler.
    ArchiveError
        Missing archive or a required earlier stage.
    """
    config = config or IdentifyConfig()
    _check(config, model)
    record_cfg = {**cfgmod.as_dict(config), "model": model}
    with arc.open_read(archive_path) as f:
        ih = hash_groups(f, inputs(f, model=model, config=config))
        if skip_if_current(f, _record_name(model), config=record_cfg, input_hash=ih,
                           force=force):
            return {**summary(archive_path, model=model), "skipped": True}
        problem = load_problem(f, config=config, model=model)
    with mapper_for(scheduler) as (mapper, sched_name):
        result = identify_problem(problem, config=config, model=model, mapper=mapper)
    result["scheduler"] = sched_name
    with arc.update(archive_path) as f:
        g = arc.replace_group(f.require_group("identify"), model)
        arc.write_dict(g, result)
        arc.write_stage_record(f, _record_name(model), config=record_cfg, input_hash=ih,
                               extra={"seconds": result["seconds"]})
    return {**summary(archive_path, model=model), "skipped": False}


def load_result(archive_path: str | Path, /, *, model: str) -> dict[str, Any]:
    """The stored ``/identify/<model>`` as a dict. Raises ArchiveError if absent."""
    with arc.open_read(archive_path) as f:
        if "identify" not in f or model not in f["identify"]:
            raise ArchiveError(f"no /identify/{model} (run `pipeline identify --model "
                               f"{model}` first)", file=str(archive_path),
                               field=f"identify/{model}")
        return arc.read_dict(f["identify"][model])


def summary(archive_path: str | Path, /, *, model: str = "linear") -> dict[str, Any]:
    """JSON-ready summary of ``/identify/<model>``."""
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

"""The sim-to-real gap diagnosis as pure computation (no I/O): fit, locate, rank, select.

Inputs are :class:`TrialData` (tared measured plate force at the sample instants, relative
to each trial's sub-sample impact instant, with the A/B/D instants of the peaks stage) and a
:class:`~pipeline.model.effects.ModelContext`; the stage ``pipeline.stages.diagnose`` builds
them from the archive. Everything here is SI (N, s, m, kg).

Settings come from the config only: :func:`settings` maps ``[diagnose]``
(``DiagnoseConfig``), ``[identify]`` (``g``) and the plate's sample rate to
:class:`Settings`, which has no defaults of its own; the ``[identify]`` search ranges reach
the models through :attr:`pipeline.model.effects.ModelContext.search`. Candidate fits run
on :func:`pipeline.parallel.mapper` (``jobs`` spawned processes).

Procedure (see also the README section "diagnose")
----------------------------------------------------
1. **Fit** a model (:class:`~pipeline.model.effects.ModelSpec`) on the identification data
   (the identification test's representative trial and its nearest repetitions): residual
   sum of squares between the measured and simulated plate force at the samples in
   ``(0, fit_window]`` after impact, the model shifted by one fitted nuisance
   ``time_shift_s`` against the detected impact instants;
   a global search (differential evolution, :func:`pipeline.model.identification.
   population_search`, seeded with the previous model's optimum nested in the augmented
   space) and a bounded Nelder-Mead refinement (:func:`pipeline.model.identification.
   refine`). Simulations run on the batched kernel.
2. **Locate** the gap of the baseline on every accepted trial: residual energy per phase,
   band and height, against the pre-impact noise floor; ISO/TS 18571-style scores; the
   Ljung-Box whiteness test (:mod:`pipeline.model.residuals`).
3. **Rank** every applicable registered effect: refit baseline + effect on the
   identification data, measure the gap on the *held-out* trials (other heights and
   repetitions, never the identification trial), the shrink, where it happened, AIC/BIC.
4. **Select** forward: add the best effect if the gap before it exceeds the calibrated
   held-out gap floor (:func:`heldout_floor`, :class:`pipeline.model.residuals.GapFloor`:
   what an exact baseline leaves on held-out repetitions), its held-out shrink is beyond
   what that floor explains (:func:`pipeline.model.residuals.shrink_threshold_floor`,
   ``z`` sigma), consistent over the held-out trials and at least ``min_shrink_pct``;
   re-identify and repeat. Each named effect gets a bootstrap confidence
   (:func:`selection_confidence`); a gap still above the floor at the end is stated
   (:func:`unexplained_gap`).
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, replace
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .. import parallel
from ..config import DiagnoseConfig, IdentifyConfig
from ..errors import ModelError
from ..trial import frozen
from . import effects as fx
from . import identification as ident
from . import residuals as res
from .identification.search import map_progress

# --------------------------------------------------------------------------- data


@dataclass(frozen=True)
class TrialData:
    """One accepted trial, ready for the model.

    Attributes
    ----------
    trial_id, test : str
    height : float
        Drop height in m (manifest ``drop_height_m``).
    t : ndarray
        Sample instants relative to the trial's impact instant (s), from ``-pre`` to the
        end of the evaluation window.
    measured : ndarray
        Tared vertical plate force at ``t`` (N, compression positive).
    t_A, t_B, t_D : float
        Impact start, main peak and end of restitution relative to the impact (s).
    noise : ndarray
        Tared pre-impact force (N): the noise floor's sample.
    """

    trial_id: str
    test: str
    height: float
    t: np.ndarray
    measured: np.ndarray
    t_A: float
    t_B: float
    t_D: float
    noise: np.ndarray
    head_speed: float = float("nan")
    """Head speed just before impact from the markers (m/s, downward positive; NaN if
    unknown): independent evidence on the impact velocity."""

    def __post_init__(self) -> None:
        # read-only copies: a Simulator keeps the rows it built from a trial's arrays
        for name in ("t", "measured", "noise"):
            object.__setattr__(self, name, frozen(getattr(self, name)))

    def mask(self, *, start: float, stop: float, after_contact: bool = False) -> np.ndarray:
        m = (self.t >= start - 1e-9) & (self.t <= stop + 1e-9)
        if after_contact:
            m &= self.t > 0.0
        return m


@dataclass(frozen=True)
class Settings:
    """Numerical settings of the diagnosis, built by :func:`settings` from the config.

    No defaults of its own: every value comes from ``[diagnose]`` (``DiagnoseConfig``),
    ``[identify]`` (``g``) or the recording (the plate's sample rate). Times in s.

    Attributes
    ----------
    fit_window, eval_window, pre : float
        ``fit_window_s``, ``eval_window_s``, ``pre_s`` (s).
    dt : float
        Kernel time step (s).
    coupling : str
    z, min_shrink_pct : float
    popsize, maxiter, refine_maxiter, seed, max_effects, max_population : int
    restarts : int
        Independent differential-evolution runs per fit (seeds ``seed + i``).
    confidence_resamples : int
        Bootstrap resamples of the held-out trials behind each named effect's confidence.
    de_tol : float
    g : float
        Gravitational acceleration (m/s^2), ``[identify] g``.
    rate : float
        The plate's sample rate (Hz): the Nyquist edge of the frequency bands and the
        time step ``1 / rate`` of the ISO/TS 18571 scores.
    max_shift : float
        ``max_shift_s`` (s).
    shift_step : float
        Step of the alignment search (s), :data:`SHIFT_STEP_S`.
    candidates : tuple of str
        Effects tried (empty: every registered one).
    jobs : int
        Worker processes fitting the candidates of a round in parallel.
    effect_modules : tuple of str
        User effect modules the worker processes import (they register themselves).
    """

    fit_window: float
    eval_window: float
    pre: float
    dt: float
    coupling: str
    z: float
    min_shrink_pct: float
    popsize: int
    maxiter: int
    refine_maxiter: int
    seed: int
    max_effects: int
    g: float
    rate: float
    max_shift: float
    shift_step: float
    candidates: tuple[str, ...]
    max_population: int
    restarts: int
    de_tol: float
    jobs: int
    effect_modules: tuple[str, ...]
    confidence_resamples: int


SHIFT_STEP_S = 5e-6
"""Step of the search for the best alignment shift of a model curve, in s."""


def settings(config: DiagnoseConfig, identify: IdentifyConfig, /, *,
             rate_hz: float) -> Settings:
    """The diagnosis' numerical settings: the one mapping from the config sections.

    Parameters
    ----------
    config : DiagnoseConfig
        The ``[diagnose]`` section.
    identify : IdentifyConfig
        The ``[identify]`` section (``g``; its search ranges reach the models through
        :attr:`pipeline.model.effects.ModelContext.search`).
    rate_hz : float, keyword-only
        The plate's sample rate of the trials, Hz.

    Raises
    ------
    ModelError
        If ``rate_hz`` is not a positive finite number.
    """
    rate = float(rate_hz)
    if not (math.isfinite(rate) and rate > 0):
        raise ModelError(f"plate sample rate must be positive, got {rate_hz!r}",
                         field="rate_hz")
    return Settings(fit_window=config.fit_window_s, eval_window=config.eval_window_s,
                    pre=config.pre_s, dt=config.dt, coupling=config.coupling, z=config.z,
                    min_shrink_pct=config.min_shrink_pct, popsize=config.popsize,
                    maxiter=config.maxiter, refine_maxiter=config.refine_maxiter,
                    seed=config.seed, max_effects=config.max_effects, g=identify.g,
                    rate=rate, max_shift=config.max_shift_s, shift_step=SHIFT_STEP_S,
                    candidates=tuple(config.candidates),
                    max_population=config.max_population, restarts=config.restarts,
                    de_tol=config.de_tol, jobs=config.jobs, effect_modules=tuple(config.effect_modules),
                    confidence_resamples=config.confidence_resamples)


# --------------------------------------------------------------------------- simulation
class Simulator:
    """Plate force of one model at measured samples, on the batched kernel.

    Parameters
    ----------
    spec : ModelSpec
    ctx : ModelContext
    settings : Settings
    """

    def __init__(self, spec: fx.ModelSpec, ctx: fx.ModelContext, settings: Settings):
        self.spec, self.ctx, self.settings = spec, ctx, settings
        self.flags = spec.flags()
        self.n_sims = 0
        self._layouts: dict[tuple, tuple] = {}
        self._columns = spec.columns(ctx)

    def _params(self, x: np.ndarray, heights: np.ndarray) -> dict[str, np.ndarray]:
        v = np.sqrt(2.0 * self.settings.g * np.asarray(heights, float))
        return self.spec.kernel_params(x, ctx=self.ctx, impact_velocity=v,
                                       columns=self._columns)

    @property
    def exact(self) -> bool:
        """Whether this model runs on the exact sampler (:mod:`pipeline.model.exact`,
        coupling 'exact'), else on the time-stepping kernel at ``dt``."""
        return self.settings.coupling == "exact"

    def rss(self, x: np.ndarray, trials: Sequence[TrialData], *, stop: float,
            shift: np.ndarray | None = None) -> np.ndarray:
        """Residual sum of squares (N^2) over the samples in (0, stop] of all ``trials``,
        one value per row of ``x``; the model is evaluated at ``t + shift + lag`` (s, one
        shift per row; ``lag`` the model's :meth:`ModelSpec.lag`), at ``t`` if ``shift``
        is None. Unstable or failed sets cost +inf.

        Exact sampler: one call for every (trial, row), each sampled exactly at its
        shifted instants. Kernel: one call for all (trial, row) pairs, recorded on the step grid
        and interpolated linearly at the shifted instants (the kernel's own sampling).
        """
        from . import exact, kernel

        x = np.atleast_2d(x)
        nx = x.shape[0]
        # the nuisance shift is counted from the model's own lag (ModelSpec.lag)
        tau = np.zeros(nx) if shift is None else (
            np.broadcast_to(np.asarray(shift, float), (nx,))
            + self.spec.lag(x, ctx=self.ctx, columns=self._columns))
        self.n_sims += nx * len(trials)
        if self.exact:
            rows, meas1, nk1, heights = self._exact_layout(trials, stop)
            # one call for every (trial, row), trial-major
            st = (rows[:, None, :] + tau[None, :, None]).reshape(-1, rows.shape[1])
            meas = np.repeat(meas1, nx, axis=0)
            nk = np.repeat(nk1, nx)
            p = self._params(np.tile(x, (len(trials), 1)), np.repeat(heights, nx))
            r = exact.sample_batch(p, sample_times=st, measured=meas, n_valid=nk,
                                   g=self.settings.g, **self.flags)
            tot = r.rss.reshape(len(trials), nx).sum(axis=0)
            return np.where(np.isfinite(tot), tot, np.inf)
        sel = [tr.mask(start=0.0, stop=stop, after_contact=True) for tr in trials]
        coupling, h = self.settings.coupling, self.settings.dt
        t_end = max(float(tr.t[m].max()) for tr, m in zip(trials, sel)) + float(
            np.max(np.abs(tau)))
        n = int(math.ceil(t_end / h)) + 2
        grid = np.arange(n + 1) * h
        p = self._params(np.tile(x, (len(trials), 1)),
                         np.repeat([tr.height for tr in trials], nx))
        out = kernel.simulate_batch(p, coupling=coupling, dt=h,
                                    duration=float(grid[-1]) + h, sample_times=grid,
                                    return_samples=True, g=self.settings.g, **self.flags)
        S = np.asarray(out.samples, dtype=float)
        tot = np.zeros(nx)
        rows = np.arange(nx)[:, None]
        for j, (tr, m) in enumerate(zip(trials, sel)):
            tt = tr.t[m][None, :] + tau[:, None]             # (nx, k) model instants
            u = np.clip(tt / h, 0.0, n - 1e-9)
            i0 = np.floor(u).astype(np.int64)
            w = u - i0
            blk = S[j * nx:(j + 1) * nx]
            pred = (1.0 - w) * blk[rows, i0] + w * blk[rows, i0 + 1]
            pred = np.where(tt >= 0.0, pred, 0.0)
            tot += np.sum((tr.measured[m][None, :] - pred) ** 2, axis=1)
        return np.where(np.isfinite(tot), tot, np.inf)

    def _exact_layout(self, trials: Sequence[TrialData], stop: float
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The exact sampler's rows of ``trials`` in (0, ``stop``], one per trial.

        Built once per trial list and ``stop``: a fit calls :meth:`rss` thousands of times
        with the same trials. The cache is keyed by the trials' ids; its entry holds the
        trials themselves, so an id cannot be reused while the entry lives, and their
        arrays are read-only (:class:`TrialData`), so the rows cannot go stale.

        Parameters
        ----------
        trials : sequence of TrialData
        stop : float
            End of the window after the impact (s).

        Returns
        -------
        rows : ndarray, shape (n_trials, K)
            Sample instants after contact (s), each trial padded to the longest one at its
            own spacing.
        measured : ndarray, shape (n_trials, K)
            Measured plate force at those instants (N), 0 in the padding.
        n_valid : ndarray of int, shape (n_trials,)
            Each trial's number of real instants.
        heights : ndarray, shape (n_trials,)
            Drop heights (m).
        """
        key = (tuple(map(id, trials)), float(stop))
        hit = self._layouts.get(key)
        if hit is not None:
            return hit[1]
        from . import exact

        sel = [tr.mask(start=0.0, stop=stop, after_contact=True) for tr in trials]
        rows, meas, nk = exact.padded_rows([tr.t[m] for tr, m in zip(trials, sel)],
                                           [tr.measured[m] for tr, m in zip(trials, sel)],
                                           single_step=1.0 / self.settings.rate)
        out = (rows, meas, nk, np.array([tr.height for tr in trials], float))
        self._layouts[key] = (tuple(trials), out)
        return out

    def predict(self, x: np.ndarray, trials: Sequence[TrialData]) -> list[np.ndarray]:
        """Simulated plate force (N) at every ``trial.t`` of each trial (0 before contact),
        at the trial's best alignment (:func:`aligned`).

        The model curve is sampled on a grid of :attr:`Settings.shift_step` (exact
        sampler) or the kernel's step grid, and interpolated linearly at the shifted
        instants (at 5 us the interpolation error is ~1e-5 of the force).
        """
        from . import exact, kernel

        if not trials:
            return []
        x = np.atleast_2d(x)
        if x.shape[0] != 1:
            raise ModelError("predict takes one parameter vector", field="x")
        # the alignment searches shifts around the model's own lag (as the fits do); the
        # grid covers the latest sample at the largest shift
        smax = self.settings.max_shift
        lag = (float(self.spec.lag(x, ctx=self.ctx, columns=self._columns)[0])
               if smax > 0 else 0.0)
        t_end = max(float(tr.t.max()) for tr in trials) + max(smax, 0.0) + lag
        p = self._params(np.repeat(x, len(trials), axis=0),
                         np.array([tr.height for tr in trials]))
        self.n_sims += len(trials)
        if self.exact:
            h = self.settings.shift_step
            n = int(math.ceil(max(t_end, h) / h)) + 1
            grid = np.arange(n + 1) * h
            curves = exact.sample_batch(p, sample_times=grid, return_samples=True,
                                        g=self.settings.g, **self.flags).samples
        else:
            coupling, h = self.settings.coupling, self.settings.dt
            n = int(math.ceil(max(t_end, h) / h)) + 1
            grid = np.arange(n + 1) * h
            curves = kernel.simulate_batch(p, coupling=coupling, dt=h,
                                           duration=float(grid[-1]) + h, sample_times=grid,
                                           return_samples=True, g=self.settings.g,
                                           **self.flags).samples
        preds = []
        for j, tr in enumerate(trials):
            if smax > 0:
                preds.append(aligned(tr, grid, curves[j], max_shift=smax, center=lag,
                                     step=self.settings.shift_step,
                                     start=-self.settings.pre,
                                     stop=self.settings.eval_window))
            else:
                y = np.interp(tr.t, grid, curves[j])
                preds.append(np.where(tr.t >= 0.0, y, 0.0))
        return preds


def aligned(trial: TrialData, grid: np.ndarray, curve: np.ndarray, /, *, max_shift: float,
            step: float, start: float, stop: float, center: float = 0.0) -> np.ndarray:
    """The model curve at ``trial.t + tau`` with the shift ``|tau - center| <= max_shift``
    (s) that best matches the measured samples in ``[start, stop]``.

    The impact instant is a nuisance: the screen detects it on the measured signal, and
    its bias depends on how the force rises (a sensor low-pass, a softer contact, the drop
    height all change it), so every model is compared with every trial at its best
    alignment. ``curve`` is the simulated plate force on the step ``grid`` (from 0 s);
    it is 0 before contact.
    """
    offs = np.arange(-max_shift, max_shift + 0.5 * step, step)
    taus = center + offs
    m = trial.mask(start=start, stop=stop)
    tt = trial.t[m][None, :] + taus[:, None]
    y = np.where(tt >= 0.0, np.interp(tt, grid, curve), 0.0)
    sse = np.sum((trial.measured[m][None, :] - y) ** 2, axis=1)
    # prefer the shift nearest the center among equal costs (argmin in that order)
    order = np.argsort(np.abs(offs), kind="stable")
    tau = float(taus[order[int(np.argmin(sse[order]))]])
    t = trial.t + tau
    return np.where(t >= 0.0, np.interp(t, grid, curve), 0.0)


def relative_scales(spec: fx.ModelSpec, x: np.ndarray, /, *, ctx: fx.ModelContext,
                    height: float, settings: Settings) -> tuple[float, float]:
    """Peak |compression| (m) and |compression rate| (m/s) while in contact.

    From the single-path engine (:func:`pipeline.model.simulate.simulate`) with the model's
    body and surface; these are the scales of the bilinear break points and of the
    Hunt-Crossley reference compression.

    Raises
    ------
    ModelError
        If the model has a part this helper does not map (only linear/rigid/plate), or if
        it never comes into contact.
    """
    from .bodies import LinearBody
    from .simulate import simulate
    from .surfaces import Rigid, SDOFSurface

    flags = spec.flags()
    if flags["body"] != "linear" or flags["two_body"] or flags["contact"] != "kelvin_voigt":
        raise ModelError("relative scales are taken from a linear one-body model",
                         field="spec")
    v = math.sqrt(2.0 * settings.g * height)
    p = spec.kernel_params(x, ctx=ctx, impact_velocity=v)
    body = LinearBody(float(p["mass"][0]), float(p["stiffness"][0]), float(p["damping"][0]))
    surface = Rigid() if flags["surface"] == "rigid" else SDOFSurface(
        float(p["surface_mass"][0]), float(p["surface_stiffness"][0]),
        float(p["surface_damping"][0]))
    r = simulate(body, surface, impact_velocity=float(p["impact_velocity"][0]),
                 dt=settings.dt, duration=settings.eval_window,
                 coupling="monolithic" if settings.coupling == "exact" else settings.coupling,
                 g=settings.g)
    on = np.asarray(r.contact, dtype=bool)
    if not on.any():
        raise ModelError("the model never comes into contact", field="spec")
    rel_x = np.abs(np.asarray(r.x_child) - np.asarray(r.x_surface))[on]
    rel_v = np.abs(np.asarray(r.v_child) - np.asarray(r.v_surface))[on]
    return float(rel_x.max()), float(rel_v.max())


# --------------------------------------------------------------------------- fitting
SHIFT = "time_shift_s"
"""Nuisance coordinate of every fit: one shift (s) of the model against the identification
trials' detected impact instants (model evaluated at t + shift)."""

@dataclass(frozen=True)
class _Space(ident.ParameterSpace):
    """A model's coordinates as an identification search space (coordinates pass through)."""

    @property
    def bilinear(self) -> bool:  # the evaluator maps coordinates itself
        return False

    def to_kernel(self, x: np.ndarray, /) -> dict[str, np.ndarray]:
        return {"x": np.atleast_2d(np.asarray(x, dtype=float))}


@dataclass(frozen=True)
class Fit:
    """A model fitted on the identification data.

    Attributes
    ----------
    spec : ModelSpec
    names : tuple of str
        Coordinate names; ``x`` their values; ``values`` both as a dict.
    cost : float
        RSS on the identification samples (N^2); ``n`` samples.
    si : dict
        The kernel's SI parameters on the (first) identification trial.
    """

    spec: fx.ModelSpec
    names: tuple[str, ...]
    x: np.ndarray
    cost: float
    n: int
    values: dict[str, float]
    si: dict[str, float]
    n_evaluations: int
    seconds: float

    @property
    def k(self) -> int:
        return len(self.names)

    @property
    def x_model(self) -> np.ndarray:
        """The model's coordinates (without the nuisance time shift)."""
        return self.x[:-1] if self.names and self.names[-1] == SHIFT else self.x

    def criteria(self) -> dict[str, float]:
        return res.information_criteria(self.cost, self.n, self.k)


def fit(spec: fx.ModelSpec, ident_trials: Sequence[TrialData], /, *,
        ctx: fx.ModelContext, settings: Settings,
        starts: Sequence[Mapping[str, float]] = ()) -> Fit:
    """Fit ``spec`` on the identification trials (global search, then local refinement).

    Parameters
    ----------
    starts : sequence of mappings, keyword-only
        Known good points (e.g. the previous model's optimum); coordinates they lack take
        the effect's neutral value. They are placed in the initial population, so the fit
        is never worse than the nested previous model.

    Raises
    ------
    ModelError
        If there is no identification trial or no sample in the fit window.
    """
    t0 = _time.perf_counter()
    if not ident_trials:
        raise ModelError("no identification trial", field="ident_trials")
    coords = spec.coordinates(ctx)
    if settings.max_shift > 0:
        # the common shift of the identification trials' detected impact instants
        coords = coords + (fx.Coordinate(SHIFT, -settings.max_shift, settings.max_shift,
                                         0.0, "s", "nuisance"),)
    names = tuple(c.name for c in coords)
    nm = len(coords) - (1 if settings.max_shift > 0 else 0)
    lo = np.array([c.lo for c in coords])
    hi = np.array([c.hi for c in coords])
    space = _Space(names, tuple(zip(lo, hi)), ctx.dummy_mass)
    sim = Simulator(spec, ctx, settings)
    n = int(sum(int(np.sum(tr.mask(start=0.0, stop=settings.fit_window,
                                   after_contact=True))) for tr in ident_trials))
    if n == 0:
        raise ModelError("no sample in the fit window", field="fit_window_s")

    def evaluate(p: Mapping[str, np.ndarray]) -> np.ndarray:
        X = p["x"]
        return sim.rss(X[:, :nm], ident_trials, stop=settings.fit_window,
                       shift=X[:, nm] if nm < X.shape[1] else None)

    init = []
    for s in starts:
        init.append(tuple(float(np.clip(s.get(c.name, c.neutral), c.lo, c.hi))
                          for c in coords))
    if not init:
        init.append(tuple(float(c.neutral) for c in coords))
    # population = popsize per coordinate, capped: the augmented models of later rounds
    # have up to ~15 coordinates and the cap keeps a round's cost bounded
    popsize = max(4, min(settings.popsize, settings.max_population // len(coords)))
    if settings.restarts < 1:
        raise ModelError(f"restarts must be >= 1, got {settings.restarts}", field="restarts")
    runs = ident.population_search(space, evaluate,
                                   seeds=[settings.seed + i for i in range(settings.restarts)],
                                   popsize=popsize, maxiter=settings.maxiter,
                                   tol=settings.de_tol, init_points=init)
    starts_cost = []
    for pt in init:  # the starts themselves (DE keeps them only as population members)
        starts_cost.append((float(evaluate({"x": np.asarray(pt)[None, :]})[0]),
                            np.asarray(pt, float)))
    n_eval = sum(int(r["n_evaluations"]) for r in runs) + len(init)
    x, cost = None, math.inf
    for r in runs:  # every run refined: the best refined point, not the best raw run
        x_start, c_start = np.asarray(r["x"], float), float(r["cost"])
        for c, pt in starts_cost:
            if c < c_start:
                x_start, c_start = pt, c
        ref = ident.refine(space, x_start, lambda x: float(evaluate({"x": x[None, :]})[0]),
                           maxiter=settings.refine_maxiter, xatol=1e-5)
        n_eval += ref.n_evaluations
        xr, cr = (ref.x, ref.cost) if ref.cost <= c_start else (x_start, c_start)
        if cr < cost:
            x, cost = np.asarray(xr, float), float(cr)
    v = math.sqrt(2.0 * settings.g * ident_trials[0].height)
    si = {k: float(a[0]) for k, a in spec.kernel_params(np.asarray(x)[:nm], ctx=ctx,
                                                        impact_velocity=v).items()}
    return Fit(spec, names, np.asarray(x, float), float(cost), n,
               dict(zip(names, map(float, x))), si,
               n_eval,
               _time.perf_counter() - t0)


# --------------------------------------------------------------------------- gap measures
def eval_masks(trials: Sequence[TrialData], settings: Settings) -> list[np.ndarray]:
    return [tr.mask(start=-settings.pre, stop=settings.eval_window) for tr in trials]


def model_bands(fit_: Fit, ctx: fx.ModelContext, settings: Settings) -> dict[str, tuple]:
    """Body, plate and rest bands for this model (plate band absent on rigid ground)."""
    plate_hz = None
    if fit_.spec.flags()["surface"] == "plate":
        plate_hz = ctx.plate_freq_hz * fit_.values.get("plate_freq_ratio", 1.0)
    return res.default_bands(body_hz=fit_.values["freq_hz"], plate_hz=plate_hz,
                             nyquist_hz=settings.rate / 2.0)


def gap_measures(trials: Sequence[TrialData], preds: Sequence[np.ndarray], /, *,
                 settings: Settings, bands: Mapping[str, tuple]) -> dict[str, Any]:
    """Residual energy in the evaluation window: total, per phase, per band, per trial."""
    masks = eval_masks(trials, settings)
    phase = dict.fromkeys(res.PHASES, 0.0)
    band: dict[str, float] = {}
    per_trial = []
    sse, n = 0.0, 0
    for tr, pr, m in zip(trials, preds, masks):
        r = (tr.measured - pr)[m]
        t = tr.t[m]
        e = float(np.sum(r ** 2))
        sse += e
        n += int(r.size)
        for k, v in res.phase_energy(r, t, t_A=tr.t_A, t_B=tr.t_B, t_D=tr.t_D).items():
            phase[k] += v
        for k, v in res.band_energy(r, rate=settings.rate, bands=bands).items():
            band[k] = band.get(k, 0.0) + v
        meas_rms = float(np.sqrt(np.mean(tr.measured[m] ** 2)))
        per_trial.append({"trial_id": tr.trial_id, "test": tr.test, "height_m": tr.height,
                          "sse": e, "n": int(r.size), "rms_N": float(np.sqrt(e / r.size)),
                          "relative_gap": float(np.sqrt(e / r.size) / meas_rms)
                          if meas_rms > 0 else float("nan")})
    return {"sse": sse, "n": n, "rms_N": float(np.sqrt(sse / n)) if n else float("nan"),
            "phase": phase, "band": band, "per_trial": per_trial}


def locate(trials: Sequence[TrialData], preds: Sequence[np.ndarray], /, *,
           settings: Settings, bands: Mapping[str, tuple],
           noise: res.NoiseFloor) -> dict[str, Any]:
    """Where the gap lies (issue part 1): shares per phase, band, height; noise; scores.

    The bands are integrated up to the Nyquist frequency of ``settings.rate`` and the
    ISO/TS 18571 scores use its sample step ``1 / settings.rate`` (both recorded as
    ``rate_hz`` and ``sample_step_s``).
    """
    g = gap_measures(trials, preds, settings=settings, bands=bands)
    masks = eval_masks(trials, settings)
    heights = sorted({tr.height for tr in trials})
    per_height = {}
    phase_by_height = {}
    for h in heights:
        idx = [i for i, tr in enumerate(trials) if tr.height == h]
        e = sum(g["per_trial"][i]["sse"] for i in idx)
        nn = sum(g["per_trial"][i]["n"] for i in idx)
        ph = dict.fromkeys(res.PHASES, 0.0)
        iso = []
        for i in idx:
            tr, m = trials[i], masks[i]
            r = (tr.measured - preds[i])[m]
            for k, v in res.phase_energy(r, tr.t[m], t_A=tr.t_A, t_B=tr.t_B,
                                         t_D=tr.t_D).items():
                ph[k] += v
            iso.append(res.iso18571(tr.measured[m], preds[i][m], dt=1.0 / settings.rate))
        rms = math.sqrt(e / nn) if nn else float("nan")
        per_height[f"{h:g}"] = {
            "height_m": h, "tests": sorted({trials[i].test for i in idx}),
            "n_trials": len(idx), "energy_share": e / g["sse"] if g["sse"] > 0 else 0.0,
            "rms_N": rms, "rms_to_noise": rms / noise.sigma if noise.sigma > 0 else None,
            "relative_gap": float(np.mean([g["per_trial"][i]["relative_gap"] for i in idx])),
            "iso18571": {k: float(np.mean([s[k] for s in iso]))
                         for k in ("corridor", "phase", "magnitude", "slope", "overall")}}
        phase_by_height[f"{h:g}"] = res.shares(ph)
    trend = res.height_trend([p["height_m"] for p in g["per_trial"]],
                             [p["relative_gap"] for p in g["per_trial"]])
    lb = []
    for tr, pr, m in zip(trials, preds, masks):
        r = (tr.measured - pr)[m]
        if r.size >= 8:
            lb.append(res.ljung_box(r))
    white = res.combine_ljung_box(lb) if lb else {}
    if white:
        white["fraction_not_white"] = float(np.mean([x["p_value"] < 0.05 for x in lb]))
    iso_all = [res.iso18571(tr.measured[m], pr[m], dt=1.0 / settings.rate)
               for tr, pr, m in zip(trials, preds, masks)]
    return {
        "n_trials": len(trials), "n_samples": g["n"], "rms_N": g["rms_N"],
        "phase": res.shares(g["phase"]), "band": res.shares(g["band"]),
        "bands_hz": {k: [list(iv) for iv in v] for k, v in bands.items()},
        "rate_hz": settings.rate, "sample_step_s": 1.0 / settings.rate,
        "height": per_height, "phase_by_height": phase_by_height,
        "height_trend": {**trend, "amplitude_dependent": bool(
            np.isfinite(trend["p_value"]) and trend["p_value"] < 0.01)},
        "noise": {"sigma_N": noise.sigma, "tau_samples": noise.tau, "n_samples": noise.n,
                  "gap_to_noise": g["rms_N"] / noise.sigma if noise.sigma > 0 else None,
                  "exceeds_noise": res.gap_exceeds_noise(g["sse"], g["n"], noise=noise,
                                                         z=settings.z)},
        "iso18571": {k: float(np.mean([s[k] for s in iso_all]))
                     for k in ("corridor", "phase", "magnitude", "slope", "overall")},
        "whiteness": white,
    }


def kinematic_evidence(trials: Sequence[TrialData], /, *, g: float, z: float,
                       min_deviation: float = 0.01) -> dict[str, Any]:
    """Measured pre-impact head speed against sqrt(2 g h) (direct evidence, no fit).

    A constant impact-speed factor is not identifiable from the plate force (the contact
    force scales with ``m v`` and the fitted mass absorbs it), so the marker kinematics are
    the only evidence for ``impact_velocity``. Deviation is flagged when the mean ratio
    differs from 1 by more than ``z`` standard errors *and* by more than ``min_deviation``
    (the marker-based speed's own systematic uncertainty: release-height spread, marker
    placement).
    """
    r = np.array([tr.head_speed / math.sqrt(2.0 * g * tr.height) for tr in trials
                  if np.isfinite(tr.head_speed) and tr.height > 0])
    if r.size < 3:
        return {"n_trials": int(r.size), "speed_ratio": None, "detected": False}
    mean = float(np.mean(r))
    sem = float(np.std(r, ddof=1) / math.sqrt(r.size))
    per_h: dict[str, Any] = {}
    for h in sorted({tr.height for tr in trials}):
        rr = [tr.head_speed / math.sqrt(2.0 * g * h) for tr in trials
              if tr.height == h and np.isfinite(tr.head_speed)]
        if rr:
            per_h[f"{h:g}"] = {"n": len(rr), "speed_ratio": float(np.mean(rr))}
    dev = abs(mean - 1.0)
    return {"n_trials": int(r.size), "speed_ratio": mean, "sem": sem,
            "z": dev / sem if sem > 0 else float("inf"), "per_height": per_h,
            "detected": bool(dev > z * sem and dev > min_deviation),
            "min_deviation": min_deviation}


def sample_keys(trials: Sequence[TrialData], settings: Settings) -> list[np.ndarray]:
    """Sample index ``round(t * rate)`` of every evaluation sample of each trial (the
    time grid the repetitions of a height are compared on,
    :func:`pipeline.model.residuals.gap_floor`)."""
    return [np.rint(tr.t[m] * settings.rate).astype(np.int64)
            for tr, m in zip(trials, eval_masks(trials, settings))]


def sample_offsets(trials: Sequence[TrialData], settings: Settings) -> np.ndarray:
    """Per trial, where its samples lie between the key grid's points (samples, in
    [-0.5, 0.5]): ``t * rate - round(t * rate)``, one value per trial since its samples
    are evenly spaced from its own sub-sample impact instant."""
    return np.array([float(np.median(tr.t * settings.rate - np.rint(tr.t * settings.rate)))
                     for tr in trials])


def heldout_floor(prob: "Problem", preds: Sequence[np.ndarray], /, *,
                  settings: Settings) -> res.GapFloor:
    """The calibrated held-out gap floor of the model whose held-out predictions are
    ``preds`` (:func:`pipeline.model.residuals.gap_floor`: repetitions grouped by drop
    height, the tare's noise as lower bound, ``len(prob.ident)`` identification
    repetitions)."""
    masks = eval_masks(prob.heldout, settings)
    return res.gap_floor([(tr.measured - p)[m] for tr, p, m in zip(prob.heldout, preds, masks)],
                         sample_keys(prob.heldout, settings),
                         [tr.height for tr in prob.heldout], noise=prob.noise,
                         n_ident=len(prob.ident), z=settings.z,
                         offsets=sample_offsets(prob.heldout, settings))


def _pct_drop(before: Mapping[str, float], after: Mapping[str, float]) -> dict[str, float]:
    return {k: (100.0 * (before[k] - after.get(k, 0.0)) / before[k] if before[k] > 0
                else 0.0) for k in before}


# --------------------------------------------------------------------------- candidates
@dataclass(frozen=True)
class Problem:
    """Everything the diagnosis needs.

    Attributes
    ----------
    ctx : ModelContext
        Session facts (x_max/v_max are filled by the diagnosis).
    ident : tuple of TrialData
        Identification data (the identification test's representative trial, first, and
        the repetitions closest to the test's average).
    heldout : tuple of TrialData
        Held-out trials the gap is judged on (never contains an identification trial).
    trials : tuple of TrialData
        Every accepted trial (where the gap lies).
    noise : NoiseFloor
    """

    ctx: fx.ModelContext
    ident: tuple[TrialData, ...]
    heldout: tuple[TrialData, ...]
    trials: tuple[TrialData, ...]
    noise: res.NoiseFloor

    def __post_init__(self) -> None:
        ids = {t.trial_id for t in self.ident}
        clash = ids & {t.trial_id for t in self.heldout}
        if clash:
            raise ModelError(f"identification trial(s) {sorted(clash)} also held out",
                             field="heldout")
        if not self.heldout:
            raise ModelError("no held-out trial to judge the effects on", field="heldout")


def _paired_t(d: np.ndarray, /) -> float:
    """t statistic of the mean per-trial SSE reduction (inf if every trial gains equally)."""
    d = np.asarray(d, dtype=float)
    if d.size < 2:
        return float("nan")
    sd = float(np.std(d, ddof=1))
    m = float(np.mean(d))
    if sd == 0:
        return float("inf") if m > 0 else (0.0 if m == 0 else float("-inf"))
    return m / (sd / math.sqrt(d.size))


def _evaluate_candidate(prob: Problem, current: Fit, cur_preds: list[np.ndarray],
                        cur_gap: Mapping[str, Any], effect: str, *, settings: Settings,
                        bands: Mapping[str, tuple]) -> tuple[dict[str, Any], Fit, list]:
    spec = current.spec.plus(effect)
    f = fit(spec, prob.ident, ctx=prob.ctx, settings=settings, starts=[current.values])
    preds = Simulator(spec, prob.ctx, settings).predict(f.x_model, prob.heldout)
    return _compare(prob, current, cur_preds, cur_gap, effect, f, preds, settings=settings,
                    bands=bands), f, preds


def _compare(prob: Problem, current: Fit, cur_preds: list[np.ndarray],
             cur_gap: Mapping[str, Any], effect: str, f: Fit, preds: list[np.ndarray], *,
             settings: Settings, bands: Mapping[str, tuple]) -> dict[str, Any]:
    """The ranking entry of candidate fit ``f`` (current model + ``effect``) against the
    current model: held-out gap, shrink, noise and consistency tests, criteria."""
    g = gap_measures(prob.heldout, preds, settings=settings, bands=bands)
    masks = eval_masks(prob.heldout, settings)
    d2 = float(sum(np.sum((a - b)[m] ** 2) for a, b, m in zip(preds, cur_preds, masks)))
    thr = res.shrink_threshold(d2, noise=prob.noise, z=settings.z)
    # the floor's covariance from the current and from the candidate's residuals, the
    # smaller per trial: a model's systematic error at high frequency is not repeatable
    # sample by sample (sub-sample instants, alignment) and inflates its own estimate
    deltas = [(a - b)[m] for a, b, m in zip(preds, cur_preds, masks)]
    keys = sample_keys(prob.heldout, settings)
    floor = heldout_floor(prob, cur_preds, settings=settings)
    v, vs = floor.variances(deltas, keys)
    v2, vs2 = heldout_floor(prob, preds, settings=settings).variances(deltas, keys)
    v, vs = np.minimum(v, v2), np.minimum(vs, vs2)
    thr_floor = floor.threshold(v, vs)
    drop = cur_gap["sse"] - g["sse"]
    shrink_pct = 100.0 * (1.0 - g["rms_N"] / cur_gap["rms_N"]) if cur_gap["rms_N"] > 0 \
        else 0.0
    d_j = np.array([b["sse"] - a["sse"] for b, a in zip(cur_gap["per_trial"], g["per_trial"])])
    t_stat = _paired_t(d_j)
    eff = fx.get(effect)
    own_p = eff.parameters(prob.ctx)
    own = [p.name for p in own_p]
    ic_cur, ic = current.criteria(), f.criteria()
    meas = eff.measured(prob.ctx)
    entry = {
        "effect": effect, "status": "fitted", "description": eff.description,
        "basis": meas["basis"] if meas else GAP_BASIS,
        **({"measurement": meas} if meas else {}),
        "bounds": {p.name: [p.lo, p.hi] for p in own_p},
        "limits": {p.name: list(p.limits) for p in own_p},
        "gap_before": cur_gap["rms_N"], "gap_after": g["rms_N"], "shrink_pct": shrink_pct,
        "sse_reduction_N2": drop, "noise_threshold_N2": thr,
        "beyond_noise": bool(drop > thr), "floor_threshold_N2": thr_floor,
        "beyond_floor": bool(drop > thr_floor), "trial_t": t_stat,
        "consistent": bool(t_stat > settings.z),
        "trials_improved": int(np.sum(d_j > 0)), "trials_heldout": int(d_j.size),
        "params": {k: f.values[k] for k in f.names},
        "effect_params": {**{k: f.values[k] for k in own},
                          **eff.derived({k: f.values[k] for k in own}, prob.ctx)},
        "ident_rss_N2": f.cost, "aic": ic["aic"], "bic": ic["bic"],
        "delta_aic": ic["aic"] - ic_cur["aic"], "delta_bic": ic["bic"] - ic_cur["bic"],
        "shrink_by_phase_pct": _pct_drop(cur_gap["phase"], g["phase"]),
        "shrink_by_band_pct": _pct_drop(cur_gap["band"], g["band"]),
        "fit_seconds": f.seconds, "n_evaluations": f.n_evaluations,
        # per held-out trial (held-out order): what the confidence bootstrap resamples
        "per_trial": {"sse_after_N2": [p["sse"] for p in g["per_trial"]],
                      "floor_var_N4": [float(x) for x in v],
                      "scatter_var_N4": [float(x) for x in vs]},
    }
    return entry


def better_incumbent(prob: Problem, current: Fit, candidates: Sequence[Fit], /, *,
                     settings: Settings) -> tuple[Fit, str] | None:
    """The current model at a candidate's optimum with the effect switched off, if that
    fits the identification data better than ``current`` (else None).

    Each candidate nests the current model (drop the effect's coordinates). Its refit
    searches the shared coordinates anew, and on a flat valley of the identification
    cost (weakly identified parameters, e.g. the plate mass) it can land at a different,
    slightly better point whose *held-out* gap differs by several percent although the
    effect itself does nothing (on the sample session: impact_velocity pinned to
    1.0001 +- 0.0009 by the markers, 7.8 % "shrink"). Such a point is a better optimum of
    the current model, so the current model moves there and every candidate is judged
    against it: a shrink is credited to an effect only beyond what the current model
    reaches on its own. Returns the new fit and the name of the candidate it came from.
    """
    sim = Simulator(current.spec, prob.ctx, settings)
    nm = len(current.names) - (1 if current.names and current.names[-1] == SHIFT else 0)
    best: tuple[float, np.ndarray, str] | None = None
    for f in candidates:
        x = np.array([f.values[k] for k in current.names], float)
        c = float(sim.rss(x[None, :nm], prob.ident, stop=settings.fit_window,
                          shift=x[nm:nm + 1] if nm < x.size else None)[0])
        if c < current.cost * (1.0 - 1e-9) and (best is None or c < best[0]):
            best = (c, x, f.spec.effects[-1])
    if best is None:
        return None
    c, x, origin = best
    v = math.sqrt(2.0 * settings.g * prob.ident[0].height)
    si = {k: float(a[0]) for k, a in current.spec.kernel_params(
        x[:nm], ctx=prob.ctx, impact_velocity=v).items()}
    return replace(current, x=x, cost=c, values=dict(zip(current.names, map(float, x))),
                   si=si), origin


def _worker_init(modules: tuple[str, ...]) -> None:
    fx.load_modules(modules)


def _candidate_job(args: tuple) -> tuple[dict[str, Any], Fit, list]:
    prob, current, cur_preds, cur_gap, name, settings, bands = args
    return _evaluate_candidate(prob, current, cur_preds, cur_gap, name, settings=settings,
                               bands=bands)


class FitCount:
    """Counts the model fits of a diagnosis for ``on_progress(done, total)``.

    The total is an estimate revised as the selection goes: the baseline fit(s), then
    per remaining round the candidates still applicable (one fewer each round); when the
    selection stops it is the number of fits made.
    """

    def __init__(self, on_progress: Callable[[int, int], None] | None, /) -> None:
        self.on_progress = on_progress
        self.done = 0
        self.total = 0

    def plan(self, *, rounds: int, candidates: int, before: int = 0) -> None:
        """Expect ``before`` more fits, then ``rounds`` more rounds, the next one of
        ``candidates`` fits (one fewer each later round)."""
        self.total = self.done + before + sum(max(candidates - r, 1)
                                              for r in range(max(rounds, 0)))
        self.tell()

    def add(self, n: int = 1, /) -> None:
        self.done += n
        self.total = max(self.total, self.done)
        self.tell()

    def finish(self) -> None:
        self.total = self.done
        self.tell()

    def tell(self) -> None:
        if self.on_progress is not None:
            self.on_progress(self.done, self.total)

    def reporter(self) -> Callable[[int, int], None]:
        """The callback for :func:`pipeline.model.identification.map_progress` (absolute
        counts), keeping :attr:`done` in step."""
        def report(done: int, total: int) -> None:
            self.done = done
            self.total = max(self.total, done)
            self.tell()
        return report


def _applicable(names: Sequence[str] | None, effects: Sequence[str]) -> list[str]:
    return [n for n in (names if names is not None else fx.names())
            if not fx.get(n).applicable(tuple(effects))]


def rank(prob: Problem, current: Fit, cur_preds: list[np.ndarray], /, *,
         settings: Settings, names: Sequence[str] | None = None,
         progress: Callable[[str], None] | None = None,
         mapper: parallel.Mapper | None = None,
         count: FitCount | None = None) -> tuple[list[dict], dict[str, Any]]:
    """Refit every applicable effect on top of ``current``; rank by held-out gap.

    Returns the ranking (best first; effects that cannot be added come last with their
    reason) and ``{effect: (Fit, held-out predictions)}`` of the fitted ones. If a
    candidate's optimum with its effect switched off fits the identification data better
    than ``current`` (:func:`better_incumbent`), the ranking is against that improved
    current model, returned under the key ``"__incumbent__"`` (a dict: ``fit``,
    ``preds``, ``from``, identification RSS and held-out gap before and after). The
    candidate fits run on ``mapper`` (:func:`pipeline.parallel.mapper`; None: in this
    process); every fit is deterministic (seeded), so the result does not depend on it.
    ``count`` (a :class:`FitCount`) is advanced as the candidate fits finish.
    """
    bands = model_bands(current, prob.ctx, settings)
    cur_gap = gap_measures(prob.heldout, cur_preds, settings=settings, bands=bands)
    fitted, skipped, fits = [], [], {}
    todo = []
    for name in (names if names is not None else fx.names()):
        why = fx.get(name).applicable(current.spec.effects)
        if why:
            skipped.append({"effect": name, "status": "not applicable", "reason": why,
                            "gap_before": cur_gap["rms_N"], "gap_after": None,
                            "shrink_pct": None, "params": {}})
            continue
        todo.append(name)
    jobs = [(prob, current, cur_preds, cur_gap, n, settings, bands) for n in todo]
    if count is not None and count.on_progress is not None:
        results = map_progress(mapper if mapper is not None and len(jobs) > 1
                               else parallel.INPROCESS, _candidate_job, jobs,
                               on_progress=count.reporter(), done=count.done,
                               total=max(count.total, count.done + len(jobs)))
    elif mapper is not None and len(jobs) > 1:
        results = mapper.map(_candidate_job, jobs)
    else:
        results = [_candidate_job(j) for j in jobs]
    incumbent = None
    better = better_incumbent(prob, current, [f for _, f, _ in results], settings=settings)
    if better is not None:
        # a candidate found a better optimum of the current model itself: judge every
        # candidate against that (no refit needed, only the comparison changes)
        new, origin = better
        cur_preds = Simulator(new.spec, prob.ctx, settings).predict(new.x_model,
                                                                     prob.heldout)
        bands = model_bands(new, prob.ctx, settings)
        old_gap = cur_gap["rms_N"]
        cur_gap = gap_measures(prob.heldout, cur_preds, settings=settings, bands=bands)
        results = [(_compare(prob, new, cur_preds, cur_gap, name, f, preds,
                             settings=settings, bands=bands), f, preds)
                   for name, (_, f, preds) in zip(todo, results)]
        for e in skipped:
            e["gap_before"] = cur_gap["rms_N"]
        incumbent = {"fit": new, "preds": cur_preds, "from": origin,
                     "ident_rss_before_N2": current.cost, "ident_rss_after_N2": new.cost,
                     "gap_before_N": old_gap, "gap_after_N": cur_gap["rms_N"]}
    for name, (entry, f, preds) in zip(todo, results):
        if progress:
            progress(name)
        fitted.append(entry)
        fits[name] = (f, preds)
    fitted.sort(key=lambda e: (e["gap_after"], e["effect"]))
    if incumbent is not None:
        fits["__incumbent__"] = incumbent
    return fitted + skipped, fits


GAP_BASIS = "held_out_gap"
"""``basis`` of a candidate judged by the held-out gap (the others are established by a
direct measurement, :meth:`pipeline.model.effects.Effect.measured`)."""


def best_candidate(ranking: Sequence[Mapping[str, Any]], /) -> Mapping[str, Any]:
    """The candidate a round considers: an effect established by direct measurement (the
    first such fitted entry) ahead of the smallest held-out gap (``ranking[0]``)."""
    meas = [e for e in ranking if e.get("status") == "fitted"
            and e.get("basis", GAP_BASIS) != GAP_BASIS]
    if meas:
        return meas[0]
    return ranking[0] if ranking else {"status": "none"}


def selected(entry: Mapping[str, Any], gap_before: Mapping[str, Any], /, *,
             noise: res.NoiseFloor, settings: Settings,
             floor: res.GapFloor | None = None) -> tuple[bool, str]:
    """The forward-selection rule for the best candidate of a round (and why).

    An effect established by direct measurement (``basis`` other than the held-out gap)
    is added whatever its gap change: the measurement, not the force fit, is its proof.
    The others need: (1) evidence of a gap beyond the held-out gap ``floor``
    (:class:`pipeline.model.residuals.GapFloor`): the structured gap exceeds it as a
    whole (:attr:`~pipeline.model.residuals.GapFloor.exceeds`), or the candidate's own
    shrink does (rule 2), a test in the one direction the effect changes the model,
    which a floor made mostly of the body's repetition scatter (a few large directions)
    hides from the omnibus test; without a floor, the white-noise floor; (2) the shrink
    is beyond what the floor explains (``beyond_floor``; without it, ``beyond_noise``);
    (3) it is consistent over the held-out trials; (4) it is at least
    ``min_shrink_pct``.
    """
    if entry.get("status") != "fitted":
        return False, "no candidate could be added"
    basis = entry.get("basis", GAP_BASIS)
    if basis != GAP_BASIS:
        m = entry.get("measurement", {})
        detail = (f" (speed ratio {m['speed_ratio']:.4f} +- {m['sem']:.4f})"
                  if "speed_ratio" in m else "")
        return True, (f"{entry['effect']} is established by direct measurement ({basis})"
                      f"{detail}; held-out gap change {entry['shrink_pct']:.1f} %")
    if floor is not None:
        if not floor.exceeds and not entry.get("beyond_floor", False):
            return False, (f"the remaining gap is within the held-out gap floor "
                           f"({floor.rms:.3g} N rms; structured excess "
                           f"{floor.excess:.3g} <= {settings.z:g} x {floor.structured_sd:.3g}"
                           " N^2)")
    elif not res.gap_exceeds_noise(gap_before["sse"], gap_before["n"], noise=noise,
                                   z=settings.z):
        return False, "the remaining gap is within the noise floor"
    if "beyond_floor" in entry and floor is not None:
        if not entry["beyond_floor"]:
            return False, (f"best candidate {entry['effect']} shrinks the held-out gap by "
                           f"{entry['shrink_pct']:.1f} %, within what the held-out gap floor "
                           f"explains ({entry['sse_reduction_N2']:.3g} <= "
                           f"{entry['floor_threshold_N2']:.3g} N^2)")
    elif not entry["beyond_noise"]:
        return False, (f"best candidate {entry['effect']} shrinks the held-out gap by "
                       f"{entry['shrink_pct']:.1f} %, within what noise explains")
    if not entry["consistent"]:
        return False, (f"best candidate {entry['effect']} shrinks the held-out gap by "
                       f"{entry['shrink_pct']:.1f} %, but not consistently over the held-out "
                       f"trials (t = {entry['trial_t']:.2f} <= {settings.z:g}): within the "
                       "repetition scatter")
    if entry["shrink_pct"] < settings.min_shrink_pct:
        return False, (f"best candidate {entry['effect']} shrinks the held-out gap by "
                       f"{entry['shrink_pct']:.1f} % < {settings.min_shrink_pct:g} %")
    thr = entry["floor_threshold_N2"] if floor is not None and "floor_threshold_N2" in entry \
        else entry["noise_threshold_N2"]
    return True, (f"{entry['effect']} shrinks the held-out gap by {entry['shrink_pct']:.1f} %"
                  f", beyond the {'floor' if floor is not None else 'noise'} "
                  f"({entry['sse_reduction_N2']:.3g} > {thr:.3g} N^2)")


CONFIDENCE_METHOD = ("bootstrap over the held-out trials (stratified by drop height): fraction "
                     "of resamples in which the effect is still the round's best candidate and "
                     "passes the stopping rule, per-trial SSEs of the ranking, no refit")
"""``confidence_method`` of an effect judged by the held-out gap."""

KINEMATIC_CONFIDENCE_METHOD = ("normal probability that the markers' impact-speed ratio "
                               "deviates from 1 by more than the 1 % systematic allowance")
"""``confidence_method`` of ``impact_velocity`` established by the markers."""


def selection_confidence(effect: str, names: Sequence[str], sse_after: np.ndarray,
                         sse_before: np.ndarray, floor_var: np.ndarray,
                         scatter_var: np.ndarray, groups: Sequence, /, *,
                         n_ident: int, z: float, min_shrink_pct: float, resamples: int,
                         seed: int) -> float:
    """Bootstrap confidence that ``effect`` is the round's effect: the fraction of
    resamples of the held-out trials (with replacement, within each group, i.e. drop
    height) in which it has the smallest held-out SSE of the candidates ``names`` and
    passes the selection rules recomputed on the resample (:func:`selected`: rule 2 from
    the per-trial floor variances, which also stands for rule 1; rule 3 the t statistic
    of the per-trial reductions; rule 4 the shrink). No refit: the candidates' per-trial
    SSEs are fixed.

    Parameters
    ----------
    effect : str
        One of ``names``.
    names : sequence of str
        The round's gap-judged candidates (columns of the per-trial arrays).
    sse_after, floor_var, scatter_var : ndarray, shape (n_candidates, n_trials)
        Per candidate and held-out trial: SSE (N^2), floor variance ``v_i`` and its
        scatter part (N^4), :meth:`pipeline.model.residuals.GapFloor.variances`.
    sse_before : ndarray, shape (n_trials,)
        The current model's per-trial SSE (N^2).
    groups : sequence, length n_trials
    n_ident, z, min_shrink_pct, resamples, seed : keyword-only

    Returns
    -------
    float in [0, 1]

    Raises
    ------
    ModelError
        If ``effect`` is not among ``names``, the arrays' shapes disagree, or
        ``resamples < 1``.
    """
    if effect not in names:
        raise ModelError(f"effect {effect!r} is not among the candidates {list(names)}",
                         field="effect")
    A = np.atleast_2d(np.asarray(sse_after, float))
    V = np.atleast_2d(np.asarray(floor_var, float))
    VS = np.atleast_2d(np.asarray(scatter_var, float))
    b = np.asarray(sse_before, float)
    nt = b.size
    if A.shape != (len(names), nt) or V.shape != A.shape or VS.shape != A.shape \
            or len(groups) != nt:
        raise ModelError(f"per-trial arrays must be ({len(names)} candidates, {nt} trials), "
                         f"got {A.shape}, {V.shape}, {VS.shape} and {len(groups)} groups",
                         field="sse_after")
    if resamples < 1:
        raise ModelError(f"resamples must be >= 1, got {resamples}",
                         field="confidence_resamples")
    rng = np.random.default_rng(seed)
    W = np.zeros((resamples, nt))
    for g in sorted(set(groups)):
        idx = np.flatnonzero(np.array([x == g for x in groups]))
        pick = idx[rng.integers(0, idx.size, size=(resamples, idx.size))]
        np.add.at(W, (np.repeat(np.arange(resamples), idx.size), pick.ravel()), 1.0)
    j = list(names).index(effect)
    tot = W @ A.T                                             # (B, n_candidates)
    best = np.argmin(tot, axis=1) == j
    d = b[None, :] - A[j][None, :]
    drop = W @ d[0]
    thr = 2.0 * z * np.sqrt(W @ V[j] + (W @ np.sqrt(VS[j])) ** 2 / n_ident)
    rule2 = drop > thr
    mean = drop / nt
    var = (W @ d[0] ** 2 - nt * mean ** 2) / max(nt - 1, 1)
    sd = np.sqrt(np.maximum(var, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(sd > 0, mean / (sd / math.sqrt(nt)), np.where(mean > 0, np.inf, 0.0))
    rule3 = t > z
    before = W @ b
    with np.errstate(divide="ignore", invalid="ignore"):
        shrink = np.where(before > 0, 100.0 * (1.0 - np.sqrt(tot[:, j] / before)), 0.0)
    rule4 = shrink >= min_shrink_pct
    return float(np.mean(best & rule2 & rule3 & rule4))


def kinematic_confidence(measurement: Mapping[str, Any], /, *, min_deviation: float = 0.01
                         ) -> float:
    """Probability (normal, from the markers' mean and sem) that the impact-speed ratio
    deviates from 1 by more than ``min_deviation`` (the marker speed's systematic
    uncertainty): the confidence of ``impact_velocity`` established by the markers."""
    r, sem = measurement.get("speed_ratio"), measurement.get("sem")
    if r is None or sem is None:
        return float("nan")
    if sem <= 0:
        return 1.0 if abs(r - 1.0) > min_deviation else 0.0

    def phi(x: float) -> float:
        return 0.5 * (1.0 + math.erf(x / math.sqrt(2.0)))

    return float(phi((r - 1.0 - min_deviation) / sem) + phi((1.0 - min_deviation - r) / sem))


def _confidence(best: Mapping[str, Any], ranking: Sequence[Mapping[str, Any]],
                cur_gap: Mapping[str, Any], floor: res.GapFloor, prob: "Problem",
                settings: Settings) -> tuple[float, str]:
    """The confidence of a round's selected effect and its method."""
    if best.get("basis", GAP_BASIS) != GAP_BASIS:
        return kinematic_confidence(best.get("measurement", {})), KINEMATIC_CONFIDENCE_METHOD
    cand = [e for e in ranking if e.get("status") == "fitted"
            and e.get("basis", GAP_BASIS) == GAP_BASIS and "per_trial" in e]
    pt = [e["per_trial"] for e in cand]
    conf = selection_confidence(
        best["effect"], [e["effect"] for e in cand],
        np.array([p["sse_after_N2"] for p in pt]),
        np.array([p["sse"] for p in cur_gap["per_trial"]]),
        np.array([p["floor_var_N4"] for p in pt]), np.array([p["scatter_var_N4"] for p in pt]),
        [tr.height for tr in prob.heldout], n_ident=floor.n_ident, z=settings.z,
        min_shrink_pct=settings.min_shrink_pct, resamples=settings.confidence_resamples,
        seed=settings.seed)
    return conf, CONFIDENCE_METHOD


def _select(prob: Problem, base_fit: Fit, cur_preds: list[np.ndarray],
            base_gap: Mapping[str, Any], /, *, settings: Settings,
            mapper: parallel.Mapper | None,
            say: Callable[[str], None], count: FitCount | None = None) -> tuple:
    """Forward selection (issue part 3); returns the final state and the rounds."""
    ctx = prob.ctx
    current, steps, rounds = base_fit, [], []
    first_ranking: list[dict] = []
    gap_now = base_gap
    reason = "maximum number of effects reached"
    names = list(settings.candidates) or None
    for r in range(settings.max_effects):
        if count is not None:
            count.plan(rounds=settings.max_effects - r,
                       candidates=len(_applicable(names, current.spec.effects)))
        ranking, fits = rank(prob, current, cur_preds, settings=settings,
                             names=names, mapper=mapper,
                             progress=lambda n: say(f"round {r + 1}: {n}"), count=count)
        inc = fits.pop("__incumbent__", None)
        improved = None
        if inc is not None:
            current, cur_preds = inc["fit"], inc["preds"]
            gap_now = gap_measures(prob.heldout, cur_preds, settings=settings,
                                   bands=model_bands(current, ctx, settings))
            improved = {k: v for k, v in inc.items() if k not in ("fit", "preds")}
        if r == 0:
            first_ranking = ranking
        best = best_candidate(ranking)
        floor = heldout_floor(prob, cur_preds, settings=settings)
        ok, why = selected(best, gap_now, noise=prob.noise, settings=settings, floor=floor)
        conf = _confidence(best, ranking, gap_now, floor, prob, settings) if ok else None
        rounds.append({"round": r + 1, "model": list(current.spec.effects),
                       "gap_before": gap_now["rms_N"], "ranking": ranking,
                       "floor": floor.summary(),
                       "selected": best["effect"] if ok else None, "reason": why,
                       **({"confidence": conf[0]} if conf else {}),
                       **({"incumbent_improved": improved} if improved else {})})
        if not ok:
            reason = why
            break
        current, cur_preds = fits[best["effect"]]
        gap_now = gap_measures(prob.heldout, cur_preds, settings=settings,
                               bands=model_bands(current, ctx, settings))
        steps.append({"effect": best["effect"], "gap_after": gap_now["rms_N"],
                      "gap_to_noise": gap_now["rms_N"] / prob.noise.sigma
                      if prob.noise.sigma > 0 else None,
                      "shrink_pct": best["shrink_pct"], "params": best["params"],
                      "basis": best.get("basis", GAP_BASIS), "confidence": conf[0],
                      "confidence_method": conf[1]})
    return current, cur_preds, gap_now, steps, rounds, first_ranking, reason


def diagnose(prob: Problem, /, *, baseline: str, settings: Settings,
             starts: Sequence[Mapping[str, float]] = (),
             progress: Callable[[str], None] | None = None,
             on_progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """The whole diagnosis (issue parts 1-3) on a loaded problem; returns the result dict.

    Parameters
    ----------
    baseline : {'rigid', 'linear', 'bilinear'}
    starts : keyword-only
        External points (e.g. the identify stage's optimum). Not used as start points
        (the search must not depend on whether identify ran); their identification RSS
        is reported in ``baseline_fit.start_check`` as a check of the search.
    progress : callable, optional, keyword-only
        Told what is being fitted (``"round 1: two_body"``).
    on_progress : callable, optional, keyword-only
        ``on_progress(done, total)`` in model fits (the baseline's, then every
        candidate's; the total is re-estimated each round, :class:`FitCount`). The result
        does not depend on it.

    Raises
    ------
    ConfigError
        On an unknown baseline.
    """
    t0 = _time.perf_counter()
    spec = fx.ModelSpec.baseline(baseline)
    say = progress or (lambda s: None)
    # The markers' impact speed is a direct measurement: the one place it enters the
    # context, where effects read it (impact_velocity's bounds and measured basis).
    kin = kinematic_evidence(prob.trials, g=settings.g, z=settings.z)
    prob = replace(prob, ctx=prob.ctx.with_kinematics(kin, z=settings.z))
    # Scales of the bilinear break points / Hunt-Crossley reference: from the baseline's
    # linear one-body version on the identification trial, fixed for the whole diagnosis.
    lin_spec = fx.ModelSpec(tuple(e for e in spec.effects if e != "bilinear_body"))
    count = FitCount(on_progress)
    count.plan(before=1 if spec == lin_spec else 2, rounds=settings.max_effects,
               candidates=len(_applicable(list(settings.candidates) or None, spec.effects)))
    say(f"fit baseline {baseline}")
    # The search starts from the neutral point and the seeded population only, never from
    # ``starts`` (identify's optimum): every later fit is seeded from this one, so a start
    # that depends on whether identify ran changed the whole selection (on the sample
    # session a third, false effect). ``starts`` are only a cross-check of the search.
    lin_fit = fit(lin_spec, prob.ident, ctx=prob.ctx, settings=settings)
    count.add()
    start_check = _start_check(lin_fit, starts, prob=prob, settings=settings)
    x_max, v_max = relative_scales(lin_spec, lin_fit.x_model, ctx=prob.ctx,
                                   height=prob.ident[0].height, settings=settings)
    ctx = prob.ctx.with_scales(x_max=x_max, v_max=v_max)
    prob = replace(prob, ctx=ctx)
    base_fit = lin_fit if spec == lin_spec else fit(
        spec, prob.ident, ctx=ctx, settings=settings, starts=[lin_fit.values])
    if spec != lin_spec:
        count.add()
    sim = Simulator(spec, ctx, settings)
    all_preds = sim.predict(base_fit.x_model, prob.trials)
    bands = model_bands(base_fit, ctx, settings)
    located = locate(prob.trials, all_preds, settings=settings, bands=bands, noise=prob.noise)
    located["kinematics"] = kin
    by_id = {tr.trial_id: p for tr, p in zip(prob.trials, all_preds)}
    cur_preds = [by_id[tr.trial_id] if tr.trial_id in by_id else
                 sim.predict(base_fit.x_model, [tr])[0] for tr in prob.heldout]
    base_preds = list(cur_preds)
    base_gap = gap_measures(prob.heldout, cur_preds, settings=settings, bands=bands)

    # spawned worker processes (numba's threading layer must not be forked once started)
    with parallel.mapper("processes" if settings.jobs > 1 else None, jobs=settings.jobs,
                         initializer=_worker_init,
                         initargs=(tuple(settings.effect_modules),)) as m:
        out = _select(prob, base_fit, cur_preds, base_gap, settings=settings, mapper=m,
                      say=say, count=count)
    count.finish()
    current, cur_preds, gap_now, steps, rounds, first_ranking, reason = out
    effects_sel = [s["effect"] for s in steps]
    remaining = gap_now["rms_N"]
    base_floor = heldout_floor(prob, base_preds, settings=settings)
    final_floor = heldout_floor(prob, cur_preds, settings=settings)
    unexplained = unexplained_gap(prob, current, cur_preds, final_floor, effects_sel,
                                  settings=settings)
    message = ("no named effect explains the gap" if not effects_sel else
               " -> ".join(effects_sel))
    if unexplained is not None:
        message += ("; a structured gap remains that no registered effect explains"
                    if not effects_sel else "; these explain only part of the gap: a "
                    "structured gap remains")
    verdict = {
        "effects": [{"effect": s["effect"], "basis": s["basis"],
                     "confidence": s["confidence"],
                     "confidence_method": s["confidence_method"]} for s in steps],
        "steps": steps, "remaining_gap": remaining,
        "remaining_gap_to_noise": remaining / prob.noise.sigma if prob.noise.sigma > 0
        else None, "noise_floor": prob.noise.sigma,
        "floor": final_floor.summary(), "baseline_floor": base_floor.summary(),
        "unexplained": unexplained,
        "stopped_because": reason,
        "message": message,
        "evidence": _evidence(kin, first_ranking),
        "where": _where(located),
    }
    final_spec = current.spec
    return {
        "baseline": baseline, "baseline_effects": list(spec.effects),
        "baseline_fit": {"params": base_fit.values, "si": base_fit.si,
                         "ident_rss_N2": base_fit.cost, "n_fit_samples": base_fit.n,
                         "start_check": start_check,
                         **{k: v for k, v in base_fit.criteria().items() if k in ("aic", "bic")}},
        "final_fit": {"effects": list(final_spec.effects), "params": current.values,
                      "si": current.si, "ident_rss_N2": current.cost},
        "scales": {"x_max_m": x_max, "v_max_m_s": v_max},
        "gap": {"metric": "rms_residual_N", "value": base_gap["rms_N"],
                "noise_floor": prob.noise.sigma,
                "ratio_to_noise": base_gap["rms_N"] / prob.noise.sigma
                if prob.noise.sigma > 0 else None,
                "n_samples": base_gap["n"], "n_trials": len(prob.heldout),
                "window_s": [-settings.pre, settings.eval_window], "on": "held-out trials"},
        "located": located, "ranking": first_ranking, "rounds": rounds, "verdict": verdict,
        "identification_trials": [t.trial_id for t in prob.ident],
        "heldout_trials": [t.trial_id for t in prob.heldout],
        "settings": {**{k: getattr(settings, k) for k in settings.__dataclass_fields__},
                     **_search_ranges(ctx.search)},
        "seconds": _time.perf_counter() - t0, "_final_fit": current, "_base_fit": base_fit,
        "_ctx": ctx,
    }


def named(verdict: Mapping[str, Any], /) -> list[str]:
    """The names of a verdict's effects, in order (``verdict["effects"]`` holds dicts with
    ``effect``, ``basis``, ``confidence``, ``confidence_method``; older documents held the
    names themselves)."""
    return [e["effect"] if isinstance(e, Mapping) else str(e)
            for e in verdict.get("effects") or []]


def bound_warnings(rounds: Sequence[Mapping[str, Any]], /) -> list[str]:
    """One message per parameter of a selected effect fitted at a search bound (within
    :data:`pipeline.model.identification.AT_BOUND_FRAC`, 0.5 %, of its range, as identify).

    Such a value may lie beyond the bound: the effect's shrink may then be understated,
    and the fitted value is not an estimate of the quantity (e.g. a plate's in-situ
    damping to type into session.toml). Bounds that are limits of the quantity itself
    (``limits`` of the ranking entry, :class:`pipeline.model.effects.EffectParam`) are
    not reported.

    Parameters
    ----------
    rounds : sequence of mappings
        The diagnosis' ``rounds`` (``selected``, ``ranking`` entries with ``bounds``,
        ``limits`` and ``effect_params``).

    Returns
    -------
    list of str
        In round order, then in the order of the effect's parameters.
    """
    out = []
    for r in rounds:
        sel = r.get("selected")
        entry = next((e for e in r.get("ranking") or [] if e.get("effect") == sel), None)
        if not sel or entry is None:
            continue
        values, limits = entry.get("effect_params") or {}, entry.get("limits") or {}
        for name, (lo, hi) in (entry.get("bounds") or {}).items():
            v, tol = values.get(name), ident.AT_BOUND_FRAC * (hi - lo)
            hard = limits.get(name, (False, False))
            side = ("lower", lo) if v is not None and v <= lo + tol and not hard[0] else (
                ("upper", hi) if v is not None and v >= hi - tol and not hard[1] else None)
            if side:
                out.append(f"{sel}: {name} = {v:.4g} is at the {side[0]} bound {side[1]:g} "
                           f"of its search range [{lo:g}, {hi:g}]: the best value may lie "
                           f"beyond it, so the shrink of {sel} may be understated and "
                           f"{v:.4g} is not an estimate of {name}")
    return out


def unexplained_gap(prob: Problem, model: Fit, preds: Sequence[np.ndarray],
                    floor: res.GapFloor, effects: Sequence[str], /, *,
                    settings: Settings) -> dict[str, Any] | None:
    """The unexplained-gap statement of the final model, or None.

    Two levels (``level``):

    * ``"beyond_floor"``: the final model's held-out gap still exceeds the calibrated floor
      (rule 1, :attr:`pipeline.model.residuals.GapFloor.exceeds`): a structured gap
      remains that the repetitions share.
    * ``"within_floor"``: the gap is within that floor but still above the white-noise
      floor (:func:`pipeline.model.residuals.gap_exceeds_noise`, the same ``z``). The floor
      counts as repetition scatter whatever does not repeat sample by sample at the
      plate's rate: content whose phase at the samples changes with each trial's
      sub-sample impact instant (near or above the Nyquist frequency, e.g. a plate mode
      aliased at 1 kHz) lands there with the body's repetition scatter, so a gap many times
      the noise that the floor "explains" is stated too, as not attributed to any effect.

    None when the gap is within the white-noise floor. Where it lies is :func:`locate` on
    the final model's held-out residuals (dominant phase and band) and the floor's
    per-height structured part (the height where the part shared by the repetitions is
    largest); its signature is :func:`pipeline.model.residuals.residual_signature`.
    """
    masks = eval_masks(prob.heldout, settings)
    resid = [(tr.measured - p)[m] for tr, p, m in zip(prob.heldout, preds, masks)]
    sse = float(sum(np.sum(r ** 2) for r in resid))
    n = int(sum(r.size for r in resid))
    if floor.exceeds:
        level = "beyond_floor"
    elif res.gap_exceeds_noise(sse, n, noise=prob.noise, z=settings.z):
        level = "within_floor"
    else:
        return None
    loc = locate(prob.heldout, preds, settings=settings,
                 bands=model_bands(model, prob.ctx, settings), noise=prob.noise)
    ph = max(loc["phase"], key=loc["phase"].get)
    bd = max(loc["band"], key=loc["band"].get)
    per_h = floor.summary()["per_height"]
    hk = max(per_h, key=lambda k: per_h[k]["structured_rms_n"] or 0.0)
    sig = res.residual_signature(resid, [tr.t[m] for tr, m in zip(prob.heldout, masks)],
                                 [(tr.t_A, tr.t_B, tr.t_D) for tr in prob.heldout],
                                 rate=settings.rate, sigma=prob.noise.sigma, z=settings.z)
    gap = loc["rms_N"]
    ratio = gap / floor.rms if floor.rms > 0 else float("inf")
    after_d = {"negative": ", the measured force below the model after D (tension the "
               "model lacks)", "positive": ", the measured force above the model after D",
               "none": ""}[sig["sign_after_D"]]
    who = ("the named effects (" + ", ".join(effects) + ") explain only part of the gap"
           if effects else "no registered effect explains it")
    where = (f"mostly in {ph} and the {bd} band, largest at {per_h[hk]['height_m']:g} m; "
             f"dominant frequency {sig['dominant_hz']:.0f} Hz{after_d}")
    if level == "beyond_floor":
        statement = (f"a structured gap remains: {gap:.3g} N rms on the held-out trials "
                     f"against a floor of {floor.rms:.3g} N ({ratio:.2f} x), {where}; {who}")
    else:
        statement = (f"a gap remains that no named effect removes: {gap:.3g} N rms, "
                     f"{gap / prob.noise.sigma:.0f} x the noise floor {prob.noise.sigma:.3g} "
                     f"N, within the held-out gap floor {floor.rms:.3g} N (what repeats "
                     f"only up to the repetitions' scatter or the sub-sample impact "
                     f"instant), {where}; "
                     + ("the named effects (" + ", ".join(effects) + ") explain only part "
                        "of it" if effects else "it is not attributed to any effect"))
    return {"statement": statement, "level": level, "phase": ph, "phase_share": loc["phase"][ph],
            "band": bd, "band_share": loc["band"][bd], "height_m": per_h[hk]["height_m"],
            "gap_rms_n": gap, "floor_rms_n": floor.rms, "ratio": ratio,
            "structured_rms_n": floor.summary()["structured_rms_n"],
            "excess_N2": floor.excess, "sd_N2": floor.structured_sd, "signature": sig}


_RANGES = ("mass_range_frac", "freq_range_hz", "zeta_range", "x_bl_range_frac",
           "v_bl_range_frac", "alpha_k_range", "alpha_c_range")
"""The ``[identify]`` search ranges the diagnosis' models use (recorded with its settings)."""


def _search_ranges(search: IdentifyConfig) -> dict[str, list[float]]:
    return {k: [float(v) for v in getattr(search, k)] for k in _RANGES}


def _start_check(lin_fit: Fit, starts: Sequence[Mapping[str, float]], /, *,
                 prob: Problem, settings: Settings) -> list[dict[str, Any]]:
    """Identification RSS (N^2) of each external start (e.g. identify's optimum, no time
    shift) under the diagnosis' own objective, against the found optimum's: a search
    that missed a better point shows ``better_than_search: true``."""
    out = []
    sim = Simulator(lin_fit.spec, prob.ctx, settings)
    coords = lin_fit.spec.coordinates(prob.ctx)
    for s in starts:
        x = np.array([[float(np.clip(s.get(c.name, c.neutral), c.lo, c.hi))
                       for c in coords]])
        c = float(sim.rss(x, prob.ident, stop=settings.fit_window)[0])
        out.append({"ident_rss_N2": c, "search_ident_rss_N2": lin_fit.cost,
                    "better_than_search": bool(c < lin_fit.cost)})
    return out


def _evidence(kin: Mapping[str, Any], ranking: Sequence[Mapping[str, Any]]) -> list[dict]:
    """Effects seen directly in the measurements although they do not shrink the gap
    (kept as a record of the marker evidence; such an effect is also in the verdict,
    with ``basis: "kinematics"``)."""
    if not kin.get("detected"):
        return []
    iv = next((e for e in ranking if e["effect"] == "impact_velocity"), {})
    return [{"effect": "impact_velocity", "source": "head markers before impact",
             "speed_ratio": kin["speed_ratio"], "sem": kin["sem"],
             "gap_shrink_pct": iv.get("shrink_pct"),
             "note": "a constant impact-speed factor is absorbed by the fitted mass: it "
                     "does not change the force gap"}]


def _where(located: Mapping[str, Any]) -> dict[str, Any]:
    """The dominant phase, band and height of the baseline's gap, in a few words."""
    ph = max(located["phase"], key=located["phase"].get)
    bd = max(located["band"], key=located["band"].get)
    hs = located["height"]
    hmax = max(hs, key=lambda k: hs[k]["rms_N"]) if hs else None
    return {"phase": ph, "phase_share": located["phase"][ph], "band": bd,
            "band_share": located["band"][bd], "worst_height_m": hs[hmax]["height_m"]
            if hmax else None, "amplitude_dependent":
            located["height_trend"]["amplitude_dependent"],
            "gap_to_noise": located["noise"]["gap_to_noise"]}


__all__ = ["TrialData", "Settings", "settings", "SHIFT_STEP_S", "Simulator", "relative_scales", "Fit", "fit",
           "gap_measures", "locate", "Problem", "rank", "selected", "diagnose",
           "model_bands", "eval_masks", "sample_keys", "sample_offsets", "heldout_floor", "selection_confidence",
           "kinematic_confidence", "unexplained_gap", "named", "bound_warnings",
           "CONFIDENCE_METHOD"]

"""Numerics of the child-model identification (paper §4, eq. 7): no I/O.

The search is written against an *evaluator*: a callable that takes a mapping of body
parameter arrays (SI: ``mass`` kg, ``stiffness`` N/m, ``damping`` N*s/m and, for the
bilinear body, ``x_bl`` m, ``v_bl`` m/s, ``alpha_k``, ``alpha_c``) broadcast to ``n`` sets
and returns the ``n`` residual sums of squares of eq. 7 (N^2). The identify stage builds it
on the batched kernel (:func:`pipeline.model.kernel.simulate_batch`); tests may build it on
anything. Keeping the search independent of the simulator is what makes the distributed
and the single-machine runs provably identical: both evaluate exactly the same chunks of
parameter sets (:func:`chunk_bounds`) and reduce them in the same order.

A *mapper* ``mapper(fn, items) -> list`` runs ``fn`` over ``items`` and returns the results
in order: :func:`local_map` here, a dask.distributed client in the identify stage.

Parameter spaces (search coordinates, paper §4 ranges)
------------------------------------------------------
* linear: ``mass_frac`` (fraction of the dummy mass), ``freq_hz``, ``zeta``;
* bilinear: the same three for the first branch, then ``x_bl_frac`` and ``v_bl_frac``
  (fractions of the linear model's peak relative displacement ``x_max`` (m) and velocity
  ``v_max`` (m/s) at the identification test), ``alpha_k = k2/k1`` and ``alpha_c = c2/c1``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from ..errors import ModelError

Evaluator = Callable[[Mapping[str, np.ndarray]], np.ndarray]
Mapper = Callable[[Callable[[Any], Any], Sequence[Any]], list]

LINEAR_NAMES = ("mass_frac", "freq_hz", "zeta")
BILINEAR_NAMES = ("mass_frac", "freq_hz", "zeta", "x_bl_frac", "v_bl_frac", "alpha_k",
                  "alpha_c")


def local_map(fn: Callable[[Any], Any], items: Sequence[Any], /) -> list:
    """Run ``fn`` over ``items`` in this process, in order (the reference mapper)."""
    return [fn(item) for item in items]


# --------------------------------------------------------------------------- measured data
def cost_samples(time: np.ndarray, force: np.ndarray, /, *, impact_time: float,
                 window: float = 0.010, baseline: float = 0.1,
                 guard: float = 0.002) -> tuple[np.ndarray, np.ndarray, float]:
    """The measured samples entering the cost (eq. 7), tared, and their model times.

    Parameters
    ----------
    time : ndarray, shape (n,)
        Sample instants of the recording in s.
    force : ndarray, shape (n,)
        Vertical plate force in N, compression positive.
    impact_time : float
        Sub-sample impact (first contact) instant in s, from the screen stage.
    window : float, keyword-only
        Length of the cost window after the impact in s (paper: 0.010 s, i.e. ten 1 kHz
        samples).
    baseline : float, keyword-only
        Length in s of the pre-impact stretch whose mean is the tare.
    guard : float, keyword-only
        Gap in s between the end of the baseline stretch and the impact, so that neither
        the onset nor an anti-alias filter's pre-ringing leaks into the tare.

    Returns
    -------
    sample_times : ndarray
        ``t_k - impact_time`` in s for the samples with ``impact_time < t_k <=
        impact_time + window`` (the instants the model is evaluated at).
    measured : ndarray
        The tared force at those samples in N.
    tare : float
        The subtracted baseline mean in N.

    Raises
    ------
    ModelError
        If the window holds no sample or the baseline stretch is empty / not finite.
    """
    t = np.asarray(time, dtype=float)
    fz = np.asarray(force, dtype=float)
    if t.shape != fz.shape or t.ndim != 1:
        raise ModelError(f"time and force must be 1-D of equal length, got {t.shape} and "
                         f"{fz.shape}", field="Fz")
    base = (t >= impact_time - guard - baseline) & (t <= impact_time - guard)
    if not base.any():
        raise ModelError(f"no pre-impact baseline samples in the {baseline} s before "
                         f"impact at {impact_time:.6f} s", field="Fz")
    tare = float(np.mean(fz[base]))
    if not np.isfinite(tare):
        raise ModelError("pre-impact baseline contains NaN", field="Fz")
    # A tiny tolerance so that a sample exactly at impact + window counts (float rounding).
    sel = (t > impact_time) & (t <= impact_time + window + 1e-9)
    if not sel.any():
        raise ModelError(f"no samples in the {window} s after impact at {impact_time:.6f} s",
                         field="Fz")
    meas = fz[sel] - tare
    if not np.all(np.isfinite(meas)):
        raise ModelError("NaN in the plate force inside the cost window", field="Fz")
    return t[sel] - impact_time, meas, tare


def baseline_noise(time: np.ndarray, force: np.ndarray, /, *, impact_time: float,
                   baseline: float = 0.1, guard: float = 0.002) -> float:
    """Standard deviation (N) of the pre-impact stretch used as the tare (the noise floor
    a good fit's residual should approach). NaN if fewer than 3 samples."""
    t = np.asarray(time, dtype=float)
    base = (t >= impact_time - guard - baseline) & (t <= impact_time - guard)
    vals = np.asarray(force, dtype=float)[base]
    return float(np.std(vals, ddof=1)) if vals.size >= 3 else float("nan")


def at_bounds(space: "ParameterSpace", x: np.ndarray, /, *, frac: float = 0.005) -> list[str]:
    """Names of the coordinates within ``frac`` of their range from a bound."""
    x = np.asarray(x, dtype=float)
    span = space.upper - space.lower
    near = (x - space.lower < frac * span) | (space.upper - x < frac * span)
    return [n for n, b in zip(space.names, near) if b]


# --------------------------------------------------------------------------- parameters
def modal_to_physical(mass: np.ndarray, freq_hz: np.ndarray,
                      zeta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Stiffness (N/m) and damping (N*s/m) of an SDOF from mass (kg), f (Hz), zeta (-)."""
    omega = 2.0 * np.pi * np.asarray(freq_hz, dtype=float)
    m = np.asarray(mass, dtype=float)
    return m * omega ** 2, 2.0 * np.asarray(zeta, dtype=float) * m * omega


@dataclass(frozen=True)
class ParameterSpace:
    """Search coordinates of a child model and their map to the kernel's SI parameters.

    Parameters
    ----------
    names : tuple of str
        Coordinate names (:data:`LINEAR_NAMES` or :data:`BILINEAR_NAMES`).
    bounds : tuple of (lo, hi)
        Search bounds per coordinate (``mass_frac`` as a fraction, ``freq_hz`` in Hz, the
        others dimensionless).
    dummy_mass : float
        Mass of the dummy in kg (session.toml ``[dummy] mass_kg``).
    x_max, v_max : float
        Reference relative displacement (m) and velocity (m/s) for the bilinear break
        points; ignored by the linear space.
    """

    names: tuple[str, ...]
    bounds: tuple[tuple[float, float], ...]
    dummy_mass: float
    x_max: float = float("nan")
    v_max: float = float("nan")

    def __post_init__(self) -> None:
        if len(self.names) != len(self.bounds):
            raise ModelError(f"{len(self.names)} names but {len(self.bounds)} bounds")
        for n, (lo, hi) in zip(self.names, self.bounds):
            if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
                raise ModelError(f"bounds must satisfy lo < hi, got ({lo}, {hi})", field=n)
        if not self.dummy_mass > 0:
            raise ModelError(f"dummy mass must be positive, got {self.dummy_mass}",
                             field="mass_kg")
        if self.bilinear and not (self.x_max > 0 and self.v_max > 0):
            raise ModelError(f"bilinear space needs positive x_max and v_max, got "
                             f"{self.x_max}, {self.v_max}")

    @property
    def bilinear(self) -> bool:
        return len(self.names) == len(BILINEAR_NAMES)

    @property
    def lower(self) -> np.ndarray:
        return np.array([b[0] for b in self.bounds])

    @property
    def upper(self) -> np.ndarray:
        return np.array([b[1] for b in self.bounds])

    def to_kernel(self, x: np.ndarray, /) -> dict[str, np.ndarray]:
        """Map search coordinates ``x`` (shape (n, d)) to the kernel's SI body parameters."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        if x.shape[1] != len(self.names):
            raise ModelError(f"expected {len(self.names)} coordinates per set, got "
                             f"{x.shape[1]}")
        mass = x[:, 0] * self.dummy_mass
        k, c = modal_to_physical(mass, x[:, 1], x[:, 2])
        out = {"mass": mass, "stiffness": k, "damping": c}
        if self.bilinear:
            out.update(x_bl=x[:, 3] * self.x_max, v_bl=x[:, 4] * self.v_max,
                       alpha_k=x[:, 5].copy(), alpha_c=x[:, 6].copy())
        return out

    def as_dict(self, x: np.ndarray, /) -> dict[str, float]:
        """One parameter vector as named values, plus the SI equivalents."""
        x = np.asarray(x, dtype=float).ravel()
        out = {n: float(v) for n, v in zip(self.names, x)}
        si = self.to_kernel(x[None, :])
        out.update({f"{k}_si": float(v[0]) for k, v in si.items()})
        return out


def linear_space(*, dummy_mass: float, mass_range_frac: tuple[float, float] = (0.25, 1.0),
                 freq_range_hz: tuple[float, float] = (5.0, 200.0),
                 zeta_range: tuple[float, float] = (0.01, 0.70)) -> ParameterSpace:
    """The linear child's search space (paper §4 ranges by default)."""
    return ParameterSpace(LINEAR_NAMES, (tuple(mass_range_frac), tuple(freq_range_hz),
                                         tuple(zeta_range)), float(dummy_mass))


def bilinear_space(*, dummy_mass: float, x_max: float, v_max: float,
                   mass_range_frac: tuple[float, float] = (0.25, 1.0),
                   freq_range_hz: tuple[float, float] = (5.0, 200.0),
                   zeta_range: tuple[float, float] = (0.01, 0.70),
                   x_bl_range_frac: tuple[float, float] = (0.25, 0.75),
                   v_bl_range_frac: tuple[float, float] = (0.25, 0.75),
                   alpha_k_range: tuple[float, float] = (0.25, 5.0),
                   alpha_c_range: tuple[float, float] = (0.25, 5.0)) -> ParameterSpace:
    """The bilinear child's seven-parameter search space (paper §4 ranges by default)."""
    return ParameterSpace(BILINEAR_NAMES, (tuple(mass_range_frac), tuple(freq_range_hz),
                                           tuple(zeta_range), tuple(x_bl_range_frac),
                                           tuple(v_bl_range_frac), tuple(alpha_k_range),
                                           tuple(alpha_c_range)),
                          float(dummy_mass), float(x_max), float(v_max))


# --------------------------------------------------------------------------- grids
def grid_axis(lo: float, hi: float, step: float, /) -> np.ndarray:
    """Grid values from ``lo`` to ``hi`` inclusive at ``step`` (the last one clipped to hi).

    Raises
    ------
    ModelError
        If ``step`` is not positive or ``hi < lo``.
    """
    if not step > 0 or hi < lo:
        raise ModelError(f"need step > 0 and hi >= lo, got lo={lo}, hi={hi}, step={step}")
    n = int(math.floor((hi - lo) / step + 1e-9)) + 1
    ax = lo + step * np.arange(n)
    if hi - ax[-1] > 1e-9 * max(1.0, abs(hi)):
        ax = np.append(ax, hi)
    return np.round(ax, 12)


def chunk_bounds(n: int, chunk: int, /) -> list[tuple[int, int]]:
    """Fixed ``[start, stop)`` chunks of ``range(n)``: the unit of work, local or remote."""
    if chunk < 1:
        raise ModelError(f"chunk size must be >= 1, got {chunk}")
    return [(s, min(s + chunk, n)) for s in range(0, n, chunk)]


def grid_points(axes: Sequence[np.ndarray], start: int, stop: int, /) -> np.ndarray:
    """Rows ``start:stop`` of the C-ordered Cartesian product of ``axes``, shape (k, d)."""
    shape = tuple(len(a) for a in axes)
    idx = np.unravel_index(np.arange(start, stop), shape)
    return np.column_stack([np.asarray(a, dtype=float)[i] for a, i in zip(axes, idx)])


@dataclass(frozen=True)
class GridChunk:
    """One unit of grid work, picklable so it can run on a dask worker."""

    axes: tuple[np.ndarray, ...]
    start: int
    stop: int
    space: ParameterSpace
    evaluate: Evaluator

    def __call__(self) -> np.ndarray:
        x = grid_points(self.axes, self.start, self.stop)
        return np.asarray(self.evaluate(self.space.to_kernel(x)), dtype=float)


def _run_chunk(chunk: GridChunk) -> np.ndarray:
    return chunk()


@dataclass(frozen=True)
class GridResult:
    """Exhaustive-grid outcome: the cost cube and its minimum (first index on ties)."""

    axes: tuple[np.ndarray, ...]
    cost: np.ndarray
    best_index: tuple[int, ...]
    best_x: np.ndarray
    best_cost: float
    n_evaluations: int

    def profiles(self) -> list[np.ndarray]:
        """Per axis, the minimum cost over all other axes (profile cost curves)."""
        out = []
        for ax in range(self.cost.ndim):
            others = tuple(i for i in range(self.cost.ndim) if i != ax)
            out.append(np.nanmin(self.cost, axis=others))
        return out


def grid_search(space: ParameterSpace, axes: Sequence[np.ndarray], evaluate: Evaluator, /,
                *, chunk: int = 65536, mapper: Mapper = local_map) -> GridResult:
    """Evaluate every point of the grid ``axes`` (exhaustive search).

    Parameters
    ----------
    space : ParameterSpace
        Maps grid coordinates to kernel parameters.
    axes : sequence of ndarray
        One axis per coordinate of ``space``.
    evaluate : Evaluator
        Returns the cost of each parameter set (N^2).
    chunk : int, keyword-only
        Sets per unit of work; the same chunks are evaluated whatever the mapper.
    mapper : Mapper, keyword-only
        How the chunks are run (:func:`local_map` or a distributed one).

    Returns
    -------
    GridResult
        Non-finite costs (unstable or failed sets) are treated as +inf. The minimum is the
        first flat index of the smallest cost (``numpy.argmin``), so ties resolve the same
        way everywhere.

    Raises
    ------
    ModelError
        If the number of axes does not match the space.
    """
    axes = tuple(np.asarray(a, dtype=float) for a in axes)
    if len(axes) != len(space.names):
        raise ModelError(f"{len(axes)} grid axes for {len(space.names)} parameters")
    n = int(np.prod([len(a) for a in axes]))
    tasks = [GridChunk(axes, s, e, space, evaluate) for s, e in chunk_bounds(n, chunk)]
    parts = mapper(_run_chunk, tasks)
    cost = np.concatenate([np.asarray(p, dtype=float) for p in parts])
    if cost.shape != (n,):
        raise ModelError(f"evaluator returned {cost.shape[0]} costs for {n} sets")
    cost = np.where(np.isfinite(cost), cost, np.inf)
    flat = int(np.argmin(cost))
    idx = tuple(int(i) for i in np.unravel_index(flat, [len(a) for a in axes]))
    best_x = np.array([a[i] for a, i in zip(axes, idx)])
    return GridResult(axes, cost.reshape([len(a) for a in axes]), idx, best_x,
                      float(cost[flat]), n)


# --------------------------------------------------------------------------- local refinement
@dataclass(frozen=True)
class RefineResult:
    x: np.ndarray
    cost: float
    n_evaluations: int
    success: bool
    message: str
    offset: float = 0.0


def refine(space: ParameterSpace, x0: np.ndarray, cost: Callable[[np.ndarray], float], /,
           *, xatol: float = 1e-5, frtol: float = 1e-9, maxiter: int = 4000,
           extra_bounds: Sequence[tuple[float, float]] = (),
           extra_x0: Sequence[float] = ()) -> RefineResult:
    """Bounded local refinement (scipy Nelder-Mead) in coordinates scaled to [0, 1].

    Nelder-Mead rather than a gradient method because the bilinear model's cost has kinks
    (the branch switches at time-step resolution) and finite-difference gradients of a
    time-stepped cost are noisy at small steps.

    Parameters
    ----------
    space : ParameterSpace
        Provides the bounds of the body coordinates.
    x0 : ndarray, shape (d,)
        Start (typically the grid or population optimum).
    cost : callable
        ``cost(x) -> float`` where ``x`` holds the body coordinates followed by the extra
        ones (e.g. a fitted time offset).
    xatol, frtol, maxiter : keyword-only
        Nelder-Mead tolerances: on the coordinates scaled to [0, 1] (1e-5 of a range is
        0.002 Hz of 5-200 Hz) and on the cost *relative* to the start cost (scipy's fatol
        is absolute; costs range from 1e-1 to 1e5 N^2 between data sets).
    extra_bounds, extra_x0 : keyword-only
        Bounds and start values of extra coordinates appended after the body ones.

    Returns
    -------
    RefineResult
        The refined coordinates (body then extra), never worse than ``x0``.
    """
    from scipy.optimize import minimize

    lo = np.concatenate([space.lower, [b[0] for b in extra_bounds]])
    hi = np.concatenate([space.upper, [b[1] for b in extra_bounds]])
    start = np.concatenate([np.asarray(x0, dtype=float).ravel(), np.asarray(extra_x0, float)])
    if start.shape != lo.shape:
        raise ModelError(f"start has {start.shape[0]} coordinates, bounds {lo.shape[0]}")
    span = hi - lo
    n_eval = [0]

    def scaled_cost(u: np.ndarray) -> float:
        n_eval[0] += 1
        val = float(cost(lo + np.clip(u, 0.0, 1.0) * span))
        return val if np.isfinite(val) else 1e300

    u0 = np.clip((start - lo) / span, 0.0, 1.0)
    f0 = scaled_cost(u0)
    # An initial simplex of 5 % of each range keeps the search local to the grid cell.
    simplex = np.vstack([u0] + [np.clip(u0 + 0.05 * np.eye(len(u0))[i] *
                                        (1 if u0[i] < 0.95 else -1), 0, 1)
                                for i in range(len(u0))])
    res = minimize(scaled_cost, u0, method="Nelder-Mead", bounds=[(0.0, 1.0)] * len(u0),
                   options={"xatol": xatol, "fatol": max(frtol * abs(f0), 1e-300),
                            "maxiter": maxiter,
                            "initial_simplex": simplex})
    u, f = (res.x, float(res.fun)) if res.fun <= f0 else (u0, f0)
    x = lo + np.clip(u, 0.0, 1.0) * span
    nd = len(space.names)
    return RefineResult(x[:nd], f, n_eval[0], bool(res.success), str(res.message),
                        float(x[nd]) if len(x) > nd else 0.0)


# --------------------------------------------------------------------------- population search
@dataclass(frozen=True)
class PopulationRun:
    """One differential-evolution run: picklable, deterministic given its seed."""

    space: ParameterSpace
    evaluate: Evaluator
    seed: int
    popsize: int = 20
    maxiter: int = 200
    tol: float = 1e-8
    init_points: tuple[tuple[float, ...], ...] = ()

    def __call__(self) -> dict[str, Any]:
        from scipy.optimize import differential_evolution

        space, evaluate = self.space, self.evaluate
        n_eval = [0]

        def vec_cost(x: np.ndarray) -> np.ndarray:
            # scipy passes x with shape (d, S) when vectorized=True.
            pts = np.asarray(x, dtype=float).T
            n_eval[0] += pts.shape[0]
            c = np.asarray(evaluate(space.to_kernel(pts)), dtype=float)
            return np.where(np.isfinite(c), c, 1e300)

        d = len(space.names)
        init: Any = "sobol"
        if self.init_points:
            rng = np.random.default_rng(self.seed)
            m = self.popsize * d
            base = space.lower + rng.random((m, d)) * (space.upper - space.lower)
            pts = np.clip(np.asarray(self.init_points, float), space.lower, space.upper)
            base[: len(pts)] = pts
            init = base
        res = differential_evolution(
            vec_cost, list(space.bounds), strategy="best1bin", popsize=self.popsize,
            maxiter=self.maxiter, tol=self.tol, atol=0.0, mutation=(0.5, 1.0),
            recombination=0.9, rng=np.random.default_rng(self.seed), polish=False,
            init=init, updating="deferred", vectorized=True)
        return {"seed": self.seed, "x": np.asarray(res.x, float), "cost": float(res.fun),
                "n_evaluations": n_eval[0], "n_generations": int(res.nit),
                "converged": bool(res.success), "message": str(res.message)}


def _run_population(run: PopulationRun) -> dict[str, Any]:
    return run()


def population_search(space: ParameterSpace, evaluate: Evaluator, /, *,
                      seeds: Sequence[int], popsize: int = 20, maxiter: int = 200,
                      tol: float = 1e-8, init_points: Sequence[Sequence[float]] = (),
                      mapper: Mapper = local_map) -> list[dict[str, Any]]:
    """Independent differential-evolution restarts, one per seed (global search).

    Each restart is a deterministic unit of work (its seed fixes every random draw), so a
    distributed mapper returns exactly what :func:`local_map` returns. Agreement of the
    restarts' best costs and parameters is the evidence that the optimum is global.

    Parameters
    ----------
    space : ParameterSpace
    evaluate : Evaluator
        Vectorised cost; called with a whole generation at a time.
    seeds : sequence of int, keyword-only
    popsize, maxiter, tol : keyword-only
        scipy ``differential_evolution`` settings (population = popsize x dimensions).
    init_points : keyword-only
        Points placed into every initial population (e.g. the linear optimum extended to
        the bilinear space); the rest of the population is uniform random.
    mapper : Mapper, keyword-only

    Returns
    -------
    list of dict
        Per seed: ``seed, x, cost, n_evaluations, n_generations, converged, message``.
    """
    runs = [PopulationRun(space, evaluate, int(s), int(popsize), int(maxiter), float(tol),
                          tuple(tuple(float(v) for v in p) for p in init_points))
            for s in seeds]
    return mapper(_run_population, runs)


# --------------------------------------------------------------------------- statistics
def spread(samples: np.ndarray, names: Sequence[str], /) -> dict[str, Any]:
    """Mean, standard deviation, percentiles and correlation matrix of estimates.

    Parameters
    ----------
    samples : ndarray, shape (n, d)
        One row of parameter estimates per repetition.
    names : sequence of str
        Parameter names (length d).

    Returns
    -------
    dict
        ``n``, per name ``{mean, std, cv, p05, p50, p95, min, max}``, and ``correlation``
        (Pearson, d x d nested lists; NaN where a parameter did not vary).
    """
    s = np.atleast_2d(np.asarray(samples, dtype=float))
    out: dict[str, Any] = {"n": int(s.shape[0]), "names": list(names), "parameters": {}}
    for j, name in enumerate(names):
        col = s[:, j]
        mean = float(np.mean(col))
        std = float(np.std(col, ddof=1)) if len(col) > 1 else float("nan")
        out["parameters"][name] = {
            "mean": mean, "std": std, "cv": std / abs(mean) if mean else float("nan"),
            "p05": float(np.percentile(col, 5)), "p50": float(np.median(col)),
            "p95": float(np.percentile(col, 95)), "min": float(col.min()),
            "max": float(col.max())}
    if s.shape[0] > 2:
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = np.corrcoef(s, rowvar=False)
    else:
        corr = np.full((s.shape[1], s.shape[1]), np.nan)
    out["correlation"] = np.atleast_2d(corr).tolist()
    return out


def local_curvature(cost: Callable[[np.ndarray], float], x: np.ndarray, /, *,
                    rel_step: float = 1e-3, n_samples: int,
                    residual_dof: int | None = None) -> dict[str, Any]:
    """Gauss-Newton style covariance from the finite-difference Hessian of the RSS.

    ``cov = 2 s^2 H^-1`` with ``s^2 = RSS / (n - d)``: the usual least-squares
    approximation. Reported as a second, local opinion next to the repetition spread.

    Returns
    -------
    dict
        ``std`` (per coordinate), ``correlation`` (d x d), ``hessian``; NaN entries if the
        Hessian is not positive definite (a flat or kinked valley).
    """
    x = np.asarray(x, dtype=float)
    d = len(x)
    h = rel_step * np.maximum(np.abs(x), 1e-3)
    f0 = cost(x)
    H = np.empty((d, d))
    for i in range(d):
        for j in range(i, d):
            ei, ej = np.eye(d)[i] * h[i], np.eye(d)[j] * h[j]
            if i == j:
                H[i, i] = (cost(x + ei) - 2 * f0 + cost(x - ei)) / h[i] ** 2
            else:
                H[i, j] = H[j, i] = (cost(x + ei + ej) - cost(x + ei - ej) - cost(x - ei + ej)
                                     + cost(x - ei - ej)) / (4 * h[i] * h[j])
    dof = residual_dof if residual_dof is not None else n_samples - d
    s2 = f0 / max(dof, 1)
    try:
        np.linalg.cholesky(H)
        cov = 2.0 * s2 * np.linalg.inv(H)
        std = np.sqrt(np.diag(cov))
        corr = cov / np.outer(std, std)
    except np.linalg.LinAlgError:
        std = np.full(d, np.nan)
        corr = np.full((d, d), np.nan)
    return {"std": std.tolist(), "correlation": corr.tolist(), "hessian": H.tolist(),
            "residual_variance": float(s2)}


__all__ = [
    "Evaluator", "Mapper", "LINEAR_NAMES", "BILINEAR_NAMES", "local_map", "cost_samples",
    "baseline_noise", "at_bounds", "modal_to_physical", "ParameterSpace", "linear_space", "bilinear_space", "grid_axis",
    "chunk_bounds", "grid_points", "GridResult", "grid_search", "RefineResult", "refine",
    "population_search", "spread", "local_curvature",
]

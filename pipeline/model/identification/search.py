"""The searches of the identification (paper §4): exhaustive grid, population, local.

The search is written against an *evaluator*: a callable that takes a mapping of body
parameter arrays (SI: ``mass`` kg, ``stiffness`` N/m, ``damping`` N*s/m and, for the
bilinear body, ``x_bl`` m, ``v_bl`` m/s, ``alpha_k``, ``alpha_c``) broadcast to ``n`` sets
and returns the ``n`` residual sums of squares of eq. 7 (N^2). The identification builds it
on the batched kernel (:class:`.cost.KernelCost`); tests may build it on anything. Keeping
the search independent of the simulator is what makes the distributed and the
single-machine runs provably identical: both evaluate exactly the same chunks of parameter
sets (:func:`chunk_bounds`) and reduce them in the same order.

A *mapper* ``mapper(fn, items) -> list`` runs ``fn`` over ``items`` and returns the results
in order: a :class:`pipeline.parallel.Mapper` (by default
:data:`pipeline.parallel.INPROCESS`; a process pool or dask from the identify stage), or
any callable of that form.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ...errors import ModelError
from ...parallel import INPROCESS
from .space import ParameterSpace

Evaluator = Callable[[Mapping[str, np.ndarray]], np.ndarray]
Mapper = Callable[[Callable[[Any], Any], Sequence[Any]], list]
#: ``on_progress(done, total)``: told how many units of work are done (of how many).
OnProgress = Callable[[int, int], None]


def map_progress(mapper: Mapper, fn: Callable[[Any], Any], items: Sequence[Any], /, *,
                 on_progress: OnProgress | None = None, done: int = 0,
                 total: int | None = None, weight: int | Sequence[int] = 1) -> list:
    """``mapper(fn, items)``, telling ``on_progress`` as the units finish.

    Without a callback this is one mapper call. With one, the items go to the mapper in
    batches (one at a time in this process; on a pool of ``workers`` about a tenth of the
    items, a whole multiple of ``workers``, so that a pool waits for its slowest unit at
    most ~10 times) and ``on_progress(done, total)`` is called after each batch: the same
    units run, each exactly once, and come back in the same order, so the result is
    identical.

    Parameters
    ----------
    mapper : Mapper
    fn : callable
        One unit of work.
    items : sequence
    on_progress : callable, optional, keyword-only
        ``on_progress(done, total)``.
    done, total : int, keyword-only
        Units done before these items, and in all (default ``done + weight * len(items)``).
    weight : int or sequence of int, keyword-only
        Units each item counts for (one number, or one per item: e.g. the parameter sets
        in each chunk).
    """
    items = list(items)
    if on_progress is None:
        return mapper(fn, items)
    weights = ([int(weight)] * len(items) if isinstance(weight, (int, np.integer))
               else [int(w) for w in weight])
    if len(weights) != len(items):
        raise ModelError(f"{len(weights)} weights for {len(items)} items")
    total = done + sum(weights) if total is None else total
    workers = max(int(getattr(mapper, "workers", 1)), 1)
    batch = 1 if workers == 1 else workers * max(1, -(-len(items) // (10 * workers)))
    out: list = []
    for lo in range(0, len(items), batch):
        out.extend(mapper(fn, items[lo:lo + batch]))
        done += sum(weights[lo:lo + batch])
        on_progress(done, total)
    return out


# --------------------------------------------------------------------------- grids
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
    """One unit of grid work, picklable so it can run on a dask worker.

    ``bounds`` (one array per axis, N^2): the lowest cost seen so far at each node of
    each axis (the profiles so far). With them, and an evaluator that has a
    ``bounded(params, stop_above)`` method, a set whose cost exceeds the largest of its
    nodes' bounds (one per axis) may stop early: it can be neither the grid's minimum nor
    any profile's, and its cost comes back as +inf (as does any set above that bound).
    """

    axes: tuple[np.ndarray, ...]
    start: int
    stop: int
    space: ParameterSpace
    evaluate: Evaluator
    bounds: tuple[np.ndarray, ...] | None = None

    def __call__(self) -> np.ndarray:
        x = grid_points(self.axes, self.start, self.stop)
        params = self.space.to_kernel(x)
        bounded = getattr(self.evaluate, "bounded", None)
        if self.bounds is None or bounded is None:
            return np.asarray(self.evaluate(params), dtype=float)
        idx = np.unravel_index(np.arange(self.start, self.stop), [len(a) for a in self.axes])
        stop = np.max(np.vstack([b[i] for b, i in zip(self.bounds, idx)]), axis=0)
        c = np.asarray(bounded(params, stop), dtype=float)
        return np.where(c > stop, np.inf, c)


def _run_chunk(chunk: GridChunk) -> np.ndarray:
    return chunk()


def _pruned_chunks(space: ParameterSpace, axes: tuple[np.ndarray, ...], evaluate: Evaluator,
                   bounds: list[tuple[int, int]], /, *, mapper: Mapper,
                   on_progress: OnProgress | None, done: int, total: int | None
                   ) -> list[np.ndarray]:
    """The grid's chunks with early stopping against the profiles known so far.

    First the slab through the middle node of the first axis and the line along the
    first axis through the slab's best set are evaluated whole: every node of every axis
    then has a cost bound (a set's cost bounds its nodes' profile values). Then the chunks
    run in order, a batch of ``mapper.workers`` at a time, each with the bounds as they
    stand (lowered by every batch): a set whose cost exceeds the largest bound of its
    nodes is above each of its profiles' minima, so it is neither the grid's minimum nor
    any profile's, and may stop early (+inf in the cube). The minimum and the profiles
    are exactly the exhaustive grid's.
    """
    shape = [len(a) for a in axes]
    prof = [np.full(k, np.inf) for k in shape]

    def lower(flat: np.ndarray, c: np.ndarray) -> None:
        idx = np.unravel_index(flat, shape)
        c = np.where(np.isfinite(c), c, np.inf)
        for p, i in zip(prof, idx):
            np.minimum.at(p, i, c)

    def whole(flat: np.ndarray) -> np.ndarray:
        x = np.column_stack([a[i] for a, i in zip(axes, np.unravel_index(flat, shape))])
        return np.asarray(evaluate(space.to_kernel(x)), dtype=float)

    rest = int(np.prod(shape[1:]))
    slab = shape[0] // 2 * rest + np.arange(rest)
    c = whole(slab)
    lower(slab, c)
    best = np.unravel_index(slab[int(np.argmin(np.where(np.isfinite(c), c, np.inf)))], shape)
    line = np.ravel_multi_index((np.arange(shape[0]), *[np.full(shape[0], b)
                                                        for b in best[1:]]), shape)
    lower(line, whole(line))
    workers = max(int(getattr(mapper, "workers", 1)), 1)
    total = done + len(bounds) if total is None else total
    out: list[np.ndarray] = []
    for lo in range(0, len(bounds), workers):
        batch = bounds[lo:lo + workers]
        snap = tuple(p.copy() for p in prof)
        parts = mapper(_run_chunk, [GridChunk(axes, s, e, space, evaluate, snap)
                                    for s, e in batch])
        for (s, e), part in zip(batch, parts):
            lower(np.arange(s, e), np.asarray(part, dtype=float))
        out.extend(parts)
        done += len(batch)
        if on_progress is not None:
            on_progress(done, total)
    return out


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
                *, chunk: int, mapper: Mapper = INPROCESS,
                on_progress: OnProgress | None = None, done: int = 0,
                total: int | None = None) -> GridResult:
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
        Sets per unit of work (``[identify] chunk_size``); the same chunks are evaluated
        whatever the mapper.
    mapper : Mapper, keyword-only
        How the chunks are run (default: in this process; or a distributed one).
    on_progress, done, total : keyword-only
        Told ``on_progress(done + chunks done, total)`` as chunks finish (one unit per
        chunk; :func:`map_progress`); ``total`` defaults to ``done`` + the chunk count.

    Returns
    -------
    GridResult
        Non-finite costs (unstable or failed sets) are treated as +inf. The minimum is the
        first flat index of the smallest cost (``numpy.argmin``), so ties resolve the same
        way everywhere. With an evaluator that has a ``bounded(params, stop_above)``
        method (:class:`.cost.KernelCost`: stop a set once its cost exceeds
        ``stop_above``), sets that provably are neither the minimum nor any profile's are
        stopped early and their cube entries are +inf (:func:`_pruned_chunks`); the
        minimum and the profiles are the exhaustive grid's, whatever the mapper.

    Raises
    ------
    ModelError
        If the number of axes does not match the space.
    """
    axes = tuple(np.asarray(a, dtype=float) for a in axes)
    if len(axes) != len(space.names):
        raise ModelError(f"{len(axes)} grid axes for {len(space.names)} parameters")
    shape = [len(a) for a in axes]
    n = int(np.prod(shape))
    bounds = chunk_bounds(n, chunk)
    if getattr(evaluate, "bounded", None) is None or n < 2 * int(np.prod(shape[1:])):
        tasks = [GridChunk(axes, s, e, space, evaluate) for s, e in bounds]
        parts = map_progress(mapper, _run_chunk, tasks, on_progress=on_progress, done=done,
                             total=total)
    else:
        parts = _pruned_chunks(space, axes, evaluate, bounds, mapper=mapper,
                               on_progress=on_progress, done=done, total=total)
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


def initial_simplex(u0: np.ndarray, /) -> np.ndarray:
    """The refinement's first simplex around ``u0`` (coordinates scaled to [0, 1]): a step
    of 5 % of each range, inwards near the upper end; it keeps the search local to the
    grid cell."""
    return np.vstack([u0] + [np.clip(u0 + 0.05 * np.eye(len(u0))[i] *
                                     (1 if u0[i] < 0.95 else -1), 0, 1)
                             for i in range(len(u0))])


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
    res = minimize(scaled_cost, u0, method="Nelder-Mead", bounds=[(0.0, 1.0)] * len(u0),
                   options={"xatol": xatol, "fatol": max(frtol * abs(f0), 1e-300),
                            "maxiter": maxiter,
                            "initial_simplex": initial_simplex(u0)})
    return refined(space, lo, span, u0, f0, res.x, float(res.fun), n_eval[0],
                   bool(res.success), str(res.message))


def refined(space: ParameterSpace, lo: np.ndarray, span: np.ndarray, u0: np.ndarray,
            f0: float, u: np.ndarray, f: float, n_eval: int, success: bool, message: str,
            /) -> RefineResult:
    """A refinement's result from its scaled end ``u`` (cost ``f``), never worse than its
    start ``u0`` (cost ``f0``): body coordinates, then an extra offset if there is one."""
    if not f <= f0:
        u, f = u0, float(f0)
    x = lo + np.clip(u, 0.0, 1.0) * span
    nd = len(space.names)
    return RefineResult(x[:nd], float(f), n_eval, success, message,
                        float(x[nd]) if len(x) > nd else 0.0)


# --------------------------------------------------------------------------- population search
@dataclass(frozen=True)
class PopulationRun:
    """One differential-evolution run: picklable, deterministic given its seed."""

    space: ParameterSpace
    evaluate: Evaluator
    seed: int
    popsize: int
    maxiter: int
    tol: float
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
                "converged": bool(res.success), "message": str(res.message),
                "population": np.asarray(res.population, float),
                "population_costs": np.asarray(res.population_energies, float)}


def distinct_best(points: np.ndarray, costs: np.ndarray, lower: np.ndarray,
                  upper: np.ndarray, /, *, k: int, separation: float) -> list[np.ndarray]:
    """The ``k`` lowest-cost points of a population, no two alike (local-search starts).

    A point is taken, in order of cost, when it differs from every point already taken
    by more than ``separation`` of the range (``upper - lower``) in at least one
    coordinate: the starts then lie in different parts of the population (different
    basins while it has not collapsed), not ``k`` copies of its best member.

    Parameters
    ----------
    points : ndarray, shape (m, d)
    costs : ndarray, shape (m,)
        Non-finite costs come last.
    lower, upper : ndarray, shape (d,)
    k : int, keyword-only
        Most starts returned (>= 1; fewer when the population has fewer distinct points).
    separation : float, keyword-only
        Fraction of each coordinate's range.

    Returns
    -------
    list of ndarray
        The starts, the population's best first.

    Raises
    ------
    ModelError
        If ``k < 1`` or the shapes disagree.
    """
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    c = np.asarray(costs, dtype=float)
    if k < 1 or c.shape != (pts.shape[0],) or pts.shape[0] == 0:
        raise ModelError(f"need k >= 1 and one cost per point, got k={k}, {pts.shape[0]} "
                         f"points and {c.shape} costs", field="bilinear_polish_starts")
    u = (pts - lower) / (np.asarray(upper, float) - lower)
    order = np.argsort(np.where(np.isfinite(c), c, np.inf), kind="stable")
    taken: list[int] = []
    for j in order:
        if all(np.max(np.abs(u[j] - u[i])) > separation for i in taken):
            taken.append(int(j))
            if len(taken) == k:
                break
    return [pts[j].copy() for j in taken]


def _run_population(run: PopulationRun) -> dict[str, Any]:
    return run()


def population_search(space: ParameterSpace, evaluate: Evaluator, /, *,
                      seeds: Sequence[int], popsize: int, maxiter: int,
                      tol: float, init_points: Sequence[Sequence[float]] = (),
                      mapper: Mapper = INPROCESS, on_progress: OnProgress | None = None,
                      done: int = 0, total: int | None = None,
                      weight: int = 1) -> list[dict[str, Any]]:
    """Independent differential-evolution restarts, one per seed (global search).

    Each restart is a deterministic unit of work (its seed fixes every random draw), so a
    distributed mapper returns exactly what the in-process one returns. Agreement of the
    restarts' best costs and parameters is the evidence that the optimum is global.

    Parameters
    ----------
    space : ParameterSpace
    evaluate : Evaluator
        Vectorised cost; called with a whole generation at a time.
    seeds : sequence of int, keyword-only
    popsize, maxiter, tol : keyword-only
        scipy ``differential_evolution`` settings (population = popsize x dimensions;
        ``tol`` is its relative convergence tolerance).
    init_points : keyword-only
        Points placed into every initial population (e.g. the linear optimum extended to
        the bilinear space); the rest of the population is uniform random.
    mapper : Mapper, keyword-only
    on_progress, done, total, weight : keyword-only
        Told ``on_progress(done + weight * restarts done, total)`` as restarts finish
        (:func:`map_progress`).

    Returns
    -------
    list of dict
        Per seed: ``seed, x, cost, n_evaluations, n_generations, converged, message``,
        ``population`` (m, d) and ``population_costs`` (m,): the last generation.
    """
    runs = [PopulationRun(space, evaluate, int(s), int(popsize), int(maxiter), float(tol),
                          tuple(tuple(float(v) for v in p) for p in init_points))
            for s in seeds]
    return map_progress(mapper, _run_population, runs, on_progress=on_progress, done=done,
                        total=total, weight=weight)



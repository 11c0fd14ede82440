"""Many local refinements side by side: :func:`refine` of each start, evaluated together.

The repetitions' spread refines one start per repetition, each on its own trial. One at a
time, every Nelder-Mead step is one kernel call for one parameter set, and the call's
fixed cost (checks, packing, dispatch: about as long as the simulation itself) is paid
~1,700 times a repetition. :func:`refine_together` runs the searches in lockstep instead:
each round, every search that is still running asks for its next point(s), and one call
``batch_cost(which, X)`` evaluates them all (``which[j]``: the search whose cost applies to
row ``j`` of ``X``).

The searches are :func:`nelder_mead`, a generator that takes the very steps of scipy's
bounded Nelder-Mead (``method="Nelder-Mead"`` with ``bounds``, ``initial_simplex``,
``xatol``, ``fatol``, ``maxiter``; non-adaptive; the installed scipy's
``_minimize_neldermead``, step for step): given the same values, each search visits the
same points and ends where :func:`~.search.refine` ends, with the same number of
evaluations (tested against it).
"""

from __future__ import annotations

from typing import Any, Callable, Generator, Sequence

import numpy as np

from .search import RefineResult, initial_simplex, refined
from .space import ParameterSpace

#: scipy's messages for the two ways a search ends (``scipy.optimize._optimize``).
SUCCESS = "Optimization terminated successfully."
MAXITER = "Maximum number of iterations has been exceeded."

BatchCost = Callable[[np.ndarray, np.ndarray], np.ndarray]


def nelder_mead(simplex: np.ndarray, /, *, xatol: float, fatol: float, maxiter: int
                ) -> Generator[np.ndarray, np.ndarray, dict[str, Any]]:
    """scipy's bounded Nelder-Mead on [0, 1]^d as a generator.

    Yields ``(k, d)`` arrays of points to evaluate (the simplex, one trial point, or the
    ``d`` points of a shrink) and is sent their ``k`` values; returns
    ``{"x", "fun", "nfev", "nit", "success", "message"}`` as scipy's result has them.
    """
    lb, ub = np.zeros(simplex.shape[1]), np.ones(simplex.shape[1])
    rho, chi, psi, sigma = 1, 2, 0.5, 0.5
    sim = np.asarray(simplex, dtype=float).copy()
    n = sim.shape[1]
    # scipy: a simplex entry above the upper bound is reflected into the box, then clipped
    sim = np.clip(np.where(sim > ub, 2 * ub - sim, sim), lb, ub)
    fsim = np.full((n + 1,), np.inf, dtype=float)
    fsim[:] = (yield sim.copy())
    nfev = n + 1
    for _ in range(2):   # scipy sorts twice here (ties may be permuted twice)
        ind = np.argsort(fsim)
        sim, fsim = np.take(sim, ind, 0), np.take(fsim, ind, 0)
    iterations = 1

    def one(x: np.ndarray) -> Generator[np.ndarray, np.ndarray, float]:
        return float((yield x[None, :])[0])

    while iterations < maxiter:
        if (np.max(np.ravel(np.abs(sim[1:] - sim[0]))) <= xatol
                and np.max(np.abs(fsim[0] - fsim[1:])) <= fatol):
            break
        xbar = np.add.reduce(sim[:-1], 0) / n
        xr = np.clip((1 + rho) * xbar - rho * sim[-1], lb, ub)
        fxr = yield from one(xr)
        nfev += 1
        if fxr < fsim[0]:
            xe = np.clip((1 + rho * chi) * xbar - rho * chi * sim[-1], lb, ub)
            fxe = yield from one(xe)
            nfev += 1
            sim[-1], fsim[-1] = (xe, fxe) if fxe < fxr else (xr, fxr)
        elif fxr < fsim[-2]:
            sim[-1], fsim[-1] = xr, fxr
        else:
            if fxr < fsim[-1]:       # outside contraction
                xc = np.clip((1 + psi * rho) * xbar - psi * rho * sim[-1], lb, ub)
                fxc = yield from one(xc)
                nfev += 1
                shrink = not fxc <= fxr
                if not shrink:
                    sim[-1], fsim[-1] = xc, fxc
            else:                    # inside contraction
                xcc = np.clip((1 - psi) * xbar + psi * sim[-1], lb, ub)
                fxcc = yield from one(xcc)
                nfev += 1
                shrink = not fxcc < fsim[-1]
                if not shrink:
                    sim[-1], fsim[-1] = xcc, fxcc
            if shrink:
                # scipy evaluates these one after the other; none depends on a value
                for j in range(1, n + 1):
                    sim[j] = np.clip(sim[0] + sigma * (sim[j] - sim[0]), lb, ub)
                fsim[1:] = (yield sim[1:].copy())
                nfev += n
        iterations += 1
        ind = np.argsort(fsim)
        sim, fsim = np.take(sim, ind, 0), np.take(fsim, ind, 0)
    ok = iterations < maxiter
    return {"x": sim[0], "fun": float(np.min(fsim)), "nfev": nfev, "nit": iterations,
            "success": ok, "message": SUCCESS if ok else MAXITER}


def refine_together(space: ParameterSpace, starts: Sequence[np.ndarray],
                    batch_cost: BatchCost, /, *, xatol: float = 1e-5, frtol: float = 1e-9,
                    maxiter: int = 4000) -> list[RefineResult]:
    """:func:`~.search.refine` of every start on its own cost, run in lockstep.

    Parameters
    ----------
    space : ParameterSpace
        The body coordinates' bounds (shared by every search).
    starts : sequence of ndarray, shape (d,)
        One start per search.
    batch_cost : callable
        ``batch_cost(which, X) -> (k,)``: the cost (N^2) of each row of ``X`` (``(k, d)``
        body coordinates) on the cost of search ``which[row]``.
    xatol, frtol, maxiter : keyword-only
        As :func:`~.search.refine`.

    Returns
    -------
    list of RefineResult
        In the order of ``starts``; each the one :func:`~.search.refine` returns for its
        start and cost (same values in, same steps taken).
    """
    lo, hi = space.lower, space.upper
    span = hi - lo
    nd = len(space.names)

    def values(which: np.ndarray, u: np.ndarray) -> np.ndarray:
        v = np.asarray(batch_cost(which, lo + np.clip(u, 0.0, 1.0) * span), dtype=float)
        return np.where(np.isfinite(v), v, 1e300)

    if not len(starts):
        return []
    u0 = np.array([np.clip((np.asarray(s, dtype=float).ravel() - lo) / span, 0.0, 1.0)
                   for s in starts]).reshape(len(starts), nd)
    f0 = values(np.arange(len(starts)), u0)
    searches = {i: nelder_mead(initial_simplex(u0[i]), xatol=xatol,
                               fatol=max(frtol * abs(float(f0[i])), 1e-300), maxiter=maxiter)
                for i in range(len(starts))}
    asks = {i: next(g) for i, g in searches.items()}
    ends: dict[int, dict[str, Any]] = {}
    while asks:
        order = sorted(asks)
        which = np.concatenate([np.full(len(asks[i]), i) for i in order])
        got = values(which, np.vstack([asks[i] for i in order]))
        at = 0
        for i in order:
            k = len(asks[i])
            try:
                asks[i] = searches[i].send(got[at:at + k])
            except StopIteration as stop:
                ends[i] = stop.value
                del asks[i]
            at += k
    return [refined(space, lo, span, u0[i], float(f0[i]), ends[i]["x"], ends[i]["fun"],
                    1 + ends[i]["nfev"], bool(ends[i]["success"]), str(ends[i]["message"]))
            for i in range(len(starts))]


__all__ = ["nelder_mead", "refine_together", "SUCCESS", "MAXITER"]

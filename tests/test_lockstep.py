"""Tests of pipeline.model.identification.lockstep: refinements side by side.

The reference is :func:`pipeline.model.identification.refine` (scipy's Nelder-Mead, one
search at a time): on the same costs the lockstep searches must take the very same steps,
so the results are compared for equality, not closeness.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.config import IdentifyConfig
from pipeline.model import identification as ident
from pipeline.model.identification import lockstep


def _space(model: str):
    if model == "linear":
        return ident.space_of(IdentifyConfig(), "linear", dummy_mass=0.35)
    return ident.space_of(IdentifyConfig(), "bilinear", dummy_mass=0.35, x_max=0.02,
                          v_max=4.0)


def _costs(space, n: int, seed: int):
    """``n`` scalar costs in body coordinates: smooth bowls, kinked ones (|.|, the
    bilinear cost's kind), minima outside the box (the search ends on a bound) and a
    region where the cost is not finite (the refinement's 1e300)."""
    rng = np.random.default_rng(seed)
    lo, hi = space.lower, space.upper
    out = []
    for i in range(n):
        target = lo + rng.uniform(-0.2, 1.2, lo.size) * (hi - lo)
        w = rng.uniform(0.5, 20.0, lo.size) / (hi - lo)
        kind = i % 4

        def f(x, target=target, w=w, kind=kind):
            d = (np.asarray(x) - target) * w
            if kind == 3 and d[0] > 0.8:
                return float("inf")
            return float(np.sum(np.abs(d)) if kind == 1 else np.sum(d ** 2)
                         + (0.3 * np.sum(np.abs(d)) if kind == 2 else 0.0))
        out.append(f)
    return out


@pytest.mark.parametrize("model", ["linear", "bilinear"])
def test_refine_together_equals_refine_one_at_a_time(model):
    space = _space(model)
    costs = _costs(space, 24, seed=5 if model == "linear" else 6)
    rng = np.random.default_rng(7)
    starts = [space.lower + rng.uniform(0.0, 1.0, space.lower.size)
              * (space.upper - space.lower) for _ in costs]
    starts[0] = space.upper.copy()           # a start on the upper bounds (u0 = 1)
    calls = []

    def batch(which, X):
        calls.append(len(which))
        return np.array([costs[i](x) for i, x in zip(which, X)])

    together = lockstep.refine_together(space, starts, batch)
    for i, (s, got) in enumerate(zip(starts, together)):
        ref = ident.refine(space, s, costs[i])
        assert np.array_equal(got.x, ref.x), i
        assert got.cost == ref.cost and got.n_evaluations == ref.n_evaluations, i
        assert (got.success, got.message) == (ref.success, ref.message), i
    # side by side: far fewer calls than evaluations
    assert sum(calls) == sum(r.n_evaluations for r in together)
    assert len(calls) < sum(calls) / 5


def test_nelder_mead_ends_as_scipy_at_maxiter():
    # a search stopped by maxiter reports scipy's message and is not a success
    space = _space("linear")
    f = _costs(space, 1, seed=9)[0]
    s = space.lower + 0.5 * (space.upper - space.lower)
    ref = ident.refine(space, s, f, maxiter=7)
    got = lockstep.refine_together(space, [s], lambda w, X: np.array([f(x) for x in X]),
                                   maxiter=7)[0]
    assert not ref.success and ref.message == lockstep.MAXITER
    assert dataclasses.astuple(got)[1:] == dataclasses.astuple(ref)[1:]
    assert np.array_equal(got.x, ref.x)


def test_refine_together_of_nothing_is_nothing():
    assert lockstep.refine_together(_space("linear"), [], lambda w, X: np.zeros(0)) == []

"""Tests of pipeline.model.identification (search numerics, independent of the simulator).

The evaluators here are analytic functions with a known minimum, so the tests check the
search machinery itself: exhaustive grid exactness, chunk-independence of the result,
bounded local refinement, the population search and the statistics. The spaces take the
paper's ranges from :class:`pipeline.config.IdentifyConfig` (their one source). The tare
and the cost window are the archive view's (tests/test_common*.py).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pipeline.config import IdentifyConfig
from pipeline.errors import ModelError
from pipeline.model import identification as ident

DUMMY = 0.35
PAPER_RANGES = IdentifyConfig()


def lin_space(**over):
    return ident.space_of(dataclasses.replace(PAPER_RANGES, **over), "linear",
                          dummy_mass=DUMMY)


def bil_space(*, x_max, v_max):
    return ident.space_of(PAPER_RANGES, "bilinear", dummy_mass=DUMMY, x_max=x_max,
                          v_max=v_max)


def quad_eval(target_si):
    """RSS-like bowl in SI parameter space around ``target_si`` (relative errors)."""

    def ev(p):
        return sum(((np.asarray(p[k]) - v) / v) ** 2 for k, v in target_si.items())

    return ev


def test_space_maps_modal_to_si():
    sp = lin_space()
    p = sp.to_kernel(np.array([[0.6, 70.0, 0.25]]))
    w = 2 * np.pi * 70.0
    assert_allclose(p["mass"], [0.21], rtol=1e-14)
    assert_allclose(p["stiffness"], [0.21 * w * w], rtol=1e-14)
    assert_allclose(p["damping"], [2 * 0.25 * 0.21 * w], rtol=1e-14)
    b = bil_space(x_max=2e-3, v_max=3.0)
    q = b.to_kernel(np.array([[0.6, 70.0, 0.25, 0.5, 0.25, 1.1, 0.5]]))
    assert_allclose([q["x_bl"][0], q["v_bl"][0], q["alpha_k"][0], q["alpha_c"][0]],
                    [1e-3, 0.75, 1.1, 0.5], rtol=1e-14)
    with pytest.raises(ModelError, match="bilinear space needs positive x_max and v_max"):
        bil_space(x_max=0.0, v_max=1.0)
    with pytest.raises(ModelError, match="bounds must satisfy lo < hi"):
        lin_space(freq_range_hz=(10.0, 5.0))


def test_grid_axis_counts_match_the_paper_grid():
    assert len(ident.grid_axis(0.25, 1.0, 0.01)) == 76
    assert len(ident.grid_axis(5.0, 200.0, 1.0)) == 196
    assert len(ident.grid_axis(0.01, 0.70, 0.01)) == 70
    ax = ident.grid_axis(0.0, 1.0, 0.3)
    assert_allclose(ax, [0.0, 0.3, 0.6, 0.9, 1.0], atol=1e-12)
    with pytest.raises(ModelError, match="need step > 0"):
        ident.grid_axis(0.0, 1.0, 0.0)


def test_grid_search_finds_grid_node_and_is_chunk_independent():
    sp = lin_space()
    axes = (ident.grid_axis(0.25, 1.0, 0.05), ident.grid_axis(5, 200, 5.0),
            ident.grid_axis(0.01, 0.70, 0.03))
    target = sp.to_kernel(np.array([[axes[0][7], axes[1][13], axes[2][5]]]))
    ev = quad_eval({k: float(v[0]) for k, v in target.items()})
    a = ident.grid_search(sp, axes, ev, chunk=1000)
    b = ident.grid_search(sp, axes, ev, chunk=37)  # different chunking, same answer
    assert a.best_index == (7, 13, 5)
    assert_allclose(a.best_cost, 0.0, atol=1e-24)
    np.testing.assert_array_equal(a.cost, b.cost)
    # Profiles: minimum over the other axes; zero at the true node.
    prof = a.profiles()
    assert prof[1].argmin() == 13 and prof[1].shape == (len(axes[1]),)


class _Partial:
    """A bowl summed over three non-negative terms, with the exact cost's early stop:
    ``bounded`` returns the sum so far once it passes ``stop_above`` (a lower bound)."""

    def __init__(self, target_si):
        self.target = target_si
        self.stopped = 0

    def terms(self, p):
        return [((np.asarray(p[k]) - v) / v) ** 2 for k, v in self.target.items()]

    def __call__(self, p):
        return sum(self.terms(p))

    def bounded(self, p, stop_above):
        acc = np.zeros(np.shape(stop_above))
        done = np.zeros(acc.shape, bool)
        for t in self.terms(p):
            acc = np.where(done, acc, acc + t)
            done |= acc > stop_above
        self.stopped += int(done.sum())
        return acc


def test_pruned_grid_search_equals_the_exhaustive_one():
    sp = lin_space()
    axes = (ident.grid_axis(0.25, 1.0, 0.05), ident.grid_axis(5, 200, 5.0),
            ident.grid_axis(0.01, 0.70, 0.03))
    target = {k: float(v[0]) for k, v in
              sp.to_kernel(np.array([[0.61, 73.0, 0.27]])).items()}   # between nodes
    full = ident.grid_search(sp, axes, quad_eval(target), chunk=500)
    ev = _Partial(target)
    two = ident.grid_search(sp, axes, ev, chunk=500,
                            mapper=_TwoWorkers())
    one = ident.grid_search(sp, axes, _Partial(target), chunk=173)
    assert ev.stopped > 0.5 * full.cost.size       # most sets stopped early
    for g in (one, two):
        assert g.best_index == full.best_index
        assert_allclose(g.best_cost, full.best_cost, rtol=0, atol=0)
        for a, b in zip(g.profiles(), full.profiles()):
            assert_allclose(a, b, rtol=0, atol=0)
        kept = np.isfinite(g.cost)
        assert 0 < kept.sum() < g.cost.size
        assert_allclose(g.cost[kept], full.cost[kept], rtol=0, atol=0)
        assert np.all(full.cost[~kept] > full.best_cost)


class _TwoWorkers:
    """A mapper that runs two units at a time (in this process): the batches' bounds."""

    workers = 2

    def __call__(self, fn, items):
        return [fn(x) for x in items]


def test_distinct_best_takes_separated_low_points():
    pts = np.array([[0.0, 0.0], [0.01, 0.0], [0.5, 0.5], [0.52, 0.9], [1.0, 1.0]])
    costs = np.array([1.0, 0.5, 2.0, 3.0, np.nan])
    got = ident.search.distinct_best(pts, costs, np.zeros(2), np.ones(2), k=3,
                                     separation=0.15)
    assert_allclose(np.array(got), pts[[1, 2, 3]], rtol=0, atol=0)
    one = ident.search.distinct_best(pts, costs, np.zeros(2), np.ones(2), k=5,
                                     separation=0.6)
    assert_allclose(np.array(one), pts[[1, 3]], rtol=0, atol=0)   # only two that far apart
    with pytest.raises(ModelError, match="need k >= 1 and one cost per point"):
        ident.search.distinct_best(pts, costs[:2], np.zeros(2), np.ones(2), k=1,
                                   separation=0.1)


def test_grid_search_rejects_wrong_length():
    sp = lin_space()
    axes = (np.array([0.5]), np.array([50.0, 60.0]), np.array([0.1]))
    with pytest.raises(ModelError, match="evaluator returned 1 costs for 2 sets"):
        ident.grid_search(sp, axes, lambda p: np.zeros(1), chunk=100)


def test_refine_reaches_off_grid_minimum_within_bounds():
    sp = lin_space()
    truth = np.array([0.613, 71.37, 0.2437])
    tsi = {k: float(v[0]) for k, v in sp.to_kernel(truth[None, :]).items()}
    ev = quad_eval(tsi)
    r = ident.refine(sp, np.array([0.6, 70.0, 0.25]), lambda x: float(ev(sp.to_kernel(x[None]))[0]))
    assert_allclose(r.x, truth, rtol=1e-4)
    # Extra coordinate (e.g. a time offset) is returned separately.
    r2 = ident.refine(sp, truth, lambda x: float(ev(sp.to_kernel(x[None, :3]))[0])
                      + (x[3] - 1e-4) ** 2 * 1e6, extra_bounds=[(-5e-4, 5e-4)], extra_x0=[0.0])
    assert_allclose(r2.offset, 1e-4, atol=2e-6)


def test_population_search_is_deterministic_and_global():
    sp = bil_space(x_max=2e-3, v_max=3.0)
    truth = np.array([0.55, 90.0, 0.3, 0.4, 0.6, 2.0, 0.7])
    tsi = {k: float(v[0]) for k, v in sp.to_kernel(truth[None, :]).items()}
    ev = quad_eval(tsi)
    runs = ident.population_search(sp, ev, seeds=[1, 2], popsize=10, maxiter=300, tol=1e-8)
    again = ident.population_search(sp, ev, seeds=[1, 2], popsize=10, maxiter=300, tol=1e-8)
    for r, s in zip(runs, again):
        np.testing.assert_array_equal(r["x"], s["x"])
    for r in runs:
        assert_allclose(r["x"], truth, rtol=2e-2)
    # A mapper that reverses the order of work and restores it gives the same result.
    def odd_map(fn, items):
        res = [fn(i) for i in reversed(items)]
        return list(reversed(res))
    other = ident.population_search(sp, ev, seeds=[1, 2], popsize=10, maxiter=300,
                                    tol=1e-8, mapper=odd_map)
    np.testing.assert_array_equal(other[0]["x"], runs[0]["x"])


def test_spread_statistics_and_correlation():
    rng = np.random.default_rng(3)
    a = rng.normal(size=200)
    s = np.column_stack([a, 2 * a + 0.01 * rng.normal(size=200), rng.normal(size=200)])
    out = ident.spread(s, ["a", "b", "c"])
    assert out["n"] == 200
    assert_allclose(out["parameters"]["a"]["std"], np.std(a, ddof=1), rtol=1e-12)
    c = np.asarray(out["correlation"])
    assert c[0, 1] > 0.999 and abs(c[0, 2]) < 0.2


def test_local_curvature_recovers_quadratic_covariance():
    # cost = sum((x - x0)^2 / s_i^2) * k: Hessian diag 2k/s_i^2
    x0 = np.array([1.0, 2.0])
    sd = np.array([0.1, 0.5])
    out = ident.local_curvature(lambda x: float(np.sum(((x - x0) / sd) ** 2)) + 8.0, x0,
                                n_samples=10)
    s2 = 8.0 / 8
    assert_allclose(out["std"], np.sqrt(s2) * sd, rtol=1e-4)


def test_space_of_takes_the_config_ranges_and_rejects_unknown_models():
    cfg = dataclasses.replace(PAPER_RANGES, freq_range_hz=(60.0, 90.0))
    sp = ident.space_of(cfg, "linear", dummy_mass=DUMMY)
    assert sp.bounds[1] == (60.0, 90.0) and sp.names == ident.LINEAR_NAMES
    b = ident.space_of(cfg, "bilinear", dummy_mass=DUMMY, x_max=1e-3, v_max=2.0)
    assert b.bounds[5] == PAPER_RANGES.alpha_k_range and b.bilinear
    with pytest.raises(ModelError, match="unknown model 'cubic'"):
        ident.space_of(cfg, "cubic", dummy_mass=DUMMY)
    # no defaults of their own: the ranges must be given (from the config)
    with pytest.raises(TypeError, match="mass_range_frac"):
        ident.linear_space(dummy_mass=DUMMY)


def test_validation_ratios_name_their_reference():
    meas = np.array([0.0, 10.0, 5.0])
    assert_allclose(ident.nrmse(meas, meas + 1.0), 0.1, rtol=1e-12)
    assert np.isnan(ident.nrmse(np.ones(3), np.zeros(3)))
    assert_allclose(ident.pct(110.0, 100.0), 10.0, rtol=1e-12)
    assert np.isnan(ident.pct(1.0, 0.0)) and np.isnan(ident.pct(1.0, float("nan")))


def test_identify_problem_rejects_unknown_model_and_missing_linear():
    trial = ident.MeasuredTrial("t", 0.2, 0.5, np.array([1e-3]), np.array([1.0]), 0.0, 0.1)
    surf = {"surface_mass": 15.0, "surface_stiffness": 8.1e7, "surface_damping": 697.0}
    prob = ident.Problem("T02", trial, (), DUMMY, surf, None)
    with pytest.raises(ModelError, match="unknown model 'cubic'"):
        ident.identify_problem(prob, config=PAPER_RANGES, model="cubic")
    with pytest.raises(ModelError, match="bilinear identification needs the linear result"):
        ident.identify_problem(prob, config=PAPER_RANGES, model="bilinear")


def test_cost_with_offset_shares_the_sampler_and_equals_shifted_instants():
    # with_offset (the refinement over the impact instant) reuses the prepared exact
    # sampler; its RSS is the cost built on the shifted instants
    t = np.arange(0.0, 0.02, 1e-3)
    plate = {"surface_mass": 15.0, "surface_stiffness": 8.0e7, "surface_damping": 1.5e4}
    meas = 300.0 * np.sin(np.pi * t / 0.02)
    base = ident.KernelCost(body="linear", surface=plate, impact_velocity=4.4, dt=1e-5,
                            coupling="monolithic", sample_times=t, measured=meas,
                            offset=0.0, g=9.81, exact=True)
    body = {"mass": np.array([0.12, 0.2]), "stiffness": np.array([9e4, 2e5]),
            "damping": np.array([40.0, 90.0])}
    base(body)
    for off in (2.5e-4, -7e-4):
        shifted = base.with_offset(off)
        assert shifted._sampler is base._sampler
        fresh = dataclasses.replace(base, sample_times=t + off)
        assert_allclose(shifted(body), fresh(body), rtol=1e-13, atol=0)
        assert_allclose(shifted.samples(body), fresh.samples(body), rtol=1e-13, atol=1e-12)


def test_rss_across_equals_each_costs_own_call():
    # several trials (lengths, heights) in one kernel call: each set's RSS is the one its
    # own cost computes, to the bit; mixed costs are refused
    plate = {"surface_mass": 15.0, "surface_stiffness": 8.0e7, "surface_damping": 1.5e4}
    rng = np.random.default_rng(3)
    costs = []
    for k, v in ((20, 4.4), (26, 3.1), (17, 5.2)):
        t = np.arange(k) * 1e-3 + rng.uniform(0.0, 1e-3)
        costs.append(ident.KernelCost(body="bilinear", surface=plate, impact_velocity=v,
                                      dt=1e-5, coupling="monolithic", sample_times=t,
                                      measured=rng.uniform(0.0, 400.0, k), offset=0.0,
                                      g=9.81, exact=True))
    n = 40
    which = rng.integers(0, 3, n)
    body = {"mass": rng.uniform(0.1, 0.3, n), "stiffness": rng.uniform(5e4, 3e5, n),
            "damping": rng.uniform(20.0, 200.0, n), "x_bl": rng.uniform(0.002, 0.02, n),
            "v_bl": rng.uniform(0.5, 4.0, n), "alpha_k": rng.uniform(0.3, 4.0, n),
            "alpha_c": rng.uniform(0.3, 4.0, n)}
    got = ident.rss_across(costs)(which, body)
    own = np.array([costs[i]({k: v[j:j + 1] for k, v in body.items()})[0]
                    for j, i in enumerate(which)])
    assert np.array_equal(got, own)
    with pytest.raises(ModelError, match="exact, unshifted costs; cost 1 is exact=True, "
                                         "offset=0.001 s"):
        ident.rss_across([costs[0], costs[1].with_offset(1e-3)])
    other = dataclasses.replace(costs[2], body="linear")
    with pytest.raises(ModelError, match="one body, plate and g; cost 1 has 'linear'"):
        ident.rss_across([costs[0], other])
    one = dataclasses.replace(costs[2], sample_times=np.array([0.002]),
                              measured=np.array([10.0]))
    with pytest.raises(ModelError, match="at least 2 sample instants a trial; cost 1 has 1"):
        ident.rss_across([costs[0], one])


def test_refine_each_side_by_side_equals_refining_alone():
    # exact costs: the searches run in lockstep on one kernel call a round; each result is
    # the one refine() gives on its own cost (same start for all, as predict refines its
    # repetitions from the joint optimum)
    plate = {"surface_mass": 15.0, "surface_stiffness": 8.0e7, "surface_damping": 1.5e4}
    rng = np.random.default_rng(4)
    sp = lin_space()
    truth = sp.to_kernel(np.array([[0.45, 85.0, 0.18]]))
    costs = []
    for k, v in ((20, 4.4), (24, 3.1), (18, 5.2)):
        t = np.arange(k) * 1e-3 + rng.uniform(0.0, 1e-3)
        c = ident.KernelCost(body="linear", surface=plate, impact_velocity=v, dt=1e-5,
                             coupling="monolithic", sample_times=t, measured=np.zeros(k),
                             offset=0.0, g=9.81, exact=True)
        clean = c.samples(truth)[0]
        costs.append(dataclasses.replace(c, measured=clean + rng.normal(0, 0.3, k)))
    x0 = np.array([0.5, 80.0, 0.2])
    got = ident.refine_each(sp, [x0] * 3, costs)
    for g, c in zip(got, costs):
        ref = ident.refine(sp, x0, ident.scalar_cost(c, sp, with_offset=False))
        assert np.array_equal(g.x, ref.x)
        assert (g.cost, g.n_evaluations, g.success) == (ref.cost, ref.n_evaluations,
                                                       ref.success)
        assert_allclose(g.x, [0.45, 85.0, 0.18], rtol=0.05)   # and it finds the drop

"""Tests of pipeline.model.diagnosis: alignment, selection rules, evidence, a known fit."""

import math
from dataclasses import replace

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pipeline.config import DiagnoseConfig, IdentifyConfig
from pipeline.errors import ModelError
from pipeline.model import diagnosis as dg
from pipeline.model import effects as fx
from pipeline.model import residuals as res

CTX = fx.ModelContext(dummy_mass=0.35, plate_mass=15.0, plate_freq_hz=370.0, plate_zeta=0.01)
ST = dg.settings(DiagnoseConfig(), IdentifyConfig(), rate_hz=1000.0)
"""The default settings on a 1 kHz plate."""


def test_settings_come_from_the_config_sections_only():
    """Every setting is the config's value (no second set of defaults); the rate is the
    plate's, and a bad one is refused."""
    cfg = DiagnoseConfig(popsize=9, jobs=3, candidates=["two_body"])
    st = dg.settings(cfg, IdentifyConfig(g=9.7), rate_hz=2000.0)
    assert (st.popsize, st.jobs, st.candidates, st.g, st.rate) == (9, 3, ("two_body",), 9.7,
                                                                   2000.0)
    assert (st.fit_window, st.eval_window, st.pre, st.max_shift) == (
        cfg.fit_window_s, cfg.eval_window_s, cfg.pre_s, cfg.max_shift_s)
    with pytest.raises(TypeError):
        dg.Settings()  # no defaults of its own
    with pytest.raises(ModelError, match="plate sample rate must be positive, got 0"):
        dg.settings(cfg, IdentifyConfig(), rate_hz=0)


def test_identify_ranges_reach_the_model_coordinates():
    """The base and bilinear search ranges are the [identify] ones (ctx.search)."""
    idc = IdentifyConfig(mass_range_frac=(0.3, 0.9), freq_range_hz=(80.0, 150.0),
                         x_bl_range_frac=(0.2, 0.6), alpha_k_range=(0.5, 3.0))
    ctx = replace(CTX, search=idc)
    c = {c.name: c for c in fx.ModelSpec.baseline("bilinear").coordinates(ctx)}
    assert (c["mass_frac"].lo, c["mass_frac"].hi) == (0.3, 0.9)
    # the neutral start is clipped into a range that excludes it
    assert (c["freq_hz"].lo, c["freq_hz"].hi, c["freq_hz"].neutral) == (80.0, 150.0, 80.0)
    assert (c["x_bl_frac"].lo, c["x_bl_frac"].hi) == (0.2, 0.6)
    assert (c["alpha_k"].lo, c["alpha_k"].hi) == (0.5, 3.0)
    d = {c.name: c for c in fx.ModelSpec.baseline("bilinear").coordinates(CTX)}
    assert (d["zeta"].lo, d["zeta"].hi) == IdentifyConfig().zeta_range


def test_kinematic_evidence():
    """A 5 % deficit of the marker speed is flagged while none is not."""
    g = 9.81
    rng = np.random.default_rng(6)

    def trials(ratio):
        out = []
        for i, h in enumerate(np.repeat([0.3, 0.5, 0.9], 5)):
            s = ratio * np.sqrt(2 * g * h) * (1 + 0.003 * rng.standard_normal())
            out.append(dg.TrialData(f"t{i}", "T", h, np.zeros(3), np.zeros(3), 0, 0, 0,
                                    np.zeros(4), s))
        return out

    assert dg.kinematic_evidence(trials(0.95), g=g, z=3.0)["detected"]
    assert not dg.kinematic_evidence(trials(1.0), g=g, z=3.0)["detected"]
    assert dg.kinematic_evidence(trials(0.95)[:2], g=g, z=3.0)["speed_ratio"] is None


def _trial(spec, x, *, height, phase, tau=0.0, tid="a", noise=0.0,
           rng=None):
    """Samples of the kernel model itself at a sub-sample phase (an optimiser test: the
    physics is tested against the generator in test_diagnose)."""
    t = (np.arange(-3, 26) - phase) * 1e-3
    tr = dg.TrialData(tid, "T02", height, t, np.zeros(t.size), 0.0, 0.002, 0.006,
                      np.zeros(10))
    sim = dg.Simulator(spec, CTX, replace(ST, max_shift=0.0))
    y = sim.predict(np.asarray(x), [dg.TrialData(tid, "T02", height, t + tau, t * 0, 0, 0,
                                                 0, np.zeros(10))])[0]
    if noise:
        y = y + noise * rng.standard_normal(y.size)
    return dg.TrialData(tid, "T02", height, t, y, 0.0, 0.002, 0.006, np.zeros(10))


def test_rss_and_predict_agree_and_fit_recovers_a_known_model():
    spec = fx.ModelSpec.baseline("linear")
    truth = [0.6, 70.0, 0.25]
    st = replace(ST, popsize=10, maxiter=40, refine_maxiter=300)
    trials = [_trial(spec, truth, height=0.5, phase=p, tau=1e-4, tid=f"t{i}")
              for i, p in enumerate((0.2, 0.55, 0.8))]
    sim = dg.Simulator(spec, CTX, st)
    r = sim.rss(np.array([truth]), trials, stop=st.fit_window, shift=1e-4)
    assert r[0] == pytest.approx(0.0, abs=1e-6)
    f = dg.fit(spec, trials, ctx=CTX, settings=st)
    assert_allclose(f.values["mass_frac"], 0.6, rtol=2e-3)
    assert_allclose(f.values["freq_hz"], 70.0, rtol=2e-3)
    assert_allclose(f.values["zeta"], 0.25, rtol=5e-3)
    assert_allclose(f.values[dg.SHIFT], 1e-4, atol=2e-6)
    # held-out alignment finds the shift of each trial on its own
    pred = sim.predict(f.x_model, trials)
    assert max(float(np.max(np.abs(p - t.measured))) for p, t in zip(pred, trials)) < 0.5


def test_rss_of_several_trials_is_the_sum_of_each_trial_alone():
    # trials of different lengths share one padded call; the rows built for one trial list
    # are kept by the simulator and reused: every call must equal its per-trial sums
    spec = fx.ModelSpec.baseline("linear")
    truth = np.array([0.6, 70.0, 0.25])
    trials = [_trial(spec, truth, height=h, phase=p, tid=f"t{i}")
              for i, (h, p) in enumerate(((0.5, 0.2), (0.9, 0.55), (0.3, 0.8)))]
    trials[1] = replace(trials[1], t=trials[1].t[:-6], measured=trials[1].measured[:-6])
    x = np.array([[0.55, 65.0, 0.2], [0.7, 80.0, 0.3]])
    shift = np.array([1e-4, -2e-4])
    sim = dg.Simulator(spec, CTX, ST)
    alone = sum(dg.Simulator(spec, CTX, ST).rss(x, [tr], stop=ST.fit_window, shift=shift)
                for tr in trials)
    # lists of the same length and the same list with another window must not share rows
    for subset, stop in ((trials, ST.fit_window), (trials, ST.fit_window),
                         (trials[1:], ST.fit_window), (trials[::2], ST.fit_window),
                         (trials, 0.006), (trials, ST.fit_window)):
        want = sum(dg.Simulator(spec, CTX, ST).rss(x, [tr], stop=stop, shift=shift)
                   for tr in subset)
        got = sim.rss(x, subset, stop=stop, shift=shift)
        assert_allclose(got, want, rtol=1e-12)
    assert_allclose(sim.rss(x, trials, stop=ST.fit_window, shift=shift), alone, rtol=1e-12)
    assert np.all(alone > 0)
    # the rows are built from the trials' arrays, which cannot change under them
    with pytest.raises(ValueError, match="read-only"):
        trials[0].measured[0] += 1.0


def test_paired_t_and_selection_rules():
    assert dg._paired_t(np.array([1.0, 1.0, 1.0])) == math.inf
    assert dg._paired_t(np.array([1.0, -1.0, 0.0])) == pytest.approx(0.0)
    noise = res.NoiseFloor(sigma=0.25, tau=1.0, n=1000)
    st = ST
    gap = {"sse": 1e4, "n": 500}
    good = {"status": "fitted", "effect": "x", "beyond_noise": True, "consistent": True,
            "shrink_pct": 30.0, "trial_t": 8.0, "sse_reduction_N2": 5e3,
            "noise_threshold_N2": 10.0}
    assert dg.selected(good, gap, noise=noise, settings=st)[0]
    ok, why = dg.selected({**good, "consistent": False, "trial_t": 1.0}, gap, noise=noise,
                          settings=st)
    assert not ok and "repetition scatter" in why
    ok, why = dg.selected({**good, "shrink_pct": 2.0}, gap, noise=noise, settings=st)
    assert not ok and "< 5 %" in why
    ok, why = dg.selected(good, {"sse": 0.25 ** 2 * 500, "n": 500}, noise=noise, settings=st)
    assert not ok and "within the noise floor" in why


def test_problem_rejects_an_identification_trial_held_out():
    tr = dg.TrialData("a", "T02", 0.5, np.zeros(3), np.zeros(3), 0, 0, 0, np.zeros(4))
    nf = res.NoiseFloor(0.2, 1.0, 10)
    with pytest.raises(ModelError, match=r"identification trial\(s\) \['a'\] also held out"):
        dg.Problem(CTX, (tr,), (tr,), (tr,), nf)
    with pytest.raises(ModelError, match="no held-out trial"):
        dg.Problem(CTX, (tr,), (), (tr,), nf)


def test_impact_velocity_bounds_follow_the_marker_measurement():
    """With a kinematic estimate the ratio is bounded by estimate +- z sem (clipped to the
    nominal 0.7-1.1); without one it is free; a zero scatter keeps lo < hi."""
    from pipeline.model.effects import impact_velocity as iv

    spec = fx.ModelSpec.baseline("linear").plus("impact_velocity")

    def bounds(ctx):
        c = {c.name: c for c in spec.coordinates(ctx)}["velocity_ratio"]
        return c.lo, c.hi, c.neutral

    assert bounds(CTX) == (0.7, 1.1, 1.0)
    ctx = CTX.with_kinematics({"speed_ratio": 0.95, "sem": 0.004, "detected": True}, z=3.0)
    assert_allclose(bounds(ctx), (0.938, 0.962, 0.95), rtol=1e-12)
    # clipped at the nominal upper bound
    ctx = CTX.with_kinematics({"speed_ratio": 1.09, "sem": 0.01}, z=3.0)
    assert_allclose(bounds(ctx), (1.06, 1.1, 1.09), rtol=1e-12)
    # a measurement wholly outside the nominal range wins over the prior
    ctx = CTX.with_kinematics({"speed_ratio": 1.3, "sem": 0.01}, z=3.0)
    assert_allclose(bounds(ctx), (1.27, 1.33, 1.3), rtol=1e-12)
    ctx = CTX.with_kinematics({"speed_ratio": 1.0, "sem": 0.0}, z=3.0)
    assert_allclose(bounds(ctx), (1.0 - iv.MIN_HALF_WIDTH, 1.0 + iv.MIN_HALF_WIDTH, 1.0),
                    rtol=1e-12)
    # too few marker trials (kinematic_evidence gives speed_ratio None): free again
    ctx = CTX.with_kinematics({"n_trials": 2, "speed_ratio": None, "detected": False}, z=3.0)
    assert bounds(ctx) == (0.7, 1.1, 1.0)
    with pytest.raises(ModelError, match="standard error must be >= 0"):
        CTX.with_kinematics({"speed_ratio": 1.0, "sem": -0.1}, z=3.0)
    with pytest.raises(ModelError, match="z must be positive"):
        CTX.with_kinematics({"speed_ratio": 1.0, "sem": 0.1}, z=0.0)


def test_kinematic_basis_establishes_impact_velocity():
    """A significant marker deviation establishes impact_velocity by measurement: it is
    the round's candidate ahead of a larger gap shrink and is selected even without a gap
    change; an insignificant one gives no measured basis."""
    eff = fx.get("impact_velocity")
    sig = CTX.with_kinematics({"speed_ratio": 0.95, "sem": 0.004, "detected": True}, z=3.0)
    flat = CTX.with_kinematics({"speed_ratio": 1.0005, "sem": 0.001, "detected": False},
                               z=3.0)
    m = eff.measured(sig)
    assert m["basis"] == "kinematics"
    assert_allclose(m["bounds"], [0.938, 0.962], rtol=1e-12)
    assert eff.measured(flat) is None and eff.measured(CTX) is None
    assert all(fx.get(n).measured(sig) is None for n in fx.names() if n != "impact_velocity")

    noise = res.NoiseFloor(sigma=0.25, tau=1.0, n=1000)
    gap = {"sse": 1e4, "n": 500}
    by_gap = {"status": "fitted", "effect": "plate_parameters", "basis": dg.GAP_BASIS,
              "beyond_noise": True, "consistent": True, "shrink_pct": 30.0, "trial_t": 8.0,
              "sse_reduction_N2": 5e3, "noise_threshold_N2": 10.0}
    by_markers = {"status": "fitted", "effect": "impact_velocity", "basis": "kinematics",
                  "measurement": m, "beyond_noise": False, "consistent": False,
                  "shrink_pct": 0.1, "trial_t": 0.2, "sse_reduction_N2": 1.0,
                  "noise_threshold_N2": 10.0}
    assert dg.best_candidate([by_gap, by_markers])["effect"] == "impact_velocity"
    assert dg.best_candidate([by_gap, {**by_markers, "basis": dg.GAP_BASIS}]) is by_gap
    ok, why = dg.selected(by_markers, gap, noise=noise, settings=ST)
    assert ok and "established by direct measurement (kinematics)" in why
    # the same entry judged by the gap is rejected (within what noise explains)
    ok, why = dg.selected({**by_markers, "basis": dg.GAP_BASIS}, gap, noise=noise,
                          settings=ST)
    assert not ok and "within what noise explains" in why


def test_better_incumbent_moves_the_current_model_to_a_candidates_nested_optimum():
    """A candidate whose optimum, with the effect switched off, fits the identification
    data better than the current model becomes the current model (so its search luck is
    not credited to the effect); a worse one changes nothing."""
    spec = fx.ModelSpec.baseline("linear")
    truth = [0.6, 70.0, 0.25]
    st = ST
    ident = tuple(_trial(spec, truth, height=0.5, phase=p, tid=f"i{k}")
                  for k, p in enumerate((0.2, 0.7)))
    held = (_trial(spec, truth, height=0.9, phase=0.4, tid="h"),)
    prob = dg.Problem(CTX, ident, held, ident + held, res.NoiseFloor(0.2, 1.0, 100))
    sim = dg.Simulator(spec, CTX, st)
    names = ("mass_frac", "freq_hz", "zeta", dg.SHIFT)

    def as_fit(sp, nm, x):
        x = np.asarray(x, float)
        m = [n for n in nm if n != dg.SHIFT]
        c = float(dg.Simulator(sp, CTX, st).rss(x[None, :len(m)], ident,
                                                stop=st.fit_window, shift=x[-1:])[0])
        return dg.Fit(sp, nm, x, c, 40, dict(zip(nm, x)), {}, 0, 0.0)

    off = as_fit(spec, names, [0.5, 75.0, 0.25, 0.0])
    iv = spec.plus("impact_velocity")
    cand = as_fit(iv, names[:3] + ("velocity_ratio", dg.SHIFT), truth + [0.98, 0.0])
    new, origin = dg.better_incumbent(prob, off, [cand], settings=st)
    assert origin == "impact_velocity" and new.spec == spec and new.names == names
    assert_allclose(new.x, truth + [0.0], rtol=1e-12)
    # the model at the truth reproduces its own samples: RSS ~ 0 (interpolation only)
    assert new.cost < 1e-6 * off.cost
    assert_allclose(new.cost, sim.rss(np.array([truth]), ident, stop=st.fit_window)[0],
                    rtol=1e-9, atol=1e-9)
    assert dg.better_incumbent(prob, new, [cand], settings=st) is None


def test_restarts_keep_the_best_refined_run():
    """A fit with restarts includes the single run (same first seed) and keeps the best
    refined point: never worse, and each extra run is counted in the evaluations."""
    spec = fx.ModelSpec.baseline("linear")
    rng = np.random.default_rng(5)
    trials = [_trial(spec, [0.6, 70.0, 0.25], height=0.5, phase=p, tid=f"t{i}", noise=0.3,
                     rng=rng) for i, p in enumerate((0.3, 0.7))]
    one = replace(ST, popsize=4, maxiter=6, refine_maxiter=20, restarts=1, max_shift=0.0)
    f1 = dg.fit(spec, trials, ctx=CTX, settings=one)
    f2 = dg.fit(spec, trials, ctx=CTX, settings=replace(one, restarts=2))
    assert f2.cost <= f1.cost
    assert f2.n_evaluations > f1.n_evaluations
    with pytest.raises(ModelError, match=r"restarts must be >= 1, got 0"):
        dg.fit(spec, trials, ctx=CTX, settings=replace(one, restarts=0))


def test_sensor_lag_is_the_butterworth_group_delay():
    """ModelSpec.lag of a sensor period p is the low-frequency group delay sqrt(2)/omega_c
    of H(s) = wc^2 / (s^2 + sqrt(2) wc s + wc^2), its phase slope at 1 Hz (rtol 1e-4);
    0 for the ideal sensor and for models without a sensor."""
    spec = fx.ModelSpec.baseline("linear").plus("sensor_bandwidth")
    x = np.array([[0.6, 70.0, 0.25, p] for p in (0.0, 1.0, 3.3)])
    lag = spec.lag(x, ctx=CTX)
    for p, got in zip((1.0, 3.3), lag[1:]):
        wc = 2 * math.pi / (p * 1e-3)
        w = 2 * math.pi * 1.0
        phase = -math.atan2(math.sqrt(2) * w * wc, wc * wc - w * w)
        assert_allclose(got, -phase / w, rtol=1e-4)
    assert lag[0] == 0.0
    assert_allclose(fx.ModelSpec.baseline("linear").lag(x[:, :3], ctx=CTX), 0.0)
    with pytest.raises(ModelError, match="expected 4 coordinates per set, got 3"):
        spec.lag(x[:, :3], ctx=CTX)


def test_fit_recovers_a_sensor_cutoff_whose_lag_the_shift_would_follow():
    """Data from the linear + sensor model (period 3.3 ms: 300 Hz) whose detected onset is
    late by the filter's delay. The fit's shift is counted from the model's lag, so the
    search finds the cutoff (rtol 2 %) and a net shift near 0; counted from 0, the
    period-shift valley is narrow and diagonal and the search stayed at the ideal sensor
    (checked: period < 0.01 ms before ModelSpec.lag)."""
    spec = fx.ModelSpec.baseline("linear").plus("sensor_bandwidth")
    truth = [0.6, 70.0, 0.25, 3.3]
    lag = float(spec.lag(np.array([truth]), ctx=CTX)[0])
    st = replace(ST, popsize=8, maxiter=40, restarts=1)
    trials = [_trial(spec, truth, height=0.5, phase=p, tau=lag, tid=f"t{i}")
              for i, p in enumerate((0.2, 0.55, 0.8))]
    base = dg.fit(fx.ModelSpec.baseline("linear"), trials, ctx=CTX, settings=st)
    f = dg.fit(spec, trials, ctx=CTX, settings=st, starts=[base.values])
    assert_allclose(f.values["sensor_period_ms"], 3.3, rtol=0.02)
    assert abs(f.values[dg.SHIFT]) < 2e-5
    assert f.cost < 1e-3 * base.cost

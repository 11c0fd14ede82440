"""Tests of pipeline.model.diagnosis: alignment, selection rules, evidence, a known fit."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pipeline.errors import ModelError
from pipeline.model import diagnosis as dg
from pipeline.model import effects as fx
from pipeline.model import residuals as res

CTX = fx.ModelContext(dummy_mass=0.35, plate_mass=15.0, plate_freq_hz=370.0, plate_zeta=0.01)


def test_kinematic_evidence_and_head_speed():
    """Marker free fall: the fitted speed is exact for noise-free parabolic data, and a
    5 % deficit is flagged while none is not."""
    from types import SimpleNamespace

    from pipeline.model import diagnosis as dg
    from pipeline.stages.diagnose import head_speed

    g, v, t_imp = 9.81, 3.0, 0.3
    t = np.arange(0, 0.6, 0.01)
    tau = t - t_imp
    z = 0.1 - v * tau - 0.5 * g * tau ** 2
    pts = np.column_stack([np.zeros_like(z), np.zeros_like(z), z])
    mk = type("M", (), {"time": t, "data": {"LFHD": pts, "RFHD": pts},
                        "__getitem__": lambda self, k: self.data[k]})()
    assert head_speed(SimpleNamespace(markers=mk), t_imp) == pytest.approx(v, rel=1e-9)
    assert np.isnan(head_speed(SimpleNamespace(markers=None), t_imp))

    rng = np.random.default_rng(6)

    def trials(ratio):
        out = []
        for i, h in enumerate(np.repeat([0.3, 0.5, 0.9], 5)):
            s = ratio * np.sqrt(2 * g * h) * (1 + 0.003 * rng.standard_normal())
            out.append(dg.TrialData(f"t{i}", "T", h, np.zeros(3), np.zeros(3), 0, 0, 0,
                                    np.zeros(4), s))
        return out

    assert dg.kinematic_evidence(trials(0.95))["detected"]
    assert not dg.kinematic_evidence(trials(1.0))["detected"]
    assert dg.kinematic_evidence(trials(0.95)[:2])["speed_ratio"] is None


def _trial(spec, x, *, height, phase, tau=0.0, settings=dg.Settings(), tid="a", noise=0.0,
           rng=None):
    """Samples of the kernel model itself at a sub-sample phase (an optimiser test: the
    physics is tested against the generator in test_diagnose)."""
    t = (np.arange(-3, 26) - phase) * 1e-3
    tr = dg.TrialData(tid, "T02", height, t, np.zeros(t.size), 0.0, 0.002, 0.006,
                      np.zeros(10))
    sim = dg.Simulator(spec, CTX, dg.Settings(max_shift=0.0))
    y = sim.predict(np.asarray(x), [dg.TrialData(tid, "T02", height, t + tau, t * 0, 0, 0,
                                                 0, np.zeros(10))])[0]
    if noise:
        y = y + noise * rng.standard_normal(y.size)
    return dg.TrialData(tid, "T02", height, t, y, 0.0, 0.002, 0.006, np.zeros(10))


def test_rss_and_predict_agree_and_fit_recovers_a_known_model():
    spec = fx.ModelSpec.baseline("linear")
    truth = [0.6, 70.0, 0.25]
    st = dg.Settings(popsize=10, maxiter=40, refine_maxiter=300)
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


def test_paired_t_and_selection_rules():
    assert dg._paired_t(np.array([1.0, 1.0, 1.0])) == math.inf
    assert dg._paired_t(np.array([1.0, -1.0, 0.0])) == pytest.approx(0.0)
    noise = res.NoiseFloor(sigma=0.25, tau=1.0, n=1000)
    st = dg.Settings()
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
    ok, why = dg.selected(by_markers, gap, noise=noise, settings=dg.Settings())
    assert ok and "established by direct measurement (kinematics)" in why
    # the same entry judged by the gap is rejected (within what noise explains)
    ok, why = dg.selected({**by_markers, "basis": dg.GAP_BASIS}, gap, noise=noise,
                          settings=dg.Settings())
    assert not ok and "within what noise explains" in why


def test_better_incumbent_moves_the_current_model_to_a_candidates_nested_optimum():
    """A candidate whose optimum, with the effect switched off, fits the identification
    data better than the current model becomes the current model (so its search luck is
    not credited to the effect); a worse one changes nothing."""
    spec = fx.ModelSpec.baseline("linear")
    truth = [0.6, 70.0, 0.25]
    st = dg.Settings()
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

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

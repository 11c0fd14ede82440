"""Tests of pipeline.dsp.pulse: the pulse model and its fit.

Truth comes from closed forms (the undamped pulse), an independent solver
(scipy.signal.lsim for the plate filter) and an exact coupled 2-DOF solution
(trial_factory).
"""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose
from scipy import signal as sps

from pipeline.dsp.onset import find_onset
from pipeline.dsp.phases import impact_phases
from pipeline.dsp.pulse import fit_pulse, kv_pulse, plate_filter, pulse_model

from trial_factory import make_trial


DT = 1e-3


def test_kv_pulse_undamped_is_half_sine():
    tau = np.linspace(-1e-3, 10e-3, 2001)
    F = kv_pulse(tau, amplitude=300.0, freq_hz=100.0, zeta=0.0)
    expect = np.where((tau >= 0) & (tau < 5e-3), 300.0 * np.sin(2 * np.pi * 100 * tau), 0.0)
    assert_allclose(F, expect, atol=1e-6 * 300)


def test_kv_pulse_damped_starts_with_step_and_ends_at_zero_force():
    tau = np.linspace(0.0, 10e-3, 100001)
    F = kv_pulse(tau, amplitude=100.0, freq_hz=70.0, zeta=0.25)
    assert_allclose(F[0], 2 * 0.25 * 100.0, rtol=1e-12)  # c v = 2 zeta m w v
    assert np.all(F >= 0.0)
    end = tau[np.nonzero(F > 0)[0][-1]]
    # separation precedes the half period of the damped oscillation
    assert end < np.pi / (2 * np.pi * 70.0 * np.sqrt(1 - 0.25 ** 2))


def test_plate_filter_matches_lsim():
    h = 1e-5
    t = np.arange(0, 0.02, h)
    u = kv_pulse(t - 1e-3, amplitude=200.0, freq_hz=80.0, zeta=0.2)
    w = 2 * np.pi * 333.0
    sys_ = sps.lti([2 * 0.025 * w, w ** 2], [1.0, 2 * 0.025 * w, w ** 2])
    _, y_ref, _ = sps.lsim(sys_, u, t)
    y = plate_filter(u, dt=h, freq_hz=333.0, zeta=0.025)
    # lsim interpolates the input linearly, the bilinear transform is 2nd order: both
    # converge; at h = 1e-5 (w h = 0.02) they agree to ~1e-3 of the peak
    assert_allclose(y, y_ref, atol=2e-3 * np.max(np.abs(y_ref)))


def _composed(t, *, t0, amplitude, freq_hz, zeta, plate_hz, plate_zeta, h):
    """The pulse model from its numpy building blocks (each tested above)."""
    tf = np.arange(0.0, max(np.max(t) - t0, 10 * h) + 2 * h, h)
    fp = plate_filter(kv_pulse(tf, amplitude=amplitude, freq_hz=freq_hz, zeta=zeta), dt=h,
                      freq_hz=plate_hz, zeta=plate_zeta)
    return np.interp(t - t0, tf, fp, left=0.0, right=fp[-1]), tf + t0, fp


def test_pulse_model_is_its_composition():
    """pulse_model (what the fit evaluates; the pulse computed up to its separation only)
    against kv_pulse -> plate_filter -> np.interp on the whole grid, over the fit's
    bounds: before contact (0), across separation, and past the fine grid."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        kw = dict(t0=rng.uniform(0.1, 0.101), amplitude=rng.uniform(10.0, 9000.0),
                  freq_hz=rng.uniform(10.0, 400.0), zeta=rng.uniform(0.0, 0.95),
                  plate_hz=rng.uniform(185.0, 3700.0), plate_zeta=rng.uniform(0.0, 0.2))
        h = float(rng.choice([1e-5, 2.5e-6, 1.25e-5]))
        t = np.arange(0.095, 0.14, 1e-3) + rng.uniform(0.0, 1e-3)
        ref, tf_ref, fp_ref = _composed(t, h=h, **kw)
        y, tf, fp = pulse_model(t, h=h, **kw)
        # same arithmetic in another order: agreement to rounding (1e-10 of the peak)
        tol = 1e-10 * np.max(np.abs(fp_ref))
        assert tf.shape == tf_ref.shape
        assert_allclose(tf, tf_ref, rtol=0, atol=1e-15)
        assert_allclose(fp, fp_ref, rtol=0, atol=tol)
        assert_allclose(y, ref, rtol=0, atol=tol)
        assert np.all(y[t < kw["t0"]] == 0.0)


def test_pulse_jacobian_is_scipys_forward_difference():
    """The fit's Jacobian (shared work, one call) against scipy's own '2-point'
    differences of pulse_model with the same relative step: the same steps (scipy's
    rule, incl. zero values and bounds closer than a step) and the same differences,
    free plate or not, over the fit's bounds."""
    from scipy.optimize._numdiff import approx_derivative

    from pipeline.dsp import pulse

    names = ["t0", "amplitude", "freq_hz", "zeta", "plate_hz", "plate_zeta"]
    rng = np.random.default_rng(8)
    for case in range(120):
        kw = dict(t0=rng.uniform(0.1, 0.101), amplitude=rng.uniform(10.0, 9000.0),
                  freq_hz=rng.uniform(10.0, 400.0), zeta=rng.uniform(0.0, 0.95),
                  plate_hz=rng.uniform(185.0, 3700.0), plate_zeta=rng.uniform(0.0, 0.2))
        if case % 5 == 0:
            kw["zeta"] = 0.0          # a zero value: scipy's sqrt(eps) step
        free = names if case % 4 else names[:4]      # datasheet plate held fixed
        x = np.array([kw[k] for k in free])
        near = rng.uniform(0.0, 2e-6, x.size) * np.maximum(1.0, np.abs(x))
        lo, hi = ((x - near, x + near[::-1]) if case % 3 == 0 else
                  (x - np.abs(x) - 1.0, x + np.abs(x) + 1.0))
        fixed = {k: kw[k] for k in names if k not in free}
        t = np.arange(0.095, 0.125, 1e-3) + rng.uniform(0.0, 1e-3)

        def f(v):
            return pulse_model(t, h=1e-5, **fixed, **dict(zip(free, v)))[0]

        ref = approx_derivative(f, x, rel_step=1e-6, method="2-point", bounds=(lo, hi))
        got = pulse._pulse_jacobian(t, x, names=free, fixed=fixed, lo=lo, hi=hi, h=1e-5,
                                    rel_step=1e-6)
        # the same operations on the same numbers (measured: equal to the bit)
        assert_allclose(got, ref, rtol=0, atol=1e-12 * np.max(np.abs(ref)))


def test_pulse_fit_recovers_its_own_model_exactly():
    """Known-truth recovery: samples of the model itself, no noise."""
    t = np.arange(300) * DT
    truth = dict(t0=0.1504, amplitude=320.0, freq_hz=72.0, zeta=0.22, plate_hz=340.0,
                 plate_zeta=0.02)
    y, tf, fp = pulse_model(t, **truth)
    y = y + 0.0  # noise-free
    on = find_onset(t, y + np.random.default_rng(0).normal(0, 1e-3, t.size))
    ph = impact_phases(t, y, onset=on)
    pf = fit_pulse(t, y, phases=ph, level=0.0, noise_sigma=1e-3, plate_hz=370.0,
                   plate_zeta=0.01)
    assert_allclose(pf.params["t0"], truth["t0"], atol=1e-3 * DT)
    assert_allclose(pf.value, np.max(fp), rtol=1e-4)
    for k in ("freq_hz", "zeta", "plate_hz"):
        assert_allclose(pf.params[k], truth[k], rtol=1e-2)
    assert pf.sigma < 0.01 * pf.value


def test_pulse_fit_on_exact_coupled_2dof_drop():
    """The factory's exact coupled child+plate solution (a more detailed model), with noise."""
    errs, t0errs = [], []
    for seed in range(4):
        tr, truth = make_trial(seed=seed, height=(0.3, 0.9)[seed % 2])
        t, fz = tr.plate.time, tr.plate["Fz"]
        on = find_onset(t, fz)
        ph = impact_phases(t, fz, onset=on)
        pf = fit_pulse(t, fz, phases=ph, level=on.level, noise_sigma=on.sigma,
                       plate_hz=370.0, plate_zeta=0.01)
        errs.append((pf.value - truth.peak_plate) / truth.peak_plate)
        t0errs.append((pf.params["t0"] - truth.impact_time) / DT)
        # the stated uncertainty covers the error (model differences are small here)
        assert abs(pf.value - truth.peak_plate) < 5 * pf.sigma + 0.005 * truth.peak_plate
    assert np.max(np.abs(errs)) < 0.01
    assert np.max(np.abs(t0errs)) < 0.05  # a twentieth of a sample


def test_pulse_fit_at_20khz_finds_a_plate_stiffer_than_its_datasheet():
    """Known truth: the model itself with a 1500 Hz plate, sampled at 20 kHz; the datasheet
    says 370 Hz. Where the rate can show it, the plate may go up to 10x the datasheet
    (before issue 12 it was held to 555 Hz and the peak came out far too low)."""
    dt = 5e-5
    t = np.arange(4000) * dt
    truth = dict(t0=0.1000123, amplitude=9000.0, freq_hz=400.0, zeta=0.1, plate_hz=1500.0,
                 plate_zeta=0.03)
    y, tf, fp = pulse_model(t, **truth, h=2.5e-6)
    y = y + np.random.default_rng(5).normal(0, 1.0, t.size)
    on = find_onset(t, y)
    ph = impact_phases(t, y, onset=on)
    pf = fit_pulse(t, y, phases=ph, level=on.level, noise_sigma=on.sigma, plate_hz=370.0,
                   plate_zeta=0.01)
    assert_allclose(pf.value, np.max(fp), rtol=0.003)
    assert_allclose(pf.params["plate_hz"], 1500.0, rtol=0.02)
    assert pf.params["h"] <= dt / 4 and pf.params["n_pulse"] == ph.iD - ph.iA - 1
    # at 1 kHz the plate stays within 0.5-1.5x the datasheet (a quarter of the rate is
    # below 1.5 x 370 Hz): the bounds there are as before
    t1 = np.arange(300) * 1e-3
    y1, _, _ = pulse_model(t1, t0=0.1504, amplitude=320.0, freq_hz=72.0, zeta=0.22,
                           plate_hz=2000.0, plate_zeta=0.02)
    on1 = find_onset(t1, y1 + np.random.default_rng(0).normal(0, 1e-3, t1.size))
    pf1 = fit_pulse(t1, y1, phases=impact_phases(t1, y1, onset=on1), level=0.0,
                    noise_sigma=1e-3, plate_hz=370.0, plate_zeta=0.01)
    assert pf1.params["plate_hz"] <= 1.5 * 370.0 + 1e-9

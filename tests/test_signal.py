"""Tests of pipeline.stages._signal: the pure signal processing of screen/peaks/represent.

Truth comes from closed forms (lines, polynomials, the undamped pulse), an independent solver
(scipy.signal.lsim for the plate filter), an exact coupled 2-DOF solution (trial_factory)
and the real 1 kHz landing in ../shared/real_data.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy import signal as sps

from pipeline.errors import InputError
from pipeline.stages import _signal as S

from trial_factory import make_trial

REAL = Path(__file__).resolve().parents[2] / "shared" / "real_data" / \
    "grf_1kHz_squat_jump_landing_BFR007_1st.csv"
DT = 1e-3


def _ramp(t0: float, *, order: int, n: int = 400, slope: float = 50.0) -> tuple:
    t = np.arange(n) * DT
    tau = np.clip(t - t0, 0.0, None)
    f = slope * (tau / DT) ** order
    f = np.where(t > t0, f, 0.0)
    return t, f


# --------------------------------------------------------------------------- baseline noise
def test_robust_noise_recovers_gaussian_sigma_despite_outliers():
    rng = np.random.default_rng(1)
    x = 3.0 + rng.normal(0.0, 0.5, 4000)
    x[:200] += 100.0  # 5 % spikes must not inflate the estimate much
    level, sigma = S.robust_noise(x)
    # MAD-based sigma: standard error ~1.65 sigma/sqrt(n) ~ 1.3 %; 5 % outliers bias it ~+7 %
    assert_allclose(level, 3.0, atol=0.05)
    assert_allclose(sigma, 0.5, rtol=0.12)


def test_robust_noise_quantised_baseline_uses_quantile():
    x = np.zeros(100)
    x[::5] = 0.1  # 20 % of samples one LSB up: MAD is 0
    level, sigma = S.robust_noise(x)
    assert level == 0.0
    assert_allclose(sigma, 0.0, atol=1e-12)  # 75th percentile is still 0: the floor applies
    x[::3] = 0.1  # now 47 % sit one LSB up: MAD still 0, the 75th percentile is 1 LSB
    level, sigma = S.robust_noise(x)
    assert_allclose(sigma, 0.1 / 1.1503493803760079, rtol=1e-12)


def test_robust_noise_too_few_samples():
    with pytest.raises(InputError, match="at least 5 are needed"):
        S.robust_noise(np.array([1.0, np.nan, 2.0]))


# --------------------------------------------------------------------------- onset
@pytest.mark.parametrize("frac", [0.1, 0.5, 0.93])
def test_onset_linear_edge_is_exact(frac):
    t0 = 0.2 + frac * DT
    t, f = _ramp(t0, order=1)
    f = np.minimum(f, 2000.0)
    f[300:] = 0.0  # the pulse ends; the peak is the top of the ramp
    on = S.find_onset(t, f, edge_order=1, edge_samples=2)
    assert on.index == int(np.ceil((t0) / DT))
    assert on.edge_order == 1
    assert_allclose(on.time, t0, atol=1e-6 * DT)  # a line back-extrapolates exactly


def test_onset_quadratic_edge_is_exact_with_order_2():
    t0 = 0.2 + 0.37 * DT
    t, f = _ramp(t0, order=2, slope=3.0)
    f = np.minimum(f, 2000.0)
    f[300:] = 0.0
    on2 = S.find_onset(t, f, edge_order=2, edge_samples=4)
    on1 = S.find_onset(t, f, edge_order=1, edge_samples=2)
    assert_allclose(on2.time, t0, atol=1e-5 * DT)
    assert abs(on1.time - t0) > 0.1 * DT  # a line on a parabola is biased: order matters


def test_onset_threshold_scales_with_noise_not_a_fixed_number():
    rng = np.random.default_rng(3)
    t, f = _ramp(0.25 + 0.5 * DT, order=1, slope=20.0)
    f = np.minimum(f, 500.0)
    f[330:] = 0.0
    for sd in (0.05, 0.5):
        on = S.find_onset(t, f + 7.0 + rng.normal(0, sd, t.size), k_sigma=6.0)
        assert_allclose(on.level, 7.0, atol=3 * sd)
        assert_allclose(on.sigma, sd, rtol=0.3)
        assert_allclose(on.threshold, on.level + 6.0 * on.sigma, rtol=1e-12)
        assert on.baseline[1] < 0.25  # the window ends before the rise


def test_onset_errors_name_the_problem():
    t = np.arange(200) * DT
    with pytest.raises(InputError, match="non-finite"):
        S.find_onset(t, np.where(t > 0.1, np.nan, 0.0))
    with pytest.raises(InputError, match="does not leave the noise band"):
        S.find_onset(t, np.random.default_rng(0).normal(0, 1, t.size), k_sigma=50.0)
    with pytest.raises(InputError, match="matching 1-D time and force"):
        S.find_onset(t, np.zeros(5))


def test_onset_on_real_landing():
    """The real 1 kHz landing: flight phase recorded as exact zeros, then the landing."""
    pd = pytest.importorskip("pandas")
    if not REAL.is_file():
        pytest.skip(f"real data not found: {REAL}")
    d = pd.read_csv(REAL)
    t = d["time"].to_numpy(float)
    fz = (d["ground_force1_vy"] + d["ground_force2_vy"]).to_numpy(float)
    on = S.find_onset(t, fz)
    # the flight phase is 0.0 exactly from 1.803 s; the first loaded sample is at 2.081 s
    assert_allclose(t[on.index], 2.081, atol=1e-9)
    assert np.all(fz[on.index - 200:on.index] == 0.0)
    assert on.sigma_floored  # no noise in the zeroed flight phase: the floor was used
    assert t[on.index] - 2 * DT <= on.time <= t[on.index]
    ph = S.impact_phases(t, fz, onset=on)
    assert_allclose(ph.tB, 2.166, atol=1e-9)  # SOURCES.md: peak 2766 N at t = 2.166 s
    assert_allclose(ph.FB, 2766.18042, rtol=1e-9)
    assert ph.iD == -1 and "no D" in ph.notes[0]  # a landing person never pulls the plate


# --------------------------------------------------------------------------- pulse pieces
def test_kv_pulse_undamped_is_half_sine():
    tau = np.linspace(-1e-3, 10e-3, 2001)
    F = S.kv_pulse(tau, amplitude=300.0, freq_hz=100.0, zeta=0.0)
    expect = np.where((tau >= 0) & (tau < 5e-3), 300.0 * np.sin(2 * np.pi * 100 * tau), 0.0)
    assert_allclose(F, expect, atol=1e-6 * 300)


def test_kv_pulse_damped_starts_with_step_and_ends_at_zero_force():
    tau = np.linspace(0.0, 10e-3, 100001)
    F = S.kv_pulse(tau, amplitude=100.0, freq_hz=70.0, zeta=0.25)
    assert_allclose(F[0], 2 * 0.25 * 100.0, rtol=1e-12)  # c v = 2 zeta m w v
    assert np.all(F >= 0.0)
    end = tau[np.nonzero(F > 0)[0][-1]]
    # separation precedes the half period of the damped oscillation
    assert end < np.pi / (2 * np.pi * 70.0 * np.sqrt(1 - 0.25 ** 2))


def test_plate_filter_matches_lsim():
    h = 1e-5
    t = np.arange(0, 0.02, h)
    u = S.kv_pulse(t - 1e-3, amplitude=200.0, freq_hz=80.0, zeta=0.2)
    w = 2 * np.pi * 333.0
    sys_ = sps.lti([2 * 0.025 * w, w ** 2], [1.0, 2 * 0.025 * w, w ** 2])
    _, y_ref, _ = sps.lsim(sys_, u, t)
    y = S.plate_filter(u, dt=h, freq_hz=333.0, zeta=0.025)
    # lsim interpolates the input linearly, the bilinear transform is 2nd order: both
    # converge; at h = 1e-5 (w h = 0.02) they agree to ~1e-3 of the peak
    assert_allclose(y, y_ref, atol=2e-3 * np.max(np.abs(y_ref)))


def test_pulse_fit_recovers_its_own_model_exactly():
    """Known-truth recovery: samples of the model itself, no noise."""
    t = np.arange(300) * DT
    truth = dict(t0=0.1504, amplitude=320.0, freq_hz=72.0, zeta=0.22, plate_hz=340.0,
                 plate_zeta=0.02)
    y, tf, fp = S.pulse_model(t, **truth)
    y = y + 0.0  # noise-free
    on = S.find_onset(t, y + np.random.default_rng(0).normal(0, 1e-3, t.size))
    ph = S.impact_phases(t, y, onset=on)
    pf = S.fit_pulse(t, y, phases=ph, level=0.0, noise_sigma=1e-3, plate_hz=370.0,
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
        on = S.find_onset(t, fz)
        ph = S.impact_phases(t, fz, onset=on)
        pf = S.fit_pulse(t, fz, phases=ph, level=on.level, noise_sigma=on.sigma,
                         plate_hz=370.0, plate_zeta=0.01)
        errs.append((pf.value - truth.peak_plate) / truth.peak_plate)
        t0errs.append((pf.params["t0"] - truth.impact_time) / DT)
        # the stated uncertainty covers the error (model differences are small here)
        assert abs(pf.value - truth.peak_plate) < 5 * pf.sigma + 0.005 * truth.peak_plate
    assert np.max(np.abs(errs)) < 0.01
    assert np.max(np.abs(t0errs)) < 0.05  # a twentieth of a sample


# --------------------------------------------------------------------------- phases + poly
def test_phases_on_sampled_half_sine():
    t = np.arange(200) * DT
    t0, T = 0.1003, 0.0074
    f = np.where((t > t0) & (t < t0 + T), 100 * np.sin(np.pi * (t - t0) / T), 0.0)
    f = f - 5.0 * ((t >= t0 + T) & (t < t0 + T + 0.002))  # plate into tension after D
    on = S.find_onset(t, f + np.random.default_rng(2).normal(0, 1e-3, t.size))
    ph = S.impact_phases(t, f, onset=on)
    assert ph.iA == 100 and ph.iB == int(np.argmax(f))
    assert t[ph.iD - 1] < t0 + T <= t[ph.iD]
    assert ph.tA < ph.tB < ph.tD
    assert ph.iC == -1 and "no secondary" in ph.notes[0]


def test_poly_peak_recovers_a_polynomial_exactly_and_documents_samples():
    t = np.arange(100) * DT
    # pulse made of a 4th-order polynomial between A (index 40) and D (index 50)
    u = (t - t[40]) / (t[50] - t[40])
    p = np.where((u >= 0) & (u <= 1), 400.0 * u * (1 - u) * (1 + u) + 1e-9, 0.0)
    p[50] = -1.0  # D: first sample below the baseline
    ph = S.Phases(iA=40, iB=46, iC=-1, iD=50, tA=t[40], tB=t[46], tC=np.nan, tD=t[50],
                  FB=p[46], FC=np.nan)
    q = p.copy()
    q[50] = 0.0
    est = S.poly_peak(t, q, phases=ph, level=0.0, noise_sigma=0.1, order=6)
    uu = np.linspace(0, 1, 100001)
    assert_allclose(est.value, np.max(400 * uu * (1 - uu) * (1 + uu)), rtol=1e-8)
    assert_allclose(est.fit_time, t[40:51])  # exactly samples iA..iD inclusive
    assert est.params["n_fitted"] == 11
    too_few = S.poly_peak(t, q, phases=ph, level=0.0, noise_sigma=0.1, order=12)
    assert np.isnan(too_few.value) and "11 samples for 13 coefficients" in too_few.params[
        "reason"]
    with pytest.raises(InputError, match="'all' or 'upper'"):
        S.poly_peak(t, q, phases=ph, level=0.0, noise_sigma=0.1, samples="max")


def test_poly_upper_drops_interior_minima():
    t = np.arange(60) * DT
    y = np.zeros(60)
    y[20:29] = [0, 100, 300, 150, 250, 200, 100, 50, -5]
    ph = S.Phases(iA=20, iB=22, iC=24, iD=28, tA=t[20], tB=t[22], tC=t[24], tD=t[28],
                  FB=300, FC=250)
    allfit = S.poly_peak(t, y, phases=ph, level=0.0, noise_sigma=1.0, order=4)
    upper = S.poly_peak(t, y, phases=ph, level=0.0, noise_sigma=1.0, order=4, samples="upper")
    assert allfit.params["n_fitted"] == 9 and upper.params["n_fitted"] == 8
    assert t[23] not in upper.fit_time  # the local minimum (150 N) is not fitted


def test_poly_estimate_converges_with_resolution_of_the_pulse():
    """The paper's estimator on a plate-filtered impact pulse: its error (RMS over random
    sampling phases) shrinks as the same pulse is stretched in time (better resolved at
    1 kHz); at the real time scale (70 Hz body, 370 Hz plate) it is several per cent."""
    errs = []
    for stretch in (1, 2, 4, 8):
        _, tf, fp = S.pulse_model(np.array([0.06 * stretch]), t0=0.0, amplitude=300.0,
                                  freq_hz=70.0 / stretch, zeta=0.25, plate_hz=370.0 / stretch,
                                  plate_zeta=0.01, h=1e-5 * stretch)
        pulse = S.PeakEstimate(float(np.max(fp)), 0.0, 0.0, np.array([]), np.array([]), tf, fp,
                               0.0)
        sd, bias = S.poly_sampling_spread(pulse, dt=DT, noise_sigma=0.1, n=24, seed=4)
        errs.append(np.hypot(sd, bias) / np.max(fp))
    assert np.all(np.diff(errs) < 0)
    assert errs[-1] < 0.02
    assert errs[0] > 0.04  # at 1 kHz the paper's polynomial is off by several per cent


# --------------------------------------------------------------------------- markers
def test_tilt_and_marker_interpolation():
    assert_allclose(S.tilt_deg(np.zeros(3), np.array([0.0, 0.0, 1.0])), 0.0, atol=1e-12)
    assert_allclose(S.tilt_deg(np.zeros(3), np.array([np.sin(0.1), 0, np.cos(0.1)])),
                    np.degrees(0.1), rtol=1e-12)
    assert np.isnan(S.tilt_deg(np.zeros(3), np.array([np.nan, 0, 1])))
    tm = np.arange(10) / 100.0
    xyz = np.column_stack([tm, 2 * tm, -3 * tm])
    assert_allclose(S.interp_point(tm, xyz, at=0.0437), [0.0437, 0.0874, -0.1311], rtol=1e-12)
    xyz[4] = np.nan
    assert np.all(np.isnan(S.interp_point(tm, xyz, at=0.0437)))
    assert np.all(np.isnan(S.interp_point(tm, xyz, at=0.5)))
    z = np.array([0.5, 0.4, 0.3, 0.2, 0.1, 0.05, 0.2, 0.3, 0.4, 0.5])
    # frames 0.02 and 0.03 s lie inside; the ends are interpolated: z(0.038 s) = 0.12 m
    assert_allclose(S.min_height_in_window(tm, z, start=0.012, stop=0.038), (0.12, 0.038),
                    rtol=1e-9)
    assert np.isnan(S.min_height_in_window(tm, np.full(10, np.nan), start=0.01,
                                           stop=0.02)[0])


def test_plate_limb_evidence_on_factory_trials():
    clean, _ = make_trial(seed=5)
    limb, _ = make_trial(seed=5, limb="LFIN", limb_delay=0.012)
    out = {}
    for name, tr in (("clean", clean), ("limb", limb)):
        t, fz = tr.plate.time, tr.plate["Fz"]
        on = S.find_onset(t, fz)
        ph = S.impact_phases(t, fz, onset=on)
        stop = on.time + 0.030
        thr = 0.05 * ph.FB
        rise = S.second_rise(t, fz, phases=ph, level=on.level, threshold=thr, stop=stop)
        jump = S.cop_jump(t, tr.plate["COPx"], tr.plate["COPy"], fz, phases=ph,
                          level=on.level, min_force=thr, stop=stop, distance=0.05)
        out[name] = (rise, jump)
    assert out["clean"][0][0] is False and out["clean"][1][0] is False
    assert out["limb"][0][0] is True and out["limb"][1][0] is True
    # the limb lands 0.22 m from the head in the factory; the smoothed COP is a weighted
    # mean of head (ringing) and limb, so it moves beyond the threshold but never past the limb
    assert 0.05 < out["limb"][1][1] <= 0.22 + 0.005


# --------------------------------------------------------------------------- alignment
@pytest.mark.parametrize("method,tol", [("cubic", 2e-3), ("sinc", 2e-3), ("linear", 3e-2)])
def test_resample_band_limited_signal(method, tol):
    t = np.arange(400) * DT
    f = lambda x: np.sin(2 * np.pi * 40 * x) + 0.5 * np.cos(2 * np.pi * 90 * x)  # noqa: E731
    at = np.linspace(0.1, 0.3, 777)
    assert_allclose(S.resample_at(t, f(t), at=at, method=method), f(at), atol=tol * 1.5)
    assert np.isnan(S.resample_at(t, f(t), at=np.array([-0.1]), method=method)[0])
    with pytest.raises(InputError, match="unknown interpolation method 'fft'"):
        S.resample_at(t, f(t), at=at, method="fft")


def test_ensemble_mean_envelope_representative():
    t = np.arange(5) * DT
    X = np.array([[0, 1, 2, 1, 0], [0, 2, 4, 2, 0], [0, 1.4, 3.2, 1.6, 0.2]], float)
    e = S.ensemble(X, t=t)
    assert_allclose(e.mean, X.mean(axis=0), rtol=1e-15)
    assert_allclose(e.lower, X.min(axis=0))
    assert_allclose(e.upper, X.max(axis=0))
    assert_allclose(e.distances, ((X - X.mean(axis=0)) ** 2).sum(axis=1), rtol=1e-15)
    assert e.representative == 2
    with pytest.raises(InputError, match="no aligned traces"):
        S.ensemble(np.zeros((0, 5)), t=t)

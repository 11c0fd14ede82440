"""Tests of pipeline.model.residuals against closed forms and seeded Monte Carlo."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pipeline.errors import ModelError
from pipeline.model import residuals as res

RATE = 1000.0


def test_phase_energy_partitions_the_total():
    t = np.arange(-3, 25) * 1e-3
    r = np.random.default_rng(0).standard_normal(t.size)
    e = res.phase_energy(r, t, t_A=0.0, t_B=0.002, t_D=0.006)
    assert_allclose(sum(e.values()), np.sum(r ** 2), rtol=1e-12)
    # before A holds exactly the samples with t < 0 (the event instant belongs to the next)
    assert_allclose(e["before_A"], np.sum(r[t < 0] ** 2), rtol=1e-12)
    assert_allclose(e["restitution"], np.sum(r[(t >= 0.002) & (t < 0.006)] ** 2), rtol=1e-12)


def test_phase_labels_reject_unordered_events():
    with pytest.raises(ModelError, match="ordered A <= B <= D"):
        res.phase_labels(np.zeros(3), t_A=0.0, t_B=0.005, t_D=0.002)


def test_band_energy_is_parseval_exact_and_puts_a_tone_in_its_band():
    bands = res.default_bands(body_hz=70.0, plate_hz=370.0, nyquist_hz=500.0)
    rng = np.random.default_rng(1)
    r = rng.standard_normal(28)
    e = res.band_energy(r, rate=RATE, bands=bands)
    assert "unassigned" not in e
    assert_allclose(sum(e.values()), np.sum(r ** 2), rtol=1e-10)
    t = np.arange(400) / RATE
    tone = np.sin(2 * np.pi * 370.0 * t)
    s = res.shares(res.band_energy(tone, rate=RATE, bands=bands))
    assert s["plate"] > 0.97
    slow = np.sin(2 * np.pi * 70.0 * t)
    assert res.shares(res.band_energy(slow, rate=RATE, bands=bands))["body"] > 0.97


def test_default_bands_split_overlaps_and_cover_up_to_nyquist():
    b = res.default_bands(body_hz=200.0, plate_hz=300.0, nyquist_hz=500.0)
    assert b["body"][0][1] == pytest.approx(np.sqrt(200 * 300))
    assert b["plate"][0][0] == pytest.approx(np.sqrt(200 * 300))
    ivs = sorted(iv for k in b for iv in b[k])
    assert ivs[0][0] == 0.0 and ivs[-1][1] == 500.0
    for (a0, a1), (b0, b1) in zip(ivs, ivs[1:]):
        assert a1 == pytest.approx(b0)
    rigid = res.default_bands(body_hz=70.0, plate_hz=None, nyquist_hz=500.0)
    assert rigid["plate"] == ()
    with pytest.raises(ModelError, match="body_hz must be positive"):
        res.default_bands(body_hz=0.0, plate_hz=370.0, nyquist_hz=500.0)


def test_noise_floor_white_and_ar1():
    rng = np.random.default_rng(2)
    segs = [0.3 * rng.standard_normal(80) + 5.0 for _ in range(40)]  # offsets are not noise
    nf = res.noise_floor(segs)
    assert_allclose(nf.sigma, 0.3, rtol=0.05)
    assert nf.tau < 1.3
    phi = 0.6
    ar = []
    for _ in range(40):
        x = np.zeros(200)
        e = rng.standard_normal(200)
        for i in range(1, 200):
            x[i] = phi * x[i - 1] + e[i]
        ar.append(x)
    # integrated autocorrelation time of AR(1): (1 + phi) / (1 - phi) = 4
    assert_allclose(res.noise_floor(ar).tau, (1 + phi) / (1 - phi), rtol=0.2)
    with pytest.raises(ModelError, match="at least 4 samples"):
        res.noise_floor([np.zeros(2)])


def test_gap_exceeds_noise_false_alarm_rate_and_power():
    rng = np.random.default_rng(3)
    nf = res.NoiseFloor(sigma=0.25, tau=1.0, n=4000)
    alarms = sum(res.gap_exceeds_noise(float(np.sum((0.25 * rng.standard_normal(500)) ** 2)),
                                       500, noise=nf, z=3.0) for _ in range(500))
    assert alarms <= 5  # one-sided 3 sigma: about 0.1-0.5 % expected
    sig = 0.3 * np.sin(np.arange(500))  # a gap of 0.21 N rms on 0.25 N noise
    hits = sum(res.gap_exceeds_noise(float(np.sum((sig + 0.25 * rng.standard_normal(500)) ** 2)),
                                     500, noise=nf, z=3.0) for _ in range(200))
    assert hits >= 190


def test_shrink_criterion_rejects_a_change_unrelated_to_the_residual():
    """Monte Carlo of the noise rule: the residual is pure noise, a 'candidate' changes the
    prediction by delta; the held-out SSE reduction must be called noise almost always."""
    rng = np.random.default_rng(4)
    nf = res.NoiseFloor(sigma=0.25, tau=1.0, n=4000)
    false = 0
    for _ in range(1000):
        r = 0.25 * rng.standard_normal(300)
        delta = 0.05 * rng.standard_normal(300)  # the candidate's (random) correction
        before = float(np.sum(r ** 2))
        after = float(np.sum((r - delta) ** 2))
        false += not res.noise_explains_shrink(before, after, float(np.sum(delta ** 2)),
                                               noise=nf, z=3.0)
    assert false <= 5
    # a correction that removes a real structure is not noise
    s = 0.5 * np.sin(np.arange(300) / 3.0)
    r = s + 0.25 * rng.standard_normal(300)
    assert not res.noise_explains_shrink(float(np.sum(r ** 2)), float(np.sum((r - s) ** 2)),
                                         float(np.sum(s ** 2)), noise=nf, z=3.0)


def test_ljung_box_white_versus_structured():
    rng = np.random.default_rng(5)
    ps = [res.ljung_box(rng.standard_normal(200))["p_value"] for _ in range(200)]
    assert 0.01 < np.mean(np.array(ps) < 0.05) < 0.12  # about 5 % false rejections
    t = np.arange(200)
    lb = res.ljung_box(np.sin(2 * np.pi * t / 20) + 0.1 * rng.standard_normal(200))
    assert lb["p_value"] < 1e-10
    comb = res.combine_ljung_box([{"Q": 10.0, "lags": 10}, {"Q": 12.0, "lags": 10}])
    assert comb["lags"] == 20 and comb["Q"] == pytest.approx(22.0)
    with pytest.raises(ModelError, match="at least 8 samples"):
        res.ljung_box(np.zeros(5))


def test_iso18571_identical_shifted_and_scaled():
    t = np.arange(60) / RATE
    ref = np.exp(-((t - 0.02) / 0.005) ** 2) * 300.0
    same = res.iso18571(ref, ref, dt=1 / RATE)
    for k in ("corridor", "phase", "magnitude", "slope", "overall"):
        assert same[k] == pytest.approx(1.0)
    shifted = np.roll(ref, 3)
    s = res.iso18571(ref, shifted, dt=1 / RATE)
    assert s["lag_s"] == pytest.approx(-3e-3)
    assert s["phase"] == pytest.approx(1 - 3 / 12)  # 20 % of 60 samples = 12 allowed
    assert s["magnitude"] > 0.99  # aligned, it is the same curve
    scaled = res.iso18571(ref, 1.2 * ref, dt=1 / RATE)
    assert scaled["magnitude"] == pytest.approx(1 - 0.2 / 0.5, rel=1e-9)
    assert scaled["slope"] == pytest.approx(1 - 0.2 / 2.0, rel=1e-9)
    with pytest.raises(ModelError, match="reference has 60 samples, comparison 59"):
        res.iso18571(ref, ref[:-1], dt=1 / RATE)


def test_height_trend_and_information_criteria():
    h = np.repeat([0.3, 0.5, 0.7, 0.9, 1.1], 4)
    v = 0.02 + 0.05 * h
    tr = res.height_trend(h, v)
    assert tr["slope_per_m"] == pytest.approx(0.05)
    assert tr["p_value"] < 1e-10
    assert np.isnan(res.height_trend([0.5, 0.5, 0.5], [1, 2, 3])["slope_per_m"])
    ic = res.information_criteria(20.0, 10, 3)
    assert_allclose(ic["aic"], 10 * np.log(2.0) + 6, rtol=1e-12)
    assert_allclose(ic["bic"], 10 * np.log(2.0) + 3 * np.log(10), rtol=1e-12)
    with pytest.raises(ModelError, match="need n >= 1"):
        res.information_criteria(1.0, 0, 1)


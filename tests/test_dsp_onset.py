"""Tests of pipeline.dsp.onset: where the force leaves the pre-impact noise band.

Truth comes from closed forms (lines, parabolas) and the real 1 kHz landing in
../shared/real_data.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pipeline.dsp.onset import find_onset, foot_span
from pipeline.dsp.phases import impact_phases
from pipeline.errors import InputError


REAL = Path(__file__).resolve().parents[2] / "shared" / "real_data" / \
    "grf_1kHz_squat_jump_landing_BFR007_1st.csv"
DT = 1e-3


def _ramp(t0: float, *, order: int, n: int = 400, slope: float = 50.0) -> tuple:
    t = np.arange(n) * DT
    tau = np.clip(t - t0, 0.0, None)
    f = slope * (tau / DT) ** order
    f = np.where(t > t0, f, 0.0)
    return t, f


@pytest.mark.parametrize("frac", [0.1, 0.5, 0.93])
def test_onset_linear_edge_is_exact(frac):
    t0 = 0.2 + frac * DT
    t, f = _ramp(t0, order=1)
    f = np.minimum(f, 2000.0)
    f[300:] = 0.0  # the pulse ends; the peak is the top of the ramp
    on = find_onset(t, f, edge_order=1, edge_samples=2)
    assert on.index == int(np.ceil((t0) / DT))
    assert on.edge_order == 1
    assert_allclose(on.time, t0, atol=1e-6 * DT)  # a line back-extrapolates exactly


def test_onset_quadratic_edge_is_exact_with_order_2():
    t0 = 0.2 + 0.37 * DT
    t, f = _ramp(t0, order=2, slope=3.0)
    f = np.minimum(f, 2000.0)
    f[300:] = 0.0
    on2 = find_onset(t, f, edge_order=2, edge_samples=4)
    on1 = find_onset(t, f, edge_order=1, edge_samples=2)
    assert_allclose(on2.time, t0, atol=1e-5 * DT)
    assert abs(on1.time - t0) > 0.1 * DT  # a line on a parabola is biased: order matters


def test_onset_threshold_scales_with_noise_not_a_fixed_number():
    rng = np.random.default_rng(3)
    t, f = _ramp(0.25 + 0.5 * DT, order=1, slope=20.0)
    f = np.minimum(f, 500.0)
    f[330:] = 0.0
    for sd in (0.05, 0.5):
        on = find_onset(t, f + 7.0 + rng.normal(0, sd, t.size), k_sigma=6.0)
        assert_allclose(on.level, 7.0, atol=3 * sd)
        assert_allclose(on.sigma, sd, rtol=0.3)
        assert_allclose(on.threshold, on.level + 6.0 * on.sigma, rtol=1e-12)
        assert on.baseline[1] < 0.25  # the window ends before the rise


def test_onset_errors_name_the_problem():
    t = np.arange(200) * DT
    with pytest.raises(InputError, match="non-finite"):
        find_onset(t, np.where(t > 0.1, np.nan, 0.0))
    with pytest.raises(InputError, match="does not leave the noise band"):
        find_onset(t, np.random.default_rng(0).normal(0, 1, t.size), k_sigma=50.0)
    with pytest.raises(InputError, match="matching 1-D time and force"):
        find_onset(t, np.zeros(5))


def test_onset_on_real_landing():
    """The real 1 kHz landing: flight phase recorded as exact zeros, then the landing."""
    if not REAL.is_file():
        pytest.skip(f"real data not found: {REAL}")
    d = np.genfromtxt(REAL, delimiter=",", names=True)
    t = np.asarray(d["time"], float)
    fz = np.asarray(d["ground_force1_vy"] + d["ground_force2_vy"], float)
    on = find_onset(t, fz)
    # the flight phase is 0.0 exactly from 1.803 s; the first loaded sample is at 2.081 s
    assert_allclose(t[on.index], 2.081, atol=1e-9)
    assert np.all(fz[on.index - 200:on.index] == 0.0)
    assert on.sigma_floored  # no noise in the zeroed flight phase: the floor was used
    assert t[on.index] - 2 * DT <= on.time <= t[on.index]
    ph = impact_phases(t, fz, onset=on)
    assert_allclose(ph.tB, 2.166, atol=1e-9)  # SOURCES.md: peak 2766 N at t = 2.166 s
    assert_allclose(ph.FB, 2766.18042, rtol=1e-9)
    assert ph.iD == -1 and "no D" in ph.notes[0]  # a landing person never pulls the plate


def test_onset_bound_follows_a_soft_foot_at_20khz():
    """A quadratic foot at 20 kHz takes many samples to rise through the noise band: the
    back-extrapolated t0 may lie further back than 2 samples (foot_span), and the exact
    quadratic is recovered; the old 2-sample bound would have clipped it."""
    dt = 5e-5
    t = np.arange(4000) * dt
    t0 = 0.1 + 0.3 * dt
    f = np.where(t > t0, 2e6 * (t - t0) ** 2, 0.0)
    f = np.minimum(f, 800.0)
    f[np.searchsorted(t, 0.13):] = 0.0
    f = f + np.random.default_rng(1).normal(0, 0.5, t.size) * (t < t0)
    on = find_onset(t, f, edge_order=2, edge_samples=3)
    assert t[on.index] - on.time > 2 * dt  # the contact lies more than 2 samples back
    assert_allclose(on.time, t0, atol=0.5 * dt)
    assert foot_span(np.array([2.0, 3.0]), dt, order=2) == pytest.approx(3 * 2.0 * dt)
    assert foot_span(np.array([2.0, 1.0]), dt, order=2) == 0.0  # not rising: no span

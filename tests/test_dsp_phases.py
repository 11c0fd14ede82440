"""Tests of pipeline.dsp.phases: points A-D on a sampled pulse of known shape.
"""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose

from pipeline.dsp.onset import find_onset
from pipeline.dsp.phases import impact_phases


DT = 1e-3


def test_phases_on_sampled_half_sine():
    t = np.arange(200) * DT
    t0, T = 0.1003, 0.0074
    f = np.where((t > t0) & (t < t0 + T), 100 * np.sin(np.pi * (t - t0) / T), 0.0)
    f = f - 5.0 * ((t >= t0 + T) & (t < t0 + T + 0.002))  # plate into tension after D
    on = find_onset(t, f + np.random.default_rng(2).normal(0, 1e-3, t.size))
    ph = impact_phases(t, f, onset=on)
    assert ph.iA == 100 and ph.iB == int(np.argmax(f))
    assert t[ph.iD - 1] < t0 + T <= t[ph.iD]
    assert ph.tA < ph.tB < ph.tD
    assert ph.iC == -1 and "no secondary" in ph.notes[0]


def test_secondary_peak_must_stand_out_of_the_noise_at_20khz():
    """At 20 kHz noise makes local maxima all over the top of a pulse; C is a crest after
    a real dip (deeper than the onset's noise band), not B's noisy neighbour."""
    dt = 5e-5
    t = np.arange(6000) * dt
    tau = t - 0.1
    for amp, hz, expect_ms in ((0.0, 370.0, None), (80.0, 600.0, 3.6)):
        clean = np.where((tau > 0) & (tau < 0.005), 400 * np.sin(np.pi * tau / 0.005)
                         + amp * np.sin(2 * np.pi * hz * tau), 0.0)
        clean[(tau >= 0.005) & (tau < 0.007)] = -5.0  # D
        f = clean + np.random.default_rng(4).normal(0, 0.5, t.size)
        on = find_onset(t, f)
        ph = impact_phases(t, f, onset=on)
        y = f - on.level
        noisy_maxima = [i for i in range(ph.iA + 1, ph.iD) if i != ph.iB and
                        y[i] > y[i - 1] and y[i] >= y[i + 1]]
        assert noisy_maxima  # what the old rule chose C from
        if expect_ms is None:  # the clean pulse has a single maximum
            assert ph.iC == -1 and "no secondary" in ph.notes[0]
        else:
            assert_allclose((ph.tC - 0.1) * 1e3, expect_ms, atol=0.1)
            assert_allclose(ph.FC, 375.8, atol=3.0)

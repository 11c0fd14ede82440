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

"""Tests of pipeline.dsp.limbs: marker geometry and plate evidence of a limb landing.

Truth comes from closed forms and the exact coupled 2-DOF trials of trial_factory.
"""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose

from pipeline.dsp.limbs import (cop_jump, interp_point, min_height_in_window, second_rise,
                               tilt_deg)
from pipeline.dsp.onset import find_onset
from pipeline.dsp.phases import impact_phases

from trial_factory import make_trial


def test_tilt_and_marker_interpolation():
    assert_allclose(tilt_deg(np.zeros(3), np.array([0.0, 0.0, 1.0])), 0.0, atol=1e-12)
    assert_allclose(tilt_deg(np.zeros(3), np.array([np.sin(0.1), 0, np.cos(0.1)])),
                    np.degrees(0.1), rtol=1e-12)
    assert np.isnan(tilt_deg(np.zeros(3), np.array([np.nan, 0, 1])))
    tm = np.arange(10) / 100.0
    xyz = np.column_stack([tm, 2 * tm, -3 * tm])
    assert_allclose(interp_point(tm, xyz, at=0.0437), [0.0437, 0.0874, -0.1311], rtol=1e-12)
    xyz[4] = np.nan
    assert np.all(np.isnan(interp_point(tm, xyz, at=0.0437)))
    assert np.all(np.isnan(interp_point(tm, xyz, at=0.5)))
    z = np.array([0.5, 0.4, 0.3, 0.2, 0.1, 0.05, 0.2, 0.3, 0.4, 0.5])
    # frames 0.02 and 0.03 s lie inside; the ends are interpolated: z(0.038 s) = 0.12 m
    assert_allclose(min_height_in_window(tm, z, start=0.012, stop=0.038), (0.12, 0.038),
                    rtol=1e-9)
    assert np.isnan(min_height_in_window(tm, np.full(10, np.nan), start=0.01,
                                         stop=0.02)[0])


def test_plate_limb_evidence_on_factory_trials():
    clean, _ = make_trial(seed=5)
    limb, _ = make_trial(seed=5, limb="LFIN", limb_delay=0.012)
    out = {}
    for name, tr in (("clean", clean), ("limb", limb)):
        t, fz = tr.plate.time, tr.plate["Fz"]
        on = find_onset(t, fz)
        ph = impact_phases(t, fz, onset=on)
        stop = on.time + 0.030
        thr = 0.05 * ph.FB
        rise = second_rise(t, fz, phases=ph, level=on.level, threshold=thr, stop=stop)
        jump = cop_jump(t, tr.plate["COPx"], tr.plate["COPy"], fz, phases=ph,
                        level=on.level, min_force=thr, stop=stop, distance=0.05)
        out[name] = (rise, jump)
    assert out["clean"][0][0] is False and out["clean"][1][0] is False
    assert out["limb"][0][0] is True and out["limb"][1][0] is True
    # the limb lands 0.22 m from the head in the factory; the smoothed COP is a weighted
    # mean of head (ringing) and limb, so it moves beyond the threshold but never past the limb
    assert 0.05 < out["limb"][1][1] <= 0.22 + 0.005

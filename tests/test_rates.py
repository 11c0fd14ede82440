"""The plate's own rate reaches every rate-dependent computation (issue 11): a 2 kHz
session through screen, peaks, represent and identify."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from numpy.testing import assert_allclose

from pipeline.config import IdentifyConfig, PeaksConfig, RepresentConfig, ScreenConfig
from pipeline.io import archive as arc
from pipeline.stages import identify, peaks, represent, screen
from pipeline.stages._common import ArchiveView

from trial_factory import make_trial, write_archive


@pytest.fixture(scope="module")
def khz2(tmp_path_factory):
    trials, truths = [], {}
    for i in range(5):
        test, h = ("T02", 0.5) if i < 3 else ("T04", 0.9)
        tr, truth = make_trial(f"{test}_{i:02d}", seed=30 + i, height=h, test=test,
                               rate=2000.0)
        trials.append(tr)
        truths[tr.trial_id] = truth
    path = tmp_path_factory.mktemp("rate") / "a.h5"
    write_archive(path, trials)
    screen.run(path, config=ScreenConfig())
    peaks.run(path, config=PeaksConfig(bootstrap_n=4))
    represent.run(path, config=RepresentConfig())
    return path, truths


def test_screen_and_tare_at_2khz(khz2):
    path, truths = khz2
    with arc.open_read(path) as f:
        v = ArchiveView(f)
        assert len(v.accepted()) == 5
        for tid in v.accepted():
            # the impact instant within a quarter of a 2 kHz sample interval
            assert abs(v.impact_time_s(tid) - truths[tid].impact_time) < 0.25 / 2000.0
            ta = v.tare(tid)
            assert ta.n in (200, 201)  # 100 ms at 2 kHz
            w = v.window(tid, start_s=0.0, stop_s=0.010, open_start=True)
            assert w.rate_hz == 2000.0 and w.force.size == 20


def test_represent_grid_is_the_plate_interval(khz2):
    path, _ = khz2
    with h5py.File(path, "r") as f:
        t = f["tests"]["T02"]["represent"]["t"][()]
    assert_allclose(np.diff(t), 1 / 2000.0, rtol=1e-9)
    assert_allclose([t[0], t[-1]], [-0.005, 0.030], atol=1e-12)


def test_identify_fits_the_2khz_samples(khz2, tmp_path):
    path, _ = khz2
    cfg = IdentifyConfig(mass_range_frac=(0.4, 0.8), freq_range_hz=(40.0, 100.0),
                         zeta_range=(0.1, 0.4), mass_step_frac=0.02, freq_step_hz=2.0,
                         zeta_step=0.02, repetitions=False)
    s = identify.run(path, config=cfg, model="linear")
    assert s["n_samples"] == 20  # the 10 ms cost window holds 20 samples at 2 kHz
    # the factory's child: 0.21 kg of a 0.35 kg dummy, 70 Hz, zeta 0.25 (a more detailed
    # exact 2-DOF model with gravity and quantisation, so recovered within grid steps)
    p = s["parameters"]
    assert_allclose(p["mass_frac"], 0.6, atol=0.06)
    assert_allclose(p["freq_hz"], 70.0, atol=8.0)

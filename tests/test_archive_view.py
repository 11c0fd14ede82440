"""The one archive view: impact time, accepted trials, session plate, the tare and the
tared windows; and every consumer sees the same tared samples of the same trial."""

from __future__ import annotations

import math
import shutil

import h5py
import numpy as np
import pytest
from numpy.testing import assert_allclose

from pipeline.config import (DiagnoseConfig, IdentifyConfig, PeaksConfig, RepresentConfig,
                             ScreenConfig)
from pipeline import dsp
from pipeline.errors import ArchiveError
from pipeline.io import archive as arc
from pipeline.stages import diagnose, identify, peaks, represent, screen
from pipeline.stages._common import ArchiveView

from trial_factory import make_trial, write_archive


@pytest.fixture(scope="module")
def screened(tmp_path_factory):
    trials = []
    for i in range(4):
        test, h = ("T02", 0.5) if i < 2 else ("T04", 0.9)
        trials.append(make_trial(f"{test}_{i:02d}", seed=80 + i, height=h, test=test,
                                 offset=3.0)[0])
    path = tmp_path_factory.mktemp("view") / "a.h5"
    write_archive(path, trials, failed=("T02_bad",))
    screen.run(path, config=ScreenConfig())
    peaks.run(path, config=PeaksConfig(bootstrap_n=4))
    represent.run(path, config=RepresentConfig())
    return path


@pytest.fixture()
def copy(screened, tmp_path):
    dst = tmp_path / "a.h5"
    shutil.copyfile(screened, dst)
    return dst


def _independent_tare(time, fz, t_imp, window=0.1, guard=0.002):
    """The documented definition, written out: mean of Fz over the closed stretch."""
    sel = (time >= t_imp - guard - window) & (time <= t_imp - guard)
    return fz[sel].mean(), sel


def test_session_facts_and_accepted_trials(screened):
    with arc.open_read(screened) as f:
        v = ArchiveView(f)
        assert v.dummy_mass_kg == 0.35
        p = v.plate
        assert (p["natural_frequency_hz"], p["damping_ratio"]) == (370.0, 0.01)
        w = 2 * math.pi * 370.0
        assert_allclose(p["surface_stiffness"], p["top_mass_kg"] * w ** 2, rtol=1e-12)
        assert_allclose(p["surface_damping"], 2 * 0.01 * p["top_mass_kg"] * w, rtol=1e-12)
        assert set(v.surface) == {"surface_mass", "surface_stiffness", "surface_damping"}
        assert v.accepted() == ["T02_00", "T02_01", "T04_02", "T04_03"]
        assert v.accepted("T04") == ["T04_02", "T04_03"]
        assert v.by_test() == {"T02": ["T02_00", "T02_01"], "T04": ["T04_02", "T04_03"]}
        assert v.representative("T02") in ("T02_00", "T02_01")
        assert v.drop_height_m("T04_02") == 0.9 and v.test_of("T04_02") == "T04"


def test_the_tare_is_the_documented_mean(screened):
    with arc.open_read(screened) as f:
        v = ArchiveView(f)
        for tid in v.accepted():
            tr = v.trial(tid)
            t_imp = v.impact_time_s(tid)
            level, sel = _independent_tare(tr.plate.time, tr.plate["Fz"], t_imp)
            ta = v.tare(tid)
            assert ta.n == sel.sum() and ta.n in (100, 101)  # 100 ms at 1 kHz
            assert_allclose(ta.level, level, rtol=1e-12)
            # the factory's offset is 3 N: the tare removes it
            assert abs(ta.level - 3.0) < 0.2
            assert_allclose(f["trials"][tid]["screen"].attrs["tare_level_N"], level,
                            rtol=1e-12)
            w = v.window(tid, start_s=-0.003, stop_s=0.010)
            assert w.rate_hz == 1000.0
            keep = (tr.plate.time - t_imp >= -0.003 - 1e-9) & \
                   (tr.plate.time - t_imp <= 0.010 + 1e-9)
            assert_allclose(w.force, tr.plate["Fz"][keep] - level, rtol=0, atol=1e-12)
            assert_allclose(w.t, tr.plate.time[keep] - t_imp, rtol=0, atol=1e-15)
            assert_allclose(w.baseline, tr.plate["Fz"][sel] - level, atol=1e-12)


def test_every_consumer_sees_the_same_tared_samples(screened, tmp_path):
    """identify's cost samples, diagnose's trial data, represent's traces and the tared
    recording for figures and the MCAP log: one tare, the same numbers."""
    with arc.open_read(screened) as f:
        v = ArchiveView(f)
        tid = "T02_00"
        tr = v.trial(tid)
        t_imp = v.impact_time_s(tid)
        level, _ = _independent_tare(tr.plate.time, tr.plate["Fz"], t_imp)
        truth = tr.plate["Fz"] - level
        rel = tr.plate.time - t_imp

        # identify: the cost samples after the impact
        mt = identify.measured_trial(v, tid, window_s=IdentifyConfig().window_s)
        after = (rel > 0) & (rel <= 0.010 + 1e-9)
        assert_allclose(mt.measured, truth[after], atol=1e-12)
        assert_allclose(mt.sample_times, rel[after], atol=1e-15)

        # diagnose: the evaluation window and the noise stretch
        td, rate = diagnose.trial_data(v, tid, config=DiagnoseConfig(), g=9.81)
        assert rate == 1000.0
        dc = DiagnoseConfig()
        win = (rel >= -dc.pre_s - 1e-9) & (rel <= dc.eval_window_s + 1e-9)
        assert_allclose(td.measured, truth[win], atol=1e-12)
        assert_allclose(td.t, rel[win], atol=1e-15)

        # the whole tared recording (report figures, the MCAP residual)
        t_all, y_all = v.tared(tid)
        assert_allclose(y_all, truth, atol=1e-12)
        assert_allclose(t_all, rel, atol=1e-15)

        # represent: its traces are the tared force resampled at the impact grid
        g = f["tests"]["T02"]["represent"]
        row = list(arc.read_dict(g)["trials"]).index(tid)
        y = dsp.resample_at(tr.plate.time, truth, at=t_imp + g["t"][()],
                            method=RepresentConfig().interpolation)
        assert_allclose(g["traces"][row], y, rtol=1e-12, atol=1e-9)


def test_view_errors_name_trial_and_field(copy):
    with arc.update(copy) as f:
        del f["trials"]["T02_01"]["screen"].attrs["impact_time_s"]
        f["trials"]["T04_02"]["screen"].attrs["tare_s"] = 10.0  # before the recording starts
        del f["trials"]["T04_03"]["screen"].attrs["tare_s"]
    with arc.open_read(copy) as f:
        v = ArchiveView(f)
        with pytest.raises(ArchiveError, match=r"trial T02_01, field screen/impact_time_s: no "
                                               r"screen impact_time_s \(run `pipeline screen` "
                                               r"first\)"):
            v.window("T02_01", start_s=0.0, stop_s=0.01)
        with pytest.raises(ArchiveError, match=r"trial T04_02, field raw/plate/Fz: the 10(\.0)? s "
                                               r"tare stretch ending 0.002 s before the impact "
                                               r"at .* starts 9.75\d* s before the recording "
                                               r"\(which begins 0.25\d* s before the impact\)"):
            v.tare("T04_02")
        with pytest.raises(ArchiveError, match=r"trial T04_03, field screen/tare_s: screen "
                                               r"result has no tare definition"):
            v.tare("T04_03")
        with pytest.raises(ArchiveError, match=r"trial T02_00, field raw/plate/Fz: no samples "
                                               r"in the window 5 .. 6 s around the impact"):
            v.window("T02_00", start_s=5.0, stop_s=6.0)
        with pytest.raises(ArchiveError, match=r"trial nope: no such trial in archive"):
            v.impact_time_s("nope")
        with pytest.raises(ArchiveError, match=r"field tests/T09/represent: no "
                                               r"/tests/T09/represent"):
            v.representative("T09")


def test_nan_in_the_tare_stretch_is_an_error_not_a_number(copy):
    with arc.update(copy) as f:
        t_imp = float(f["trials"]["T02_00"]["screen"].attrs["impact_time_s"])
        d = f["trials"]["T02_00"]["raw"]["plate"]["Fz"]
        fz = d[()]
        time = d.attrs["starting_time"] + np.arange(fz.size) / d.attrs["rate"]
        fz[np.argmin(np.abs(time - (t_imp - 0.05)))] = np.nan
        d[...] = fz
    with arc.open_read(copy) as f:
        with pytest.raises(ArchiveError, match=r"trial T02_00, field raw/plate/Fz: .*tare "
                                               r"stretch.*contains NaN or inf"):
            ArchiveView(f).tare("T02_00")


def test_a_trial_without_a_usable_tare_is_not_accepted(tmp_path):
    """Screen records why: the trial cannot be analysed without its tare."""
    tr, _ = make_trial("T02_00", seed=3, pre_s=0.05)  # only 50 ms before the impact
    path = tmp_path / "a.h5"
    write_archive(path, [tr])
    screen.run(path, config=ScreenConfig(tare_s=0.2))
    with h5py.File(path, "r") as f:
        d = arc.read_dict(f["trials"]["T02_00"]["screen"])
    assert d["verdict"] == "cannot_judge" and not d["accepted"]
    assert any(r.startswith("tare: the 0.2 s tare stretch") and "before the recording" in r
               for r in d["reasons"]), d["reasons"]

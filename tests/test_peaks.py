"""Tests of the peaks stage: points A-D, both F_max estimates, Table 1, truth comparison."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import jsonschema
import numpy as np
import pytest
from numpy.testing import assert_allclose
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.config import PeaksConfig, ScreenConfig
from pipeline.errors import ArchiveError, ConfigError, InputError
from pipeline.io import archive as arc
from pipeline.io.layout import describe
from pipeline.stages import peaks, screen

from trial_factory import make_trial, write_archive

SCHEMA = json.loads((Path(__file__).resolve().parents[1] / "schemas" /
                     "stages_screen_peaks_represent.schema.json").read_text())
FAST = PeaksConfig(bootstrap_n=12)


@pytest.fixture(scope="module")
def factory(tmp_path_factory):
    """Two heights x 3 drops (exact coupled 2-DOF force) and one tilted drop."""
    trials, truths = [], {}
    for i in range(7):
        test, h = ("T02", 0.5) if i < 3 else ("T04", 0.9)
        tid = f"{test}_{i:02d}"
        tr, tru = make_trial(tid, seed=40 + i, height=h, test=test,
                             tilt_deg=9.0 if i == 6 else 1.0)
        trials.append(tr)
        truths[tid] = tru
    path = tmp_path_factory.mktemp("peaks") / "a.h5"
    write_archive(path, trials)
    screen.run(path, config=ScreenConfig())
    return path, truths


@pytest.fixture()
def fresh(factory, tmp_path):
    dst = tmp_path / "a.h5"
    shutil.copyfile(factory[0], dst)
    return dst, factory[1]


def test_points_and_estimates_on_exact_drops(fresh):
    path, truths = fresh
    s = peaks.run(path, config=FAST)
    rows = {r["id"]: r for r in s["trials"]}
    assert set(rows) == set(truths) - {"T04_06"}  # the tilted trial has no peaks
    with h5py.File(path, "r") as f:
        for tid, r in rows.items():
            tr = arc.read_trial(f, tid)
            t, fz = tr.plate.time, tr.plate["Fz"]
            level = f["trials"][tid]["screen"].attrs["baseline_level_N"]
            assert r["t_A"] < r["t_B"] < r["t_D"]
            assert_allclose(r["F_B"], fz.max() - level, rtol=1e-12)  # B is the sampled max
            iD = int(np.searchsorted(t, r["t_D"]))
            assert fz[iD] - level < 0 <= fz[iD - 1] - level  # D: plate into tension
            tru = truths[tid]
            # pulse fit on the exact 2-DOF force: < 1 % (it neglects plate-child coupling)
            assert_allclose(r["F_max_pulse"], tru.peak_plate, rtol=0.01)
            # each estimate's stated uncertainty covers its error (3 sigma)
            assert abs(r["F_max_poly"] - tru.peak_plate) < 3 * r["F_max_poly_sigma"]
            assert abs(r["F_max_pulse"] - tru.peak_plate) < 3 * r["F_max_pulse_sigma"] + \
                0.005 * tru.peak_plate
            assert r["poly_n_fitted"] >= 7


def test_table_per_test_and_schema(fresh):
    path, _ = fresh
    s = peaks.run(path, config=FAST)
    for test in ("T02", "T04"):
        sel = [r for r in s["trials"] if r["test"] == test]
        row = s["table"][test]
        assert row["n"] == len(sel) == 3
        assert row["drop_height_m"] == (0.5 if test == "T02" else 0.9)
        for est in ("F_max_poly", "F_max_pulse", "F_B"):
            vals = [r[est] for r in sel]
            assert_allclose(row[est]["mean"], np.mean(vals), rtol=1e-12)
            assert_allclose(row[est]["sd"], np.std(vals, ddof=1), rtol=1e-12)
    assert s["table"]["T04"]["F_max_pulse"]["mean"] > s["table"]["T02"]["F_max_pulse"]["mean"]
    with h5py.File(path, "r") as f:
        jsonschema.validate(describe(f), SCHEMA)


def test_compare_truth_arithmetic():
    summ = {"trials": [{"id": "a", "test": "T1", "F_max_poly": 110.0, "F_max_pulse": 101.0},
                       {"id": "b", "test": "T1", "F_max_poly": 90.0, "F_max_pulse": 103.0},
                       {"id": "c", "test": "T1", "F_max_poly": 100.0, "F_max_pulse": 99.0}]}
    truth = {"trials": [{"trial_id": "a", "peak_plate_force_n": 100.0},
                        {"trial_id": "b", "peak_plate_force_n": 100.0}]}
    out = peaks.compare_truth(summ, truth)
    assert out["per_test"]["T1"]["poly"] == {"n": 2, "bias": 0.0, "sd": pytest.approx(
        np.std([10, -10], ddof=1)), "rmse": 10.0}
    assert out["per_test"]["T1"]["pulse"]["bias"] == pytest.approx(2.0)
    with pytest.raises(InputError, match="no trial of the archive has a true peak"):
        peaks.compare_truth(summ, {"trials": [{"trial_id": "zz", "peak_plate_force_n": 1.0}]})


def test_rerun_and_trials_leaving_the_accepted_set(fresh):
    path, _ = fresh
    peaks.run(path, config=FAST)
    assert peaks.run(path, config=FAST)["skipped"] is True
    screen.run(path, config=ScreenConfig(max_angle_deg=0.5))  # now every trial is "tilted"
    s = peaks.run(path, config=FAST)
    assert s["skipped"] is False and s["n_trials"] == 0
    with h5py.File(path, "r") as f:
        assert not any("peaks" in f["trials"][t] for t in f["trials"])


def test_errors(tmp_path):
    tr, _ = make_trial("T02_01", seed=1)
    write_archive(tmp_path / "a.h5", [tr])
    with pytest.raises(ArchiveError, match=r"needs ingest, screen \(run `pipeline ingest`, "
                                           r"then `pipeline screen`\)"):
        peaks.run(tmp_path / "a.h5", config=FAST)
    with pytest.raises(ConfigError, match="poly_samples must be 'all' or 'upper'"):
        peaks.run(tmp_path / "a.h5", config=PeaksConfig(poly_samples="max"))


def test_cli_truth_option(fresh, tmp_path):
    path, truths = fresh
    tf = tmp_path / "truth.json"
    tf.write_text(json.dumps({"trials": [{"trial_id": k, "peak_plate_force_n": v.peak_plate}
                                         for k, v in truths.items()]}))
    cfg = tmp_path / "c.toml"
    cfg.write_text("[peaks]\nbootstrap_n = 8\n")
    res = CliRunner().invoke(app, ["peaks", str(path), "--json", "--truth", str(tf),
                                   "--config", str(cfg)])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert set(doc["truth"]["per_test"]) == {"T02", "T04"}
    assert abs(doc["truth"]["per_test"]["T02"]["pulse"]["bias"]) < 0.01 * 400
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    res = CliRunner().invoke(app, ["peaks", str(path), "--truth", str(bad)])
    assert res.exit_code == 1 and "not valid JSON" in res.stderr


# --------------------------------------------------------------------------- sample session
@pytest.fixture(scope="module")
def sample_peaks(ingested_archive, sample_session, tmp_path_factory):
    """Screen + peaks on a subset of the sample session (T01, T05 and 6 each of T02/T04)."""
    truth_file = sample_session / "truth.json"
    if not truth_file.is_file():
        pytest.skip(f"no truth.json in {sample_session}")
    truth = json.loads(truth_file.read_text())
    dst = tmp_path_factory.mktemp("sample_peaks") / "archive.h5"
    shutil.copyfile(ingested_archive, dst)
    with arc.update(dst) as f:
        for tid in list(f["trials"]):
            test, rep = tid.split("_")
            if test in ("T02", "T03", "T04") and int(rep) > 6:
                del f["trials"][tid]
    screen.run(dst, config=ScreenConfig())
    s = peaks.run(dst, config=FAST)
    return s, peaks.compare_truth(s, truth)


def test_sample_session_estimates_against_truth(sample_peaks):
    """Both estimates against the generator's true continuous peak plate force.

    Measured on all 97 accepted trials of the seed-2017 session (bilinear body, in-situ
    plate 333 Hz / 2.5 %): polynomial bias -20 .. -39 N (-5 .. -7 %) with SD 10-34 N per
    height; pulse fit bias -2 .. +10 N (<= 2.2 %) with SD 2-2.5 N. Asserted: pulse |bias|
    < 4 % and SD < 2 % of the mean peak per height, and the pulse RMSE below the
    polynomial's at every height.
    """
    s, cmp_ = sample_peaks
    assert cmp_["per_test"], "no accepted trial with truth"
    for test, d in cmp_["per_test"].items():
        mean_peak = s["table"][test]["F_max_pulse"]["mean"]
        assert abs(d["pulse"]["bias"]) < 0.04 * mean_peak, (test, d)
        if d["pulse"]["sd"] is not None:
            assert d["pulse"]["sd"] < 0.02 * mean_peak, (test, d)
        assert d["pulse"]["rmse"] < d["poly"]["rmse"], (test, d)
    for r in s["trials"]:
        assert r["F_max_poly_sigma"] > 0 and r["F_max_pulse_sigma"] > 0

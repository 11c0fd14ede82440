"""Tests of the floors stage (pipeline.stages.floors) and the ``pipeline floors`` command.

The numerics are tested in tests/test_model_floors.py, figures and notes in
tests/test_reporting_floors.py.
"""

from __future__ import annotations

import json

import h5py
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from pipeline.errors import ArchiveError, ConfigError
from pipeline.model import floors as model
from pipeline.stages import floors

from _floors_data import small_config  # noqa: F401  (re-exported for test_reproduction)


def test_run_writes_the_archive_and_skips_when_current(tmp_path):
    cfg = small_config(evidence=True, evidence_couplings=["staggered"], evidence_dt=[2e-5])
    out = tmp_path / "floors.h5"
    s = floors.run(out, config=cfg)
    assert s["status"] == "ran" and s["n_cases"] == 2 * 9 * 6 and s["n_peak_not_reached"] == 0
    assert s["scheduler"] == "inprocess"
    assert "figures" not in s  # the stage draws nothing (reporting.floors does)
    assert not (tmp_path / "floors_figures").exists()
    with h5py.File(out, "r") as f:
        assert set(model.SWEEP_NAMES) <= set(f["floors"])
        assert f["floors/raised_mass/ipe_pct"].shape == (2, 3, 3)
        assert "staggered_dt2e-05" in f["floors/evidence"]
        assert f["stages/floors"].attrs["input_hash"]
    # what is stored is what the model computes
    stored = floors.read_results(out)
    direct = model.compute_sweeps(cfg, names=["raised_mass"])
    for key in ("ipe_pct", "peak_interactive_N", "window_s", "peak_reached"):
        assert_array_equal(stored["sweeps"]["raised_mass"][key], direct["raised_mass"][key])
    assert stored["evidence"]["staggered_dt2e-05"]["coupling"] == "staggered"
    assert stored["sweeps"]["raised_mass"]["sweep"].varied == "floor_mass"
    assert set(s["released_floor"]) == set(model.SWEEP_NAMES)
    # stored summary == returned summary; the second run is skipped
    assert floors.summary(out)["ipe_max_pct"] == s["ipe_max_pct"]
    assert floors.run(out, config=cfg)["status"] == "current"
    assert floors.run(out, config=cfg, force=True)["status"] == "ran"
    assert floors.inputs() == []


def test_run_rejects_an_unknown_scheduler(tmp_path):
    with pytest.raises(ConfigError, match=r"field scheduler: unknown scheduler 'nowhere': "
                                          r"expected one of inprocess, processes, local"):
        floors.run(tmp_path / "f.h5", config=small_config(), scheduler="nowhere")
    assert not (tmp_path / "f.h5").exists()


def test_summary_of_archive_without_floors(tmp_path):
    p = tmp_path / "x.h5"
    with h5py.File(p, "w"):
        pass
    with pytest.raises(ArchiveError, match=r"x\.h5: archive has no /floors group"):
        floors.summary(p)


def test_cli_case_and_floors_json(tmp_path):
    from typer.testing import CliRunner

    from pipeline.cli import app

    runner = CliRunner()
    r = runner.invoke(app, ["floors", "case", "--human-mass", "60", "--human-freq", "10",
                            "--human-zeta", "0.1", "--floor-mass", "500", "--floor-freq", "20",
                            "--floor-zeta", "0.01", "--height", "0.5", "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    ref = model.case(human_mass_kg=60, human_freq_hz=10, human_zeta=0.1, floor_mass_kg=500,
                      floor_freq_hz=20, floor_zeta=0.01)
    assert_allclose(doc["ipe_pct"], ref["ipe_pct"], rtol=1e-12)
    assert_allclose(doc["peak_interactive_N"], ref["peak_interactive_N"], rtol=1e-12)
    assert doc["peak_reached"] is True

    r = runner.invoke(app, ["floors", "case", "--human-mass", "60", "--human-freq", "10",
                            "--human-zeta", "2", "--floor-mass", "500", "--floor-freq", "20",
                            "--floor-zeta", "0.01"])
    assert r.exit_code != 0
    assert "human_zeta: expected damping ratios < 1" in r.output

    cfg = tmp_path / "c.toml"
    cfg.write_text("[floors]\nhuman_mass_kg = [10.0, 100.0]\nhuman_freq_hz = [10.0, 40.0]\n"
                   "human_zeta = [0.1]\nbuilding_mass_sweep_kg = [2000.0]\n"
                   "raised_mass_sweep_kg = [200.0]\nbuilding_freq_sweep_hz = [10.0]\n"
                   "raised_freq_sweep_hz = [20.0]\nevidence = false\n")
    out = tmp_path / "f.h5"
    r = runner.invoke(app, ["floors", "--config", str(cfg), "--out", str(out), "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)  # exactly one JSON document on stdout
    assert doc["status"] == "ran" and doc["n_cases"] == 6 * 4
    assert out.exists() and (tmp_path / "floors_figures" / "fig9.png").exists()
    assert doc["figures"][0] == str(tmp_path / "floors_figures" / "fig9.png")

    # current: figures reused, notes written on request, text output for people
    md = tmp_path / "notes.md"
    r = runner.invoke(app, ["floors", "--config", str(cfg), "--out", str(out), "--report",
                            str(md), "--figures", str(tmp_path / "figs")])
    assert r.exit_code == 0, r.output
    assert r.stdout.startswith("floors: current (monolithic, dt = 2e-05 s, 24 cases")
    assert (tmp_path / "figs" / "fig9a_building_zeta.png").exists()
    assert md.read_text().startswith("# Reproduction: falls on floors")

    r = runner.invoke(app, ["floors", "--config", str(cfg), "--out", str(out), "--scheduler",
                            "nowhere", "--force"])
    assert r.exit_code != 0
    assert "unknown scheduler 'nowhere'" in r.output



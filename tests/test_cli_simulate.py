"""`pipeline simulate`: JSON output, history files, clear errors."""

import json

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.model.bodies import LinearBody
from pipeline.model.simulate import simulate
from pipeline.model.surfaces import Rigid, force_plate

BASE = ["simulate", "--height", "0.5", "--mass", "0.21", "--freq", "70", "--zeta", "0.25",
        "--duration", "0.012"]


@pytest.fixture()
def runner():
    return CliRunner()


def test_json_summary_matches_the_engine(runner):
    res = runner.invoke(app, BASE + ["--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    body = LinearBody.from_modal(0.21, 70.0, 0.25)
    v0 = (2 * 9.81 * 0.5) ** 0.5
    plate = simulate(body, force_plate(), impact_velocity=v0, duration=0.012)
    rigid = simulate(body, Rigid(), impact_velocity=v0, duration=0.012)
    np.testing.assert_allclose(doc["peak_child_force_N"], plate.peak_child_force, rtol=1e-12)
    np.testing.assert_allclose(doc["peak_plate_force_N"], plate.peak_plate_force, rtol=1e-12)
    np.testing.assert_allclose(doc["contact_duration_s"], plate.contact_duration, rtol=1e-12)
    np.testing.assert_allclose(doc["peak_child_force_rigid_N"], rigid.peak_child_force, rtol=1e-12)
    assert doc["settings"]["coupling"] == "monolithic"


def test_staggered_floor_and_bilinear_options(runner):
    res = runner.invoke(app, BASE + ["--json", "--surface", "floor", "--surface-mass", "500",
                                     "--surface-freq", "20", "--surface-zeta", "0.01",
                                     "--body", "bilinear", "--x-bl", "0.004", "--v-bl", "1.5",
                                     "--alpha-k", "2", "--alpha-c", "0.5",
                                     "--coupling", "staggered"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["settings"]["coupling"] == "staggered"
    # a soft heavy floor lowers the child's peak force below the rigid-ground one
    assert doc["peak_child_force_N"] < doc["peak_child_force_rigid_N"]


def test_bad_mass_gives_a_message_not_a_traceback(runner):
    res = runner.invoke(app, BASE[:4] + ["-0.21"] + BASE[5:])
    assert res.exit_code == 1
    assert "body mass must be a positive finite number, got -0.21" in res.output
    assert "Traceback" not in res.output


def test_bad_zeta_and_dt(runner):
    res = runner.invoke(app, BASE[:8] + ["1.2"] + BASE[9:])
    assert res.exit_code == 1 and "0 <= zeta < 1" in res.output
    res = runner.invoke(app, BASE + ["--dt", "1e-3"])
    assert res.exit_code == 1 and "too large for the highest natural frequency" in res.output


def test_bad_option_combinations_exit_2(runner):
    res = runner.invoke(app, BASE + ["--surface", "floor"])
    assert res.exit_code == 2 and "--surface floor needs --surface-mass" in res.output
    res = runner.invoke(app, BASE + ["--x-bl", "0.01"])
    assert res.exit_code == 2 and "--x-bl needs --body bilinear" in res.output
    res = runner.invoke(app, BASE + ["--surface", "carpet"])
    assert res.exit_code == 2 and "--surface must be one of plate, rigid, floor" in res.output


def test_history_files(runner, tmp_path):
    csv = tmp_path / "h.csv"
    res = runner.invoke(app, BASE + ["--out", str(csv), "--json"])
    assert res.exit_code == 0, res.output
    data = np.genfromtxt(csv, delimiter=",", names=True)
    assert data.shape == (1201,)
    np.testing.assert_allclose(data["plate_force_N"].max(),
                               json.loads(res.stdout)["peak_plate_force_N"], rtol=1e-9)
    h5 = tmp_path / "h.h5"
    res = runner.invoke(app, BASE + ["--out", str(h5), "--surface", "rigid"])
    assert res.exit_code == 0, res.output
    with h5py.File(h5) as f:
        assert set(f) == {"simulation", "rigid"}
        np.testing.assert_array_equal(f["simulation/child_force"][()], f["rigid/child_force"][()])
        assert json.loads(f.attrs["summary__json"])["contact_duration_s"] > 0
    res = runner.invoke(app, BASE + ["--out", str(tmp_path / "h.txt")])
    assert res.exit_code == 2 and "--out must end in .h5 or .csv" in res.output
    assert not (tmp_path / "h.txt").exists()

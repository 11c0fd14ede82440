"""Tests of the represent stage (alignment, average, envelope, representative) and figures."""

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
from pipeline.config import PeaksConfig, RepresentConfig, ScreenConfig
from pipeline.errors import ArchiveError, ConfigError
from pipeline.io import archive as arc
from pipeline.io.layout import describe
from pipeline import dsp as S
from pipeline.reporting import figures
from pipeline.stages import peaks, represent, screen

from trial_factory import make_trial, write_archive

SCHEMA = json.loads((Path(__file__).resolve().parents[1] / "schemas" /
                     "stages_screen_peaks_represent.schema.json").read_text())


def test_subsample_alignment_beats_nearest_sample():
    """Six noise-free drops identical but for where the impact falls between samples: after
    alignment at the true impact instants they should coincide; the residual spread is the
    interpolation error. Measured RMS spread: sinc 3.0 N, cubic 7.4 N, linear 14 N,
    nearest-sample alignment 37 N (peak ~390 N)."""
    pairs = [make_trial(seed=s, noise=0.0, lsb=1e-9, offset=0.0) for s in range(6)]
    grid = np.arange(-5, 31) * 1e-3

    def spread(X):
        return float(np.sqrt(np.mean((X - X.mean(axis=0)) ** 2)))

    res = {}
    for m in ("sinc", "cubic", "linear"):
        res[m] = spread(np.array([S.resample_at(tr.plate.time, tr.plate["Fz"],
                                                at=tru.impact_time + grid, method=m)
                                  for tr, tru in pairs]))
    nearest = spread(np.array([np.interp(np.round((tru.impact_time + grid) * 1e3) / 1e3,
                                         tr.plate.time, tr.plate["Fz"]) for tr, tru in pairs]))
    assert res["sinc"] < res["cubic"] < res["linear"] < nearest
    assert res["sinc"] < 0.15 * nearest


@pytest.fixture(scope="module")
def factory(tmp_path_factory):
    trials = []
    for i in range(5):
        test, h = ("T02", 0.5) if i < 3 else ("T04", 0.9)
        trials.append(make_trial(f"{test}_{i:02d}", seed=60 + i, height=h, test=test)[0])
    path = tmp_path_factory.mktemp("represent") / "a.h5"
    write_archive(path, trials)
    screen.run(path, config=ScreenConfig())
    return path


@pytest.fixture()
def fresh(factory, tmp_path):
    dst = tmp_path / "a.h5"
    shutil.copyfile(factory, dst)
    return dst


def test_envelope_mean_representative_distances(fresh):
    s = represent.run(fresh, config=RepresentConfig())
    assert set(s["tests"]) == {"T02", "T04"}
    with h5py.File(fresh, "r") as f:
        for test, n in (("T02", 3), ("T04", 2)):
            g = f["tests"][test]["represent"]
            X, t = g["traces"][()], g["t"][()]
            ids = json.loads(g.attrs["trials__json"])
            assert X.shape == (n, t.size) and len(ids) == n
            assert_allclose(t[0], -0.005, atol=1e-12)
            assert_allclose(t[-1], 0.030, atol=1e-12)
            assert_allclose(g["mean"][()], X.mean(axis=0), rtol=1e-12)
            assert np.all(g["lower"][()] <= X) and np.all(X <= g["upper"][()])
            d = json.loads(g.attrs["distances__json"])
            assert_allclose([d[i] for i in ids], ((X - X.mean(axis=0)) ** 2).sum(axis=1),
                            rtol=1e-12)
            rep = g.attrs["representative"]
            assert d[rep] == min(d.values())
            assert g.attrs["impact_time_s"] == f["trials"][rep]["screen"].attrs["impact_time_s"]
            # the trace is the trial's force minus its tare (mean over the 100 ms ending 2 ms
            # before the impact) at impact + t (sinc interpolation)
            tr = arc.read_trial(f, ids[0])
            scr = f["trials"][ids[0]]["screen"].attrs
            ti = scr["impact_time_s"]
            stretch = (tr.plate.time >= ti - 0.102) & (tr.plate.time <= ti - 0.002)
            assert stretch.sum() in (100, 101)
            tare = tr.plate["Fz"][stretch].mean()
            assert_allclose(scr["tare_level_N"], tare, rtol=1e-12)
            y = S.resample_at(tr.plate.time, tr.plate["Fz"] - tare,
                              at=scr["impact_time_s"] + t, method="sinc")
            assert_allclose(X[0], y, rtol=1e-12)
        jsonschema.validate(describe(f), SCHEMA)
    assert s["tests"]["T04"]["mean_peak_N"] > s["tests"]["T02"]["mean_peak_N"]


def test_rerun_skip_and_config_errors(fresh):
    represent.run(fresh, config=RepresentConfig())
    assert represent.run(fresh, config=RepresentConfig())["skipped"] is True
    s = represent.run(fresh, config=RepresentConfig(interpolation="cubic"))
    assert s["skipped"] is False
    with pytest.raises(ConfigError, match="interpolation must be 'cubic', 'sinc' or 'linear'"):
        represent.run(fresh, config=RepresentConfig(interpolation="fft"))
    with pytest.raises(ArchiveError, match="leaves the recording"):
        represent.run(fresh, config=RepresentConfig(window_s=5.0))


def test_figures_and_cli(fresh, tmp_path):
    peaks.run(fresh, config=PeaksConfig(bootstrap_n=8))
    res = CliRunner().invoke(app, ["represent", str(fresh), "--json"])
    assert res.exit_code == 0, res.output
    assert set(json.loads(res.stdout)["tests"]) == {"T02", "T04"}
    res = CliRunner().invoke(app, ["figures", str(fresh), "--out", str(tmp_path / "fig"),
                                   "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert len(doc["files"]) == 2
    for p in doc["files"]:
        data = Path(p).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    assert not list((tmp_path / "fig").glob(".tmp-*"))  # atomic writes leave no temporaries
    with pytest.raises(ArchiveError, match="trial has no peaks result"):
        figures.run(fresh, out=tmp_path / "f2", trial="T02_99")


def test_sample_session_representatives(ingested_archive, tmp_path):
    """Sample session: every test gets a representative among its accepted trials."""
    dst = tmp_path / "archive.h5"
    shutil.copyfile(ingested_archive, dst)
    with arc.update(dst) as f:  # a subset keeps the test fast: all of T01/T03/T05
        for tid in list(f["trials"]):
            test, rep = tid.split("_")
            if test in ("T02", "T04") and int(rep) > 10:
                del f["trials"][tid]
    sc = screen.run(dst, config=ScreenConfig())
    s = represent.run(dst, config=RepresentConfig())
    accepted = {r["id"]: r["test"] for r in sc["trials"] if r["accepted"]}
    assert set(s["tests"]) == set(accepted.values())
    for test, r in s["tests"].items():
        assert accepted[r["representative"]] == test
        assert set(r["distances_N2"]) == {i for i, t in accepted.items() if t == test}
        assert r["representative_distance_N2"] == min(r["distances_N2"].values())

"""The ingest stage: archive layout, skip-if-unchanged, --force, atomicity, CLI."""

from __future__ import annotations

import hashlib
import json
import re

import ezc3d
import h5py
import numpy as np
import pytest
from numpy.testing import assert_allclose
from typer.testing import CliRunner

from c3d_factory import make_drop_c3d, make_session, write_nexus_csv, write_plate_csv
from pipeline.cli import app
from pipeline.config import IngestConfig
from pipeline.errors import ArchiveError
from pipeline.io import archive as arc
from pipeline.io.isolated import IsolatedReader
from pipeline.io.layout import validate_archive
from pipeline.stages import ingest

CFG = IngestConfig()


def _sha(p):
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.fixture()
def session(tmp_path):
    return make_session(tmp_path / "session")


def test_archive_layout_and_content(session, tmp_path):
    out = tmp_path / "a.h5"
    s = ingest.run(session, out=out, config=CFG, command=["pipeline", "ingest"])
    assert (s["rows"], s["read"], s["failed"], s["skipped"]) == (3, 3, 0, False)
    validate_archive(out)
    with h5py.File(out, "r") as f:
        meta = json.loads(f["session"].attrs["session"])
        assert meta["dummy"]["mass_kg"] == 0.35 and meta["plate"]["model"] == "AMTI BP400600"
        prov = json.loads(f["session"].attrs["provenance"])
        assert prov["command"] == ["pipeline", "ingest"] and prov["package_version"]
        rows = json.loads(f["session/manifest"].attrs["rows"])
        assert [r["trial_id"] for r in rows] == ["T02_000", "T02_001", "T02_002"]
        assert rows[0]["note"] == "ok" and rows[0]["drop_height_m"] == 0.5
        g = f["trials/T02_001"]
        assert g.attrs["status"] == "read" and g.attrs["source"] == "trials/T02_001.c3d"
        assert g.attrs["source_sha256"] == _sha(session / "trials" / "T02_001.c3d")
        assert json.loads(g.attrs["manifest_row"])["note"] == "ok"
        fz = g["raw/plate/Fz"]
        assert (fz.attrs["unit"], fz.attrs["rate"], fz.attrs["starting_time"]) == ("N", 1000.0,
                                                                                   0.0)
        assert g["raw/plate/Mx"].attrs["unit"] == "N*m"
        assert g["raw/markers/LFHD"].shape == (100, 3)
        assert g["raw/markers/LFHD"].attrs["unit"] == "m"
        tr = arc.read_trial(f, "T02_001")
        assert tr.info["test"] == "T02" and tr.info["drop_height_m"] == 0.5
        assert tr.info["sha256"] == g.attrs["source_sha256"]
        assert "moments Nmm -> N*m" in tr.info["applied"]
    assert tr.plate["Fz"].max() == pytest.approx(260.0, abs=0.3)  # peak_n = 250 + 10 k


def test_layout_check_catches_a_missing_unit(session, tmp_path):
    out = tmp_path / "a.h5"
    ingest.run(session, out=out, config=CFG)
    with arc.update(out) as f:
        del f["trials/T02_000/raw/plate/Fz"].attrs["unit"]
    with pytest.raises(ArchiveError, match=r"field /trials/T02_000/raw/plate/Fz.*'unit' is "
                       "missing"):
        validate_archive(out)


def test_unchanged_inputs_skip_and_changed_inputs_need_force(session, tmp_path):
    out = tmp_path / "a.h5"
    ingest.run(session, out=out, config=CFG)
    before = _sha(out)
    again = ingest.run(session, out=out, config=CFG)
    assert again["skipped"] is True and again["read"] == 3
    assert _sha(out) == before  # nothing rewritten
    assert ingest.summary(out)["read"] == 3
    # another config: the archive is stale and is not replaced without force
    with pytest.raises(ArchiveError, match="archive exists; pass --force"):
        ingest.run(session, out=out, config=IngestConfig(cop_min_fz_n=5.0))
    assert _sha(out) == before
    # a changed input file likewise
    make_drop_c3d(session / "trials" / "T02_000.c3d", peak_n=400.0)
    with pytest.raises(ArchiveError, match="archive exists; pass --force"):
        ingest.run(session, out=out, config=CFG)
    s = ingest.run(session, out=out, config=CFG, force=True)
    assert s["skipped"] is False
    with h5py.File(out, "r") as f:
        assert arc.read_trial(f, "T02_000").plate["Fz"].max() == pytest.approx(400, abs=0.3)
    # forced with unchanged inputs: re-ingested (a new provenance time), still 3 read
    assert ingest.run(session, out=out, config=CFG, force=True)["skipped"] is False


@pytest.mark.parametrize("exc", [KeyboardInterrupt, SystemExit])
def test_crash_mid_write_leaves_previous_archive(session, tmp_path, monkeypatch, exc):
    out = tmp_path / "a.h5"
    ingest.run(session, out=out, config=CFG)
    before = _sha(out)
    real = IsolatedReader.read  # ingest reads every file through the isolated worker
    calls = []

    def dying(self, path, /, **kw):
        calls.append(path)
        if len(calls) == 2:  # first trial already written into the temporary file
            raise exc()
        return real(self, path, **kw)

    monkeypatch.setattr(IsolatedReader, "read", dying)
    with pytest.raises(exc):
        ingest.run(session, out=out, config=CFG, force=True)
    assert len(calls) == 2
    assert _sha(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.h5", "session"]  # no temp left
    with h5py.File(out, "r") as f:
        assert arc.trial_ids(f) == ["T02_000", "T02_001", "T02_002"]


def test_csv_pair_session(tmp_path):
    root = tmp_path / "s"
    (root / "trials").mkdir(parents=True)
    truth = make_drop_c3d(tmp_path / "src.c3d", noise_n=0.0)
    write_plate_csv(root / "trials" / "p1.csv", truth)
    write_nexus_csv(root / "trials" / "m1.csv", truth)
    make_session(root, trials=[])
    (root / "manifest.csv").write_text("trial_id,test,drop_height_m,plate_csv,mocap_csv\n"
                                       "c1,T01,0.3,trials/p1.csv,trials/m1.csv\n")
    s = ingest.run(root, out=tmp_path / "a.h5", config=CFG)
    assert s["read"] == 1, s
    with h5py.File(tmp_path / "a.h5", "r") as f:
        tr = arc.read_trial(f, "c1")
        assert f["trials/c1"].attrs["source"] == "trials/p1.csv"
    assert tr.markers.rate == 100.0 and tr.plate.rate == 1000.0
    assert_allclose(tr.plate["Fz"], truth["fz"], atol=1e-3)
    assert np.isnan(tr.markers["LTOE"][3:7]).all()  # the CSV's gap
    assert set(tr.info["sources"]) == {"plate_csv", "mocap_csv"}


def test_declared_vertical_axis_when_corners_are_degenerate(tmp_path):
    trials = [{"trial_id": "v1", "test": "T02", "drop_height_m": 0.5,
               "c3d_kw": {"degenerate_corners": True, "noise_n": 0.0}}]
    root = make_session(tmp_path / "s", trials=trials)
    s = ingest.run(root, out=tmp_path / "a.h5", config=CFG)
    assert s["failed"] == 1
    assert "CORNERS absent or degenerate; declare [plate] vertical_axis" in \
        s["failures"][0]["reason"]
    root = make_session(tmp_path / "s2", plate_extra='vertical_axis = "-z"', trials=trials)
    s = ingest.run(root, out=tmp_path / "b.h5", config=CFG)
    assert s["read"] == 1
    with h5py.File(tmp_path / "b.h5", "r") as f:
        tr = arc.read_trial(f, "v1")
    assert tr.info["plates"][0]["axes_from"] == "session.toml [plate] vertical_axis=-z"
    assert tr.plate["Fz"].max() == pytest.approx(300.0, abs=1e-3)
    loaded = tr.plate["Fz"] > 20
    # no corners: the plate centre is the lab origin; COP offset as written (0.05, -0.08)
    assert_allclose(tr.plate["COPx"][loaded], 0.05, atol=1e-6)
    assert_allclose(tr.plate["COPy"][loaded], -0.08, atol=1e-6)


def test_cli_json_is_one_document_and_progress_goes_to_stderr(session, tmp_path, monkeypatch):
    monkeypatch.setenv("PIPELINE_PROGRESS", "1")
    res = CliRunner().invoke(app, ["ingest", str(session), "--out", str(tmp_path / "a.h5"),
                                   "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["read"] == 3 and doc["failed"] == 0
    assert "ingest" in res.stderr  # the progress bar's label
    res = CliRunner().invoke(app, ["ingest", str(session), "--out", str(tmp_path / "a.h5")])
    assert res.exit_code == 0 and "unchanged, skipped" in res.stdout


def test_cli_config_file(session, tmp_path):
    cfg = tmp_path / "cfg.toml"
    cfg.write_text("[ingest]\ncop_min_fz_n = 50.0\n")
    out = tmp_path / "a.h5"
    res = CliRunner().invoke(app, ["ingest", str(session), "--out", str(out), "--config",
                                   str(cfg), "--json"])
    assert res.exit_code == 0, res.output
    with h5py.File(out, "r") as f:
        assert json.loads(f["stages/ingest"].attrs["config"])["cop_min_fz_n"] == 50.0
        tr = arc.read_trial(f, "T02_000")
    assert np.isnan(tr.plate["COPx"][tr.plate["Fz"] < 50.0]).all()
    cfg.write_text("[ingest]\ncop_min_fz = 50.0\n")
    # a wide terminal: the usage-error box would otherwise wrap the message mid-phrase
    res = CliRunner().invoke(app, ["ingest", str(session), "--out", str(out), "--config",
                                   str(cfg)], env={"COLUMNS": "240"})
    assert res.exit_code == 2 and "did you mean 'cop_min_fz_n'" in res.output


def test_cli_existing_archive_without_force(session, tmp_path):
    out = tmp_path / "a.h5"
    out.write_bytes(b"not an archive")
    res = CliRunner().invoke(app, ["ingest", str(session), "--out", str(out)])
    assert res.exit_code == 1 and "archive exists; pass --force" in res.stderr
    assert out.read_bytes() == b"not an archive"
    res = CliRunner().invoke(app, ["ingest", str(session), "--out", str(out), "--force"])
    assert res.exit_code == 0


def test_sample_session_ingests(ingested_archive):
    """The shipped synthetic session: every row accounted for, all C3D trials read."""
    s = ingest.summary(ingested_archive)
    assert s["read"] + s["failed"] == s["rows"] > 0
    validate_archive(ingested_archive)
    with h5py.File(ingested_archive, "r") as f:
        ids = arc.trial_ids(f)
        tr = arc.read_trial(f, ids[0])
    assert tr.plate.rate == 1000.0 and tr.markers is not None and tr.markers.rate == 100.0
    assert np.nanmax(tr.plate["Fz"]) > 50.0  # compression positive on load
    assert {"LFHD", "RFHD", "LTOE", "RTOE"} <= set(tr.markers.data)


def test_archive_copy_is_private(archive_copy, ingested_archive):
    with arc.update(archive_copy) as f:
        f.attrs["touched"] = 1
    with h5py.File(ingested_archive, "r") as f:
        assert "touched" not in f.attrs


# ----------------------------------------------------------------- issue 12: lab frame, warnings
def test_y_up_session_reads_right_and_says_how(tmp_path):
    trials = [{"trial_id": f"y{k}", "test": "T02", "drop_height_m": 0.5,
               "c3d_kw": {"lab_up": "y", "seed": k, "noise_n": 0.0}} for k in range(2)]
    root = make_session(tmp_path / "s", trials=trials)
    s = ingest.run(root, out=tmp_path / "a.h5", config=CFG)
    assert (s["read"], s["failed"]) == (2, 0)
    truth = make_drop_c3d(tmp_path / "ref.c3d", lab_up="y", seed=0, noise_n=0.0)
    with h5py.File(tmp_path / "a.h5", "r") as f:
        tr = arc.read_trial(f, "y0")
    assert_allclose(tr.plate["Fz"], truth["fz"], atol=1e-3)
    assert_allclose(tr.markers["LFHD"], truth["markers"]["LFHD"], atol=1e-6)
    axis = [w for w in s["warnings"] if "the lab's vertical is the file's +Y axis" in w["warning"]]
    assert [w["trial"] for w in axis] == ["y0", "y1"]
    assert "2 trials (y0, y1): the lab's vertical is the file's +Y axis" in ingest.text(s)
    # declared in session.toml: no inference to warn about, the same numbers
    (root / "session.toml").write_text((root / "session.toml").read_text()
                                       + '\n[lab]\nvertical_axis = "y"\n')
    s2 = ingest.run(root, out=tmp_path / "b.h5", config=CFG)
    assert s2["read"] == 2 and not [w for w in s2["warnings"] if "+Y axis" in w["warning"]]
    with h5py.File(tmp_path / "b.h5", "r") as f:
        assert_allclose(arc.read_trial(f, "y0").plate["Fz"], tr.plate["Fz"], atol=1e-12)


def test_wrong_lab_axis_fails_the_trial_naming_the_fix(tmp_path):
    trials = [{"trial_id": "y0", "test": "T02", "drop_height_m": 0.5,
               "c3d_kw": {"lab_up": "y", "peak_n": 600.0}}]
    root = make_session(tmp_path / "s", trials=trials)
    (root / "session.toml").write_text((root / "session.toml").read_text()
                                       + '\n[lab]\nvertical_axis = "z"\n')
    s = ingest.run(root, out=tmp_path / "a.h5", config=CFG)
    assert s["failed_by_reason"] == {"implausible_vertical": 1}
    assert re.search(r"trial y0.*plate 1: the horizontal force Fy .* set \[lab\] "
                     r"vertical_axis = 'y'", s["failures"][0]["reason"])


def test_unreadable_other_plate_is_a_warning_in_summary_and_json(tmp_path):
    trials = [{"trial_id": "two", "test": "T02", "drop_height_m": 0.5,
               "c3d_kw": {"second_plate": True, "bad_plate2_channels": True}}]
    root = make_session(tmp_path / "s", trials=trials)
    res = CliRunner().invoke(app, ["ingest", str(root), "--out", str(tmp_path / "a.h5"),
                                   "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["read"] == 1
    [w] = [w for w in doc["warnings"] if "plate 2" in w["warning"]]
    assert w["trial"] == "two"
    assert re.match(r"plate 2 of the file is unreadable \(the trial uses plate 1\): plate 2: "
                    r"FORCE_PLATFORM:CHANNEL names analog channel\(s\)", w["warning"])
    res = CliRunner().invoke(app, ["ingest", str(root), "--out", str(tmp_path / "b.h5")])
    assert "warnings (1; conversions and decisions to check):" in res.output


def test_infinite_force_fails_its_trial(tmp_path):
    root = make_session(tmp_path / "s")
    p = root / "trials" / "T02_001.c3d"
    c = ezc3d.c3d(str(p))
    a = c["data"]["analogs"]
    a[0, 2, 500] = np.inf
    c["data"]["analogs"] = a
    c.write(str(p))
    s = ingest.run(root, out=tmp_path / "a.h5", config=CFG)
    assert (s["read"], s["failed_by_reason"]) == (2, {"non_finite": 1})
    assert re.search(r"trial T02_001, field Fz: plate Fz holds 1 infinite sample\(s\), the "
                     r"first at t = 0.5000 s", s["failures"][0]["reason"])


def test_nul_byte_in_a_manifest_path_is_a_failed_row_not_a_traceback(tmp_path):
    root = make_session(tmp_path / "s")
    with open(root / "manifest.csv", "a", encoding="utf-8") as fh:
        fh.write("bad,T02,0.5,trials/x\0y.c3d\n")
    res = CliRunner().invoke(app, ["ingest", str(root), "--out", str(tmp_path / "a.h5"),
                                   "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["read"] == 3 and doc["failed"] == 1
    with h5py.File(tmp_path / "a.h5", "r") as f:
        assert "\\0" in f["trials"]["bad"].attrs["source"]

"""Bad input: every problem gives a message naming the trial and the problem, and none
stops the batch (issue 3, "Bad input gets a clear error, and nothing is lost").

The inputs are built in tmp_path with ezc3d's writer (tests/c3d_factory.py). Each problem
is tested twice: directly (``pytest.raises(InputError, match=...)``) and inside one
ingest of a session that mixes good trials with all the bad ones, where every bad row
must be recorded as failed with its reason while the good ones are read.
"""

from __future__ import annotations

import json
import re

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from c3d_factory import make_drop_c3d, make_session
from pipeline.cli import app
from pipeline.config import IngestConfig
from pipeline.errors import InputError
from pipeline.io import archive as arc
from pipeline.io.c3d import read_c3d
from pipeline.io.session import load_session
from pipeline.stages import ingest

CFG = IngestConfig()

# trial id -> (how to make it, regex its failure reason must match)
BAD = {
    "trunc": ("truncated C3D", r"trial trunc.*truncated C3D: POINT:FRAMES promises 100 frames, "
              r"the file holds data for \d+"),
    "notc3d": ("text file named .c3d", r"trial notc3d.*not a C3D file"),
    "nochan": ("plate channels past the end", r"trial nochan.*plate 1: FORCE_PLATFORM:CHANNEL "
               r"names analog channel\(s\) 9, 10, but the file has only 8"),
    "nanrun": ("NaN run in Fz", r"trial nanrun.*field Fz.*run of 5 missing \(NaN\) samples"),
    "clipped": ("Fz clipped", r"trial clipped.*field Fz.*plate Fz is clipped: pinned at "
                r"200 N for \d+ samples"),
    "fastrate": ("2 kHz where 1 kHz declared", r"trial fastrate.*analog \(plate\) rate is "
                 r"2000 Hz but 1000 Hz is declared \(session.toml \[plate\] rate_hz\)"),
    "escape": ("path outside the session", r"trial escape.*field c3d.*path '\.\./outside\.c3d' "
               r"escapes the session folder"),
    "absent": ("missing file", r"trial absent.*field c3d.*file 'trials/absent\.c3d' not "
               r"found"),
    "good_1__row9": ("duplicate id", r"trial good_1.*duplicate trial_id 'good_1' \(first used "
                     r"on row 2\)"),
    "badheight": ("height not a number", r"trial badheight.*field drop_height_m.*'high' is "
                  r"not of type 'number'"),
}


def _bad_session(root):
    trials = [
        {"trial_id": "good_1", "test": "T02", "drop_height_m": 0.5, "c3d_kw": {"seed": 1}},
        {"trial_id": "trunc", "test": "T02", "drop_height_m": 0.5},
        {"trial_id": "notc3d", "test": "T02", "drop_height_m": 0.5, "write": False},
        {"trial_id": "nochan", "test": "T02", "drop_height_m": 0.5,
         "c3d_kw": {"plate_channels": [1, 2, 3, 4, 9, 10]}},
        {"trial_id": "nanrun", "test": "T02", "drop_height_m": 0.5,
         "c3d_kw": {"fz_nan": (300, 5)}},
        {"trial_id": "clipped", "test": "T02", "drop_height_m": 0.5,
         "c3d_kw": {"clip_n": 200.0, "peak_n": 300.0}},
        {"trial_id": "fastrate", "test": "T02", "drop_height_m": 0.5,
         "c3d_kw": {"analog_rate": 2000.0}},
        {"trial_id": "good_1", "test": "T02", "drop_height_m": 0.5, "write": False},
        {"trial_id": "escape", "test": "T02", "drop_height_m": 0.5, "c3d": "../outside.c3d"},
        {"trial_id": "absent", "test": "T02", "drop_height_m": 0.5, "write": False},
        {"trial_id": "good_2", "test": "T04", "drop_height_m": 0.9, "c3d_kw": {"seed": 2}},
        {"trial_id": "badheight", "test": "T04", "drop_height_m": "high", "write": False,
         "c3d": "trials/good_2.c3d"},
    ]
    root = make_session(root, trials=trials, plate_extra="rate_hz = 1000.0")
    full = (root / "trials" / "trunc.c3d").read_bytes()
    (root / "trials" / "trunc.c3d").write_bytes(full[: len(full) // 2])
    (root / "trials" / "notc3d.c3d").write_text("Frame,Fx,Fy,Fz\n1,0,0,0\n")
    make_drop_c3d(root.parent / "outside.c3d")  # exists: refused for escaping, not absence
    return root


@pytest.fixture(scope="module")
def bad_session(tmp_path_factory):
    return _bad_session(tmp_path_factory.mktemp("bad") / "session")


@pytest.fixture(scope="module")
def bad_ingest(bad_session, tmp_path_factory):
    out = tmp_path_factory.mktemp("bad_out") / "archive.h5"
    return out, ingest.run(bad_session, out=out, config=CFG)


# ------------------------------------------------------------------ inside one batch
def test_batch_accounts_for_every_row(bad_ingest):
    out, s = bad_ingest
    assert s["rows"] == 12 and s["read"] == 2 and s["failed"] == 10
    assert {f["trial"] for f in s["failures"]} == set(BAD)
    assert s["failed_by_reason"] == {
        "not_c3d": 1, "truncated": 1, "missing_channels": 1, "nan_run": 1, "saturated": 1,
        "rate_mismatch": 1, "path_escapes_session": 1, "missing_file": 1,
        "duplicate_trial_id": 1, "bad_manifest": 1}
    with h5py.File(out, "r") as f:
        assert arc.trial_ids(f, status="read") == ["good_1", "good_2"]
        assert sorted(arc.trial_ids(f, status="failed")) == sorted(BAD)
        assert len(json.loads(f["session/manifest"].attrs["rows"])) == 12


@pytest.mark.parametrize("tid", sorted(BAD))
def test_batch_reason_names_trial_and_problem(bad_ingest, tid):
    out, s = bad_ingest
    reason = next(f["reason"] for f in s["failures"] if f["trial"] == tid)
    with h5py.File(out, "r") as f:
        assert f["trials"][tid].attrs["status"] == "failed"
        assert f["trials"][tid].attrs["reason"] == reason
    assert re.search(BAD[tid][1], reason), reason


def test_cli_reports_failures_without_traceback(bad_session, tmp_path):
    res = CliRunner().invoke(app, ["ingest", str(bad_session), "--out",
                                   str(tmp_path / "a.h5"), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["read"] == 2 and doc["failed"] == 10
    assert "Traceback" not in res.output


# ------------------------------------------------------------------ one by one
def _row(session, tid):
    return next(r for r in session.rows if r.trial_id == tid and r.error is None)


def _load(root, tid):
    sess = load_session(root)
    row = _row(sess, tid)
    hashes = {p.relative_to(sess.root).as_posix(): "x" for p in row.paths.values()}
    return ingest.load_trial(sess, row, config=CFG, hashes=hashes)


@pytest.mark.parametrize("tid", ["trunc", "notc3d", "nochan", "nanrun", "clipped", "fastrate"])
def test_trial_error_directly(bad_session, tid):
    with pytest.raises(InputError, match=BAD[tid][1]):
        _load(bad_session, tid)


@pytest.mark.parametrize("tid", ["escape", "absent", "good_1__row9", "badheight"])
def test_row_error_directly(bad_session, tid):
    sess = load_session(bad_session)
    line = {"escape": 10, "absent": 11, "good_1__row9": 9, "badheight": 13}[tid]
    row = next(r for r in sess.rows if r.line == line)
    with pytest.raises(InputError, match=BAD[tid][1]):
        raise row.error


def test_good_trials_still_read(bad_ingest):
    out, _ = bad_ingest
    with h5py.File(out, "r") as f:
        tr = arc.read_trial(f, "good_2")
    assert tr.plate["Fz"].max() == pytest.approx(300.0, abs=0.5)
    assert tr.info["manifest"]["note"] == "ok"  # extra column kept


def test_failed_rows_never_take_a_valid_trials_name(tmp_path):
    root = make_session(tmp_path / "s", trials=[
        {"trial_id": "a/b", "test": "T02", "drop_height_m": 0.5, "write": False,
         "c3d": "trials/row3.c3d"},
        {"trial_id": "row2", "test": "T02", "drop_height_m": 0.5}])
    s = ingest.run(root, out=tmp_path / "a.h5", config=CFG)
    assert s["read"] == 1 and s["failures"][0]["trial"] == "row2_"
    with h5py.File(tmp_path / "a.h5", "r") as f:
        assert f["trials/row2"].attrs["status"] == "read"
        assert "'a/b' does not match" in f["trials/row2_"].attrs["reason"]


def test_non_c3d_and_tiny_files(tmp_path):
    p = tmp_path / "x.c3d"
    p.write_bytes(b"\x02\x50" + b"\x00" * 100)
    with pytest.raises(InputError, match=r"not a C3D file \(102 bytes"):
        read_c3d(p)
    p.write_bytes(b"hello world" * 100)
    with pytest.raises(InputError, match="not a C3D file .byte 2 is not the C3D key"):
        read_c3d(p)
    with pytest.raises(InputError, match="file not found"):
        read_c3d(tmp_path / "nope.c3d")


def test_quiet_channel_repeating_its_extreme_is_not_clipping(tmp_path):
    # Fy carries only noise: its largest |value| may repeat; that is not saturation
    sess_root = make_session(tmp_path / "s", trials=[
        {"trial_id": "q", "test": "T02", "drop_height_m": 0.5, "c3d_kw": {"noise_n": 0.0}}])
    tr = _load(sess_root, "q")
    assert np.all(tr.plate["Fy"] == 0.0)


def test_rates_declared_in_manifest_and_for_markers(tmp_path):
    root = make_session(tmp_path / "s", plate_extra="", trials=[
        {"trial_id": "m1", "test": "T02", "drop_height_m": 0.5}])
    (root / "manifest.csv").write_text("trial_id,test,drop_height_m,c3d,plate_rate_hz\n"
                                       "m1,T02,0.5,trials/m1.c3d,500\n")
    with pytest.raises(InputError, match=r"trial m1, field plate_rate_hz: analog \(plate\) "
                       r"rate is 1000 Hz but 500 Hz is declared \(manifest.csv column "
                       r"plate_rate_hz\)"):
        _load(root, "m1")
    (root / "manifest.csv").write_text("trial_id,test,drop_height_m,c3d\n"
                                       "m1,T02,0.5,trials/m1.c3d\n")
    with open(root / "session.toml", "a") as fh:
        fh.write("\n[mocap]\nrate_hz = 120.0\n")
    with pytest.raises(InputError, match=r"trial m1, field mocap_rate_hz: marker rate is "
                       r"100 Hz but 120 Hz is declared \(session.toml \[mocap\] rate_hz\)"):
        _load(root, "m1")


def test_nan_run_allowed_by_config(bad_session):
    sess = load_session(bad_session)
    row = _row(sess, "nanrun")
    tr = ingest.load_trial(sess, row, config=IngestConfig(max_nan_run_s=0.005),
                           hashes={"trials/nanrun.c3d": "x"})
    assert int(np.isnan(tr.plate["Fz"]).sum()) == 5  # kept as NaN, never filled in


# ------------------------------------------------------------------ whole-session problems
def test_empty_manifest(tmp_path):
    root = make_session(tmp_path / "s", trials=[])
    with pytest.raises(InputError, match=r"manifest.csv.*has a header but no trial rows"):
        ingest.run(root, out=tmp_path / "a.h5", config=CFG)
    (root / "manifest.csv").write_text("")
    with pytest.raises(InputError, match=r"manifest.csv.*is empty"):
        ingest.run(root, out=tmp_path / "a.h5", config=CFG)
    assert not (tmp_path / "a.h5").exists()
    res = CliRunner().invoke(app, ["ingest", str(root), "--out", str(tmp_path / "a.h5")])
    assert res.exit_code == 1 and "manifest.csv is empty" in res.output
    assert "Traceback" not in res.output


def test_missing_session_files(tmp_path):
    with pytest.raises(InputError, match="session folder not found"):
        ingest.run(tmp_path / "none", out=tmp_path / "a.h5", config=CFG)
    root = make_session(tmp_path / "s", trials=[])
    (root / "session.toml").unlink()
    with pytest.raises(InputError, match=r"session.toml.*session.toml not found"):
        load_session(root)


def test_bad_session_copy_is_untouched(bad_session, tmp_path):
    # raw inputs are never written: ingest leaves every byte of the session as it was
    before = {p.name: p.read_bytes() for p in bad_session.rglob("*") if p.is_file()}
    ingest.run(bad_session, out=tmp_path / "b.h5", config=CFG)
    after = {p.name: p.read_bytes() for p in bad_session.rglob("*") if p.is_file()}
    assert before == after

"""Killing a run at any moment (SIGKILL) never leaves a corrupt archive; bad trials complete.

A real `pipeline run` on a small session (copied sample-session trials plus two bad ones)
is killed after several delays, spread over its start-up, ingest, screen, peaks and
represent. After every kill the archive is either absent (killed before the first write
completed) or a valid HDF5 file whose every stage record has its results (the previous
good archive or a new complete one: writes are whole-file atomic renames). The rerun then
completes.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import pytest

from pipeline.io import archive as arc

from _small_session import make_small_session

EXE = Path(sys.executable).parent / "pipeline"
ENV = {**os.environ, "PIPELINE_PROGRESS": "0"}


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    return make_small_session(tmp_path_factory.mktemp("r") / "session", bad=True)


def _cmd(session: Path, out: Path, *extra: str) -> list[str]:
    return [str(EXE), "run", str(session), "--out", str(out), "--to", "represent", *extra]


def assert_consistent(path: Path) -> set[str]:
    """The archive opens and every recorded stage has its groups; returns the records."""
    assert h5py.is_hdf5(path), f"{path} is not a valid HDF5 file"
    with h5py.File(path, "r") as f:
        recs = set(f["stages"])
        assert "ingest" in recs and "session" in f
        ids = arc.trial_ids(f, status=None)
        assert set(ids) == set(f["trials"])  # every manifest row accounted for
        failed = arc.trial_ids(f, status="failed")
        assert set(failed) == {"BAD_01", "BAD_02"}
        read = arc.trial_ids(f)
        for tid in read:
            assert "raw/plate/Fz" in f["trials"][tid]
        if "screen" in recs:
            assert all("screen" in f["trials"][t] for t in read)
        if "peaks" in recs:
            accepted = [t for t in read if f["trials"][t]["screen"].attrs["accepted"]]
            assert accepted and all("peaks" in f["trials"][t] for t in accepted)
        if "represent" in recs:
            assert "tests" in f and all("represent" in f["tests"][t] for t in f["tests"])
    return recs


def test_sigkill_at_several_points_never_corrupts_and_the_rerun_completes(small, tmp_path):
    out = tmp_path / "out"
    good = subprocess.run(_cmd(small, out), capture_output=True, text=True, env=ENV,
                          timeout=120)
    assert good.returncode == 0, good.stderr
    assert assert_consistent(out / "archive.h5") >= {"ingest", "screen", "peaks", "represent"}
    seen, killed = [], 0
    for delay in (0.4, 0.9, 1.4, 1.9, 2.5):
        p = subprocess.Popen(_cmd(small, out, "--force"), stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL, env=ENV, start_new_session=True)
        time.sleep(delay)
        finished = p.poll() is not None
        if not finished:
            os.killpg(p.pid, signal.SIGKILL)
            killed += 1
        p.wait(timeout=30)
        seen.append(sorted(assert_consistent(out / "archive.h5")))
    temps = {x.name for x in out.glob(".tmp-*")}  # what the killed writers left behind
    rerun = subprocess.run(_cmd(small, out, "--json"), capture_output=True, text=True,
                           env=ENV, timeout=120)
    assert rerun.returncode == 0, rerun.stderr
    doc = json.loads(rerun.stdout)
    assert set(doc["removed_temporaries"]) == temps and not list(out.glob(".tmp-*"))
    assert doc["ok"] and doc["complete"]
    assert {t["trial_id"] for t in doc["failed_trials"]} == {"BAD_01", "BAD_02"}
    assert assert_consistent(out / "archive.h5") >= {"ingest", "screen", "peaks", "represent"}
    assert len(seen) == 5 and killed >= 1  # 0.4 s is shorter than the start-up alone


def test_sigkill_during_the_first_ingest_leaves_no_archive_or_a_complete_one(small, tmp_path):
    for delay in (0.8, 1.6):
        out = tmp_path / f"first{delay}"
        p = subprocess.Popen([str(EXE), "run", str(small), "--out", str(out), "--only",
                              "ingest"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             env=ENV, start_new_session=True)
        time.sleep(delay)
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
        p.wait(timeout=30)
        target = out / "archive.h5"
        if target.exists():
            assert assert_consistent(target) == {"ingest"}
        r = subprocess.run([str(EXE), "run", str(small), "--out", str(out), "--only",
                            "ingest", "--json"], capture_output=True, text=True, env=ENV,
                           timeout=120)
        assert r.returncode == 0, r.stderr
        assert json.loads(r.stdout)["stages"][0]["status"] in ("ran", "current")
        assert assert_consistent(target) == {"ingest"}


def test_a_session_with_bad_trials_completes_and_lists_them(small, tmp_path):
    r = subprocess.run(_cmd(small, tmp_path / "o"), capture_output=True, text=True, env=ENV,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert "2 trial(s) failed at ingest" in r.stdout
    assert "BAD_01: file trials/BAD_01.c3d" in r.stdout and "not a C3D file" in r.stdout
    assert "BAD_02" in r.stdout and "missing.c3d' not found" in r.stdout

"""pipeline.io.archive: content hashes ignore run metadata; leftovers of killed writers."""

from __future__ import annotations

import os
import subprocess
import sys

import h5py
import numpy as np

from pipeline.io import archive as arc


def test_group_hash_ignores_run_metadata_but_not_content(tmp_path):
    with h5py.File(tmp_path / "a.h5", "w") as f:
        g = f.create_group("g")
        g.create_dataset("x", data=np.arange(3.0))
        g.attrs["value"] = 1.0
        h0 = arc.group_hash(g)
        for k, v in (("completed_utc", "2026"), ("provenance", "{}"), ("seconds", 3.2),
                     ("fit_seconds", 1.0), ("git_commit", "abc")):
            g.attrs[k] = v
        assert arc.group_hash(g) == h0
        g.attrs["window_s"] = 0.01  # a quantity in seconds is content
        assert arc.group_hash(g) != h0
        del g.attrs["window_s"]
        g["x"][1] = 1.5
        assert arc.group_hash(g) != h0


def test_stale_temporaries_of_dead_writers_are_removed_live_ones_kept(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    live = os.getppid()  # the process that started this test: certainly alive
    (tmp_path / f".tmp-archive.h5.{dead.pid}.abc.h5").write_bytes(b"x")
    (tmp_path / f".tmp-archive.h5.{live}.def.h5").write_bytes(b"y")
    (tmp_path / "archive.h5").write_bytes(b"z")
    removed = arc.remove_stale_temporaries(tmp_path)
    assert removed == [f".tmp-archive.h5.{dead.pid}.abc.h5"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [f".tmp-archive.h5.{live}.def.h5",
                                                         "archive.h5"]


def test_atomic_path_names_its_temporary_with_the_writer_pid(tmp_path):
    with arc.atomic_path(tmp_path / "out.txt") as tmp:
        assert tmp.name.startswith(f".tmp-out.txt.{os.getpid()}.")
        tmp.write_text("done")
    assert (tmp_path / "out.txt").read_text() == "done"


def test_stage_records_and_provenance_carry_code_and_library_versions(tmp_path):
    prov = arc.provenance(["x"])
    assert prov["command"] == ["x"] and set(prov["libraries"]) >= {"numpy", "scipy", "numba"}
    with arc.create(tmp_path / "a.h5") as f:
        arc.write_stage_record(f, "screen", config={"a": 1}, input_hash="h")
        rec = arc.stage_record(f, "screen")
    assert rec["git_commit"] == (arc.git_commit() or "")
    assert rec["input_hash"] == "h" and rec["config"] == arc.dumps({"a": 1})


def test_atomic_writes_get_ordinary_permissions(tmp_path):
    """A report or archive must be readable like any file the user writes (not mkstemp's 0600)."""
    import os
    import stat

    from pipeline.io import archive as arc

    target = tmp_path / "r.txt"
    arc.write_text_atomic(target, "x")
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~mask


def test_a_stage_made_by_other_code_is_not_current(tmp_path, monkeypatch):
    """After an upgrade, stored results must be recomputed even with the same inputs."""
    import h5py

    from pipeline.io import archive as arc

    path = tmp_path / "a.h5"
    with h5py.File(path, "w") as f:
        arc.write_stage_record(f, "screen", config={"a": 1}, input_hash="h")
        assert arc.stage_is_current(f, "screen", config={"a": 1}, input_hash="h")
        monkeypatch.setattr(arc, "code_hash", lambda: "other code")
        assert not arc.stage_is_current(f, "screen", config={"a": 1}, input_hash="h")

"""`pipeline run` (pipeline.workflows.run): stage order, skipping, stamps, honest statuses."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import h5py
import pytest

from pipeline.errors import ConfigError
from pipeline.workflows import run as runmod

from _small_session import make_small_session

EARLY = ["ingest", "screen", "peaks", "represent"]
ROOT = Path(__file__).resolve().parents[1]


def test_stage_selection_and_unknown_names():
    assert [s.name for s in runmod.select()] == list(runmod.STAGE_NAMES)
    assert [s.name for s in runmod.select(from_stage="export")] == ["export", "report"]
    assert [s.name for s in runmod.select(to_stage="peaks")] == ["ingest", "screen", "peaks"]
    assert [s.name for s in runmod.select(only="floors")] == ["floors"]
    with pytest.raises(ConfigError, match="unknown stage 'idnetify' \\(did you mean 'identify'"):
        runmod.select(only="idnetify")
    with pytest.raises(ConfigError, match="either --only or --from/--to"):
        runmod.select(only="screen", from_stage="ingest")
    with pytest.raises(ConfigError, match="--to ingest comes before --from peaks"):
        runmod.select(from_stage="peaks", to_stage="ingest")
    assert runmod.STAGE_NAMES == ("ingest", "screen", "peaks", "represent", "identify",
                                  "validate", "diagnose", "floors", "export", "report")


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    return make_small_session(tmp_path_factory.mktemp("s") / "session", bad=True)


def test_runs_then_skips_and_writes_stamps(small, tmp_path):
    out = tmp_path / "out"
    first = runmod.run(small, out=out, to_stage="represent")
    assert [e["stage"] for e in first["stages"]] == EARLY
    assert [e["status"] for e in first["stages"]] == ["ran"] * 4
    assert first["ok"] and first["complete"]
    # the failing trials are listed with their reasons, and the rest completed
    failed = {t["trial_id"]: t["reason"] for t in first["failed_trials"]}
    assert set(failed) == {"BAD_01", "BAD_02"}
    assert "not a C3D file" in failed["BAD_01"] and "not found" in failed["BAD_02"]
    with h5py.File(out / "archive.h5", "r") as f:
        assert {"ingest", "screen", "peaks", "represent"} <= set(f["stages"])
    stamps = {p.name: json.loads(p.read_text()) for p in (out / ".stamps").iterdir()}
    assert {s: stamps[s]["status"] for s in EARLY} == {s: "ran" for s in EARLY}
    again = runmod.run(small, out=out, to_stage="represent")
    assert [e["status"] for e in again["stages"]] == ["current"] * 4
    # a changed config reruns the stage it belongs to, and the others stay current
    from pipeline.config import Config, ScreenConfig

    cfg = Config(screen=ScreenConfig(max_angle_deg=4.0))
    third = runmod.run(small, out=out, to_stage="screen", config=cfg)
    assert [e["status"] for e in third["stages"]] == ["current", "ran"]
    text = runmod.text(third)
    assert "screen     ran" in text and "BAD_01" in text


def test_steps_are_static_calls_of_the_stage_and_reporting_functions():
    from pipeline.reporting import html
    from pipeline.stages import ingest, screen

    st = {s.name: s for s in runmod.STAGES}
    assert st["ingest"].run is ingest.run and st["screen"].run is screen.run
    assert st["report"].run is html.run and st["floors"].run is runmod.run_floors
    for mod in ("run", "verify"):
        src = (ROOT / "pipeline" / "workflows" / f"{mod}.py").read_text()
        assert "importlib" not in src and "find_spec" not in src, mod
    assert "not available" not in runmod.STATUSES


def test_a_failing_stage_is_named_and_later_stages_are_not_run(small, tmp_path, monkeypatch):
    from pipeline.config import ScreenConfig
    from pipeline.stages import screen

    def refused(ctx):  # the stage refuses its config: a ConfigError
        return ctx.archive, {"config": ScreenConfig(tare_guard_s=-1.0), "force": False}

    bad = runmod.StageSpec("screen", screen.run, ("ingest",), (("screen", refused),))
    monkeypatch.setattr(runmod, "STAGES", (runmod.spec("ingest"), bad,
                                           runmod.spec("peaks")))
    res = runmod.run(small, out=tmp_path / "o")
    st = {e["stage"]: e for e in res["stages"]}
    assert st["screen"]["status"] == "failed" and "ConfigError" in st["screen"]["reason"]
    assert "tare_guard_s must be >= 0" in st["screen"]["reason"]
    assert st["peaks"]["status"] == "not run" and "screen" in st["peaks"]["reason"]
    assert not res["ok"]
    assert not (tmp_path / "o" / ".stamps" / "screen").exists()  # make will retry it


def test_a_bug_in_a_stage_is_raised_not_recorded(small, tmp_path, monkeypatch):
    from pipeline.stages import screen

    def broken(ctx):  # a call the stage's run() does not accept: a bug, not a refusal
        return ctx.archive, {"config": None, "no_such_argument": 1}

    bad = runmod.StageSpec("screen", screen.run, ("ingest",), (("screen", broken),))
    monkeypatch.setattr(runmod, "STAGES", (runmod.spec("ingest"), bad))
    with pytest.raises(TypeError, match="no_such_argument"):
        runmod.run(small, out=tmp_path / "o")
    assert (tmp_path / "o" / ".stamps" / "ingest").exists()
    assert not (tmp_path / "o" / ".stamps" / "screen").exists()


def test_cli_json_is_one_document_and_exit_codes(small, tmp_path):
    exe = Path(sys.executable).parent / "pipeline"
    r = subprocess.run([str(exe), "run", str(small), "--out", str(tmp_path / "o"), "--to",
                        "screen", "--json"], capture_output=True, text=True, timeout=120,
                       env={"PIPELINE_PROGRESS": "0", "PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert [e["stage"] for e in doc["stages"]] == ["ingest", "screen"]
    r = subprocess.run([str(exe), "run", str(small), "--out", str(tmp_path / "o"), "--only",
                        "nosuch"], capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and "unknown stage 'nosuch'" in r.stderr


@pytest.mark.skipif(subprocess.run(["which", "make"], capture_output=True).returncode != 0,
                    reason="make not installed")
def test_real_make_targets_do_nothing_the_second_time(small, tmp_path):
    """The real Makefile and the real `pipeline`: a second `make` finds nothing to do."""
    out = tmp_path / "mk"
    installed = tmp_path / "installed"  # stands for .venv/.installed: newer than pyproject
    installed.write_text("")
    common = [f"SESSION={small}", f"OUT={out}", f"STAMP={installed}",
              f"BIN={Path(sys.executable).parent}", "PIPELINE_PROGRESS=0"]
    r = subprocess.run(["make", "--no-print-directory", "stage-represent", *common], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.count("--only") == 4
    stamps = {p.name: json.loads(p.read_text())["status"] for p in (out / ".stamps").iterdir()
              if p.name in EARLY}
    assert stamps == {s: "ran" for s in EARLY}
    dry = subprocess.run(["make", "--no-print-directory", "-n", "stage-represent", *common],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert dry.returncode == 0 and "--only" not in dry.stdout

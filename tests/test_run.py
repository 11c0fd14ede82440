"""`pipeline run` (pipeline.workflows.run): stage order, skipping, stamps, honest statuses."""

from __future__ import annotations

import json
import re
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
                                  "validate", "diagnose", "predict", "tables", "sensitivity",
                                  "floors", "export", "report")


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
    assert re.search(r"^screen +ran +\d", text, re.M) and "BAD_01" in text
    # the stamps carry what the summary table shows
    st = json.loads((out / ".stamps" / "screen").read_text())
    assert st["status"] == "ran" and st["seconds"] > 0 and "accepted" in st["result"]
    assert isinstance(st["warnings"], list) and "summary" not in st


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


def _lock_taken(out: Path) -> bool:
    """Whether another open of the archive's lock file holds it (flock: per open)."""
    import fcntl
    import os

    fd = os.open(out / runmod.LOCK_NAME, os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return False
    except BlockingIOError:
        return True
    finally:
        os.close(fd)


def test_archive_writers_hold_the_lock_for_the_stage_or_for_the_rewrite(tmp_path):
    from pipeline.config import Config

    ctx = runmod.Context(tmp_path, tmp_path, Config(), False)
    seen = {}

    def whole(arg, **kw):
        seen["whole"] = _lock_taken(tmp_path)
        return {"skipped": True}

    def rewrite_only(arg, *, lock, **kw):
        seen["computing"] = _lock_taken(tmp_path)
        with lock():
            seen["rewriting"] = _lock_taken(tmp_path)
        return {"skipped": True}

    def reader(arg, **kw):
        seen["reader"] = _lock_taken(tmp_path)
        return {"skipped": True}

    for name, fn, locks in [("w", whole, "stage"), ("p", rewrite_only, "write"),
                            ("r", reader, "none")]:
        runmod._call_stage(ctx, runmod.StageSpec(name, fn, (), ((name, lambda c: (0, {})),),
                                                 locks=locks))
    assert seen == {"whole": True, "computing": False, "rewriting": True, "reader": False}
    assert not _lock_taken(tmp_path)  # released after each stage
    st = {s.name: s.locks for s in runmod.STAGES}
    assert {n for n, v in st.items() if v == "write"} == {"predict", "sensitivity", "validate"}
    assert {n for n, v in st.items() if v == "none"} == {"floors", "export", "report"}


def test_the_wait_for_the_lock_is_not_the_stages_time(tmp_path):
    import threading
    import time

    from pipeline.config import Config

    ctx = runmod.Context(tmp_path, tmp_path, Config(), False)
    taken, release = threading.Event(), threading.Event()

    def other_writer():
        with runmod.archive_lock(tmp_path):
            taken.set()
            release.wait(10)

    def rewrite_only(arg, *, lock, **kw):
        time.sleep(0.2)  # its computation
        threading.Timer(0.4, release.set).start()
        with lock():
            pass
        return {"skipped": True}

    t = threading.Thread(target=other_writer)
    t.start()
    taken.wait(10)
    entry = runmod._call_stage(ctx, runmod.StageSpec(
        "p", rewrite_only, (), (("p", lambda c: (0, {})),), locks="write"))
    t.join(10)
    assert entry["lock_wait_s"] >= 0.3
    assert 0.15 <= entry["seconds"] < 0.35  # the computation, not the wait


def test_two_writers_at_once_keep_both_rewrites(tmp_path):
    """The lock makes a rewrite wait for another writer's: neither group is lost."""
    import threading
    import time

    from pipeline.io import archive as arc

    path = tmp_path / "archive.h5"
    with arc.create(path) as f:
        f.create_group("first")
    order = []

    def writer(name, pause):
        with runmod.archive_lock(tmp_path), arc.update(path) as f:
            order.append(name)
            time.sleep(pause)
            f.create_group(name)

    a = threading.Thread(target=writer, args=("a", 0.5))
    a.start()
    time.sleep(0.1)
    b = threading.Thread(target=writer, args=("b", 0.0))
    b.start()
    a.join(10)
    b.join(10)
    with h5py.File(path, "r") as f:
        assert {"first", "a", "b"} <= set(f)
    assert order == ["a", "b"]


def test_a_failing_stage_is_named_and_later_stages_are_not_run(small, tmp_path, monkeypatch):
    from pipeline.config import ScreenConfig
    from pipeline.stages import screen

    def refused(ctx):  # the stage refuses its config: a ConfigError
        return ctx.archive, {"config": ScreenConfig(tare_guard_s=-1.0), "force": False}

    bad = runmod.StageSpec("screen", screen.run, ("ingest",), (("screen", refused),))
    good = runmod.spec("screen")
    monkeypatch.setattr(runmod, "STAGES", (runmod.spec("ingest"), bad,
                                           runmod.spec("peaks")))
    res = runmod.run(small, out=tmp_path / "o")
    st = {e["stage"]: e for e in res["stages"]}
    assert st["screen"]["status"] == "failed" and "ConfigError" in st["screen"]["reason"]
    assert "tare_guard_s must be >= 0" in st["screen"]["reason"]
    assert st["peaks"]["status"] == "not run" and "screen" in st["peaks"]["reason"]
    assert not res["ok"]
    assert not (tmp_path / "o" / ".stamps" / "screen").exists()  # make will retry it
    assert not (tmp_path / "o" / ".stamps" / "peaks").exists()
    # ... but its failure is recorded beside, for make's summary table
    failed = json.loads((tmp_path / "o" / ".stamps" / "screen.failed").read_text())
    assert failed["status"] == "failed" and "tare_guard_s must be >= 0" in failed["reason"]
    summ = runmod.summary_from_stamps(tmp_path / "o")
    by = {e["stage"]: e["status"] for e in summ["stages"]}
    assert (by["ingest"], by["screen"], by["peaks"], by["report"]) == (
        "ran", "failed", "not run", "not run")
    table = runmod.table(summ)
    assert re.search(r"^screen +failed +- +ConfigError: .*tare_guard_s", table, re.M)
    assert table.rstrip().endswith("FAILED (see the stages above)")
    # with --json the run's document carries the failed stage's error too
    from typer.testing import CliRunner

    from pipeline.cli import app

    r = CliRunner().invoke(app, ["run", str(small), "--out", str(tmp_path / "o"), "--json"])
    assert r.exit_code == 1
    doc = json.loads(r.stdout)
    assert doc["ok"] is False and doc["error"]["stage"] == "screen"
    assert (doc["error"]["code"], doc["error"]["type"], doc["error"]["field"]) == (
        "config_error", "ConfigError", "screen.tare_guard_s")
    # once it completes, the failure record goes and the stamp is back
    monkeypatch.setattr(runmod, "STAGES", (runmod.spec("ingest"), good))
    assert runmod.run(small, out=tmp_path / "o")["ok"]
    assert (tmp_path / "o" / ".stamps" / "screen").exists()
    assert not (tmp_path / "o" / ".stamps" / "screen.failed").exists()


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


def test_the_summary_table_lists_stages_results_and_warnings():
    result = {"session": "s", "out": "o", "ok": True, "complete": True, "failed_trials": [],
              "stages": [
                  {"stage": "screen", "status": "ran", "seconds": 7.25,
                   "result": "97 of 124 accepted",
                   "warnings": ["27 of 124 trials excluded (tilted 15, limb_contact 15)"]},
                  {"stage": "identify", "status": "current", "seconds": 0.01,
                   "result": "linear rms 80 N",
                   "warnings": ["linear zeta = 0.01 is at the lower bound 0.01"]},
                  {"stage": "report", "status": "ran", "seconds": 75.0, "result": "x.html",
                   "warnings": []}]}
    lines = runmod.table(result).splitlines()
    assert re.match(r"stage +status +time +result +warnings$", lines[0])
    assert set(lines[1]) == {"-"}
    assert re.match(r"screen +ran +7\.2 s +97 of 124 accepted +1$", lines[2])
    assert re.match(r"identify +current +0\.0 s +linear rms 80 N +1$", lines[3])
    assert re.match(r"report +ran +1 min 15 s +x\.html$", lines[4])
    assert lines[6] == "warnings (2):"
    assert lines[7] == "  screen: 27 of 124 trials excluded (tilted 15, limb_contact 15)"
    assert lines[8] == "  identify: linear zeta = 0.01 is at the lower bound 0.01"
    assert lines[-1] == "ok"
    assert runmod.brief(result).splitlines()[0] == \
        "screen: ran in 7.2 s - 97 of 124 accepted (1 warning)"


def test_key_results_and_warnings_from_stage_summaries():
    ident = {"identify linear": {"model": "linear", "rms_residual_n": 80.05,
                                 "noise_sd_n": 0.284, "warnings": [
                                     {"code": "parameter_at_bound", "message": "zeta at 0.01"}]},
             "identify bilinear": {"model": "bilinear", "rms_residual_n": 14.8,
                                   "noise_sd_n": 0.284, "warnings": []}}
    assert runmod.key_result("identify", ident) == \
        "linear rms 80 N; bilinear rms 14.8 N (noise 0.284 N)"
    assert runmod.stage_warnings("identify", ident) == ["zeta at 0.01"]
    ingest = {"read": 122, "rows": 124, "failed": 2, "failed_by_reason": {"not_found": 2},
              "warnings": [{"trial": "T01_01", "warning": "plate 1: Fz offset removed"}]}
    assert runmod.key_result("ingest", ingest) == "122 of 124 trials read, 2 failed"
    assert runmod.stage_warnings("ingest", ingest) == [
        "T01_01: plate 1: Fz offset removed", "2 trial(s) failed at ingest: not_found 2"]
    diag = {"baseline": "linear", "warnings": ["[diagnose] joint_tests: T04 has no usable "
                                                "represented trial in this session; "
                                                "identified without it"],
            "excluded_trials": [{"trial_id": "T02_01", "reason": "no samples"}]}
    assert runmod.stage_warnings("diagnose", diag) == [
        diag["warnings"][0], "diagnosis could not use T02_01: no samples"]
    screen = {"accepted": 97, "total": 124, "rejected": 27, "cannot_judge": 0,
              "reasons": {"tilted": 15, "limb_contact": 15}}
    assert runmod.stage_warnings("screen", screen) == [
        "27 of 124 trials excluded (tilted 15, limb_contact 15)"]
    peaks = {"n_trials": 2, "table": {"T01": {"F_max_pulse": {"mean": 385.7}},
                                      "T02": {"F_max_pulse": {"mean": 465.2}}},
             "warnings": ["T01_02: polynomial peak 20 % below the sampled maximum"]}
    assert runmod.key_result("peaks", peaks) == "2 trials, 2 tests; peak (pulse fit) 386-465 N"
    assert runmod.stage_warnings("peaks", peaks) == peaks["warnings"]
    # a summary without the expected facts shows none, it does not fail the run
    assert runmod.key_result("validate", {"models": ["linear"]}) == "peak error "
    assert runmod.key_result("floors", {}) == ""


def test_run_checks_the_session_before_any_stage(tmp_path):
    from pipeline.errors import InputError

    (tmp_path / "sess").mkdir()
    (tmp_path / "sess" / "session.toml").write_text("[dummy]\nmass_kg = 'heavy'\n")
    with pytest.raises(InputError, match="manifest.csv"):
        runmod.run(tmp_path / "sess", out=tmp_path / "o", only="floors")
    assert not (tmp_path / "o").exists()


def test_run_summary_command_prints_the_table_from_the_stamps(small, tmp_path):
    from typer.testing import CliRunner

    from pipeline.cli import app

    out = tmp_path / "o"
    runmod.run(small, out=out, to_stage="screen")
    res = CliRunner().invoke(app, ["run-summary", "--out", str(out)])
    assert res.exit_code == 1   # identify ... report have no record: not complete
    assert re.search(r"^ingest +ran +[\d.]+ s +8 of 10 trials read, 2 failed +1$",
                     res.stdout, re.M), res.stdout
    assert re.search(r"^identify +not run +- +no record", res.stdout, re.M)
    assert "ingest: 2 trial(s) failed at ingest" in res.stdout
    doc = json.loads(CliRunner().invoke(app, ["run-summary", "--out", str(out),
                                              "--json"]).stdout)
    assert [e["stage"] for e in doc["stages"]] == list(runmod.STAGE_NAMES)
    assert doc["stages"][1]["status"] == "ran" and not doc["complete"]


def _tables_module():
    from pipeline.stages import tables

    return tables


def test_tables_step_runs_after_diagnose_into_out_tables(small, tmp_path):
    tables = _tables_module()
    st = {s.name: s for s in runmod.STAGES}
    assert st["tables"].run is tables.run
    names = list(runmod.STAGE_NAMES)
    assert names.index("diagnose") < names.index("tables") < names.index("export")
    out = tmp_path / "o"
    runmod.run(small, out=out, to_stage="represent")
    res = runmod.run(small, out=out, only="tables")
    e = res["stages"][0]
    assert e["stage"] == "tables" and e["status"] == "ran", e
    assert (out / "tables").is_dir() and any((out / "tables").glob("*.csv"))
    assert e["result"].endswith(f"tables -> {out / 'tables'}")
    assert json.loads((out / ".stamps" / "tables").read_text())["status"] == "ran"
    again = runmod.run(small, out=out, only="tables")
    assert again["stages"][0]["status"] == "current"
    from typer.testing import CliRunner

    from pipeline.cli import app

    r = CliRunner().invoke(app, ["tables", str(out / "archive.h5"), "--out",
                                 str(tmp_path / "t2"), "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["out"] == str(tmp_path / "t2") and any((tmp_path / "t2").glob("*.csv"))


def test_a_log_gets_plain_progress_lines_and_ends_with_the_table(small, tmp_path):
    """`pipeline run ... > log 2>&1`: one plain line per ~10 % per stage, no bar."""
    exe = Path(sys.executable).parent / "pipeline"
    r = subprocess.run([str(exe), "run", str(small), "--out", str(tmp_path / "o"), "--to",
                        "peaks"], capture_output=True, text=True, timeout=300,
                       env={"PIPELINE_PROGRESS": "1", "PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stderr
    assert "\r" not in r.stderr
    lines = r.stderr.splitlines()
    for stage in ("ingest", "screen", "peaks"):
        mine = [x for x in lines if x.startswith(f"{stage}: ")]
        assert mine and len(mine) <= 10, (stage, lines)
        assert all(re.match(rf"{stage}: \d+/\d+ \w* ?\(\d+ %\), ", x) for x in mine), mine
        assert re.search(r"done in [\d.]+ s$", mine[-1])
    out = r.stdout.splitlines()
    head = next(i for i, x in enumerate(out) if x.startswith("stage "))
    assert re.match(r"stage +status +time +result +warnings$", out[head])
    assert [x.split()[0] for x in out[head + 2:head + 5]] == ["ingest", "screen", "peaks"]
    assert out[-1] == "ok" and "warnings (2):" in out

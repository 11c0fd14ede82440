"""The Makefile's `make run`: per-stage stamp targets with real file dependencies.

Runs make in a temporary copy of the project (Makefile, pyproject.toml, package sources,
MCAP schemas) on a tiny fake session, with PIPELINE replaced by a recorder script that
does what `pipeline run --only STAGE` does for make (writes the stage's stamp) and logs
the stage. So the tests prove the Makefile's dependency graph with make's own dry-run
output (`make -n`) and with real runs, independently of how long the stages take.
The end-to-end run with the real `pipeline` is in tests/test_run.py.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SESSION_STAGES = ["ingest", "screen", "peaks", "represent", "identify", "validate",
                  "diagnose", "predict", "tables", "sensitivity"]
ALL = SESSION_STAGES + ["floors", "export", "report"]

FAKE = """#!/bin/sh
# fake `pipeline run SESSION --out OUT --only STAGE --brief` (record the stage, write its
# stamp) and `pipeline run-summary --out OUT` (record that the summary was asked for)
if [ "$1" = run-summary ]; then
  mkdir -p "$3"; echo "summary" >> "$3/summary.log"; echo "SUMMARY TABLE"; exit 0
fi
out="$4"; stage="$6"
[ "$7" = --brief ] || { echo "no --brief" >&2; exit 3; }
mkdir -p "$out/.stamps"
echo "$stage" >> "$out/calls.log"
echo '{"status": "ran"}' > "$out/.stamps/$stage"
"""

pytestmark = pytest.mark.skipif(shutil.which("make") is None, reason="make not installed")


@pytest.fixture()
def proj(tmp_path):
    """A copy of the project's build inputs, with a fake session and a fake pipeline."""
    p = tmp_path / "proj"
    p.mkdir()
    shutil.copy(ROOT / "Makefile", p / "Makefile")
    shutil.copy(ROOT / "pyproject.toml", p / "pyproject.toml")
    shutil.copytree(ROOT / "pipeline", p / "pipeline",
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    shutil.copytree(ROOT / "schemas", p / "schemas")
    (p / "pipeline" / "model").mkdir(exist_ok=True)
    (p / "pipeline" / "model" / "kernel_placeholder.py").write_text("# model source\n")
    s = p / "session"
    (s / "trials").mkdir(parents=True)
    (s / "session.toml").write_text("[dummy]\nmass_kg = 0.35\n")
    (s / "manifest.csv").write_text("trial_id,test,drop_height_m,c3d\nA,T02,0.5,trials/a.c3d\n")
    (s / "trials" / "a.c3d").write_bytes(b"c3d")
    (s / "truth.json").write_text("{}")
    fake = p / "fakepipeline"
    fake.write_text(FAKE)
    fake.chmod(0o755)
    installed = p / "installed"
    installed.write_text("")
    # sources and session older than anything make will write
    old = time.time() - 100
    for path in p.rglob("*"):
        os.utime(path, (old, old))
    return p


def make(proj: Path, *args: str, **vars: str) -> subprocess.CompletedProcess:
    v = {"PIPELINE": str(proj / "fakepipeline"), "STAMP": str(proj / "installed"),
         "SESSION": "session", "OUT": "out", "KERNEL_WARM": "true",
         "NUMBA_CACHE_DIR": str(proj / "numba-cache"), **vars}
    cmd = ["make", "--no-print-directory", *args, *(f"{k}={val}" for k, val in v.items())]
    return subprocess.run(cmd, cwd=proj, capture_output=True, text=True, timeout=60)


def planned(proj: Path, **vars: str) -> list[str]:
    """The stages `make -n run` would run (make's own dry-run output)."""
    r = make(proj, "-n", "run", **vars)
    assert r.returncode == 0, r.stderr
    return [line.split("--only ")[1].split()[0] for line in r.stdout.splitlines()
            if "--only " in line]


def calls(proj: Path, out: str = "out") -> list[str]:
    log = proj / out / "calls.log"
    return log.read_text().split() if log.exists() else []


def summaries(proj: Path, out: str = "out") -> int:
    """How many times make asked for the summary table."""
    log = proj / out / "summary.log"
    return len(log.read_text().split()) if log.exists() else 0


def touch(path: Path) -> None:
    """Make ``path`` newer than every stamp and older than any stamp written from now on.

    (Stamps are set back to 50 s ago, the file to 20 s ago: no dependence on the file
    system's timestamp resolution.)
    """
    now = time.time()
    root = next(p for p in path.parents if (p / "Makefile").exists())
    for stamp in root.glob("*/.stamps/*"):
        os.utime(stamp, (now - 50, now - 50))
    os.utime(path, (now - 20, now - 20))


def test_first_run_runs_every_stage_in_dependency_order(proj):
    assert sorted(planned(proj)) == sorted(ALL)
    r = make(proj, "run")
    assert r.returncode == 0, r.stderr
    done = calls(proj)
    assert sorted(done) == sorted(ALL)
    # (predict, sensitivity and validate compute beside other stages: the archive's lock
    # keeps their rewrites apart, tests/test_run.py)
    for a, b in [("ingest", "screen"), ("screen", "peaks"), ("peaks", "represent"),
                 ("represent", "identify"), ("identify", "validate"), ("identify", "diagnose"),
                 ("diagnose", "tables"), ("validate", "tables"), ("tables", "export"),
                 ("tables", "report"), ("diagnose", "export"), ("floors", "report"),
                 ("diagnose", "report"), ("ingest", "sensitivity"), ("sensitivity", "report"),
                 ("represent", "predict"), ("predict", "report"), ("validate", "report")]:
        assert done.index(a) < done.index(b), (a, b)
    # and make run ends with the one summary table, printed last
    assert summaries(proj) == 1 and r.stdout.rstrip().endswith("SUMMARY TABLE")


def test_nothing_changed_means_make_runs_no_stage_and_still_ends_with_the_table(proj):
    assert make(proj, "run").returncode == 0
    n = len(calls(proj))
    assert planned(proj) == []
    r = make(proj, "run")
    assert r.returncode == 0 and r.stdout.strip().endswith("SUMMARY TABLE")
    assert "--only" not in r.stdout
    assert len(calls(proj)) == n and summaries(proj) == 2
    assert make(proj, "-q", str(Path("out/.stamps/report"))).returncode == 0


@pytest.mark.parametrize("touched, expected", [
    ("session/trials/a.c3d", SESSION_STAGES + ["export", "report"]),
    ("session/manifest.csv", SESSION_STAGES + ["export", "report"]),
    ("pipeline/stages/peaks.py", ["peaks", "represent", "identify", "validate", "diagnose",
                                  "predict", "tables", "export", "report"]),
    ("pipeline/stages/identify.py", ["identify", "validate", "diagnose", "tables", "export",
                                     "report"]),
    ("pipeline/stages/validate.py", ["validate", "tables", "export", "report"]),
    ("pipeline/stages/tables.py", ["tables", "report"]),
    ("schemas/tables.schema.json", ["tables", "report"]),
    ("pipeline/stages/floors.py", ["floors", "report"]),
    ("pipeline/model/kernel_placeholder.py", ["identify", "validate", "diagnose", "predict",
                                              "tables", "sensitivity", "floors", "export",
                                              "report"]),
    ("pipeline/stages/predict.py", ["predict", "report"]),
    ("pipeline/stages/sensitivity.py", ["sensitivity", "report"]),
    ("pipeline/io/mcaplog.py", ["export"]),
    ("pipeline/reporting/html.py", ["report"]),
    ("pipeline/reporting/floors.py", ["floors", "report"]),
    ("pipeline/dsp/noise.py", ["screen", "peaks", "represent", "identify", "validate",
                               "diagnose", "predict", "tables", "export", "report"]),
    ("pipeline/workflows/run.py", ALL),
    ("pipeline/config.py", ALL),
])
def test_touching_one_input_reruns_only_its_dependents(proj, touched, expected):
    assert make(proj, "run").returncode == 0
    touch(proj / touched)
    assert sorted(planned(proj)) == sorted(expected)
    n = len(calls(proj))
    assert make(proj, "run").returncode == 0
    assert sorted(calls(proj)[n:]) == sorted(expected)
    assert planned(proj) == []


def test_truth_json_is_not_an_input(proj):
    assert make(proj, "run").returncode == 0
    touch(proj / "session" / "truth.json")
    assert planned(proj) == []


def test_another_session_or_config_into_the_same_out_reruns(proj):
    assert make(proj, "run").returncode == 0
    other = proj / "session2"
    shutil.copytree(proj / "session", other)
    old = time.time() - 100
    for path in [other, *other.rglob("*")]:
        os.utime(path, (old, old))  # older than the stamps: only the session switch counts
    assert sorted(planned(proj, SESSION="session2")) == sorted(SESSION_STAGES + ["export",
                                                                                  "report"])
    assert make(proj, "run", SESSION="session2").returncode == 0
    assert planned(proj, SESSION="session2") == []
    cfg = proj / "my.toml"
    cfg.write_text("[screen]\nmax_angle_deg = 4.0\n")
    os.utime(cfg, (old, old))
    assert sorted(planned(proj, SESSION="session2", CONFIG="my.toml")) == sorted(ALL)


def test_a_failing_stage_stops_make_and_is_retried(proj):
    bad = proj / "fakepipeline"
    bad.write_text(FAKE.replace('echo "$stage" >> "$out/calls.log"',
                                'echo "$stage" >> "$out/calls.log"\n'
                                '[ "$stage" = peaks ] && exit 1'))
    r = make(proj, "run")
    assert r.returncode != 0
    # nothing that needs peaks is run (floors and sensitivity, which do not need it, may
    # have been started beside peaks and are let finish)
    done = calls(proj)
    assert "peaks" in done and not {"represent", "identify", "validate", "diagnose", "predict",
                                    "tables", "export", "report"} & set(done)
    assert set(done[done.index("peaks") + 1:]) <= {"floors", "sensitivity"}
    # the failure still ends with the summary table (which names the failed stage)
    assert summaries(proj) == 1 and "SUMMARY TABLE" in r.stdout
    assert not (proj / "out" / ".stamps" / "peaks").exists()
    bad.write_text(FAKE)
    assert planned(proj)[:1] == ["peaks"]  # ingest and screen stay done


def test_one_stage_target(proj):
    r = make(proj, "stage-screen")
    assert r.returncode == 0
    assert calls(proj) == ["ingest", "screen"]

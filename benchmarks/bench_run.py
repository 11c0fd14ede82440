"""`make run` on the sample session: fresh clone, warm, and the no-change rerun.

Targets (issue 16, this 2-core machine), each measured with the real Makefile:

* **fresh** <= 120 s: a new ``git clone`` of this repository's HEAD (committed work only)
  with ``shared/`` copied beside it, no virtual environment, an empty numba cache
  (``NUMBA_CACHE_DIR`` unset, so the Makefile's ``.venv/numba-cache`` of the clone) and
  empty uv and pip caches (temporary folders): ``make run`` there, timed as ``make
  setup`` (venv creation and install) plus ``make run`` (kernel compilation and every
  stage), both reported;
* **warm** <= 40 s: in this tree, with its installed environment and a valid numba cache,
  ``make run`` into a new empty OUT folder, so every stage runs (what ``make clean; make
  run`` does);
* **no change** <= 5 s: a second ``make run`` into that OUT folder.

Each case also reports ``cpu_s``: the user + system CPU seconds of every process the make
run started (``getrusage`` of the waited-for children), and ``cpu_floor_s`` = ``cpu_s`` /
the machine's cores: no schedule of that work finishes sooner, so a target below it needs
less work, not more overlap.

``PIPELINE_BENCH_FRESH=0`` leaves the fresh case out (it takes minutes). Also reported:
per-stage seconds and statuses of the warm run (from its summary table; stages run side
by side, so they do not add up to the total, and a stage's seconds leave out its waits
for the archive's lock), and which stages were not available.
"""

from __future__ import annotations

import json
import os
import re
import resource
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SESSION = ROOT / "sample_data" / "session"
TARGET_FRESH_S = 120.0
TARGET_WARM_S = 40.0
TARGET_NOCHANGE_S = 5.0
# the summary table's rows ("identify     ran     1 min 09 s  ..."), at the line's start
_STAGE_LINE = re.compile(r"^\s*(\w+)\s+(ran|current)\s+([\d.]+) s", re.M)
_STAGE_MIN = re.compile(r"^\s*(\w+)\s+(ran|current)\s+(\d+) min (\d+) s", re.M)


def _stage_seconds(log: str) -> dict[str, float]:
    out = {m.group(1): float(m.group(3)) for m in _STAGE_LINE.finditer(log)}
    out.update({m.group(1): 60.0 * int(m.group(3)) + int(m.group(4))
                for m in _STAGE_MIN.finditer(log)})
    return out


def _cpu() -> float:
    """User + system CPU seconds of this process's terminated, waited-for descendants."""
    u = resource.getrusage(resource.RUSAGE_CHILDREN)
    return u.ru_utime + u.ru_stime


def _cpu_fields(cpu_s: float) -> dict:
    cores = os.cpu_count() or 1
    return {"cpu_s": round(cpu_s, 1), "cores": cores, "cpu_floor_s": round(cpu_s / cores, 1)}


def _make(target: str, out: Path | None, cwd: Path, env: dict[str, str]
          ) -> tuple[float, str, float]:
    """Run ``make target``; its wall seconds, output and CPU seconds (:func:`_cpu`)."""
    args = ["make", "--no-print-directory", target]
    if out is not None:
        args += [f"SESSION={cwd / 'sample_data' / 'session'}", f"OUT={out}"]
    c0, t0 = _cpu(), time.perf_counter()
    r = subprocess.run(args, cwd=cwd, capture_output=True, text=True, env=env, timeout=3600)
    dt, cpu = time.perf_counter() - t0, _cpu() - c0
    if r.returncode != 0:
        raise RuntimeError(f"make {target} failed ({r.returncode}): {r.stdout[-1500:]} "
                           f"{r.stderr[-1500:]}")
    return dt, r.stdout + r.stderr, cpu


def _fresh(tmp: Path) -> dict:
    clone = tmp / "main"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True, timeout=600)
    shared = ROOT.parent / "shared"
    if shared.is_dir():
        shutil.copytree(shared, tmp / "shared")
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "VIRTUAL_ENV")}
    env.update(PIPELINE_PROGRESS="0", UV_CACHE_DIR=str(tmp / "uv-cache"),
               PIP_NO_CACHE_DIR="1")
    setup_s, _, setup_cpu = _make("setup", None, clone, env)
    run_s, log, run_cpu = _make("run", clone / "out", clone, env)
    total = setup_s + run_s
    return {"setup_s": round(setup_s, 2), "run_s": round(run_s, 2), "total_s": round(total, 2),
            "target_s": TARGET_FRESH_S, "within_target": total <= TARGET_FRESH_S,
            **_cpu_fields(setup_cpu + run_cpu),
            "stage_s": _stage_seconds(log),
            "installer": "uv" if (clone / ".venv" / "bin" / "uv").exists() else "pip"}


def run() -> dict:
    """Time `make run` fresh (a new clone), warm (a fresh OUT) and with nothing changed."""
    if not (SESSION / "manifest.csv").exists():
        return {"error": f"sample session missing: {SESSION} (run `make sample-data`)"}
    if shutil.which("make") is None:
        return {"error": "make not installed"}
    tmp = Path(tempfile.mkdtemp(prefix="bench-run-"))
    env = {**os.environ, "PIPELINE_PROGRESS": "0"}
    try:
        out = tmp / "out"
        warm_s, warm_log, warm_cpu = _make("run", out, ROOT, env)
        # The rerun must find nothing changed. If a source file was edited while the first
        # run went on (a shared working tree), make rightly reruns what depends on it; then
        # that catch-up run is reported too and the next one is the no-change measurement.
        catch_up = []
        again_s, again_log, _ = _make("run", out, ROOT, env)
        while again_log.count("--only") and len(catch_up) < 2:
            catch_up.append({"s": round(again_s, 2), "stages": again_log.count("--only")})
            again_s, again_log, _ = _make("run", out, ROOT, env)
        stamps = {p.name: json.loads(p.read_text()).get("status")
                  for p in sorted((out / ".stamps").iterdir()) if not p.name.endswith("-key")}
        result = {
            "warm": {"s": round(warm_s, 2), "target_s": TARGET_WARM_S,
                     "within_target": warm_s <= TARGET_WARM_S, **_cpu_fields(warm_cpu),
                     "definition": "installed venv, valid numba cache, empty OUT"},
            "nochange": {"s": round(again_s, 3), "target_s": TARGET_NOCHANGE_S,
                         "within_target": again_s <= TARGET_NOCHANGE_S,
                         "ran_stages": again_log.count("--only"), "catch_up_runs": catch_up},
            "stage_s": _stage_seconds(warm_log),
            "stage_status": stamps,
            "missing_stages": sorted(k for k, v in stamps.items()
                                     if v in ("not available", "blocked")),
        }
        if os.environ.get("PIPELINE_BENCH_FRESH", "1") != "0":
            result["fresh"] = _fresh(tmp / "fresh")
        else:
            result["fresh"] = {"skipped": "PIPELINE_BENCH_FRESH=0", "target_s": TARGET_FRESH_S,
                               "within_target": None}
        return result
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))

"""`make run` on the sample session: full run from a warm environment, and the no-change rerun.

Targets (issue 8): the whole pipeline in <= 180 s on this 2-core machine from a warm
environment (the virtual environment installed; numba caches may be cold), and <= 5 s when
nothing changed. Both are measured with the real Makefile: ``make run`` with OUT set to a
fresh temporary folder (nothing reused from an earlier run), then a second ``make run``
into the same folder. Also reported: per-stage seconds and statuses of the first run (from
the stages' summary lines and the stamps), and which stages were not available.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SESSION = ROOT / "sample_data" / "session"
TARGET_FULL_S = 180.0
TARGET_NOCHANGE_S = 5.0
_STAGE_LINE = re.compile(r"^\s+(\w+)\s+(ran|current)\s+([\d.]+) s", re.M)


def _make(out: Path) -> tuple[float, str]:
    env = {**os.environ, "PIPELINE_PROGRESS": "0"}
    t0 = time.perf_counter()
    r = subprocess.run(["make", "--no-print-directory", "run", f"SESSION={SESSION}",
                        f"OUT={out}"], cwd=ROOT, capture_output=True, text=True, env=env,
                       timeout=3600)
    dt = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"make run failed ({r.returncode}): {r.stdout[-1500:]} "
                           f"{r.stderr[-1500:]}")
    return dt, r.stdout


def run() -> dict:
    """Time `make run` (fresh OUT) and a second `make run` with nothing changed."""
    if not (SESSION / "manifest.csv").exists():
        return {"error": f"sample session missing: {SESSION} (run `make sample-data`)"}
    if shutil.which("make") is None:
        return {"error": "make not installed"}
    tmp = Path(tempfile.mkdtemp(prefix="bench-run-"))
    try:
        out = tmp / "out"
        full_s, full_log = _make(out)
        # The rerun must find nothing changed. If a source file was edited while the first
        # run went on (a shared working tree), make rightly reruns what depends on it; then
        # that catch-up run is reported too and the next one is the no-change measurement.
        catch_up = []
        again_s, again_log = _make(out)
        while again_log.count("--only") and len(catch_up) < 2:
            catch_up.append({"s": round(again_s, 2), "stages": again_log.count("--only")})
            again_s, again_log = _make(out)
        stamps = {p.name: json.loads(p.read_text()).get("status")
                  for p in sorted((out / ".stamps").iterdir()) if not p.name.endswith("-key")}
        return {
            "make_run_s": round(full_s, 2), "target_make_run_s": TARGET_FULL_S,
            "make_run_within_target": full_s <= TARGET_FULL_S,
            "make_run_nochange_s": round(again_s, 3), "target_nochange_s": TARGET_NOCHANGE_S,
            "nochange_within_target": again_s <= TARGET_NOCHANGE_S,
            "nochange_ran_stages": again_log.count("--only"),
            "catch_up_runs": catch_up,
            "stage_s": {m.group(1): float(m.group(3)) for m in _STAGE_LINE.finditer(full_log)},
            "stage_status": stamps,
            "missing_stages": sorted(k for k, v in stamps.items()
                                     if v in ("not available", "blocked")),
        }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))

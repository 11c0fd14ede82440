"""Benchmark: `pipeline diagnose-check`, the proof of the diagnosis (issue 16: the full
`make check-diagnosis` matrix in <= 5 min on 2 cores).

Two cases, each timing exactly what it names (nothing is extrapolated):

* ``subset`` (always): a stated small subset, ``--effects plate_parameters,two_body
  --strengths 1 --seeds 1 --no-pairs --no-null --no-unregistered --jobs 2`` (two
  sessions with the oracle); it has no target of its own: it shows the cost of one case;
* ``full`` (only with ``PIPELINE_BENCH_FULL_CHECK=1``, it takes minutes): the matrix of
  ``make check-diagnosis`` (its command without ``--docs``, so docs/diagnose.md is not
  rewritten), against the 300 s target.
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGET_FULL_S = 300.0
SUBSET = ["--effects", "plate_parameters,two_body", "--strengths", "1", "--seeds", "1",
          "--no-pairs", "--no-null", "--no-unregistered", "--jobs", "2"]
SUBSET_SESSIONS = 2  # 2 effects x 1 strength x 1 seed
FULL = ["--jobs", "2"]  # the Makefile's check-diagnosis command, without --docs
FULL_ENV = "PIPELINE_BENCH_FULL_CHECK"


def _check(args: list[str]) -> float:
    env = {**os.environ, "PIPELINE_PROGRESS": "0"}
    cmd = [str(ROOT / ".venv" / "bin" / "pipeline"), "diagnose-check", *args, "--json"]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=env, timeout=7200)
    dt = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"diagnose-check failed ({r.returncode}): {r.stderr[-1500:]}")
    return dt


def run() -> dict:
    """Time the stated subset, and the full matrix when ``PIPELINE_BENCH_FULL_CHECK=1``."""
    sub_s = _check(SUBSET)
    out = {"subset": {"command": "pipeline diagnose-check " + " ".join(SUBSET),
                      "seconds": round(sub_s, 2), "n_sessions": SUBSET_SESSIONS,
                      "note": "a stated subset, not the matrix: no target"},
           "cpu_count": os.cpu_count()}
    if os.environ.get(FULL_ENV) == "1":
        full_s = _check(FULL)
        out["full"] = {"command": "pipeline diagnose-check " + " ".join(FULL),
                       "seconds": round(full_s, 2),
                       "target_seconds": TARGET_FULL_S, "within_target": full_s <= TARGET_FULL_S}
    else:
        out["full"] = {"skipped": f"set {FULL_ENV}=1 to time the full matrix (minutes)",
                       "target_seconds": TARGET_FULL_S, "within_target": None}
    return out


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))

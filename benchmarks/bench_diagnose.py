"""Benchmark: the sim-to-real gap diagnosis of the sample session (issue 16: <= 10 s warm).

``run()`` copies an archive of ``sample_data/session`` that has been through ingest,
screen, peaks and represent (made once in a temporary folder; those stages are not
timed), then times ``pipeline.stages.diagnose.run`` against the linear baseline with the
default configuration: 7 candidates, forward selection, figures not drawn. Reported: the
wall time, the number of kernel simulations behind it (``n_evaluations`` summed over the
fits) and the verdict, with the machine's core count. Warm: the numba kernels are compiled
(or loaded from the cache) by a first diagnosis, which is not timed.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGET_S = 10.0


def _prepared_archive(folder: Path) -> Path:
    from pipeline import config as cfgmod
    from pipeline.stages import ingest, peaks, represent, screen

    cfg = cfgmod.Config()
    a = folder / "sample.h5"
    ingest.run(ROOT / "sample_data" / "session", out=a, config=cfg.ingest, force=True)
    screen.run(a, config=cfg.screen, force=True)
    peaks.run(a, config=cfg.peaks, force=True)
    represent.run(a, config=cfg.represent, force=True)
    return a


def run() -> dict:
    """Time the sample-session diagnosis; return a JSON-ready dict."""
    from pipeline import config as cfgmod
    from pipeline.stages import diagnose

    tmp = Path(tempfile.mkdtemp(prefix="bench-diagnose-"))
    try:
        a = _prepared_archive(tmp)
        cfg = cfgmod.Config()
        diagnose.run(a, config=cfg.diagnose, identify=cfg.identify, baseline="linear",
                     force=True)  # warm-up: compiles or loads the kernels (not timed)
        t0 = time.perf_counter()
        s = diagnose.run(a, config=cfg.diagnose, identify=cfg.identify, baseline="linear",
                         force=True)
        wall = time.perf_counter() - t0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    n_eval = sum(e.get("n_evaluations", 0) for r in s["rounds"] for e in r["ranking"])
    return {"benchmark": "diagnose_sample_session", "baseline": "linear",
            "seconds": wall, "target_seconds": TARGET_S, "within_target": wall <= TARGET_S,
            "candidate_fits": sum(e.get("status") == "fitted" for r in s["rounds"]
                                  for e in r["ranking"]),
            "rounds": len(s["rounds"]), "n_evaluations": int(n_eval),
            "n_heldout_trials": s["gap"]["n_trials"],
            "n_accepted_trials": s["n_accepted"],
            "verdict": s["verdict"]["effects"], "cpu_count": os.cpu_count()}


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))

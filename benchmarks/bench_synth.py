"""Benchmark: generating the full default synthetic session (124 trials, C3D).

``run()`` times :func:`pipeline.synth.generate` for the sample session's settings (seed
2017, bilinear_body + plate_parameters) into a temporary folder, after a one-trial warm-up
that loads/compiles the numba kernel. Target: well under 60 s on one core.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path


def run() -> dict:
    from pipeline import synth

    with tempfile.TemporaryDirectory() as tmp:
        synth.generate(Path(tmp) / "warm", seed=1, tests=["T01"], repetitions=1)
        t0 = time.perf_counter()
        out = synth.generate(Path(tmp) / "session", seed=2017)
        seconds = time.perf_counter() - t0
        n = json.loads((out / "truth.json").read_text())["counts"]["trials"]
        size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    return {"name": "synth_default_session", "seconds": round(seconds, 3),
            "target_seconds": 60.0, "n_trials": n,
            "seconds_per_trial": round(seconds / n, 4), "bytes": size,
            "dt_fine_s": synth.SynthConfig().dt_fine_s}


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))

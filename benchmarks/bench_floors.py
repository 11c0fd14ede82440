"""Benchmark: the six default sweeps of the floors study (paper §5, Fig. 9 a-f).

``run()`` times :func:`pipeline.model.floors.compute_sweeps` on the default grids
(11 human masses x 20 frequencies x 42 swept values: 9240 interactive cases plus 880
rigid-ground ones), in-process, after one warm-up call that loads/compiles the numba
kernel. Target: <= 10 s on the project's 2-core machine.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np


def run() -> dict:
    from pipeline.config import FloorsConfig
    from pipeline.model import floors

    cfg = FloorsConfig()
    # Warm-up: compile / load the cached kernels on a one-point grid.
    floors.compute_sweeps(dataclasses.replace(cfg, human_mass_kg=[60.0], human_freq_hz=[20.0],
                                              human_zeta=[0.1],
                                              building_mass_sweep_kg=[3500.0],
                                              raised_mass_sweep_kg=[500.0],
                                              building_freq_sweep_hz=[10.0],
                                              raised_freq_sweep_hz=[20.0]))
    t0 = time.perf_counter()
    res = floors.compute_sweeps(cfg)
    seconds = time.perf_counter() - t0
    n = int(sum(e["ipe_pct"].size for e in res.values()))
    not_reached = int(sum(np.sum(~e["peak_reached"]) for e in res.values()))
    return {
        "name": "floors_six_default_sweeps",
        "seconds": round(seconds, 3),
        "target_seconds": 10.0,
        "n_interactive_cases": n,
        "cases_per_second": round(n / seconds, 1),
        "n_peak_not_reached": not_reached,
        "dt_s": cfg.dt,
        "coupling": cfg.coupling,
        "ipe_max_pct": {k: round(float(np.nanmax(e["ipe_pct"])), 3) for k, e in res.items()},
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))

"""Benchmark: the identification searches of paper §4 (eq. 7) on the batched kernel.

``run()`` times, in-process after a warm-up call that loads the cached numba kernel:

* the **full fine linear grid** over the paper's ranges (mass 25-100 % of the 0.35 kg
  dummy at 1 %, 5-200 Hz at 1 Hz, zeta 1-70 % at 1 %: 76 x 196 x 70 = 1,042,720
  simulations of 10 ms at dt = 1e-5 s, staggered coupling, the datasheet plate), as
  ``pipeline.model.identification.grid_search`` runs it in the identify stage; target
  <= 10 s;
* the **bilinear identification** of the identify stage with its default settings
  (4 differential-evolution restarts of 20 x 7 members, <= 300 generations, each
  restart polished by Nelder-Mead, then the final refinement with and without a fitted
  time offset and the local curvature; no repetitions); target <= 60 s;
* the two **together** (the sum of the two timed calls above, both measured): issue 16's
  target <= 10 s.

The measured curve is a synthetic drop from the generator's own integrator
(``pipeline.synth.dynamics``: child 0.21 kg / 70 Hz / 25 %, bilinear head, 0.5 m).
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

TARGET_BOTH_S = 10.0


def _problem():
    from pipeline import dsp
    from pipeline.config import IdentifyConfig, ScreenConfig
    from pipeline.model import identification as ident
    from pipeline.synth import dynamics as dyn

    m, f, z = 0.21, 70.0, 0.25
    w = 2 * math.pi * f
    p = dyn.default_params(m_h=m, k1=m * w * w, c1=2 * z * m * w, bilinear=1.0,
                           x_bl=2.5e-3, v_bl=1.5, alpha_k=1.5, alpha_c=0.5)
    fs, t0 = 1000.0, 0.2004
    t = np.arange(400) / fs
    i0 = int(math.ceil(t0 * fs))
    out, _ = dyn.run(p, t0=t0, t_first=t[i0], n_samples=400 - i0, fs=fs)
    fz = np.zeros(400)
    fz[i0:] = out[:, 2]
    fz += np.random.default_rng(0).normal(0, 0.25, 400)
    # the archive view's tare and cost window (ArchiveView.window), without an archive
    sc = ScreenConfig()
    tare = dsp.tare(t, fz, impact_time=t0, window_s=sc.tare_s, guard_s=sc.tare_guard_s)
    sel = (t - t0 > 0) & (t - t0 <= IdentifyConfig().window_s + 1e-9)
    trial = ident.MeasuredTrial("bench", t0, 0.5, t[sel] - t0, fz[sel] - tare.level,
                                tare.level, tare.noise_sd)
    k, c = ident.modal_to_physical(15.0, 370.0, 0.01)
    surface = {"surface_mass": 15.0, "surface_stiffness": float(k),
               "surface_damping": float(c)}
    return trial, surface


def run() -> dict:
    import numba

    from pipeline.config import IdentifyConfig
    from pipeline.model import identification as ident

    trial, surface = _problem()
    cfg = IdentifyConfig(repetitions=False)
    cost = ident.cost_for(trial, body="linear", surface=surface, config=cfg)
    space = ident.space_of(cfg, "linear", dummy_mass=0.35)
    axes = ident.linear_axes(cfg, coarse=False)
    # Warm-up (load the cached kernels).
    ident.grid_search(space, [a[:2] for a in axes], cost, chunk=cfg.chunk_size)
    t0 = time.perf_counter()
    g = ident.grid_search(space, axes, cost, chunk=cfg.chunk_size)
    t_grid = time.perf_counter() - t0

    # Bilinear: the stage's own search on this trial, given the linear optimum.
    lin = ident.identify_problem(
        ident.Problem("T02", trial, (), 0.35, surface, None),
        config=IdentifyConfig(repetitions=False, mass_step_frac=0.05, freq_step_hz=5.0,
                              zeta_step=0.05), model="linear")
    prob = ident.Problem("T02", trial, (), 0.35, surface,
                       {"x_max": lin["x_max"], "v_max": lin["v_max"],
                        "parameters": lin["parameters"]})
    t0 = time.perf_counter()
    bil = ident.identify_problem(prob, config=cfg, model="bilinear")
    t_bil = time.perf_counter() - t0
    gl = bil["global"]
    return {
        "name": "identify",
        "cpu_count": os.cpu_count(),
        "numba_threads": numba.get_num_threads(),
        "linear_grid_sims": int(g.n_evaluations),
        "linear_grid_seconds": round(t_grid, 3),
        "linear_grid_target_seconds": 10.0,
        "linear_grid_sims_per_second": round(g.n_evaluations / t_grid, 1),
        "linear_grid_best": [float(x) for x in g.best_x],
        "bilinear_seconds": round(t_bil, 3),
        "bilinear_target_seconds": 60.0,
        "bilinear_evaluations": int(gl["n_evaluations"]),
        "bilinear_restart_costs_n2": [round(r["cost"], 6) for r in gl["restarts"]],
        "bilinear_cost_n2": round(float(bil["cost"]), 6),
        # issue 16: the linear grid and the bilinear search together, one number
        "grid_plus_bilinear_seconds": round(t_grid + t_bil, 3),
        "grid_plus_bilinear_target_seconds": TARGET_BOTH_S,
        "grid_plus_bilinear_within_target": t_grid + t_bil <= TARGET_BOTH_S,
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))

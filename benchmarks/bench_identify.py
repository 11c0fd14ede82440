"""Benchmark: the identification searches of paper §4 (eq. 7), on the exact cost.

``run()`` times, in-process after a warm-up call that loads the cached numba code, with
the identify stage's default ``[identify]`` settings (``exact_cost``: eq. 7 on the exact
state-transition sampler, :mod:`pipeline.model.exact`):

* the **full fine linear grid** over the paper's ranges (mass 25-100 % of the 0.35 kg
  dummy at 1 %, 5-200 Hz at 1 Hz, zeta 1-70 % at 1 %: 76 x 196 x 70 = 1,042,720
  parameter sets, 10 ms of 1 kHz samples, the datasheet plate), as
  ``pipeline.model.identification.grid_search`` runs it in the identify stage (a set
  whose cost passes every profile cost known so far stops early: the minimum and the
  profiles are the exhaustive grid's); target <= 10 s;
* the **bilinear search** of the identify stage (``identify_problem`` with
  ``posterior = false``, no repetitions): 4 differential-evolution restarts (popsize 20 x 7 parameters; the
  unseeded restarts' Sobol populations are rounded up to 256 by scipy) of
  ``bilinear_generations`` (20) generations, each polished by Nelder-Mead from the
  ``bilinear_polish_starts`` (4) best distinct members of its last generation; the
  final refinement with and without a fitted time offset; the local curvature;
* the two **together** (the sum of the two timed calls above, both measured): issue 16's
  target <= 10 s ("identify's linear grid and bilinear search");
* the **bilinear identification** as the stage runs it by default, the same call with
  the posterior (emcee, 32 walkers, 1000 burn-in steps, at most 3000 kept: uncertainty,
  not search); target <= 60 s.

Besides the wall times it reports the process CPU times (the machine is shared: a wall
time far above the CPU time over the threads used means the cores were busy elsewhere),
the bilinear search's and the posterior's own seconds, and the evaluations.

The measured curve is a synthetic drop from the generator's own integrator
(``pipeline.synth.dynamics``: child 0.21 kg / 70 Hz / 25 %, bilinear head, 0.5 m).
"""
from __future__ import annotations

import dataclasses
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
    t0, c0 = time.perf_counter(), time.process_time()
    g = ident.grid_search(space, axes, cost, chunk=cfg.chunk_size)
    t_grid, c_grid = time.perf_counter() - t0, time.process_time() - c0

    # Bilinear: the stage's own search on this trial, given the linear optimum.
    lin = ident.identify_problem(
        ident.Problem("T02", trial, (), 0.35, surface, None),
        config=IdentifyConfig(repetitions=False, mass_step_frac=0.05, freq_step_hz=5.0,
                              zeta_step=0.05), model="linear")
    prob = ident.Problem("T02", trial, (), 0.35, surface,
                       {"x_max": lin["x_max"], "v_max": lin["v_max"],
                        "parameters": lin["parameters"]})
    t0, c0 = time.perf_counter(), time.process_time()
    srch = ident.identify_problem(prob, config=dataclasses.replace(cfg, posterior=False),
                                  model="bilinear")
    t_srch, c_srch = time.perf_counter() - t0, time.process_time() - c0
    t0, c0 = time.perf_counter(), time.process_time()
    bil = ident.identify_problem(prob, config=cfg, model="bilinear")
    t_bil, c_bil = time.perf_counter() - t0, time.process_time() - c0
    gl = bil["global"]
    post = bil.get("posterior", {}).get("diagnostics", {})
    return {
        "name": "identify",
        "cpu_count": os.cpu_count(),
        "numba_threads": numba.get_num_threads(),
        "linear_grid_sims": int(g.n_evaluations),
        "linear_grid_seconds": round(t_grid, 3),
        "linear_grid_cpu_seconds": round(c_grid, 3),
        "linear_grid_target_seconds": 10.0,
        "linear_grid_sims_per_second": round(g.n_evaluations / t_grid, 1),
        "linear_grid_stopped_early_fraction": round(float(np.mean(~np.isfinite(g.cost))), 4),
        "linear_grid_best": [float(x) for x in g.best_x],
        "bilinear_search_seconds": round(t_srch, 3),
        "bilinear_search_cpu_seconds": round(c_srch, 3),
        "bilinear_search_cost_n2": round(float(srch["cost"]), 6),
        "bilinear_seconds": round(t_bil, 3),
        "bilinear_cpu_seconds": round(c_bil, 3),
        "bilinear_target_seconds": 60.0,
        "bilinear_global_seconds": round(float(gl["seconds"]), 3),
        "bilinear_posterior_seconds": round(float(post.get("seconds", 0.0)), 3),
        "bilinear_evaluations": int(gl["n_evaluations"]),
        "bilinear_polish_evaluations": int(gl["n_polish_evaluations"]),
        "bilinear_posterior_evaluations": int(post.get("n_evaluations", 0)),
        "bilinear_restart_costs_n2": [round(r["cost"], 6) for r in gl["restarts"]],
        "bilinear_restart_spread_rel": float(gl["cost_spread_rel"]),
        "bilinear_cost_n2": round(float(bil["cost"]), 6),
        # issue 16: the linear grid and the bilinear search together, one number
        "grid_plus_bilinear_search_seconds": round(t_grid + t_srch, 3),
        "grid_plus_bilinear_search_target_seconds": TARGET_BOTH_S,
        "grid_plus_bilinear_search_within_target": t_grid + t_srch <= TARGET_BOTH_S,
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))

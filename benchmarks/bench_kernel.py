"""Benchmark: the batched contact-model kernel (issue 2 target: >= 200,000 sims/s).

Reference problem: child 0.21 kg, 70 Hz, zeta 0.25 (each set jittered by up to +-5 % in
mass, frequency and damping ratio so that the sets differ), falling from 0.5 m onto the
default force plate (15 kg, 370 Hz, 1 %), dt = 1e-5 s, 0.03 s, linear body, both
couplings. Reported side by side, in the same run:

* the kernel (all threads numba uses), default early termination, and also full length
  (``early_exit=False``: all 3000 steps) and with the identification cost (RSS against a
  curve at 11 sample times in 5-15 ms);
* a plain numpy-vectorised batch (our own implementation of the same monolithic Newmark
  step over arrays of sets, time loop in Python, full length; contact state from the
  previous step without the kernel's in-step re-check);
* scipy ``solve_ivp`` RK45 with a contact-end event (``rtol=1e-8, atol=1e-12``), a few
  simulations one after the other;
* the kernel on one numba thread (a quarter of the sets), and the 1-minute load average
  before and after (other processes share the cores, so the load says how much was ours);
* the peak memory of a 10^6-set batch (with RSS), measured in a fresh subprocess as the
  growth of the resident set size (``ru_maxrss``) over the warmed-up interpreter.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time

import numpy as np

N_SETS = 100_000
N_NUMPY = 20_000
N_IVP = 4
DT = 1e-5
DURATION = 0.03
SAMPLE_T = np.linspace(0.005, 0.015, 11)


def reference_params(n: int, seed: int = 0) -> dict:
    """The reference problem's parameters, n sets jittered by up to +-5 %."""
    from pipeline.model.surfaces import force_plate

    rng = np.random.default_rng(seed)
    m = 0.21 * rng.uniform(0.95, 1.05, n)
    f = 70.0 * rng.uniform(0.95, 1.05, n)
    z = 0.25 * rng.uniform(0.95, 1.05, n)
    w = 2 * np.pi * f
    k = m * w * w
    c = 2 * z * np.sqrt(k * m)
    plate = force_plate()
    return dict(mass=m, stiffness=k, damping=c, impact_velocity=math.sqrt(2 * 9.81 * 0.5),
                surface_mass=plate.mass, surface_stiffness=plate.stiffness,
                surface_damping=plate.damping)


def numpy_batch(p: dict, *, dt: float = DT, duration: float = DURATION, g: float = 9.81):
    """Monolithic Newmark (average acceleration) over arrays of sets, plain numpy.

    Returns (peak child force, peak plate force) per set.
    """
    n = len(p["mass"])
    mh, k, c = (np.broadcast_to(np.asarray(p[x], float), (n,)) for x in ("mass", "stiffness",
                                                                       "damping"))
    mf, kf, cf = (float(p[x]) for x in ("surface_mass", "surface_stiffness", "surface_damping"))
    b, gm = 0.25 * dt * dt, 0.5 * dt
    P = mf + gm * cf + b * kf
    xh = np.zeros(n); vh = np.full(n, float(p["impact_velocity"])); xf = np.zeros(n)
    vf = np.zeros(n)
    pkc = np.full(n, -np.inf); pkp = np.full(n, -np.inf)
    for _ in range(int(round(duration / dt))):
        d, dd = xh - xf, vh - vf
        F = k * d + c * dd
        on = ((d > 0) & (F > 0)) | ((d == 0) & (dd > 0))
        kon, con = np.where(on, k, 0.0), np.where(on, c, 0.0)
        F0 = np.where(on, F, 0.0)
        ah0 = g - F0 / mh
        af0 = (F0 - kf * xf - cf * vf) / mf
        xht, vht = xh + dt * vh + b * ah0, vh + gm * ah0
        xft, vft = xf + dt * vf + b * af0, vf + gm * af0
        e = gm * con + b * kon
        q = 1.0 / (P + e)
        Ft = kon * (xht - xft) + con * (vht - vft)
        rh = mh * g - Ft
        rf = Ft - kf * xft - cf * vft
        ahn = (rh + e * q * rf) / (mh + e - e * e * q)
        afn = (rf + e * ahn) * q
        xh, vh = xht + b * ahn, vht + gm * ahn
        xf, vf = xft + b * afn, vft + gm * afn
        fc = np.where(on, k * (xh - xf) + c * (vh - vf), 0.0)
        np.maximum(pkc, fc, out=pkc)
        np.maximum(pkp, kf * xf + cf * vf, out=pkp)
    return pkc, pkp


def _head(p: dict, n: int) -> dict:
    return {k: (v[:n] if np.ndim(v) else v) for k, v in p.items()}


def _rate(fn, n: int, repeat: int = 2) -> float:
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return n / best


_MEMORY_SCRIPT = r"""
import json, resource, sys, time
import numpy as np
sys.path.insert(0, {root!r})
from benchmarks.bench_kernel import reference_params, SAMPLE_T
from pipeline.model import kernel
small = reference_params(64)
kernel.simulate_batch(small, sample_times=SAMPLE_T, measured=np.zeros(SAMPLE_T.size))
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
p = reference_params(1_000_000)
t0 = time.perf_counter()
r = kernel.simulate_batch(p, sample_times=SAMPLE_T, measured=np.zeros(SAMPLE_T.size))
dt = time.perf_counter() - t0
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps(dict(base_mib=base / 1024, peak_mib=peak / 1024, seconds=dt,
                      finite=bool(np.isfinite(r.rss).all()))))
"""


def memory_1e6() -> dict:
    """Peak RSS growth of a 10^6-set batch (with RSS), in a fresh interpreter."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run([sys.executable, "-c", _MEMORY_SCRIPT.format(root=root)],
                         capture_output=True, text=True, check=True, env=dict(os.environ))
    m = json.loads(out.stdout.strip().splitlines()[-1])
    return {"n_sets": 1_000_000, "rss_growth_mib": round(m["peak_mib"] - m["base_mib"], 1),
            "peak_rss_mib": round(m["peak_mib"], 1), "seconds": round(m["seconds"], 3),
            "sims_per_s": round(1e6 / m["seconds"]), "all_finite": m["finite"]}


def run() -> dict:
    import numba

    from pipeline.model import kernel, reference

    p = reference_params(N_SETS)
    small = reference_params(64, seed=1)
    meas = np.zeros(SAMPLE_T.size)
    for coupling in ("monolithic", "staggered"):      # warm-up: load/compile the kernels
        kernel.simulate_batch(small, coupling=coupling)
        kernel.simulate_batch(small, coupling=coupling, sample_times=SAMPLE_T, measured=meas)

    res: dict = {"problem": "child 0.21 kg 70 Hz zeta 0.25 (+-5 %), h 0.5 m, plate 15 kg "
                            "370 Hz 1 %, dt 1e-5 s, 0.03 s, linear",
                 "numba_threads": numba.get_num_threads(), "n_sets": N_SETS,
                 # other processes share the 2 cores: the load says how much was ours
                 "load_average_1min_before": round(os.getloadavg()[0], 2)}
    for coupling in ("monolithic", "staggered"):
        res[coupling] = {
            "kernel_sims_per_s": round(_rate(lambda: kernel.simulate_batch(
                p, coupling=coupling), N_SETS)),
            "kernel_full_length_sims_per_s": round(_rate(lambda: kernel.simulate_batch(
                p, coupling=coupling, early_exit=False), N_SETS, repeat=1)),
            "kernel_with_rss_sims_per_s": round(_rate(lambda: kernel.simulate_batch(
                p, coupling=coupling, sample_times=SAMPLE_T, measured=meas), N_SETS)),
        }
        n_threads = numba.get_num_threads()
        numba.set_num_threads(1)
        try:
            res[coupling]["kernel_one_thread_sims_per_s"] = round(_rate(
                lambda: kernel.simulate_batch(_head(p, N_SETS // 4),
                                              coupling=coupling), N_SETS // 4))
        finally:
            numba.set_num_threads(n_threads)

    # the exact sampler (issue 16) on the identification cost, side by side with the kernel
    from pipeline.model import exact
    n_ex = N_SETS // 10
    pe = _head(p, n_ex)
    exact.sample_batch(_head(p, 300), sample_times=SAMPLE_T, measured=meas)   # warm-up
    ex_rate = _rate(lambda: exact.sample_batch(pe, sample_times=SAMPLE_T, measured=meas),
                    n_ex)
    k_rate = _rate(lambda: kernel.simulate_batch(pe, coupling="monolithic",
                                                 sample_times=SAMPLE_T, measured=meas), n_ex)
    ex = exact.sample_batch(_head(p, 64), sample_times=SAMPLE_T, return_samples=True).samples
    kr = kernel.simulate_batch(_head(p, 64), sample_times=SAMPLE_T,
                               return_samples=True).samples
    res["exact"] = {"what": "exact sampler (state-transition steps, located events) vs the "
                            "monolithic kernel at dt 1e-5, RSS at the 11 sample times, same "
                            "sets, same run",
                    "n_sets": n_ex, "exact_sims_per_s": round(ex_rate),
                    "kernel_with_rss_sims_per_s": round(k_rate),
                    "exact_over_kernel": round(ex_rate / k_rate, 3),
                    "kernel_max_abs_diff_from_exact_N": float(np.max(np.abs(kr - ex)))}

    # numpy-vectorised batch (monolithic), full length, and its agreement with the kernel
    pn = _head(p, N_NUMPY)
    t0 = time.perf_counter()
    pkc, pkp = numpy_batch(pn)
    np_rate = N_NUMPY / (time.perf_counter() - t0)
    kr = kernel.simulate_batch(pn)
    res["numpy_sims_per_s"] = round(np_rate)
    res["numpy_vs_kernel_max_rel_diff_peak_plate"] = float(
        np.max(np.abs(pkp / kr.peak_plate_force - 1)))

    # scipy solve_ivp RK45 with a contact event
    t0 = time.perf_counter()
    for i in range(N_IVP):
        sol = reference.solve_contact(p["mass"][i], p["stiffness"][i], p["damping"][i],
                                      p["impact_velocity"],
                                      surface=(p["surface_mass"], p["surface_stiffness"],
                                               p["surface_damping"]),
                                      duration=DURATION, method="RK45", rtol=1e-8, atol=1e-12)
    ivp_rate = N_IVP / (time.perf_counter() - t0)
    res["solve_ivp_rk45_sims_per_s"] = round(ivp_rate, 2)
    res["solve_ivp_rk45_rtol"] = 1e-8
    res["solve_ivp_rk45_nfev_last"] = sol.nfev

    for coupling in ("monolithic", "staggered"):
        r = res[coupling]["kernel_sims_per_s"]
        rf = res[coupling]["kernel_full_length_sims_per_s"]
        res[coupling]["ratio_to_numpy"] = round(r / np_rate, 1)
        # the same work (all 3000 steps, no early termination) in both
        res[coupling]["ratio_to_numpy_full_length"] = round(rf / np_rate, 1)
        res[coupling]["ratio_to_solve_ivp"] = round(r / ivp_rate)
        res[coupling]["meets_200k_target"] = r >= 200_000
    res["memory_1e6"] = memory_1e6()
    res["load_average_1min_after"] = round(os.getloadavg()[0], 2)
    return res

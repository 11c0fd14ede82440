"""Batched contact-model kernel: many parameter sets at once, no histories (numba).

Same definitions as :func:`pipeline.model.simulate.simulate` (read its module docstring
for the conventions, the damper rule, the couplings and what is reported) -- the tests
check agreement to round-off. Per parameter set it returns the peak child force, the peak
plate (sensor) force, their times, the first contact phase's duration and, with
``sample_times``, the plate force at those times (relative to first contact) and the
residual sum of squares against a measured curve.

Layout: parameter sets are split in chunks (``chunk`` sets, ``prange`` over chunks); for
each chunk the time loop is outside and the loop over the chunk's sets inside, over
contiguous float64 arrays, with the contact state chosen by selects rather than branches.
Per-set constants (Newmark effective masses and their inverses for every contact state)
are computed once per chunk. Memory is O(n_sets) (a few dozen float64 per set), never
O(n_sets * n_steps).

Two compiled kernels serve every combination through run-time flags: ``_run_fast`` (one-
body child, Kelvin-Voigt contact, no sensor: linear or bilinear, rigid or SDOF surface,
both couplings and dampers), whose per-step loops over the chunk are straight-line code
that LLVM vectorises (rare events -- a step to recompute, the start or end of the contact
phase -- are flagged and handled in a scalar loop only at the steps where they occur);
and ``_run`` (everything, including Hunt-Crossley, the sensor and the two-body child).
Both are tested against :func:`pipeline.model.simulate.simulate` and against each other.
The fast path's helpers use ``fastmath={"contract"}`` (fused multiply-add only: changes
round-off, not results beyond it).

Sampling: ``sample_times`` need not lie on the step grid; the plate force is interpolated
linearly between the two neighbouring steps. The interpolation error is at most
``dt^2 / 8 * max|F''|``; for a 370 Hz plate at dt = 1e-5 s that is
``(2 pi 370 dt)^2 / 8 = 6.8e-5`` of the force amplitude. Times before 0 (before contact)
give 0 (the tared plate is at rest).

Early termination (``early_exit=True``, default): a chunk stops stepping when, for every
set in it, no output can change any more. Proof, per set, at a step start ``t_i`` with the
bodies separated (contact law says no contact) and a one-body child:

1. Without contact the child is in free fall, which Newmark integrates exactly:
   ``x_c(t) = x_c + v_c s + g s^2 / 2`` (convex in s), so over the remaining time
   ``tau`` its largest value is at an end point: ``max(x_c, x_c + v_c tau + g tau^2/2)``.
2. The free surface's discrete energy ``E = (k_f x_f^2 + m_f v_f^2)/2`` does not increase
   under Newmark average acceleration (the trapezoidal rule: ``E_1 - E_0 =
   -dt c_f v_mid^2 <= 0``), so ``|x_f| <= sqrt(2E/k_f)`` and, by Cauchy-Schwarz, the
   plate force ``|k_f x_f + c_f v_f| <= sqrt((k_f + c_f^2/m_f) 2E)`` for all later steps.
3. If ``max x_c + sqrt(2E/k_f) < 0`` the compression stays negative, so (by induction)
   the bodies never touch again, the child force stays 0 and the plate stays free; if
   also the plate bound is below the recorded plate peak and the child peak is >= 0,
   neither peak nor its time can change; the contact phase already ended (or never
   began); and if every sample time has been passed the samples and RSS are final.
The bounds carry a relative margin of 1e-9 against round-off. It is not used with the
sensor filter or the two-body child (their extra states are not bounded here). The tests
check that results equal the full-length run exactly.
"""

from __future__ import annotations

import contextlib
import math
import threading
from dataclasses import dataclass
from typing import Any, Iterator, Mapping

import llvmlite.binding as _llvm
import numpy as np
from numba import get_num_threads, njit, prange, set_num_threads

from ..errors import ModelError
from . import newmark
from .simulate import check_options, n_steps_for

#: The one lock around the kernel: numba's parallel regions (workqueue layer) and the
#: thread-local thread count are not safe to enter from two Python threads at once (dask
#: workers with several threads, in-process clusters). Every call of the jitted loops
#: goes through :func:`simulate_batch`, which holds it.
_LOCK = threading.Lock()
_COMPILE_OPTIONS_SET = False


def _set_compile_options() -> None:
    """LLVM options for the kernel's loops, set once, just before its first compilation.

    The fast path's vector loops read ~25 and write ~20 arrays; LLVM's default limit of 8
    run-time pointer-overlap checks would keep them scalar (checks run once per loop).
    They are process-wide LLVM options, so they are set only when this kernel is about to
    be compiled (or loaded from numba's cache), never merely because the module was
    imported. Called under :data:`_LOCK`.
    """
    global _COMPILE_OPTIONS_SET
    if _COMPILE_OPTIONS_SET:
        return
    _llvm.set_option("pipeline", "-runtime-memory-check-threshold=2048")
    _llvm.set_option("pipeline", "-vectorize-memory-check-threshold=2048")
    _COMPILE_OPTIONS_SET = True

#: Parameter names and defaults (None: required). Units: kg, N/m, N*s/m, m/s, m, Hz.
PARAMS: dict[str, float | None] = {
    "mass": None, "stiffness": None, "damping": None, "impact_velocity": None,
    "surface_mass": None, "surface_stiffness": None, "surface_damping": None,
    "x_bl": math.inf, "v_bl": math.inf, "alpha_k": 1.0, "alpha_c": 1.0,
    "sensor_cutoff_hz": None, "torso_mass": None, "neck_stiffness": None,
    "neck_damping": 0.0, "hc_delta_ref": None, "hc_blend": 1.0,
}

#: Batches with fewer parameter sets than this run on one numba thread. For small batches
#: (a Nelder-Mead point, one differential-evolution generation: a few 256-set chunks) the
#: parallel region's thread-pool wake-up and synchronisation cost (measured ~6-15 ms per
#: call on a loaded 2-core machine) exceeds the simulation itself (~0.3 ms). Results do
#: not depend on it: the chunks are fixed by ``chunk`` alone, never by the thread count.
SERIAL_BELOW = 1024

# Rows of the packed per-set input array.
(_MH, _K1, _C1, _V0, _MF, _KF, _CF, _XBL, _VBL, _AK, _AC, _FC, _MT, _KN, _CN, _HCR,
 _HCS) = range(17)
FIELDS = _FIELDS = ("mass", "stiffness", "damping", "impact_velocity", "surface_mass",
           "surface_stiffness", "surface_damping", "x_bl", "v_bl", "alpha_k", "alpha_c",
           "sensor_cutoff_hz", "torso_mass", "neck_stiffness", "neck_damping", "hc_delta_ref",
           "hc_blend")
# Rows of the fast path's per-chunk constants array.
(_C_IMH, _C_MH, _C_IMF, _C_KF, _C_CF, _C_PE, _C_IP, _C_K1, _C_K2, _C_C1, _C_C2, _C_XBL,
 _C_VBL) = range(13)
# Rows of the packed output array.
_O_PKC, _O_PKP, _O_TPC, _O_TPP, _O_DUR, _O_RSS = range(6)


@dataclass(frozen=True)
class BatchResult:
    """Per-set results (arrays of shape (n_sets,)), SI: N, s.

    ``rss`` is None without ``measured``; ``samples`` (n_sets, n_samples) of plate force
    at ``sample_times`` is None unless ``return_samples=True``.
    """

    peak_child_force: np.ndarray
    peak_plate_force: np.ndarray
    t_peak_child: np.ndarray
    t_peak_plate: np.ndarray
    contact_duration: np.ndarray
    rss: np.ndarray | None = None
    samples: np.ndarray | None = None


@contextlib.contextmanager
def _threads_for(n_sets: int, /) -> Iterator[None]:
    """One numba thread for the block if ``n_sets < SERIAL_BELOW``, else unchanged.

    numba's thread count is thread-local, so this does not affect kernel calls from other
    threads (callers that share a process between threads still serialise their calls).
    The previous count is restored even if the kernel raises.
    """
    if n_sets >= SERIAL_BELOW:
        yield
        return
    old = get_num_threads()
    set_num_threads(1)
    try:
        yield
    finally:
        set_num_threads(old)


@njit(cache=True, inline="always")
def _sel(c, a, b):
    return a if c else b


@njit(cache=True, parallel=True, error_model="numpy")
def _run(par, flags, h, g, n_steps, s_idx, s_a, s_b, measured, out, samples, chunk):
    """The kernel. ``par`` (17, n) packed inputs; ``flags`` int64 array:
    [rigid, monolithic, clip, hunt, two_body, sensor, early_exit, record_samples,
    have_measured]; samples processed at step s_idx[k] as s_a[k]*y_prev + s_b[k]*y."""
    n = par.shape[1]
    rigid = flags[0] != 0
    mono = flags[1] != 0
    clip = flags[2] != 0
    hunt = flags[3] != 0
    two = flags[4] != 0
    sensor = flags[5] != 0
    early = flags[6] != 0
    rec = flags[7] != 0
    have_meas = flags[8] != 0
    n_samp = s_idx.shape[0]
    last_sample_step = s_idx[n_samp - 1] if n_samp > 0 else 0
    meas_rows = measured.shape[0]
    bnm = 0.25 * h * h       # beta dt^2
    gnm = 0.5 * h            # gamma dt
    bp = 0.25 * h * h        # (1/2 - beta) dt^2
    gp = 0.5 * h             # (1 - gamma) dt
    t_end = n_steps * h
    n_chunks = (n + chunk - 1) // chunk
    for ic in prange(n_chunks):
        j0 = ic * chunk
        nc = min(chunk, n - j0)
        # ---- per-set constants
        mh = np.empty(nc); imh = np.empty(nc); mt = np.empty(nc); imt = np.empty(nc)
        kn = np.empty(nc); cn = np.empty(nc); imf = np.empty(nc); kf = np.empty(nc)
        cf = np.empty(nc); mf = np.empty(nc); k1 = np.empty(nc); c1 = np.empty(nc)
        k2 = np.empty(nc); c2 = np.empty(nc); xbl = np.empty(nc); vbl = np.empty(nc)
        ihr = np.empty(nc); en = np.empty(nc); iT = np.empty(nc); Pe = np.empty(nc)
        iP = np.empty(nc); pbound = np.empty(nc); hb0 = np.empty(nc); hbs = np.empty(nc)
        ih = np.empty((5, nc)); qf = np.empty((5, nc)); ihs = np.empty((5, nc))
        fb0 = np.empty(nc); fb1 = np.empty(nc); fb2 = np.empty(nc); fa1 = np.empty(nc)
        fa2 = np.empty(nc)
        for jj in range(nc):
            j = j0 + jj
            mh[jj] = par[_MH, j]; imh[jj] = 1.0 / par[_MH, j]
            k1[jj] = par[_K1, j]; c1[jj] = par[_C1, j]
            k2[jj] = par[_AK, j] * par[_K1, j]; c2[jj] = par[_AC, j] * par[_C1, j]
            xbl[jj] = par[_XBL, j]; vbl[jj] = par[_VBL, j]
            ihr[jj] = 1.0 / par[_HCR, j] if hunt else 0.0
            # blended Hunt-Crossley damping factor (1 - s) + s d / d_ref = hb0 + hbs d
            hb0[jj] = 1.0 - par[_HCS, j] if hunt else 1.0
            hbs[jj] = par[_HCS, j] * ihr[jj] if hunt else 0.0
            if two:
                mt[jj] = par[_MT, j]; imt[jj] = 1.0 / par[_MT, j]
                kn[jj] = par[_KN, j]; cn[jj] = par[_CN, j]
                en[jj] = gnm * cn[jj] + bnm * kn[jj]
                iT[jj] = 1.0 / (mt[jj] + en[jj])
            else:
                mt[jj] = 0.0; imt[jj] = 0.0; kn[jj] = 0.0; cn[jj] = 0.0
                en[jj] = 0.0; iT[jj] = 0.0
            if rigid:
                mf[jj] = 0.0; imf[jj] = 0.0; kf[jj] = 0.0; cf[jj] = 0.0
                Pe[jj] = 0.0; iP[jj] = 0.0; pbound[jj] = 0.0
            else:
                mf[jj] = par[_MF, j]; imf[jj] = 1.0 / par[_MF, j]
                kf[jj] = par[_KF, j]; cf[jj] = par[_CF, j]
                Pe[jj] = mf[jj] + gnm * cf[jj] + bnm * kf[jj]
                iP[jj] = 1.0 / Pe[jj]
                pbound[jj] = math.sqrt(kf[jj] + cf[jj] * cf[jj] / mf[jj])
            for m in range(5):
                if m == 0:
                    e = 0.0
                else:
                    kk = k1[jj] if m <= 2 else k2[jj]
                    cc = c1[jj] if (m % 2) == 1 else c2[jj]
                    e = gnm * cc + bnm * kk
                q = 0.0 if rigid else 1.0 / (Pe[jj] + e)
                qf[m, jj] = q
                ih[m, jj] = 1.0 / (mh[jj] + en[jj] + e - en[jj] * en[jj] * iT[jj] - e * e * q)
                ihs[m, jj] = 1.0 / (mh[jj] + en[jj] + e - en[jj] * en[jj] * iT[jj])
            if sensor:
                fc = par[_FC, j]
                if math.isinf(fc):
                    fb0[jj] = 1.0; fb1[jj] = 0.0; fb2[jj] = 0.0; fa1[jj] = 0.0; fa2[jj] = 0.0
                else:
                    K = math.tan(math.pi * fc * h)
                    nrm = 1.0 / (1.0 + math.sqrt(2.0) * K + K * K)
                    fb0[jj] = K * K * nrm; fb1[jj] = 2.0 * K * K * nrm; fb2[jj] = K * K * nrm
                    fa1[jj] = 2.0 * (K * K - 1.0) * nrm
                    fa2[jj] = (1.0 - math.sqrt(2.0) * K + K * K) * nrm
        # ---- state
        xh = np.zeros(nc); vh = np.empty(nc); xt = np.zeros(nc); vt = np.empty(nc)
        xf = np.zeros(nc); vf = np.zeros(nc)
        Pprev = np.zeros(nc)      # load transmitted to the plate at t_{i-1} (staggered)
        yprev = np.zeros(nc)      # sensor output at t_{i-1}
        z1 = np.zeros(nc); z2 = np.zeros(nc)
        pkc = np.full(nc, -np.inf); pkp = np.full(nc, -np.inf)
        tpc = np.zeros(nc); tpp = np.zeros(nc)
        phase = np.zeros(nc, np.int64); tstart = np.zeros(nc); dur = np.zeros(nc)
        fip = np.zeros(nc); dp = np.zeros(nc)
        rss = np.zeros(nc)
        for jj in range(nc):
            vh[jj] = par[_V0, j0 + jj]
            vt[jj] = par[_V0, j0 + jj]
        k_next = 0  # next sample to process
        for i in range(n_steps + 1):
            ti = i * h
            if i > 0 and early and (not sensor) and (not two) and (i % 16 == 0) \
                    and k_next >= n_samp:
                tau = t_end - (i - 1) * h
                all_done = True
                for jj in range(nc):
                    d = xh[jj] - xf[jj]
                    if phase[jj] == 1 or d > 0.0 or pkc[jj] < 0.0:
                        all_done = False
                        break
                    E2 = kf[jj] * xf[jj] * xf[jj] + mf[jj] * vf[jj] * vf[jj]
                    amp = math.sqrt(E2 / kf[jj]) if not rigid else 0.0
                    amp = amp * (1.0 + 1e-9) + 1e-300
                    xend = xh[jj] + vh[jj] * tau + 0.5 * g * tau * tau
                    if not (xh[jj] + amp < 0.0 and xend + amp < 0.0):
                        all_done = False
                        break
                    if pbound[jj] * math.sqrt(E2) * (1.0 + 1e-9) >= pkp[jj]:
                        all_done = False
                        break
                if all_done:
                    break
            record_y = False
            for jj in range(nc):
                # -- contact state and coefficients for the step, from the state at t_{i-1}
                d = xh[jj] - xf[jj]
                dd = vh[jj] - vf[jj]
                kk = _sel(abs(d) > xbl[jj], k2[jj], k1[jj])
                kb = abs(d) > xbl[jj]
                cb = abs(dd) > vbl[jj]
                cc = _sel(cb, c2[jj], c1[jj])
                if hunt:
                    cs = cc * (hb0[jj] + hbs[jj] * max(0.0, d + 0.5 * h * dd))
                    fi = kk * d + cc * (hb0[jj] + hbs[jj] * d) * dd
                else:
                    cs = cc
                    fi = kk * d + cc * dd
                on = _sel(d > 0.0, (fi > 0.0) or (not clip), (d == 0.0) and (dd > 0.0))
                # -- first-contact-phase tracking at index i-1 (the state at t_{i-1}); at
                # i = 0 and i = 1 the state is the same (t_0), processing it twice is a no-op
                iprev = i - 1 if i > 0 else 0
                if phase[jj] == 0:
                    if on:
                        if i == 0:
                            tstart[jj] = 0.0
                        else:
                            frac = _sel(dp[jj] <= 0.0 and d > 0.0, -dp[jj] / (d - dp[jj]), 1.0)
                            tstart[jj] = (iprev - 1 + frac) * h
                        phase[jj] = 1
                elif phase[jj] == 1:
                    if not on:
                        if clip and fip[jj] > 0.0 and fi <= 0.0:
                            frac = fip[jj] / (fip[jj] - fi)
                        elif dp[jj] > 0.0 and d <= 0.0:
                            frac = dp[jj] / (dp[jj] - d)
                        else:
                            frac = 1.0
                        dur[jj] = (iprev - 1 + frac) * h - tstart[jj]
                        phase[jj] = 2
                fip[jj] = fi
                dp[jj] = d
                F0 = _sel(on, kk * d + cs * dd, 0.0)
                # law: k d + c ((1 - s) + s d / d_ref) d_dot = k d + c (hb0 + hbs d) d_dot
                # (Kelvin-Voigt: hb0 = 1, hbs = 0, the factor is exactly 1)
                c_law = cc
                hs = hbs[jj]
                hz = hb0[jj]
                if i == 0:
                    # t_0: outputs at the initial state with the first step's force
                    Fout = _sel(on, kk * d + c_law * (hz + hs * d) * dd, 0.0)
                    Praw = Fout if rigid else 0.0
                    Pprev[jj] = Fout
                else:
                    # effective contact coupling and the selected inverses
                    kon = _sel(on, kk, 0.0)
                    con = _sel(on, cs, 0.0)
                    if hunt:
                        e = gnm * con + bnm * kon
                        q = 0.0 if rigid else 1.0 / (Pe[jj] + e)
                        ihh = 1.0 / (mh[jj] + en[jj] + e - en[jj] * en[jj] * iT[jj] - e * e * q)
                        ihsj = 1.0 / (mh[jj] + en[jj] + e - en[jj] * en[jj] * iT[jj])
                        e0 = 0.0
                        q0 = 0.0 if rigid else iP[jj]
                        ih0 = ih[0, jj]
                        ihs0 = ihs[0, jj]
                        e1 = gnm * cs + bnm * kk
                        q1 = 0.0 if rigid else 1.0 / (Pe[jj] + e1)
                        ih1 = 1.0 / (mh[jj] + en[jj] + e1 - en[jj] * en[jj] * iT[jj] - e1 * e1 * q1)
                    else:
                        mc = _sel(kb, _sel(cb, 4, 3), _sel(cb, 2, 1))
                        m = _sel(on, mc, 0)
                        e = gnm * con + bnm * kon
                        q = qf[m, jj]
                        ihh = ih[m, jj]
                        ihsj = ihs[m, jj]
                        e0 = 0.0
                        q0 = qf[0, jj]
                        ih0 = ih[0, jj]
                        ihs0 = ihs[0, jj]
                        e1 = gnm * cs + bnm * kk
                        q1 = qf[mc, jj]
                        ih1 = ih[mc, jj]
                    xh0 = xh[jj]; vh0 = vh[jj]; xt0 = xt[jj]; vt0 = vt[jj]
                    xf0 = xf[jj]; vf0 = vf[jj]
                    N0 = kn[jj] * (xh0 - xt0) + cn[jj] * (vh0 - vt0)
                    ah0 = g - (F0 + N0) * imh[jj]
                    at0 = g + N0 * imt[jj]
                    xht = xh0 + h * vh0 + bp * ah0
                    vht = vh0 + gp * ah0
                    xtt = xt0 + h * vt0 + bp * at0
                    vtt = vt0 + gp * at0
                    Nt = kn[jj] * (xht - xtt) + cn[jj] * (vht - vtt)
                    rt = mt[jj] * g + Nt
                    if mono:
                        af0 = (F0 - kf[jj] * xf0 - cf[jj] * vf0) * imf[jj]
                        xft = xf0 + h * vf0 + bp * af0
                        vft = vf0 + gp * af0
                        Ft = kon * (xht - xft) + con * (vht - vft)
                        rh = mh[jj] * g - Ft - Nt
                        rf = Ft - kf[jj] * xft - cf[jj] * vft
                        ahn = (rh + en[jj] * iT[jj] * rt + e * q * rf) * ihh
                        atn = (rt + en[jj] * ahn) * iT[jj]
                        afn = (rf + e * ahn) * q
                        xh1 = xht + bnm * ahn; vh1 = vht + gnm * ahn
                        xf1 = xft + bnm * afn; vf1 = vft + gnm * afn
                        d1 = xh1 - xf1
                        F1 = kk * d1 + c_law * (hz + hs * d1) * (vh1 - vf1)
                        contra = _sel(on, (d1 < 0.0) or (clip and F1 < 0.0),
                                      (d1 > 0.0) and ((not clip) or F1 > 0.0))
                        state = on
                        if contra:
                            # recompute the step once with the other contact state
                            state = not on
                            F0r = _sel(state, kk * d + cs * dd, 0.0)
                            kon = _sel(state, kk, 0.0)
                            con = _sel(state, cs, 0.0)
                            e = _sel(state, e1, e0)
                            q = _sel(state, q1, q0)
                            ihh = _sel(state, ih1, ih0)
                            ah0 = g - (F0r + N0) * imh[jj]
                            xht = xh0 + h * vh0 + bp * ah0
                            vht = vh0 + gp * ah0
                            Nt = kn[jj] * (xht - xtt) + cn[jj] * (vht - vtt)
                            rt = mt[jj] * g + Nt
                            af0 = (F0r - kf[jj] * xf0 - cf[jj] * vf0) * imf[jj]
                            xft = xf0 + h * vf0 + bp * af0
                            vft = vf0 + gp * af0
                            Ft = kon * (xht - xft) + con * (vht - vft)
                            rh = mh[jj] * g - Ft - Nt
                            rf = Ft - kf[jj] * xft - cf[jj] * vft
                            ahn = (rh + en[jj] * iT[jj] * rt + e * q * rf) * ihh
                            atn = (rt + en[jj] * ahn) * iT[jj]
                            afn = (rf + e * ahn) * q
                            xh1 = xht + bnm * ahn; vh1 = vht + gnm * ahn
                            xf1 = xft + bnm * afn; vf1 = vft + gnm * afn
                            d1 = xh1 - xf1
                            F1 = kk * d1 + c_law * (hz + hs * d1) * (vh1 - vf1)
                        Fout = _sel(state, F1, 0.0)
                        Praw = Fout if rigid else kf[jj] * xf1 + cf[jj] * vf1
                    else:
                        # staggered: child with the plate's previous state as base motion
                        Ft = kon * (xht - xf0) + con * (vht - vf0)
                        rh = mh[jj] * g - Ft - Nt
                        ahn = (rh + en[jj] * iT[jj] * rt) * ihsj
                        atn = (rt + en[jj] * ahn) * iT[jj]
                        xh1 = xht + bnm * ahn; vh1 = vht + gnm * ahn
                        d1 = xh1 - xf0
                        Fi = _sel(on, kk * d1 + c_law * (hz + hs * d1) * (vh1 - vf0), 0.0)
                        s2 = (xh1 - xf0 > 0.0) and ((not clip) or Fi > 0.0)
                        Pi = _sel(s2, Fi, 0.0)
                        af0 = (Pprev[jj] - kf[jj] * xf0 - cf[jj] * vf0) * imf[jj]
                        xft = xf0 + h * vf0 + bp * af0
                        vft = vf0 + gp * af0
                        afn = (Pi - cf[jj] * vft - kf[jj] * xft) * iP[jj]
                        xf1 = xft + bnm * afn; vf1 = vft + gnm * afn
                        Pprev[jj] = Pi
                        Fout = Fi
                        Praw = Pi if rigid else kf[jj] * xf1 + cf[jj] * vf1
                    xh[jj] = xh1; vh[jj] = vh1
                    xt[jj] = xtt + bnm * atn; vt[jj] = vtt + gnm * atn
                    xf[jj] = xf1; vf[jj] = vf1
                # -- sensor, peaks, samples
                if sensor:
                    y = fb0[jj] * Praw + z1[jj]
                    z1[jj] = fb1[jj] * Praw - fa1[jj] * y + z2[jj]
                    z2[jj] = fb2[jj] * Praw - fa2[jj] * y
                else:
                    y = Praw
                if Fout > pkc[jj]:
                    pkc[jj] = Fout
                    tpc[jj] = ti
                if y > pkp[jj]:
                    pkp[jj] = y
                    tpp[jj] = ti
                kk2 = k_next
                while kk2 < n_samp and s_idx[kk2] == i:
                    val = s_a[kk2] * yprev[jj] + s_b[kk2] * y
                    if rec:
                        samples[j0 + jj, kk2] = val
                    if have_meas:
                        r = val - measured[_sel(meas_rows == 1, 0, j0 + jj), kk2]
                        rss[jj] += r * r
                    kk2 += 1
                yprev[jj] = y
            while k_next < n_samp and s_idx[k_next] == i:
                k_next += 1
        # final contact tracking at t_n (state after the last step), unless stopped early
        for jj in range(nc):
            if phase[jj] == 1:
                d = xh[jj] - xf[jj]
                dd = vh[jj] - vf[jj]
                kk = _sel(abs(d) > xbl[jj], k2[jj], k1[jj])
                cc = _sel(abs(dd) > vbl[jj], c2[jj], c1[jj])
                if hunt:
                    fi = kk * d + cc * (hb0[jj] + hbs[jj] * d) * dd
                else:
                    fi = kk * d + cc * dd
                on = _sel(d > 0.0, (fi > 0.0) or (not clip), (d == 0.0) and (dd > 0.0))
                if not on:
                    if clip and fip[jj] > 0.0 and fi <= 0.0:
                        frac = fip[jj] / (fip[jj] - fi)
                    elif dp[jj] > 0.0 and d <= 0.0:
                        frac = dp[jj] / (dp[jj] - d)
                    else:
                        frac = 1.0
                    dur[jj] = (n_steps - 1 + frac) * h - tstart[jj]
                    phase[jj] = 2
            j = j0 + jj
            out[_O_PKC, j] = pkc[jj]
            out[_O_PKP, j] = pkp[jj]
            out[_O_TPC, j] = tpc[jj]
            out[_O_TPP, j] = tpp[jj]
            out[_O_DUR, j] = _sel(phase[jj] == 0, 0.0, _sel(phase[jj] == 1, np.nan, dur[jj]))
            out[_O_RSS, j] = rss[jj]


# ----------------------------------------------------------------------------- fast path
# The hot loops of the fast path are small separate functions with straight-line bodies
# (both operands loaded before a select, no short-circuit logic, no values live after the
# loop) so that LLVM vectorises them over the chunk's sets.
# Per-set state bits of the fast path (one int8 array, fewer pointers to check):
# the contact state and branches chosen for the next step, contact-phase event, and, for
# the monolithic step just taken, "recompute" and the state it assumed.
_B_ON, _B_KB, _B_CB, _B_EV, _B_REDO, _B_ONP = 1, 2, 4, 8, 16, 32


@njit(cache=True, error_model="numpy", fastmath={"contract"}, inline="always")
def _fp_next_mode(jj, nclip, x_h, v_h, x_f, v_f, CO, phase, st, fis, ds, dds, extra):
    """Contact state and branches for the next step from the new state of set jj; returns
    1 if it starts/ends the first contact phase. ``extra`` bits are or-ed into st."""
    d = x_h - x_f
    dd = v_h - v_f
    kb = abs(d) > CO[_C_XBL, jj]
    cb = abs(dd) > CO[_C_VBL, jj]
    a1 = CO[_C_K1, jj]; a2 = CO[_C_K2, jj]; b1 = CO[_C_C1, jj]; b2 = CO[_C_C2, jj]
    kk = a2 if kb else a1
    cc = b2 if cb else b1
    fi = kk * d + cc * dd
    on = ((d > 0.0) & ((fi > 0.0) | nclip)) | ((d == 0.0) & (dd > 0.0))
    ph = phase[jj]
    ev = ((ph == 0) & on) | ((ph == 1) & (~on))
    st[jj] = np.int8(((_B_ON if on else 0) | (_B_KB if kb else 0) | (_B_CB if cb else 0)
                      | (_B_EV if ev else 0)) | extra)
    fis[jj] = fi
    ds[jj] = d
    dds[jj] = dd
    return 1 if ev else 0


@njit(cache=True, error_model="numpy", fastmath={"contract"})
def _fp_mode(nc, nclip, xh, vh, xf, vf, CO, phase, st, fis, ds, dds):
    """Contact state for the first step (state at t_0); returns the number of events."""
    n_event = 0
    for jj in range(nc):
        n_event += _fp_next_mode(jj, nclip, xh[jj], vh[jj], xf[jj], vf[jj], CO, phase, st, fis,
                                 ds, dds, 0)
    return n_event


@njit(cache=True, error_model="numpy", inline="always")
def _fp_coef(CO, jj, s):
    """(on, k, c) of the step from the state bits s of set jj."""
    a1 = CO[_C_K1, jj]; a2 = CO[_C_K2, jj]; b1 = CO[_C_C1, jj]; b2 = CO[_C_C2, jj]
    kk = a2 if (s & _B_KB) != 0 else a1
    cc = b2 if (s & _B_CB) != 0 else b1
    return (s & _B_ON) != 0, kk, cc


@njit(cache=True, error_model="numpy")
def _fp_peaks(nc, ti, fout, praw, pkc, tpc, pkp, tpp):
    for jj in range(nc):
        fo = fout[jj]
        y = praw[jj]
        pc = pkc[jj]; tc = tpc[jj]; pp = pkp[jj]; tp = tpp[jj]
        up_c = fo > pc
        up_p = y > pp
        pkc[jj] = fo if up_c else pc
        tpc[jj] = ti if up_c else tc
        pkp[jj] = y if up_p else pp
        tpp[jj] = ti if up_p else tp


@njit(cache=True, error_model="numpy", fastmath={"contract"})
def _fp_mono2(nc, h, g, ti, nclip, rigid, xh, vh, xf, vf, xhn, vhn, xfn, vfn, CO, phase, st, dp,
              dds, fis, ds, praw, pkc, tpc, pkp, tpp):
    """One monolithic step for the chunk (mode of step i in st/dp/dds), peaks at t_i (not
    for sets flagged to be recomputed) and the mode of step i+1 (overwrites st/fis/ds/dds).
    Returns (sets to recompute, contact-phase events)."""
    bnm = 0.25 * h * h
    gnm = 0.5 * h
    n_redo = 0
    n_event = 0
    for jj in range(nc):
        on, kk, cc = _fp_coef(CO, jj, st[jj])
        kon = kk if on else 0.0
        con = cc if on else 0.0
        d = dp[jj]; dd = dds[jj]
        F0 = kon * d + con * dd
        xh0 = xh[jj]; vh0 = vh[jj]; xf0 = xf[jj]; vf0 = vf[jj]
        mhj = CO[_C_MH, jj]
        e = gnm * con + bnm * kon
        qv = 1.0 / (CO[_C_PE, jj] + e)
        q = 0.0 if rigid else qv
        ihh = 1.0 / (mhj + e - e * e * q)
        ah0 = g - F0 * CO[_C_IMH, jj]
        xht = xh0 + h * vh0 + bnm * ah0
        vht = vh0 + gnm * ah0
        kfj = CO[_C_KF, jj]; cfj = CO[_C_CF, jj]
        af0 = (F0 - kfj * xf0 - cfj * vf0) * CO[_C_IMF, jj]
        xft = xf0 + h * vf0 + bnm * af0
        vft = vf0 + gnm * af0
        Ft = kon * (xht - xft) + con * (vht - vft)
        rh = mhj * g - Ft
        rf = Ft - kfj * xft - cfj * vft
        ahn = (rh + e * q * rf) * ihh
        afn = (rf + e * ahn) * q
        xh1 = xht + bnm * ahn
        vh1 = vht + gnm * ahn
        xf1 = xft + bnm * afn
        vf1 = vft + gnm * afn
        d1 = xh1 - xf1
        F1 = kk * d1 + cc * (vh1 - vf1)
        c_on = (d1 < 0.0) | ((~nclip) & (F1 < 0.0))
        c_off = (d1 > 0.0) & (nclip | (F1 > 0.0))
        contra = c_on if on else c_off
        n_redo += 1 if contra else 0
        fo = F1 if on else 0.0
        pp = kfj * xf1 + cfj * vf1
        y = fo if rigid else pp
        praw[jj] = y
        pc = pkc[jj]; tc = tpc[jj]; pq = pkp[jj]; tq = tpp[jj]
        up_c = (fo > pc) & (~contra)
        up_p = (y > pq) & (~contra)
        pkc[jj] = fo if up_c else pc
        tpc[jj] = ti if up_c else tc
        pkp[jj] = y if up_p else pq
        tpp[jj] = ti if up_p else tq
        xhn[jj] = xh1; vhn[jj] = vh1; xfn[jj] = xf1; vfn[jj] = vf1
        extra = (_B_REDO if contra else 0) | (_B_ONP if on else 0)
        n_event += _fp_next_mode(jj, nclip, xh1, vh1, xf1, vf1, CO, phase, st, fis, ds, dds,
                                 extra)
    return n_redo, n_event


@njit(cache=True, error_model="numpy", fastmath={"contract"})
def _fp_stag2(nc, h, g, ti, nclip, rigid, xh, vh, xf, vf, CO, phase, st, dp, dds, fis, ds,
              Pprev, praw, pkc, tpc, pkp, tpp):
    """One staggered step (paper I-IX) for the chunk, peaks at t_i, the next mode.
    Returns the number of contact-phase events."""
    bnm = 0.25 * h * h
    gnm = 0.5 * h
    n_event = 0
    for jj in range(nc):
        on, kk, cc = _fp_coef(CO, jj, st[jj])
        kon = kk if on else 0.0
        con = cc if on else 0.0
        d = dp[jj]; dd = dds[jj]
        F0 = kon * d + con * dd
        xh0 = xh[jj]; vh0 = vh[jj]; xf0 = xf[jj]; vf0 = vf[jj]
        mhj = CO[_C_MH, jj]
        ah0 = g - F0 * CO[_C_IMH, jj]
        xht = xh0 + h * vh0 + bnm * ah0
        vht = vh0 + gnm * ah0
        ihh = 1.0 / (mhj + gnm * con + bnm * kon)
        Ft = kon * (xht - xf0) + con * (vht - vf0)
        ahn = (mhj * g - Ft) * ihh
        xh1 = xht + bnm * ahn
        vh1 = vht + gnm * ahn
        d1 = xh1 - xf0
        Fl = kk * d1 + cc * (vh1 - vf0)
        Fi = Fl if on else 0.0
        s2 = (d1 > 0.0) & (nclip | (Fi > 0.0))
        Pi = Fi if s2 else 0.0
        kfj = CO[_C_KF, jj]; cfj = CO[_C_CF, jj]
        af0 = (Pprev[jj] - kfj * xf0 - cfj * vf0) * CO[_C_IMF, jj]
        xft = xf0 + h * vf0 + bnm * af0
        vft = vf0 + gnm * af0
        afn = (Pi - cfj * vft - kfj * xft) * CO[_C_IP, jj]
        xf1 = xft + bnm * afn
        vf1 = vft + gnm * afn
        Pprev[jj] = Pi
        pp = kfj * xf1 + cfj * vf1
        y = Pi if rigid else pp
        praw[jj] = y
        pc = pkc[jj]; tc = tpc[jj]; pq = pkp[jj]; tq = tpp[jj]
        up_c = Fi > pc
        up_p = y > pq
        pkc[jj] = Fi if up_c else pc
        tpc[jj] = ti if up_c else tc
        pkp[jj] = y if up_p else pq
        tpp[jj] = ti if up_p else tq
        xh[jj] = xh1; vh[jj] = vh1; xf[jj] = xf1; vf[jj] = vf1
        n_event += _fp_next_mode(jj, nclip, xh1, vh1, xf1, vf1, CO, phase, st, fis, ds, dds, 0)
    return n_event


@njit(cache=True, error_model="numpy")
def _fp_track(nc, tidx, h, clip, st, phase, tstart, dur, fis, ds, fip, dp):
    """First-contact-phase start/end at step index tidx for the flagged sets (rare)."""
    for jj in range(nc):
        if (st[jj] & _B_EV) == 0:
            continue
        d = ds[jj]
        fi = fis[jj]
        if phase[jj] == 0:
            if tidx == 0:
                tstart[jj] = 0.0
            else:
                frac = -dp[jj] / (d - dp[jj]) if (dp[jj] <= 0.0 and d > 0.0) else 1.0
                tstart[jj] = (tidx - 1 + frac) * h
            phase[jj] = 1
        else:
            if clip and fip[jj] > 0.0 and fi <= 0.0:
                frac = fip[jj] / (fip[jj] - fi)
            elif dp[jj] > 0.0 and d <= 0.0:
                frac = dp[jj] / (dp[jj] - d)
            else:
                frac = 1.0
            dur[jj] = (tidx - 1 + frac) * h - tstart[jj]
            phase[jj] = 2


@njit(cache=True, error_model="numpy")
def _fp_count_bit(nc, st, bit):
    s = 0
    for jj in range(nc):
        s += 1 if (st[jj] & bit) != 0 else 0
    return s


@njit(cache=True, parallel=True, error_model="numpy")
def _run_fast(par, flags, h, g, n_steps, s_idx, s_a, s_b, measured, out, samples, chunk):
    """Fast path for the one-body child, Kelvin-Voigt contact, no sensor (linear or
    bilinear body, rigid or SDOF surface, both couplings, both dampers).

    The same arithmetic as :func:`_run`, arranged so that the loop over a chunk's sets is
    straight-line code (selects only) that LLVM vectorises: rare events (a contact-state
    contradiction that needs the step recomputed, the start/end of the contact phase) are
    flagged in the vector loop and handled in a separate loop only at the steps where some
    set of the chunk has one. ``flags``: [rigid, monolithic, clip, early_exit,
    record_samples, have_measured]."""
    n = par.shape[1]
    rigid = flags[0] != 0
    mono = flags[1] != 0
    clip = flags[2] != 0
    early = flags[3] != 0
    rec = flags[4] != 0
    have_meas = flags[5] != 0
    nclip = not clip
    n_samp = s_idx.shape[0]
    meas_rows = measured.shape[0]
    bnm = 0.25 * h * h
    gnm = 0.5 * h
    bp = 0.25 * h * h
    gp = 0.5 * h
    t_end = n_steps * h
    n_chunks = (n + chunk - 1) // chunk
    for ic in prange(n_chunks):
        j0 = ic * chunk
        nc = min(chunk, n - j0)
        CO = np.empty((13, nc))
        mh = CO[_C_MH]; imh = CO[_C_IMH]; imf = CO[_C_IMF]; kf = CO[_C_KF]; cf = CO[_C_CF]
        k1 = CO[_C_K1]; c1 = CO[_C_C1]; k2 = CO[_C_K2]; c2 = CO[_C_C2]; xbl = CO[_C_XBL]
        vbl = CO[_C_VBL]; iP = CO[_C_IP]; Pe = CO[_C_PE]
        mf = np.empty(nc); pbound = np.empty(nc)
        for jj in range(nc):
            j = j0 + jj
            mh[jj] = par[_MH, j]; imh[jj] = 1.0 / par[_MH, j]
            k1[jj] = par[_K1, j]; c1[jj] = par[_C1, j]
            k2[jj] = par[_AK, j] * par[_K1, j]; c2[jj] = par[_AC, j] * par[_C1, j]
            xbl[jj] = par[_XBL, j]; vbl[jj] = par[_VBL, j]
            if rigid:
                mf[jj] = 0.0; imf[jj] = 0.0; kf[jj] = 0.0; cf[jj] = 0.0
                Pe[jj] = 0.0; iP[jj] = 0.0; pbound[jj] = 0.0
            else:
                mf[jj] = par[_MF, j]; imf[jj] = 1.0 / par[_MF, j]
                kf[jj] = par[_KF, j]; cf[jj] = par[_CF, j]
                Pe[jj] = mf[jj] + gnm * cf[jj] + bnm * kf[jj]
                iP[jj] = 1.0 / Pe[jj]
                pbound[jj] = math.sqrt(kf[jj] + cf[jj] * cf[jj] / mf[jj])
        # state at t_{i-1}, the start-of-step copy for recomputation, per-step values
        xh = np.zeros(nc); vh = np.empty(nc); xf = np.zeros(nc); vf = np.zeros(nc)
        xho = np.zeros(nc); vho = np.zeros(nc); xfo = np.zeros(nc); vfo = np.zeros(nc)
        st = np.zeros(nc, np.int8)
        fout = np.zeros(nc); praw = np.zeros(nc)
        Pprev = np.zeros(nc); yprev = np.zeros(nc)
        pkc = np.full(nc, -np.inf); pkp = np.full(nc, -np.inf)
        tpc = np.zeros(nc); tpp = np.zeros(nc)
        phase = np.zeros(nc, np.int64); tstart = np.zeros(nc); dur = np.zeros(nc)
        fip = np.zeros(nc); dp = np.zeros(nc); fis = np.zeros(nc); ds = np.zeros(nc)
        dds = np.zeros(nc)
        rss = np.zeros(nc)
        for jj in range(nc):
            vh[jj] = par[_V0, j0 + jj]
        k_next = 0
        # t_0: the first step's contact state, and the outputs at the initial state
        n_event = _fp_mode(nc, nclip, xh, vh, xf, vf, CO, phase, st, fis, ds, dds)
        for jj in range(nc):
            on0, kk0, cc0 = _fp_coef(CO, jj, st[jj])
            f0 = (kk0 * ds[jj] + cc0 * dds[jj]) if on0 else 0.0
            fout[jj] = f0
            praw[jj] = f0 if rigid else 0.0
            Pprev[jj] = f0
        _fp_peaks(nc, 0.0, fout, praw, pkc, tpc, pkp, tpp)
        stopped = False
        for i in range(n_steps + 1):
            ti = i * h
            if i > 0:
                if early and (i % 16 == 0) and k_next >= n_samp:
                    tau = t_end - (i - 1) * h
                    all_done = True
                    for jj in range(nc):
                        d = xh[jj] - xf[jj]
                        if phase[jj] == 1 or d > 0.0 or pkc[jj] < 0.0:
                            all_done = False
                            break
                        E2 = kf[jj] * xf[jj] * xf[jj] + mf[jj] * vf[jj] * vf[jj]
                        amp = math.sqrt(E2 / kf[jj]) if not rigid else 0.0
                        amp = amp * (1.0 + 1e-9) + 1e-300
                        xend = xh[jj] + vh[jj] * tau + 0.5 * g * tau * tau
                        if not (xh[jj] + amp < 0.0 and xend + amp < 0.0):
                            all_done = False
                            break
                        if pbound[jj] * math.sqrt(E2) * (1.0 + 1e-9) >= pkp[jj]:
                            all_done = False
                            break
                    if all_done:
                        stopped = True
                        break
                # first-contact-phase tracking at index i-1 (rare: scalar loop)
                if n_event > 0:
                    _fp_track(nc, i - 1, h, clip, st, phase, tstart, dur, fis, ds, fip, dp)
                # (fip, dp) <- state i-1; (fis, ds) receive the state of t_i
                tmp = fip; fip = fis; fis = tmp
                tmp = dp; dp = ds; ds = tmp
                if mono:
                    n_redo, n_event = _fp_mono2(
                        nc, h, g, ti, nclip, rigid, xh, vh, xf, vf, xho, vho, xfo, vfo, CO,
                        phase, st, dp, dds, fis, ds, praw, pkc, tpc, pkp, tpp)
                    if n_redo > 0:
                        # recompute the step once with the other contact state (rare)
                        for jj in range(nc):
                            if (st[jj] & _B_REDO) == 0:
                                continue
                            xh0 = xh[jj]; vh0 = vh[jj]; xf0 = xf[jj]; vf0 = vf[jj]
                            d = xh0 - xf0
                            dd = vh0 - vf0
                            kk = k2[jj] if abs(d) > xbl[jj] else k1[jj]
                            cc = c2[jj] if abs(dd) > vbl[jj] else c1[jj]
                            on = (st[jj] & _B_ONP) == 0
                            kon = kk if on else 0.0
                            con = cc if on else 0.0
                            F0 = kon * d + con * dd
                            e = gnm * con + bnm * kon
                            q = 0.0 if rigid else 1.0 / (Pe[jj] + e)
                            ihh = 1.0 / (mh[jj] + e - e * e * q)
                            ah0 = g - F0 * imh[jj]
                            xht = xh0 + h * vh0 + bp * ah0
                            vht = vh0 + gp * ah0
                            af0 = (F0 - kf[jj] * xf0 - cf[jj] * vf0) * imf[jj]
                            xft = xf0 + h * vf0 + bp * af0
                            vft = vf0 + gp * af0
                            Ft = kon * (xht - xft) + con * (vht - vft)
                            rh = mh[jj] * g - Ft
                            rf = Ft - kf[jj] * xft - cf[jj] * vft
                            ahn = (rh + e * q * rf) * ihh
                            afn = (rf + e * ahn) * q
                            xh1 = xht + bnm * ahn; vh1 = vht + gnm * ahn
                            xf1 = xft + bnm * afn; vf1 = vft + gnm * afn
                            F1 = kk * (xh1 - xf1) + cc * (vh1 - vf1)
                            fo = F1 if on else 0.0
                            y = fo if rigid else kf[jj] * xf1 + cf[jj] * vf1
                            praw[jj] = y
                            if fo > pkc[jj]:
                                pkc[jj] = fo
                                tpc[jj] = ti
                            if y > pkp[jj]:
                                pkp[jj] = y
                                tpp[jj] = ti
                            xho[jj] = xh1; vho[jj] = vh1; xfo[jj] = xf1; vfo[jj] = vf1
                            _fp_next_mode(jj, nclip, xh1, vh1, xf1, vf1, CO, phase, st, fis,
                                          ds, dds, 0)
                        n_event = _fp_count_bit(nc, st, _B_EV)
                    # the new state was written to the spare arrays: swap them in
                    tmp = xh; xh = xho; xho = tmp
                    tmp = vh; vh = vho; vho = tmp
                    tmp = xf; xf = xfo; xfo = tmp
                    tmp = vf; vf = vfo; vfo = tmp
                else:
                    n_event = _fp_stag2(
                        nc, h, g, ti, nclip, rigid, xh, vh, xf, vf, CO, phase, st, dp, dds, fis,
                        ds, Pprev, praw, pkc, tpc, pkp, tpp)
            # samples (only at sample steps)
            if k_next < n_samp and s_idx[k_next] == i:
                for jj in range(nc):
                    kk2 = k_next
                    y = praw[jj]
                    while kk2 < n_samp and s_idx[kk2] == i:
                        val = s_a[kk2] * yprev[jj] + s_b[kk2] * y
                        if rec:
                            samples[j0 + jj, kk2] = val
                        if have_meas:
                            r = val - measured[0 if meas_rows == 1 else j0 + jj, kk2]
                            rss[jj] += r * r
                        kk2 += 1
                while k_next < n_samp and s_idx[k_next] == i:
                    k_next += 1
            tmp = yprev; yprev = praw; praw = tmp
        # contact tracking at t_n (the state after the last step), unless stopped early
        if not stopped and n_event > 0:
            _fp_track(nc, n_steps, h, clip, st, phase, tstart, dur, fis, ds, fip, dp)
        for jj in range(nc):
            j = j0 + jj
            out[_O_PKC, j] = pkc[jj]
            out[_O_PKP, j] = pkp[jj]
            out[_O_TPC, j] = tpc[jj]
            out[_O_TPP, j] = tpp[jj]
            out[_O_DUR, j] = 0.0 if phase[jj] == 0 else (np.nan if phase[jj] == 1 else dur[jj])
            out[_O_RSS, j] = rss[jj]

def pack_params(params: Mapping[str, Any], /, *, rigid: bool, bilinear: bool, hunt: bool,
                two_body: bool, sensor: bool, caller: str = "simulate_batch"
                ) -> tuple[np.ndarray, int]:
    """The parameter sets as the packed ``(len(FIELDS), n_sets)`` array, validated.

    The one reading of the contact models' parameters (names, defaults, what each model
    needs, broadcasting, value ranges), shared by this kernel and the exact sampler
    (:mod:`pipeline.model.exact`), whose rows are :data:`FIELDS` in this order. The sensor
    cutoff is not range-checked here (its upper limit is the kernel's Nyquist frequency).

    Raises
    ------
    TypeError
        For unknown parameter names.
    ModelError
        For a missing parameter (the message names ``caller``), parameters of another
        model, arrays that do not broadcast to one 1-D shape, or an invalid value.
    """
    par, n = _broadcast_params(params, rigid=rigid, bilinear=bilinear, hunt=hunt,
                               two_body=two_body, sensor=sensor, caller=caller)
    _check_values(par, rigid=rigid, hunt=hunt, two_body=two_body)
    return par, n


def _broadcast_params(params: Mapping[str, Any], *, rigid: bool, bilinear: bool, hunt: bool,
                      two_body: bool, sensor: bool, caller: str) -> tuple[np.ndarray, int]:
    unknown = set(params) - set(PARAMS)
    if unknown:
        raise TypeError(f"unknown parameter(s) {sorted(unknown)}; known: {sorted(PARAMS)}")
    needed = {"mass", "stiffness", "damping", "impact_velocity"}
    if not rigid:
        needed |= {"surface_mass", "surface_stiffness", "surface_damping"}
    if hunt:
        needed.add("hc_delta_ref")
    if two_body:
        needed |= {"torso_mass", "neck_stiffness"}
    if sensor:
        needed.add("sensor_cutoff_hz")
    missing = sorted(needed - set(params))
    if missing:
        raise ModelError(f"{caller} needs parameter(s) {missing}", field="params")
    if not bilinear:
        extra = sorted({"x_bl", "v_bl", "alpha_k", "alpha_c"} & set(params))
        if extra:
            raise ModelError(f"parameter(s) {extra} need body='bilinear'", field="params")
    if not hunt and "hc_blend" in params:
        raise ModelError("parameter hc_blend needs contact='hunt_crossley'", field="hc_blend")
    arrays = []
    for name in _FIELDS:
        default = PARAMS[name]
        v = params.get(name, default if default is not None else 0.0)
        arrays.append(np.asarray(v, dtype=float))
    try:
        shape = np.broadcast_shapes(*(a.shape for a in arrays))
    except ValueError:
        raise ModelError("parameter arrays do not broadcast to one shape: "
                         + ", ".join(f"{n}{a.shape}" for n, a in zip(_FIELDS, arrays)),
                         field="params") from None
    if len(shape) > 1:
        raise ModelError(f"parameters must be scalars or 1-D arrays, got shape {shape}",
                         field="params")
    n = shape[0] if shape else 1
    par = np.empty((len(_FIELDS), n))
    for r, a in enumerate(arrays):
        par[r] = a   # a scalar or (1,) broadcasts on assignment
    return par, n


def _check_values(par: np.ndarray, *, rigid: bool, hunt: bool, two_body: bool) -> None:
    def bad(row, cond, what, name):
        x = par[row]
        viol = ~cond(x)
        if np.any(viol):
            i = int(np.argmax(viol))
            raise ModelError(f"{name} must be {what}, got {float(x[i])!r} (set {i})", field=name)
    pos = lambda x: np.isfinite(x) & (x > 0)
    nonneg = lambda x: np.isfinite(x) & (x >= 0)
    bad(_MH, pos, "a positive finite number (kg)", "mass")
    bad(_K1, pos, "a positive finite number (N/m)", "stiffness")
    bad(_C1, nonneg, "a finite number >= 0 (N*s/m)", "damping")
    bad(_V0, np.isfinite, "finite (m/s)", "impact_velocity")
    bad(_XBL, lambda x: x > 0, "> 0 (m, inf allowed)", "x_bl")
    bad(_VBL, lambda x: x > 0, "> 0 (m/s, inf allowed)", "v_bl")
    bad(_AK, pos, "a positive finite number", "alpha_k")
    bad(_AC, nonneg, "a finite number >= 0", "alpha_c")
    if not rigid:
        bad(_MF, pos, "a positive finite number (kg)", "surface_mass")
        bad(_KF, pos, "a positive finite number (N/m)", "surface_stiffness")
        bad(_CF, nonneg, "a finite number >= 0 (N*s/m)", "surface_damping")
    if two_body:
        bad(_MT, pos, "a positive finite number (kg)", "torso_mass")
        bad(_KN, pos, "a positive finite number (N/m)", "neck_stiffness")
        bad(_CN, nonneg, "a finite number >= 0 (N*s/m)", "neck_damping")
    if hunt:
        bad(_HCR, pos, "a positive finite number (m)", "hc_delta_ref")
        bad(_HCS, lambda x: np.isfinite(x) & (x >= 0) & (x <= 1),
            "a finite number in [0, 1] (the Hunt-Crossley blend s)", "hc_blend")


def simulate_batch(params: Mapping[str, Any], /, *, body: str = "linear", surface: str = "plate",
                   coupling: str = "monolithic", dt: float = 1e-5, duration: float = 0.03,
                   sample_times=None, measured=None, return_samples: bool = False,
                   damper: str = "clip", contact: str = "kelvin_voigt", two_body: bool = False,
                   sensor: bool = False, early_exit: bool = True, chunk: int = 256,
                   g: float = 9.81, fast: bool | None = None) -> BatchResult:
    """Simulate every parameter set of ``params`` (conventions of :mod:`.simulate`).

    Parameters
    ----------
    params : mapping of str to scalar or 1-D array
        Broadcast to n_sets. ``mass`` (kg), ``stiffness`` (N/m), ``damping`` (N*s/m),
        ``impact_velocity`` (m/s); with ``surface="plate"`` also ``surface_mass`` (kg),
        ``surface_stiffness`` (N/m), ``surface_damping`` (N*s/m) (any SDOF surface:
        plate or floor); ``body="bilinear"``: ``x_bl`` (m), ``v_bl`` (m/s), ``alpha_k``,
        ``alpha_c`` (``stiffness``/``damping`` are k1/c1); ``sensor=True``:
        ``sensor_cutoff_hz``; ``contact="hunt_crossley"``: ``hc_delta_ref`` (m) and
        optionally ``hc_blend`` (s in [0, 1], default 1: damping
        ``c ((1 - s) + s delta / hc_delta_ref)``; 0 is Kelvin-Voigt);
        ``two_body=True``: ``torso_mass`` (kg), ``neck_stiffness`` (N/m),
        ``neck_damping`` (N*s/m). Unknown names raise TypeError.
    body : {"linear", "bilinear"}
    surface : {"plate", "rigid"}
        "plate" is any SDOF surface given by the surface_* parameters.
    coupling : {"monolithic", "staggered"}
    dt, duration : float
        Step and simulated time after first contact, s.
    sample_times : array, optional
        Times (s, relative to first contact, ascending) at which the plate force is
        sampled (linear interpolation between steps, see the module docstring).
    measured : array, optional
        (n_samples,) or (n_sets, n_samples) measured plate force (N) at ``sample_times``;
        gives ``rss``.
    return_samples : bool
        Also return the sampled plate forces, (n_sets, n_samples).
    damper, contact : str
        As in :func:`pipeline.model.simulate.simulate`.
    two_body, sensor : bool
        Enable the torso behind the head / the sensor low-pass.
    early_exit : bool
        Stop a chunk when provably no output can change (module docstring); results are
        identical either way.
    chunk : int
        Sets per chunk (64-256; larger chunks amortise the per-step loop overhead,
        smaller ones stop earlier when their sets have separated). Batches of fewer than
        :data:`SERIAL_BELOW` sets run on one numba thread (same results, less overhead).
    g : float
        m/s^2.
    fast : bool, optional
        Use the vectorised fast path (one-body, Kelvin-Voigt, no sensor); default: when
        those apply. ``False`` forces the general kernel (same results to round-off).

    Returns
    -------
    BatchResult

    Raises
    ------
    ModelError
        For invalid options, parameters or a time step too large for some set.
    TypeError
        For unknown parameter names.
    """
    check_options(coupling=coupling, damper=damper, contact=contact)
    if body not in ("linear", "bilinear"):
        raise ModelError(f"body must be 'linear' or 'bilinear', got {body!r}", field="body")
    if surface not in ("plate", "rigid"):
        raise ModelError(f"surface must be 'plate' or 'rigid', got {surface!r}", field="surface")
    rigid = surface == "rigid"
    hunt = contact == "hunt_crossley"
    h = newmark.coefficients(dt).dt
    if not (math.isfinite(duration) and duration > 0):
        raise ModelError(f"duration must be a positive number of seconds, got {duration!r}",
                         field="duration")
    chunk = int(chunk)
    if chunk < 1:
        raise ModelError(f"chunk must be >= 1, got {chunk}", field="chunk")
    par, n = pack_params(params, rigid=rigid, bilinear=body == "bilinear", hunt=hunt,
                         two_body=two_body, sensor=sensor)
    kmax = np.where(np.isfinite(par[_XBL]), np.maximum(par[_K1], par[_AK] * par[_K1]), par[_K1])
    f_max = newmark.max_natural_frequency_hz(
        par[_MH], kmax, m_surface=None if rigid else par[_MF],
        k_surface=None if rigid else par[_KF], m_torso=par[_MT] if two_body else None,
        k_neck=par[_KN] if two_body else None)
    newmark.check_dt(h, f_max)
    if sensor:
        newmark.butter2_coefficients(par[_FC], h)
    n_steps = n_steps_for(duration, h)

    # samples: processed at step s_idx as s_a * y[s_idx - 1] + s_b * y[s_idx]
    if sample_times is None:
        if measured is not None or return_samples:
            raise ModelError("measured/return_samples need sample_times", field="sample_times")
        st = np.zeros(0)
    else:
        st = np.asarray(sample_times, float).ravel()
        if st.size == 0 or not np.all(np.isfinite(st)) or np.any(np.diff(st) < 0):
            raise ModelError("sample_times must be a non-empty ascending array of finite "
                             "seconds", field="sample_times")
        if st[-1] > n_steps * h + 1e-12:
            raise ModelError(f"sample_times reach {st[-1]:g} s, beyond the simulated "
                             f"{n_steps * h:g} s", field="sample_times")
    pos = st >= 0
    u = np.where(pos, st / h, 0.0)
    idx = np.floor(u).astype(np.int64)
    w = u - idx
    s_idx = np.where(w > 0, idx + 1, idx)
    s_a = np.where(pos, np.where(w > 0, 1.0 - w, 0.0), 0.0)
    s_b = np.where(pos, np.where(w > 0, w, 1.0), 0.0)
    s_idx = np.minimum(s_idx, n_steps)
    have_meas = measured is not None
    if have_meas:
        meas = np.asarray(measured, float)
        if meas.ndim == 1:
            meas = meas[None, :]
        if meas.ndim != 2 or meas.shape[1] != st.size or meas.shape[0] not in (1, n):
            raise ModelError(f"measured must have shape ({st.size},) or ({n}, {st.size}), got "
                             f"{np.shape(measured)}", field="measured")
        if not np.all(np.isfinite(meas)):
            raise ModelError("measured contains non-finite values", field="measured")
        meas = np.ascontiguousarray(meas)
    else:
        meas = np.zeros((1, max(st.size, 1)))
    samples = np.zeros((n, st.size)) if return_samples else np.zeros((1, 1))
    flags = np.array([rigid, coupling == "monolithic", damper == "clip", hunt, bool(two_body),
                      bool(sensor), bool(early_exit), bool(return_samples), have_meas],
                     dtype=np.int64)
    out = np.empty((6, n))
    if fast is None:
        fast = not (hunt or two_body or sensor)
    if fast:
        if hunt or two_body or sensor:
            raise ModelError("the fast path has no Hunt-Crossley, two-body or sensor",
                             field="fast")
        ffl = np.array([rigid, coupling == "monolithic", damper == "clip", bool(early_exit),
                        bool(return_samples), have_meas], dtype=np.int64)
        run, run_flags = _run_fast, ffl
    else:
        run, run_flags = _run, flags
    with _LOCK:
        _set_compile_options()
        with _threads_for(n):
            run(par, run_flags, h, float(g), n_steps, s_idx.astype(np.int64), s_a, s_b, meas, out,
                samples, chunk)
    return BatchResult(peak_child_force=out[_O_PKC].copy(), peak_plate_force=out[_O_PKP].copy(),
                       t_peak_child=out[_O_TPC].copy(), t_peak_plate=out[_O_TPP].copy(),
                       contact_duration=out[_O_DUR].copy(),
                       rss=out[_O_RSS].copy() if have_meas else None,
                       samples=samples if return_samples else None)

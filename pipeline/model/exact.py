"""Exact sampled plate force of the piecewise-linear contact models (state-transition steps).

Same model definitions as :mod:`pipeline.model.simulate` (read its docstring for the
conventions: displacements positive downward, compression ``delta = x_c - x_f``, the
contact force ``k delta + c delta_dot``, the ``clip`` rule, the bilinear secant law, the
two-body child, the sensor low-pass), but not a time-stepping scheme of them: between
contact events every model here is a *linear* system with constant forcing,
``z' = A_m z + b_m`` (mode ``m``: separated, or in contact on one of the bilinear
branches), whose solution over any interval ``s`` is ``z(t + s) = expm(A_m s) z(t)``
(augmented with a constant state for the forcing). The only approximation left is where
the events (separation, re-contact, the bilinear branch switches) fall; they are located
inside each step from the exact state and its exact derivative at both ends (cubic Hermite
root, then one Newton correction with an exact propagation), so the result is the
converged (dt -> 0) solution of the model to within round-off and event location
(~1e-9 s). Newmark's period error grows through the plate ringing (0.09-0.25 N rms at
dt = 1e-5 s over the paper's ranges, issue 16); here there is none.

* The sensor is the analogue 2nd-order Butterworth low-pass (the limit of the kernel's
  bilinear-transform filter as the step goes to 0), two more linear states fed by the
  plate force.
* The bilinear branches switch when ``|delta|`` crosses ``x_bl`` and ``|delta_dot|``
  crosses ``v_bl`` (the limit of the kernel's previous-step switching).
* Hunt-Crossley contact (``k delta + c ((1 - s) + s delta / delta_ref) delta_dot``) is the
  one nonlinear law: its contact phases are integrated by classical RK4 at
  :data:`RK4_STEP_S` (fourth order, ~1e-10 of the force per step), everything else
  exactly; ``s = 0`` is Kelvin-Voigt and exact.

Steps: a set's sample instants must be evenly spaced (spacing ``D``); the internal step is
``D / M`` with the smallest ``M`` for which the mechanical modes turn by at most
:data:`MAX_TURN` rad per step (events are searched per step). ``expm(A_m h)`` is computed
once per set and mode (scaling and squaring of a Taylor series; the separated mode once per
batch and step when every set has the same plate, torso and sensor: an identification
batch), so a step costs one small matrix-vector product whatever the frequencies (the
sensor's fast poles included).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numba
import numpy as np
from numba import njit, prange

from ..errors import ModelError
from . import kernel

MAX_TURN = 1.0
"""Largest phase (rad) a mechanical mode turns in one internal step: the event search's
resolution (a sign change of an event function inside one step is found from the end
values and slopes, so the step must be short against the oscillations)."""

_BUTTER_ZETA = 1.0 / math.sqrt(2.0)

#: Parameter names (SI) and defaults (None: required): the kernel's, read by its
#: :func:`pipeline.model.kernel.pack_params`; the packed rows are its ``FIELDS`` in order,
#: plus this sampler's own RK4 step.
PARAMS = kernel.PARAMS
_FIELDS = kernel.FIELDS + ("_rk4_step",)
(_MH, _K1, _C1, _V0, _MF, _KF, _CF, _XBL, _VBL, _AK, _AC, _FC, _MT, _KN, _CN, _HCR, _HCS,
 _HRK) = range(18)

RK4_STEP_S = 1e-5
"""Largest classical Runge-Kutta step (s) of a Hunt-Crossley contact phase (the one
nonlinear law; every other phase is propagated exactly). Fourth order: at 1e-5 s the
fastest mechanical mode (<= ~2.5 kHz rad/s) turns 0.025 rad per step, a local error
~1e-10 of the force; with a sensor the step is also kept below 0.05 / its pole."""


# --------------------------------------------------------------------------- numerics
@njit(cache=True)
def _balance(A, B, d):
    """``B = D^-1 A D`` with ``D = diag(d)`` (powers of two, Osborne's sweeps), and the
    infinity norm of B."""
    n = A.shape[0]
    for i in range(n):
        d[i] = 1.0
        for j in range(n):
            B[i, j] = A[i, j]
    for _ in range(4):
        for i in range(n):
            c = 0.0
            r = 0.0
            for j in range(n):
                if j != i:
                    c += abs(B[j, i])
                    r += abs(B[i, j])
            if c == 0.0 or r == 0.0:
                continue
            f = 2.0 ** round(0.5 * math.log2(r / c))
            if f != 1.0:
                d[i] *= f
                for j in range(n):
                    B[j, i] *= f
                    B[i, j] /= f
    nrm = 0.0
    for i in range(n):
        r = 0.0
        for j in range(n):
            r += abs(B[i, j])
        nrm = max(nrm, r)
    return nrm


@njit(cache=True)
def _expm(B, d, nrm, t, out, tmp, term):
    """``out = expm(A t)`` for ``A = D B D^-1`` (``B, d, nrm`` from :func:`_balance`).

    Scaling and squaring of a Taylor series on the balanced B (``||B t / 2^s|| <= 0.5``,
    terms to 1e-18, at most 18: truncation below 1e-22), then ``D expm(B t) D^-1``. The
    balancing matters: the states mix metres, m/s and N, so the raw norm is ~w^2 t and
    would need a dozen squarings."""
    n = B.shape[0]
    s = 0
    if nrm * abs(t) > 0.5:
        s = int(math.ceil(math.log2(nrm * abs(t) / 0.5)))
    sc = t / (2.0 ** s)
    for i in range(n):
        for j in range(n):
            out[i, j] = 1.0 if i == j else 0.0
            term[i, j] = out[i, j]
    for q in range(1, 19):
        for i in range(n):
            for j in range(n):
                acc = 0.0
                for l in range(n):
                    acc += term[i, l] * B[l, j]
                tmp[i, j] = acc * sc / q
        small = 0.0
        for i in range(n):
            for j in range(n):
                term[i, j] = tmp[i, j]
                out[i, j] += tmp[i, j]
                small = max(small, abs(tmp[i, j]))
        if small < 1e-18:
            break
    for _ in range(s):
        for i in range(n):
            for j in range(n):
                acc = 0.0
                for l in range(n):
                    acc += out[i, l] * out[l, j]
                tmp[i, j] = acc
        for i in range(n):
            for j in range(n):
                out[i, j] = tmp[i, j]
    for i in range(n):
        for j in range(n):
            out[i, j] *= d[i] / d[j]


@njit(cache=True)
def _expv(B, d, nrm, z, t, out, y, term):
    """``out = expm(A t) z`` for ``A = D B D^-1``: a Taylor series on the vector in pieces
    with ``||B|| t_piece <= 0.5`` (terms to 1e-17 of the vector; no matrix products)."""
    n = z.shape[0]
    p = max(1, int(math.ceil(nrm * t / 0.5)))
    hs = t / p
    for i in range(n):
        y[i] = z[i] / d[i]
    for _ in range(p):
        for i in range(n):
            term[i] = y[i]
            out[i] = y[i]
        ref = 0.0
        for i in range(n):
            ref = max(ref, abs(y[i]))
        for q in range(1, 30):
            big = 0.0
            for i in range(n):
                acc = 0.0
                for j in range(n):
                    acc += B[i, j] * term[j]
                out[i] += 0.0  # placeholder to keep the loop shape simple
                y[i] = acc * hs / q
                big = max(big, abs(y[i]))
            for i in range(n):
                term[i] = y[i]
                out[i] += y[i]
            if big <= 1e-17 * ref:
                break
        for i in range(n):
            y[i] = out[i]
    for i in range(n):
        out[i] = y[i] * d[i]


@njit(cache=True)
def _propagate(B, d, nrm, z, t, out, P, tmp, term, y, v):
    """``out = expm(A t) z``: the vector series (:func:`_expv`), or where it would need many
    pieces (a stiff mode: a fast sensor pole) the matrix by squaring times z."""
    if nrm * t > 8.0:
        _expm(B, d, nrm, t, P, tmp, term)
        _matvec(P, z, out)
    else:
        _expv(B, d, nrm, z, t, out, y, v)


@njit(cache=True, inline="always")
def _matvec(P, z, out):
    n = z.shape[0]
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += P[i, j] * z[j]
        out[i] = acc


@njit(cache=True, inline="always")
def _dot(w, z):
    acc = 0.0
    for i in range(z.shape[0]):
        acc += w[i] * z[i]
    return acc


@njit(cache=True)
def _hermite_root(g0, d0, g1, d1, h, start_sign):
    """Earliest s in (0, h] where the cubic Hermite interpolant of (g0, d0) -> (g1, d1)
    changes sign from ``start_sign`` (-1 or 1); -1.0 if none."""
    # p(u) = a + b u + c u^2 + e u^3, u = s / h
    a = g0
    b = d0 * h
    c = 3.0 * (g1 - g0) - (2.0 * d0 + d1) * h
    e = 2.0 * (g0 - g1) + (d0 + d1) * h
    n = 16
    prev = 0.0
    for i in range(1, n + 1):
        u = i / n
        p = a + u * (b + u * (c + u * e))
        if p * start_sign <= 0.0:
            lo, hi = prev, u
            for _ in range(40):  # bisection on the cubic (cheap, exact sign logic)
                mid = 0.5 * (lo + hi)
                pm = a + mid * (b + mid * (c + mid * e))
                if pm * start_sign <= 0.0:
                    hi = mid
                else:
                    lo = mid
            return hi * h
        prev = u
    return -1.0


# --------------------------------------------------------------------------- one set
@njit(cache=True)
def _system(A, row, on, kb, cb, rigid, two_body, sensor, g, ix):
    """Fill the augmented system matrix of mode (on, kb, cb) for parameter row ``row``."""
    n = A.shape[0]
    for i in range(n):
        for j in range(n):
            A[i, j] = 0.0
    ih, it, jf, js, jc = ix[0], ix[1], ix[2], ix[3], n - 1
    mh = row[_MH]
    k = row[_K1] * (row[_AK] if kb else 1.0)
    c = row[_C1] * (row[_AC] if cb else 1.0) * (1.0 - row[_HCS])  # HC: the linear part
    if not on:
        k = 0.0
        c = 0.0
    A[ih, ih + 1] = 1.0
    A[ih + 1, jc] = g
    # contact force F = k (x_h - x_f) + c (v_h - v_f) on the head (-) and the plate (+)
    A[ih + 1, ih] -= k / mh
    A[ih + 1, ih + 1] -= c / mh
    if not rigid:
        A[ih + 1, jf] += k / mh
        A[ih + 1, jf + 1] += c / mh
        mf = row[_MF]
        A[jf, jf + 1] = 1.0
        A[jf + 1, ih] += k / mf
        A[jf + 1, ih + 1] += c / mf
        A[jf + 1, jf] -= (k + row[_KF]) / mf
        A[jf + 1, jf + 1] -= (c + row[_CF]) / mf
    if two_body:
        mt, kn, cn = row[_MT], row[_KN], row[_CN]
        A[it, it + 1] = 1.0
        A[it + 1, jc] = g
        A[ih + 1, ih] -= kn / mh
        A[ih + 1, ih + 1] -= cn / mh
        A[ih + 1, it] += kn / mh
        A[ih + 1, it + 1] += cn / mh
        A[it + 1, it] -= kn / mt
        A[it + 1, it + 1] -= cn / mt
        A[it + 1, ih] += kn / mt
        A[it + 1, ih + 1] += cn / mt
    if sensor and math.isfinite(row[_FC]):
        w = 2.0 * math.pi * row[_FC]
        A[js, js + 1] = 1.0
        A[js + 1, js] -= w * w
        A[js + 1, js + 1] -= 2.0 * _BUTTER_ZETA * w
        # input: the plate force (rigid: the contact force)
        if rigid:
            A[js + 1, ih] += w * w * k
            A[js + 1, ih + 1] += w * w * c
        else:
            A[js + 1, jf] += w * w * row[_KF]
            A[js + 1, jf + 1] += w * w * row[_CF]


@njit(cache=True, inline="always")
def _rel(z, rigid, ix):
    if rigid:
        return z[ix[0]], z[ix[0] + 1]
    return z[ix[0]] - z[ix[2]], z[ix[0] + 1] - z[ix[2] + 1]


@njit(cache=True)
def _plate_force(z, row, mode, kb, cb, rigid, sensor, ix, wl, wh):
    """The (sensor's) plate force of the state in ``mode`` (rigid ground: the contact's)."""
    if sensor and math.isfinite(row[_FC]):
        return z[ix[3]]
    if rigid:
        if mode == 0:
            return 0.0
        if mode == 5:
            return _dot(wh, z)
        _law_row(wl, row, kb, cb, rigid, ix)
        d, dd = _rel(z, rigid, ix)
        return _dot(wl, z) + _hc_q(row, cb) * d * dd
    return row[_KF] * z[ix[2]] + row[_CF] * z[ix[2] + 1]


@njit(cache=True)
def _law_row(w, row, kb, cb, rigid, ix):
    """``w . z`` = the contact law's force on branch (kb, cb) (the row is overwritten)."""
    for j in range(w.shape[0]):
        w[j] = 0.0
    k = row[_K1] * (row[_AK] if kb else 1.0)
    c = row[_C1] * (row[_AC] if cb else 1.0) * (1.0 - row[_HCS])  # HC: the linear part
    ih, jf = ix[0], ix[2]
    w[ih] = k
    w[ih + 1] = c
    if not rigid:
        w[jf] = -k
        w[jf + 1] = -c


@njit(cache=True)
def _held_row(w, row, rigid, two_body, g, ix):
    """``w . z`` = the contact force that holds the compression rate constant (the
    Filippov sliding force on the damping break): ``mu (g + F_neck/m_h + P/m_f)``."""
    n = w.shape[0]
    for j in range(n):
        w[j] = 0.0
    ih, it, jf = ix[0], ix[1], ix[2]
    mh = row[_MH]
    inv = 1.0 / mh + (0.0 if rigid else 1.0 / row[_MF])
    mu = 1.0 / inv
    w[n - 1] = mu * g
    if two_body:
        kn, cn = row[_KN], row[_CN]
        w[it] += mu * kn / mh
        w[it + 1] += mu * cn / mh
        w[ih] -= mu * kn / mh
        w[ih + 1] -= mu * cn / mh
    if not rigid:
        w[jf] += mu * row[_KF] / row[_MF]
        w[jf + 1] += mu * row[_CF] / row[_MF]


@njit(cache=True)
def _slide_system(A, row, rigid, two_body, sensor, g, ix, wh):
    """The sliding mode on ``|delta_dot| = v_bl``: the free system plus the holding force."""
    _system(A, row, False, False, False, rigid, two_body, sensor, g, ix)
    _held_row(wh, row, rigid, two_body, g, ix)
    n = A.shape[0]
    ih, jf, js = ix[0], ix[2], ix[3]
    for j in range(n):
        A[ih + 1, j] -= wh[j] / row[_MH]
        if not rigid:
            A[jf + 1, j] += wh[j] / row[_MF]
        elif sensor and math.isfinite(row[_FC]):
            w = 2.0 * math.pi * row[_FC]
            A[js + 1, j] += w * w * wh[j]


@njit(cache=True)
def _events(W, WC, act, row, mode, kb, cb, rigid, clip, two_body, g, ix):
    """Event functions of the mode (value = W[e] . z + WC[e], rows ``act[e] = 1``).

    0: the contact's state: in contact the force (or, under 'paper', the compression)
       falling to 0; separated the compression rising through 0; sliding the holding force
       falling to 0.
    1: separated and compressed (under 'clip'): the law's force rising through 0;
       sliding: the holding force rising to the law's force (the contact holds again).
    2: the stiffness break ``delta = x_bl``; 3, 4: the damping breaks ``delta_dot = +-v_bl``
       (not while sliding on one).
    """
    n = W.shape[1]
    for i in range(5):
        act[i] = 0
        WC[i] = 0.0
        for j in range(n):
            W[i, j] = 0.0
    ih, jf = ix[0], ix[2]
    if mode == 5:
        _held_row(W[0], row, rigid, two_body, g, ix)
        act[0] = 1
        _held_row(W[1], row, rigid, two_body, g, ix)
        _law_row(W[4], row, kb, False, rigid, ix)
        for j in range(n):
            W[1, j] -= W[4, j]
            W[4, j] = 0.0
        act[1] = 1
    elif mode > 0:
        if clip:
            _law_row(W[0], row, kb, cb, rigid, ix)
        else:
            W[0, ih] = 1.0
            if not rigid:
                W[0, jf] = -1.0
        act[0] = 1
    else:
        W[0, ih] = 1.0
        if not rigid:
            W[0, jf] = -1.0
        act[0] = 1
        if clip:
            _law_row(W[1], row, kb, cb, rigid, ix)
            act[1] = 1
    if math.isfinite(row[_XBL]):
        W[2, ih] = 1.0
        if not rigid:
            W[2, jf] = -1.0
        WC[2] = -row[_XBL]
        act[2] = 1
    if math.isfinite(row[_VBL]) and mode != 5:
        for e, sgn in ((3, 1.0), (4, -1.0)):
            W[e, ih + 1] = 1.0
            if not rigid:
                W[e, jf + 1] = -1.0
            WC[e] = -sgn * row[_VBL]
            act[e] = 1


@njit(cache=True, inline="always")
def _value(w, wc, z):
    return _dot(w, z) + wc


@njit(cache=True, inline="always")
def _contact_mode(kb, cb):
    """The mode index of contact on the branch (kb, cb): 1-4 (0 separated, 5 sliding)."""
    return 1 + (1 if kb else 0) + (2 if cb else 0)


@njit(cache=True)
def _settle(z, row, on, kb, cb, rigid, clip, two_body, g, ix, wl, wh, on_break):
    """The contact mode consistent with the state after an event (the branch flags are
    kept by their own events): 0 separated, 1-4 in contact on (kb, cb), 5 sliding on the
    damping break. ``on_break``: the event was a damping break (the state is on it)."""
    d, dd = _rel(z, rigid, ix)
    _law_row(wl, row, kb, cb, rigid, ix)
    f = _dot(wl, z) + _hc_q(row, cb) * d * dd
    tol = 1e-9 * (abs(row[_K1] * d) + abs(row[_C1] * dd)) + 1e-12
    if clip:
        contact = d > -1e-15 and f > -tol if on else (d > 0.0 and f > tol)
    else:
        contact = d > 0.0 or (d > -1e-15 and dd > 0.0)
    if clip and math.isfinite(row[_VBL]) and row[_AC] > 1.0 and d > 0.0 and row[_HCS] == 0.0:
        # on the damping break with the high-damping side tensile: Filippov sliding if
        # the holding force lies between 0 and the low-damping side's force
        if on_break:
            _held_row(wh, row, rigid, two_body, g, ix)
            fh = _dot(wh, z)
            _law_row(wl, row, kb, False, rigid, ix)
            f1 = _dot(wl, z)
            _law_row(wl, row, kb, True, rigid, ix)
            f2 = _dot(wl, z)
            if f2 < 0.0 and 0.0 < fh < f1:
                return 5
    if not contact:
        return 0
    return _contact_mode(kb, cb)


@njit(cache=True)
def _ensure(mode, A, Phi, have, row, rigid, two_body, sensor, g, ix, h, tmp, term, wh,
            Bm, dm, nrmv):
    if have[mode] == 0:
        if mode == 5:
            _slide_system(A[mode], row, rigid, two_body, sensor, g, ix, wh)
        else:
            kb = mode in (2, 4)
            cb = mode in (3, 4)
            _system(A[mode], row, mode > 0, kb, cb, rigid, two_body, sensor, g, ix)
        nrmv[mode] = _balance(A[mode], Bm[mode], dm[mode])
        _expm(Bm[mode], dm[mode], nrmv[mode], h, Phi[mode], tmp, term)
        have[mode] = 1


@njit(cache=True, inline="always")
def _hc_q(row, cb):
    """Coefficient q of the Hunt-Crossley law's nonlinear force ``q delta delta_dot``."""
    if row[_HCS] == 0.0:
        return 0.0
    return row[_C1] * (row[_AC] if cb else 1.0) * row[_HCS] / row[_HCR]


@njit(cache=True)
def _rhs(Am, z, out, q, row, rigid, sensor, ix):
    """``out = z'`` of a contact mode: the linear system plus the nonlinear force."""
    _matvec(Am, z, out)
    if q != 0.0:
        d, dd = _rel(z, rigid, ix)
        N = q * d * dd
        out[ix[0] + 1] -= N / row[_MH]
        if not rigid:
            out[ix[2] + 1] += N / row[_MF]
        elif sensor and math.isfinite(row[_FC]):
            w = 2.0 * math.pi * row[_FC]
            out[ix[3] + 1] += w * w * N


@njit(cache=True)
def _rk4(Am, z, tau, out, q, row, rigid, sensor, ix, k1, k2, k3, k4, y):
    """Classical RK4 over ``tau`` in steps of at most the set's RK4 step."""
    n = z.shape[0]
    R = max(1, int(math.ceil(tau / row[_HRK] - 1e-9)))
    hs = tau / R
    for i in range(n):
        out[i] = z[i]
    for _ in range(R):
        _rhs(Am, out, k1, q, row, rigid, sensor, ix)
        for i in range(n):
            y[i] = out[i] + 0.5 * hs * k1[i]
        _rhs(Am, y, k2, q, row, rigid, sensor, ix)
        for i in range(n):
            y[i] = out[i] + 0.5 * hs * k2[i]
        _rhs(Am, y, k3, q, row, rigid, sensor, ix)
        for i in range(n):
            y[i] = out[i] + hs * k3[i]
        _rhs(Am, y, k4, q, row, rigid, sensor, ix)
        for i in range(n):
            out[i] += hs / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit(cache=True, inline="always")
def _law_extra(z, dz, q, rigid, ix):
    """The nonlinear force ``q delta delta_dot`` and its rate, at z with derivative dz."""
    if q == 0.0:
        return 0.0, 0.0
    d, dd = _rel(z, rigid, ix)
    ddd = dz[ix[0] + 1] - (0.0 if rigid else dz[ix[2] + 1])
    return q * d * dd, q * (dd * dd + d * ddd)


@njit(cache=True)
def _one(row_in, rigid, two_body, sensor, clip, g, t_first, D, K, M, meas, have_meas,
         samples, rec, ix, n, ws, u0, sA, sB, sd, snrm, sPhi, stop):
    """Sample one parameter set; returns the RSS against ``meas`` (inf if not finite; the
    partial sum, a lower bound, as soon as it exceeds ``stop``).

    ``ws``: the scratch arrays (:func:`_work`, reset here); ``u0 >= 0``: the separated
    mode's system, balancing and step matrix are ``sA[u0], sB[u0], sd[u0], snrm[u0],
    sPhi[u0]`` (:func:`_separated`), else they are made here when first needed."""
    (z, z1, dz0, dz1, ze, A, Phi, have, Bm, dm, nrmv, v1, v2, P, tmp, term, W, WA, WC, act,
     wl, wh, k1, k2, k3, k4, yw, rowc, gc, dc) = ws
    for i in range(rowc.shape[0]):  # the set's parameters, contiguous
        rowc[i] = row_in[i]
    row = rowc
    for i in range(n):  # (the rest is written before it is read)
        z[i] = 0.0
    for i in range(6):
        have[i] = 0
    z[ix[0] + 1] = row[_V0]
    if two_body:
        z[ix[1] + 1] = row[_V0]
    z[n - 1] = 1.0
    if u0 >= 0:  # the separated mode, shared by the batch (the same system and step)
        A[0] = sA[u0]
        Bm[0] = sB[u0]
        dm[0] = sd[u0]
        nrmv[0] = snrm[u0]
        Phi[0] = sPhi[u0]
        have[0] = 1
    h = D / M
    kb = False
    cb = abs(row[_V0]) > row[_VBL]
    mode = _contact_mode(kb, cb)          # first contact: closing at delta = 0
    ev_key = -1
    fresh = True
    cached = False  # gc, dc: the event functions' values and rates at the step's start
    rss = 0.0
    k0 = 0
    while k0 < K and t_first + k0 * D < 0.0:  # before contact: the tared plate at rest
        if rec:
            samples[k0] = 0.0
        if have_meas:
            rss += meas[k0] * meas[k0]
        k0 += 1
    if k0 == K:
        return rss
    t_target = t_first + k0 * D
    J = int(math.floor(t_target / h + 1e-9))
    tau0 = max(t_target - J * h, 0.0)
    # the march: a partial step tau0, J steps of h to the first sample, then M per sample
    total = J + (K - k0 - 1) * M
    step = -1
    while step < total:
        if have[mode] == 0:  # (the check outside the call: a call costs ~0.1 us)
            _ensure(mode, A, Phi, have, row, rigid, two_body, sensor, g, ix, h, tmp, term,
                    wh, Bm, dm, nrmv)
        left = tau0 if step < 0 else h
        full = step >= 0
        n_ev = 0
        while left > 0.0:
            n_ev += 1
            q_law = _hc_q(row, cb)
            q = q_law if 1 <= mode <= 4 else 0.0   # the nonlinear force acts in contact
            if q != 0.0:
                _rk4(A[mode], z, left, z1, q, row, rigid, sensor, ix, k1, k2, k3, k4, yw)
            elif full and left == h:
                _matvec(Phi[mode], z, z1)
            else:
                _propagate(Bm[mode], dm[mode], nrmv[mode], z, left, z1, P, tmp, term, v1, v2)
            if n_ev > 64:  # a pathological chatter: accept the rest of the step
                for i in range(n):
                    z[i] = z1[i]
                cached = False
                break
            key = mode * 4 + (2 if kb else 0) + (1 if cb else 0)
            if ev_key != key:  # the event functions of this mode and branch
                cached = False
                _events(W, WC, act, row, mode, kb, cb, rigid, clip, two_body, g, ix)
                ev_key = key
                for e in range(5):  # the functions' rates: (W A) . z in a linear mode
                    for j in range(n):
                        acc = 0.0
                        for l in range(n):
                            acc += W[e, l] * A[mode][l, j]
                        WA[e, j] = acc
            need_dz = q != 0.0 or (q_law != 0.0 and mode == 0)
            if need_dz:  # the nonlinear law: rates from the full right-hand side
                if fresh:
                    _rhs(A[mode], z, dz0, q, row, rigid, sensor, ix)
                else:
                    for i in range(n):
                        dz0[i] = dz1[i]
                _rhs(A[mode], z1, dz1, q, row, rigid, sensor, ix)
                fresh = False
            d_start, dd_start = _rel(z, rigid, ix)
            best = -1.0
            which = -1
            for e in range(5):
                if act[e] == 0:
                    continue
                law = q_law != 0.0 and clip and ((e == 0 and 1 <= mode <= 4)
                                                 or (e == 1 and mode == 0))
                if cached:  # the start is the last step's end: its values, unchanged
                    g0 = gc[e]
                    d0 = dc[e]
                else:
                    g0 = _value(W[e], WC[e], z)
                    d0 = _dot(W[e], dz0) if need_dz else _dot(WA[e], z)
                    if law:
                        a0, b0 = _law_extra(z, dz0, q_law, rigid, ix)   # Hunt-Crossley law
                        g0 += a0
                        d0 += b0
                g1 = _value(W[e], WC[e], z1)
                d1 = _dot(W[e], dz1) if need_dz else _dot(WA[e], z1)
                if law:
                    a1, b1 = _law_extra(z1, dz1, q_law, rigid, ix)
                    g1 += a1
                    d1 += b1
                gc[e] = g1
                dc[e] = d1
                scale = abs(g0) + abs(g1) + (abs(d0) + abs(d1)) * left + 1e-300
                if e == 2:  # the branch functions' signs follow the flags (the state
                    sg = 1.0 if kb else -1.0  # machine), never a value at round-off
                elif e == 3:
                    sg = 1.0 if (cb and dd_start > 0.0) else -1.0
                elif e == 4:
                    sg = -1.0 if (cb and dd_start < 0.0) else 1.0
                elif abs(g0) > 1e-12 * scale:
                    sg = 1.0 if g0 > 0 else -1.0
                elif d0 != 0.0:
                    sg = 1.0 if d0 > 0 else -1.0
                else:
                    continue
                if e == 0 and mode > 0 and sg < 0:
                    best, which = 0.0, 0  # the force turns tensile here: contact ends
                    break
                if e == 0 and mode == 0 and sg > 0:
                    continue  # compressed though separated: function 1 decides
                if e == 1 and mode == 0:
                    if d_start <= 0.0:
                        continue  # the law only matters while compressed
                    if sg > 0:
                        best, which = 0.0, 1  # compressed and compressive: in contact
                        break
                if e == 1 and mode == 5 and sg > 0:
                    best, which = 0.0, 1
                    break
                if g1 * sg > 0.0 and not (d0 * sg < 0.0 and d1 * sg > 0.0):
                    continue  # same sign at both ends and no interior dip: no crossing
                s = _hermite_root(g0, d0, g1, d1, left, sg)
                if s > 0.0 and (which < 0 or s < best):
                    best, which = s, e
            if which < 0:
                for i in range(n):
                    z[i] = z1[i]
                cached = True
                break
            cached = False
            fresh = True  # an event: the derivative at the next start is recomputed
            if best > 0.0 and q != 0.0:
                _rk4(A[mode], z, best, ze, q, row, rigid, sensor, ix, k1, k2, k3, k4, yw)
                for i in range(n):
                    z[i] = ze[i]
            elif best > 0.0:  # the exact state at the event, one Newton correction
                _propagate(Bm[mode], dm[mode], nrmv[mode], z, best, ze, P, tmp, term, v1, v2)
                _matvec(A[mode], ze, dz1)
                ge = _value(W[which], WC[which], ze)
                de = _dot(W[which], dz1)
                if de != 0.0 and which >= 2:  # 0, 1: the force is continuous there
                    s2 = best - ge / de
                    if 0.0 < s2 <= left:
                        best = s2
                        _propagate(Bm[mode], dm[mode], nrmv[mode], z, best, ze, P, tmp,
                                   term, v1, v2)
                for i in range(n):
                    z[i] = ze[i]
            left -= best
            if which == 0:
                if mode == 0:
                    mode = _contact_mode(kb, cb)
                else:
                    if mode == 5:
                        cb = True       # leaves to the high-damping (separated) side
                    mode = 0
            elif which == 1:
                if mode == 5:
                    cb = False          # the low-damping side holds again
                mode = _contact_mode(kb, cb)
            else:
                if which == 2:
                    kb = not kb
                else:
                    cb = not cb
                if mode != 5:
                    mode = _settle(z, row, mode > 0, kb, cb, rigid, clip, two_body, g, ix,
                                   wl, wh, which >= 3)
            if have[mode] == 0:
                _ensure(mode, A, Phi, have, row, rigid, two_body, sensor, g, ix, h, tmp,
                        term, wh, Bm, dm, nrmv)
            full = False
            if left <= 1e-15 * h:
                break
        step += 1
        if step >= J and (step - J) % M == 0:  # a sample instant
            kk = k0 + (step - J) // M
            if kk < K:
                y = _plate_force(z, row, mode, kb, cb, rigid, sensor, ix, wl, wh)
                if rec:
                    samples[kk] = y
                if have_meas:
                    r = meas[kk] - y
                    rss += r * r
                    if rss > stop:  # above what the caller can use: a lower bound
                        return rss
    for i in range(n):
        if not math.isfinite(z[i]):
            return math.inf
    return rss if math.isfinite(rss) else math.inf


@njit(cache=True)
def _work(n):
    """The scratch arrays of :func:`_one` (one set at a time per thread)."""
    return (np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n),
            np.zeros((6, n, n)), np.zeros((6, n, n)), np.zeros(6, np.int64),
            np.zeros((6, n, n)), np.ones((6, n)), np.zeros(6), np.zeros(n), np.zeros(n),
            np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n)), np.zeros((5, n)),
            np.zeros((5, n)), np.zeros(5), np.zeros(5, np.int64), np.zeros(n), np.zeros(n),
            np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n),
            np.zeros(len(_FIELDS)), np.zeros(5), np.zeros(5))


@njit(cache=True)
def _separated(par, rigid, two_body, sensor, g, D, M, first, ix, n):
    """The separated mode's system, balancing and step matrix for the sets ``first[u]``
    (one per distinct separated system and step; see :func:`_shared_separated`)."""
    U = first.shape[0]
    A0 = np.zeros((U, n, n))
    B0 = np.zeros((U, n, n))
    d0 = np.ones((U, n))
    nrm0 = np.zeros(U)
    Phi0 = np.zeros((U, n, n))
    tmp = np.zeros((n, n))
    term = np.zeros((n, n))
    for u in range(U):
        j = first[u]
        row = par[:, j]
        _system(A0[u], row, False, False, False, rigid, two_body, sensor, g, ix)
        nrm0[u] = _balance(A0[u], B0[u], d0[u])
        _expm(B0[u], d0[u], nrm0[u], D[j] / M[j], Phi0[u], tmp, term)
    return A0, B0, d0, nrm0, Phi0


BLOCK = 32
"""Most sets per unit of the parallel loop (its scratch arrays are made once per unit;
small batches get smaller units, at least two per thread)."""


@njit(cache=True, parallel=True)
def _run_parallel(par, rigid, two_body, sensor, clip, g, t_first, D, K, M, meas, have_meas,
                  samples, rec, ix, n, rss, u0, A0, B0, d0, nrm0, Phi0, blk, stop):
    # K: samples per set (a set's rows of meas/samples beyond K[j] are not touched)
    nm = meas.shape[0]
    ns = par.shape[1]
    for b in prange((ns + blk - 1) // blk):
        ws = _work(n)
        for j in range(b * blk, min(ns, (b + 1) * blk)):
            jm = np.int64(j) % nm
            js = np.int64(j) if rec else np.int64(0)
            rss[j] = _one(par[:, j], rigid, two_body, sensor, clip, g, t_first[j], D[j], K[j],
                          M[j], meas[jm], have_meas, samples[js], rec, ix, n, ws, u0[j], A0,
                          B0, d0, nrm0, Phi0, stop[j])


@njit(cache=True)
def _run_serial(par, rigid, two_body, sensor, clip, g, t_first, D, K, M, meas, have_meas,
                samples, rec, ix, n, rss, u0, A0, B0, d0, nrm0, Phi0, blk, stop):
    nm = meas.shape[0]
    ws = _work(n)
    for j in range(par.shape[1]):
        jm = np.int64(j) % nm
        js = np.int64(j) if rec else np.int64(0)
        rss[j] = _one(par[:, j], rigid, two_body, sensor, clip, g, t_first[j], D[j], K[j],
                      M[j], meas[jm], have_meas, samples[js], rec, ix, n, ws, u0[j], A0, B0,
                      d0, nrm0, Phi0, stop[j])


# shared by every one-set batch; the kernels only read them (and left writable: numba
# would compile a read-only array's specialisation as well)
_OWN = np.full(1, -1, np.int64)
_NONE = np.zeros(0, np.int64)


def _shared_separated(par: np.ndarray, D: np.ndarray, M: np.ndarray, *, rigid: bool,
                      two_body: bool, sensor: bool) -> tuple[np.ndarray, np.ndarray]:
    """Per set, the index of its separated mode among the batch's distinct ones (-1: its
    own), and the first set of each distinct one.

    The separated system reads only the plate, torso and sensor rows (and the head mass
    through the neck), and the step is ``D / M``: when those are the same in every set
    (an identification batch: one plate, one trial) the sets differ only in ``M``, and
    the few distinct step matrices are made once for the batch instead of once per set.
    Otherwise every set makes its own (``u0 = -1``)."""
    n_sets = par.shape[1]
    if n_sets < 2:
        return (_OWN if n_sets == 1 else np.full(0, -1, np.int64)), _NONE
    rows = [_MF, _KF, _CF, _FC] + ([_MH, _MT, _KN, _CN] if two_body else [])
    key = par[rows]
    if not (np.all(key == key[:, :1]) and np.all(D == D[0])):
        return np.full(n_sets, -1, np.int64), _NONE
    _, first, inv = np.unique(M, return_index=True, return_inverse=True)
    return inv.astype(np.int64).ravel(), first.astype(np.int64)


# --------------------------------------------------------------------------- interface
@dataclass(frozen=True)
class SampledResult:
    """Plate force at the sample instants (N, ``(n_sets, n_samples)``, or None) and the
    residual sum of squares against the measured samples (N^2, ``(n_sets,)``, or None)."""

    samples: np.ndarray | None
    rss: np.ndarray | None


SERIAL_BELOW = 32
"""Batches with fewer sets run on one thread (the parallel region's wake-up costs more).
Measured on the sample session's diagnosis, whose fits are 8-60 sets a call: 32 against
256 took 11 % less time, with the same verdicts."""


@njit(cache=True)
def _steps(par, D, rigid, two_body, M):
    """The internal steps per sample interval, ``M[j] = max(1, ceil(D[j] omega_j /
    MAX_TURN))``, with omega_j (rad/s) an upper bound of set j's mechanical modes'
    frequencies: Gershgorin on the stiffest contact branch (``sum_j |K_ij| / M_i``),
    the square root plus the damping rate (a damped pair's eigenvalues are bounded by
    sqrt(w2) + the damping rate)."""
    for j in range(par.shape[1]):
        k1, c1 = par[_K1, j], par[_C1, j]
        ka = par[_AK, j] * k1 if math.isfinite(par[_XBL, j]) else k1
        ca = par[_AC, j] * c1 if math.isfinite(par[_VBL, j]) else c1
        k = max(k1, ka)
        c = max(c1, ca)
        kn = par[_KN, j] if two_body else 0.0
        cn = par[_CN, j] if two_body else 0.0
        w2 = (2 * k + 2 * kn) / par[_MH, j]
        wc = (2 * c + 2 * cn) / par[_MH, j]
        if not rigid:
            w2 = max(w2, (2 * k + par[_KF, j]) / par[_MF, j])
            wc = max(wc, (2 * c + par[_CF, j]) / par[_MF, j])
        if two_body:
            w2 = max(w2, 2 * kn / par[_MT, j])
            wc = max(wc, 2 * cn / par[_MT, j])
        M[j] = max(1, math.ceil(D[j] * (math.sqrt(w2) + wc) / MAX_TURN))


_NO_SHARED: dict[int, tuple[np.ndarray, ...]] = {}
"""Per state size, :func:`_separated`'s (empty) result for a batch that shares nothing."""


def sample_batch(params: Mapping[str, Any], /, *, sample_times, body: str = "linear",
                 surface: str = "plate", two_body: bool = False, sensor: bool = False,
                 contact: str = "kelvin_voigt", damper: str = "clip",
                 measured=None, return_samples: bool = False, g: float = 9.81,
                 n_valid=None, serial_below: int = SERIAL_BELOW) -> SampledResult:
    """The models' plate force at evenly spaced sample instants, exactly.

    Parameters
    ----------
    params : mapping of str to scalar or 1-D array
        As :func:`pipeline.model.kernel.simulate_batch` (SI; broadcast to n_sets).
    sample_times : array, keyword-only
        ``(n_samples,)`` shared or ``(n_sets, n_samples)`` per-set instants relative to
        first contact (s), evenly spaced in each row (spacing > 0); instants before 0 give 0
        (the tared plate at rest).
    body, surface, two_body, sensor, damper, g
        As the kernel's (``body``: 'linear' or 'bilinear'; ``surface``: 'plate' or
        'rigid'; ``damper``: 'clip' or 'paper'; g in m/s^2).
    contact : str
        'kelvin_voigt' or 'hunt_crossley' (needs ``hc_delta_ref`` in m; ``hc_blend``
        in [0, 1], default 1, as the kernel's).
    measured : array, optional
        ``(n_samples,)`` or ``(n_sets, n_samples)`` measured plate force (N): gives ``rss``.
    return_samples : bool
    n_valid : array of int, optional
        ``(n_sets,)``: only the first ``n_valid[j]`` instants of row j are sampled (and
        enter the RSS); the rest of the row is padding (several trials of different
        lengths in one call).
    serial_below : int
        Batches of fewer sets run on this thread, larger ones on numba's threads (the
        result is the same either way; default :data:`SERIAL_BELOW`).

    Returns
    -------
    SampledResult

    Raises
    ------
    ModelError
        For unknown options, invalid parameter values, or sample instants that are not
        finite and evenly spaced.
    TypeError
        For unknown parameter names.
    """
    if contact not in ("kelvin_voigt", "hunt_crossley"):
        raise ModelError(f"contact must be 'kelvin_voigt' or 'hunt_crossley', got "
                         f"{contact!r}", field="contact")
    hunt = contact == "hunt_crossley"
    if body not in ("linear", "bilinear"):
        raise ModelError(f"body must be 'linear' or 'bilinear', got {body!r}", field="body")
    if surface not in ("plate", "rigid"):
        raise ModelError(f"surface must be 'plate' or 'rigid', got {surface!r}", field="surface")
    if damper not in ("clip", "paper"):
        raise ModelError(f"damper must be 'clip' or 'paper', got {damper!r}", field="damper")
    rigid = surface == "rigid"
    if not hunt:  # the Hunt-Crossley parameters belong to that law only
        extra = sorted(set(params) & {"hc_delta_ref", "hc_blend"})
        if extra:
            raise TypeError(f"unknown parameter(s) {extra} for contact='kelvin_voigt'")
    # a linear body ignores the break points (as if infinite), so they may be passed
    par0, n_sets = kernel.pack_params(params, rigid=rigid, bilinear=True, hunt=hunt,
                                      two_body=two_body, sensor=sensor, caller="sample_batch")
    st = np.asarray(sample_times, float)
    if st.ndim == 1:
        st = st[None, :]
    if st.ndim == 2 and n_sets == 1:
        n_sets = st.shape[0]
    if st.ndim != 2 or st.shape[1] == 0 or st.shape[0] not in (1, n_sets):
        raise ModelError(f"sample_times must have shape (n,) or ({n_sets}, n), got "
                         f"{np.shape(sample_times)}", field="sample_times")
    n_sets = max(n_sets, st.shape[0])
    par = _packed_rows(par0, n_sets, linear=body == "linear", hunt=hunt, sensor=sensor)
    _check(par, sensor=sensor)
    st = np.broadcast_to(st, (n_sets, st.shape[1]))
    K = st.shape[1]
    if not np.all(np.isfinite(st)):
        raise ModelError("sample_times must be finite seconds", field="sample_times")
    nk = np.full(n_sets, K, np.int64) if n_valid is None else np.broadcast_to(
        np.asarray(n_valid, np.int64), (n_sets,)).copy()
    if np.any(nk < 1) or np.any(nk > K):
        raise ModelError(f"n_valid must be in [1, {K}]", field="n_valid")
    if K > 1:
        D = st[:, 1] - st[:, 0]
        valid = np.arange(K - 1)[None, :] < (nk - 1)[:, None]
        dev = np.where(valid, np.abs(np.diff(st, axis=1) - D[:, None]), 0.0)
        if np.any(D <= 0) or np.any(dev > 1e-9 * np.maximum(D, 1e-12)[:, None] + 1e-15):
            raise ModelError("sample_times must be evenly spaced and ascending in each row",
                             field="sample_times")
    else:
        D = np.full(n_sets, max(float(np.max(st)), 1e-4) if np.max(st) > 0 else 1e-4)
    have_meas = measured is not None
    if have_meas:
        meas = np.asarray(measured, float)
        if meas.ndim == 1:
            meas = meas[None, :]
        if meas.ndim != 2 or meas.shape[1] != K or meas.shape[0] not in (1, n_sets):
            raise ModelError(f"measured must have shape ({K},) or ({n_sets}, {K}), got "
                             f"{np.shape(measured)}", field="measured")
        if not np.all(np.isfinite(meas)):
            raise ModelError("measured contains non-finite values", field="measured")
    else:
        meas = np.zeros((1, K))
    return _execute(par, st[:, 0], D, nk, meas, have_meas, K,
                    return_samples=return_samples, rigid=rigid, two_body=bool(two_body),
                    sensor=bool(sensor), clip=damper == "clip", g=float(g),
                    serial_below=serial_below)


def padded_rows(times: Sequence[np.ndarray], measured: Sequence[np.ndarray], /, *,
                single_step: float | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Several trials' instants and samples as :func:`sample_batch`'s padded rows.

    Each row is continued past its trial's end at its own spacing (the instants must be
    evenly spaced to the end of the row); ``n_valid`` stops the sampling and the RSS at
    the trial's own length.

    Parameters
    ----------
    times : sequence of 1-D arrays
        Each trial's evenly spaced sample instants (s), at least one each.
    measured : sequence of 1-D arrays
        Each trial's measured plate force at those instants (N).
    single_step : float, optional, keyword-only
        The spacing (s) to pad a trial of a single instant with.

    Returns
    -------
    sample_times, measured : ndarray, shape (n_trials, K)
        K the longest trial's length; the measured force is 0 in the padding.
    n_valid : ndarray of int64, shape (n_trials,)

    Raises
    ------
    ModelError
        If the two sequences differ in length, a trial has no instant, its samples do
        not match its instants, or it has a single instant and ``single_step`` is not
        given.
    """
    if len(times) != len(measured):
        raise ModelError(f"{len(times)} trials' instants but {len(measured)} trials' "
                         "samples", field="measured")
    K = max((np.size(t) for t in times), default=0)
    rows, meas = np.empty((len(times), K)), np.zeros((len(times), K))
    nk = np.empty(len(times), np.int64)
    for j, (t, y) in enumerate(zip(times, measured)):
        t, y = np.asarray(t, float), np.asarray(y, float)
        k = t.size
        if k == 0 or y.shape != t.shape or (k == 1 and single_step is None):
            raise ModelError(f"trial {j}: need matching instants and samples (at least "
                             f"{1 if single_step is not None else 2}), got {t.shape} and "
                             f"{y.shape}", field="sample_times")
        step = (t[1] - t[0]) if k > 1 else single_step
        rows[j] = np.concatenate([t, t[-1] + step * np.arange(1, K - k + 1)])
        meas[j, :k] = y
        nk[j] = k
    return rows, meas, nk


def _layout(rigid: bool, two_body: bool, sensor: bool) -> tuple[np.ndarray, int]:
    """The state's index rows ``ix`` (-1: the block is absent) and its size ``n``."""
    key = (rigid, two_body, sensor)
    if key not in _LAYOUTS:
        ix = np.zeros(4, np.int64)
        nxt = 2
        ix[1:] = -1
        for slot, present in ((1, two_body), (2, not rigid), (3, sensor)):
            if present:
                ix[slot] = nxt
                nxt += 2
        _LAYOUTS[key] = (ix, nxt + 1)
    return _LAYOUTS[key]


_LAYOUTS: dict[tuple[bool, bool, bool], tuple[np.ndarray, int]] = {}


def _execute(par: np.ndarray, t_first: np.ndarray, D: np.ndarray, nk: np.ndarray,
             meas: np.ndarray, have_meas: bool, K: int, *, return_samples: bool,
             rigid: bool, two_body: bool, sensor: bool, clip: bool, g: float,
             serial_below: int, stop_above: np.ndarray | None = None,
             checked: bool = False) -> SampledResult:
    """Run the checked batch (:func:`sample_batch` after its checks; :class:`Sampler`).

    ``checked``: the arrays are already writable C arrays of the kernel's dtypes (the
    sampler's quick path makes them so), and ``stop_above`` is one.
    """
    if not checked:
        # numba compiles one specialisation per array layout: hand it writable C arrays
        # only (a one-set batch's instants are a read-only broadcast view), so one is
        # compiled
        par, t_first, D, nk, meas = (np.require(a, requirements=("C", "W"))
                                     for a in (par, t_first, D, nk, meas))
        if stop_above is not None:
            stop_above = np.require(stop_above, float, ("C", "W"))
    n_sets = par.shape[1]
    M = np.empty(n_sets, np.int64)
    _steps(par, D, rigid, two_body, M)
    samples = np.zeros((n_sets, K)) if return_samples else np.zeros((1, K))
    ix, n = _layout(rigid, two_body, sensor)
    rss = np.empty(n_sets)
    u0, first = _shared_separated(par, D, M, rigid=rigid, two_body=two_body, sensor=sensor)
    if first.size == 0:
        if n not in _NO_SHARED:
            _NO_SHARED[n] = _separated(par, rigid, two_body, sensor, g, D, M, first, ix, n)
        shared = _NO_SHARED[n]
    else:
        shared = _separated(par, rigid, two_body, sensor, g, D, M, first, ix, n)
    if n_sets < max(int(serial_below), 2):
        run, blk = _run_serial, 1
    else:
        # units of the parallel loop: at most BLOCK sets, at least two units a thread
        run, blk = _run_parallel, max(1, min(BLOCK, n_sets // (2 * numba.get_num_threads())))
    run(par, rigid, two_body, sensor, clip, g, t_first, D, nk, M, meas, have_meas, samples,
        bool(return_samples), ix, n, rss, u0, *shared, blk,
        np.full(n_sets, math.inf) if stop_above is None else stop_above)
    return SampledResult(samples=samples if return_samples else None,
                         rss=rss if have_meas else None)


class Sampler:
    """:func:`sample_batch` for many calls that differ only in the body's parameters.

    An identification's searches call the sampler thousands of times with the same
    options, sample instants, measured samples and plate, changing only the body's
    parameters (few sets per call: a population, a simplex vertex). The first call runs
    :func:`sample_batch` whole; later calls reuse its checked rows, instants and samples,
    check only the body's rows (positive and finite, else the whole :func:`sample_batch`
    runs and raises what it raises) and run the same batch: the same results.

    Parameters
    ----------
    fixed : mapping of str to float
        The parameters that do not change between calls (SI scalars).
    sample_times : array
        ``(n_samples,)`` instants shared by every set (as :func:`sample_batch`).
    **options
        ``body, surface, two_body, sensor, contact, damper, measured, g, serial_below``
        as :func:`sample_batch`.
    """

    #: The parameters a call may change on the quick path (a linear body: the first 3).
    VARYING = ("mass", "stiffness", "damping", "x_bl", "v_bl", "alpha_k", "alpha_c")

    def __init__(self, fixed: Mapping[str, float], /, *, sample_times,
                 **options: Any) -> None:
        self._fixed = {k: float(v) for k, v in fixed.items()}
        self._times = np.asarray(sample_times, float)
        self._options = dict(options)
        self._template: np.ndarray | None = None

    def __call__(self, varying: Mapping[str, Any], /, *, return_samples: bool = False,
                 stop_above: np.ndarray | None = None, offset: float = 0.0
                 ) -> SampledResult:
        """:func:`sample_batch` of ``fixed`` and ``varying`` (1-D arrays or scalars).

        ``stop_above`` (``(n_sets,)`` N^2, with ``measured``): a set whose RSS exceeds its
        value may stop there; its ``rss`` is then only some value above it (the sum so
        far), and its samples after that instant are not computed.

        ``offset`` (s): the model is sampled at ``sample_times + offset`` (an impact
        instant shifted by a nuisance offset), on the same quick path.

        Raises
        ------
        ModelError, TypeError
            As :func:`sample_batch`.
        """
        names = tuple(varying)
        par = None
        if self._template is not None and names == self._names:
            par = self._quick_rows([varying[k] for k in names])
        if par is None:
            res = sample_batch({**self._fixed, **varying},
                               sample_times=self._times + float(offset),
                               return_samples=return_samples, **self._options)
            meas = self._options.get("measured")
            linear = self._options.get("body", "linear") == "linear"
            if (self._template is None and self._times.ndim == 1
                    and set(names) <= set(self.VARYING[:3] if linear else self.VARYING)
                    and not set(names) & set(self._fixed)
                    and "n_valid" not in self._options
                    and (meas is None or np.ndim(meas) == 1)):
                self._prepare(names)
            return res
        offset = float(offset)
        if not math.isfinite(offset):
            raise ModelError(f"offset must be finite seconds, got {offset!r}", field="offset")
        n_sets = par.shape[1]
        if n_sets not in self._rows_of:   # the instants' rows for this many sets
            self._rows_of[n_sets] = (np.full(n_sets, self._D),
                                     np.full(n_sets, self._times.size, np.int64),
                                     np.full(n_sets, math.inf))
        D, nk, no_stop = self._rows_of[n_sets]
        if stop_above is None:
            stop = no_stop
        else:
            stop = np.require(np.broadcast_to(np.asarray(stop_above, float), (n_sets,)),
                              float, ("C", "W"))
        f = self._flags
        return _execute(par, np.full(n_sets, self._times[0] + offset), D, nk, self._meas,
                        self._have_meas, self._times.size, return_samples=return_samples,
                        stop_above=stop, checked=True, **f)

    def _quick_rows(self, vals: list[Any]) -> np.ndarray | None:
        """The packed rows for the body's values (1-D, or scalars, broadcast), or None
        where they are not the quick path's (not 1-D, empty, not positive and finite):
        :func:`sample_batch` then checks them and says what is wrong."""
        arrs = [np.asarray(v, float) for v in vals]
        shapes = {a.shape for a in arrs}
        if len(shapes) == 1:
            shape = arrs[0].shape
        else:
            try:
                shape = np.broadcast_shapes(*shapes)
            except ValueError:
                return None
        if len(shape) != 1 or shape[0] == 0:
            return None
        par = np.repeat(self._template, shape[0], axis=1)
        for r, a in zip(self._rows, arrs):
            par[r] = a
        body = par[self._rows]
        if not np.all((body > 0) & (body < math.inf)):  # positive, finite
            return None
        return par

    def _prepare(self, names: tuple[str, ...]) -> None:
        """The packed rows of the fixed parameters (one column), as :func:`sample_batch`
        makes them, after a first call has checked everything."""
        one = {k: 1.0 for k in names}
        o = self._options
        hunt = o.get("contact", "kelvin_voigt") == "hunt_crossley"
        par0, _ = kernel.pack_params({**self._fixed, **one},
                                     rigid=o.get("surface", "plate") == "rigid",
                                     bilinear=True, hunt=hunt,
                                     two_body=bool(o.get("two_body", False)),
                                     sensor=bool(o.get("sensor", False)),
                                     caller="Sampler")
        col = _packed_rows(par0[:, :1], 1, linear=o.get("body", "linear") == "linear",
                           hunt=hunt, sensor=bool(o.get("sensor", False)))
        self._rows = [_FIELDS.index(k) for k in names]
        # per number of sets: the step, sample count and no-stop rows
        self._rows_of: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        t = self._times
        self._D = float(t[1] - t[0]) if t.size > 1 else (
            max(float(np.max(t)), 1e-4) if np.max(t) > 0 else 1e-4)
        meas = o.get("measured")
        self._have_meas = meas is not None
        self._meas = (np.ascontiguousarray(np.asarray(meas, float).reshape(1, -1))
                      if self._have_meas else np.zeros((1, t.size)))
        self._names = names
        self._flags = {"rigid": o.get("surface", "plate") == "rigid",
                       "two_body": bool(o.get("two_body", False)),
                       "sensor": bool(o.get("sensor", False)),
                       "clip": o.get("damper", "clip") == "clip",
                       "g": float(o.get("g", 9.81)),
                       "serial_below": int(o.get("serial_below", SERIAL_BELOW))}
        self._template = col


def _packed_rows(par0: np.ndarray, n_sets: int, /, *, linear: bool, hunt: bool,
                 sensor: bool) -> np.ndarray:
    """This sampler's ``(len(_FIELDS), n_sets)`` rows from :func:`kernel.pack_params`'
    ``par0`` (broadcast to ``n_sets``): the Hunt-Crossley rows neutral without that law,
    the RK4 step below 0.05 / the sensor's pole, a linear body's break points infinite."""
    par = np.empty((len(_FIELDS), n_sets))
    par[:-1] = np.broadcast_to(par0, (par0.shape[0], n_sets))
    if not hunt:
        par[_HCS] = 0.0
        par[_HCR] = 1.0
    with np.errstate(divide="ignore"):
        w_s = np.where(np.isfinite(par[_FC]) & sensor, 2 * np.pi * par[_FC], 0.0)
        par[_HRK] = np.minimum(RK4_STEP_S, np.where(w_s > 0, 0.05 / np.maximum(w_s, 1e-300),
                                                    np.inf))
    if linear:
        par[_XBL] = math.inf
        par[_VBL] = math.inf
    return par


def _check(par: np.ndarray, *, sensor: bool) -> None:
    """What this sampler needs beyond :func:`pipeline.model.kernel.pack_params`: a closing
    first contact and a positive sensor cutoff (any, no Nyquist limit here)."""
    def bad(row: int, ok: np.ndarray, name: str, what: str) -> None:
        if not np.all(ok):
            j = int(np.argmin(ok))
            raise ModelError(f"{name} must be {what}, got {par[row, j]!r} (set {j})", field=name)

    bad(_V0, par[_V0] > 0, "impact_velocity", "a positive finite number (m/s)")
    if sensor:
        bad(_FC, (par[_FC] > 0), "sensor_cutoff_hz", "a positive number (Hz; inf: ideal)")

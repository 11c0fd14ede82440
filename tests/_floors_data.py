"""Shared helpers of the floors tests: an independent DOP853 reference and small grids."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import minimize_scalar

from pipeline.config import FloorsConfig

G = 9.81


def reference_peak(mh: float, fh: float, zh: float, floor: tuple[float, float, float] | None,
                   *, height: float = 0.5) -> tuple[float, float]:
    """Peak contact force (N) and its time (s) of the first contact, by DOP853.

    Human (down positive, x_h = 0 at first contact) on a floor SDOF (x_s from its static
    equilibrium), or on rigid ground when ``floor`` is None. Contact force
    F = k_h (x_h - x_s) + c_h (v_h - v_s); the integration stops when the spring returns to
    its rest length (separation).
    """
    wh = 2 * math.pi * fh
    kh, ch = mh * wh ** 2, 2 * zh * mh * wh
    if floor is None:
        ms, ks, cs = 1.0, 0.0, 0.0
    else:
        ms, fs, zs = floor
        ws = 2 * math.pi * fs
        ks, cs = ms * ws ** 2, 2 * zs * ms * ws
    rigid = floor is None

    def rhs(t, y):
        xh, vh, xs, vs = y
        f = kh * (xh - xs) + ch * (vh - vs)
        a_s = 0.0 if rigid else (f - ks * xs - cs * vs) / ms
        return [vh, G - f / mh, vs, a_s]

    def separation(t, y):
        return y[0] - y[2]

    separation.terminal = True
    separation.direction = -1
    v0 = math.sqrt(2 * G * height)
    # Start just after contact so that the event does not fire at t = 0.
    sol = solve_ivp(rhs, (0.0, 5.0 / fh), [0.0, v0, 0.0, 0.0], method="DOP853", rtol=1e-12,
                    atol=1e-14, events=separation, dense_output=True,
                    first_step=1e-7, max_step=1.0 / (200 * max(fh, 1.0)))
    assert sol.status == 1, "the reference contact did not end"

    def force(t):
        xh, vh, xs, vs = sol.sol(t)
        return kh * (xh - xs) + ch * (vh - vs)

    t = np.linspace(0.0, sol.t[-1], 20001)
    f = force(t)
    i = int(np.argmax(f))
    if i == 0:
        return float(f[0]), 0.0
    r = minimize_scalar(lambda s: -force(s), bounds=(t[i - 1], t[min(i + 1, t.size - 1)]),
                        method="bounded", options={"xatol": 1e-12})
    return float(-r.fun), float(r.x)


def small_config(**kw) -> FloorsConfig:
    """A small grid of every sweep (fast), no evidence reruns unless asked."""
    base = dict(human_mass_kg=[3.0, 50.0, 100.0], human_freq_hz=[5.0, 20.0, 60.0],
                human_zeta=[0.05, 0.3], building_mass_sweep_kg=[1000.0, 8000.0],
                raised_mass_sweep_kg=[100.0, 1000.0], building_freq_sweep_hz=[5.0, 40.0],
                raised_freq_sweep_hz=[5.0, 40.0], evidence=False)
    base.update(kw)
    return dataclasses.replace(FloorsConfig(), **base)


def cases_of(**arrays) -> dict[str, np.ndarray]:
    n = max(np.size(v) for v in arrays.values())
    return {k: np.broadcast_to(np.asarray(v, float), (n,)).copy() for k, v in arrays.items()}

"""An independent reference solution of the contact model with scipy's ``solve_ivp``.

Adaptive Runge-Kutta (DOP853 by default) of the same equations as
:mod:`pipeline.model.simulate` (one- or two-body child, rigid or SDOF surface,
Kelvin-Voigt or Hunt-Crossley contact, "clip" or "paper" damper), with the contact
switches located by event functions instead of a fixed step: the contact phase ends where
the contact force reaches 0 ("clip") or the compression reaches 0 ("paper"); a free phase
ends where the compression becomes positive again. Used by the tests (truth for the
Newmark engine) and the benchmark (RK45, speed comparison). Linear body only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import minimize_scalar


@dataclass
class ReferenceSolution:
    """Piecewise dense solution: ``phases`` of (t0, t1, dense_output, in_contact)."""

    phases: list = field(default_factory=list)
    m_c: float = 0.0
    k: float = 0.0
    c: float = 0.0
    surface: tuple | None = None
    torso: tuple | None = None
    hc_ref: float | None = None
    nfev: int = 0

    def _law(self, y):
        d = y[0] - (y[-2] if self.surface else 0.0)
        dd = y[1] - (y[-1] if self.surface else 0.0)
        if self.hc_ref is None:
            return self.k * d + self.c * dd
        return self.k * d + self.c * (d / self.hc_ref) * dd

    def state(self, t):
        """State vector(s) at time(s) t: [x_c, v_c, (x_t, v_t), (x_f, v_f)]."""
        t = np.atleast_1d(np.asarray(t, float))
        out = np.full((len(self.phases[0][2](0.0)), t.size), np.nan)
        for t0, t1, sol, _ in self.phases:
            sel = (t >= t0) & (t <= t1)
            if np.any(sel):
                out[:, sel] = sol(t[sel])
        return out

    def child_force(self, t):
        """Contact force (N) at time(s) t (0 in free phases)."""
        t = np.atleast_1d(np.asarray(t, float))
        f = np.zeros(t.size)
        for t0, t1, sol, on in self.phases:
            sel = (t >= t0) & (t <= t1)
            if on and np.any(sel):
                f[sel] = self._law(sol(t[sel]))
        return f

    def plate_force(self, t):
        """Surface (sensor) force (N) at time(s) t: k_f x_f + c_f v_f, or the contact force
        on rigid ground."""
        if self.surface is None:
            return self.child_force(t)
        y = self.state(t)
        _, kf, cf = self.surface
        return kf * y[-2] + cf * y[-1]

    def _peak(self, fun):
        best = (-np.inf, 0.0)
        for t0, t1, _, _ in self.phases:
            tt = np.linspace(t0, t1, 4001)
            ff = fun(tt)
            i = int(np.argmax(ff))
            lo, hi = tt[max(i - 1, 0)], tt[min(i + 1, tt.size - 1)]
            if hi > lo:
                r = minimize_scalar(lambda s: -fun(s)[0], bounds=(lo, hi), method="bounded",
                                    options={"xatol": 1e-13})
                cand = (-r.fun, r.x) if -r.fun > ff[i] else (ff[i], tt[i])
            else:
                cand = (ff[i], tt[i])
            if cand[0] > best[0]:
                best = cand
        return best

    def peak_child_force(self):
        """(peak contact force N, its time s)."""
        return self._peak(self.child_force)

    def peak_plate_force(self):
        """(peak plate force N, its time s)."""
        return self._peak(self.plate_force)

    @property
    def contact_end(self) -> float:
        """End of the first contact phase (s), nan if it did not end."""
        for i, (t0, t1, _, on) in enumerate(self.phases):
            if on:
                return t1 if (i + 1 < len(self.phases) or self.ended_by_event) else math.nan
        return math.nan

    ended_by_event: bool = False


def solve_contact(m_c: float, k: float, c: float, v0: float, *, surface=None, torso=None,
                  damper: str = "clip", hc_delta_ref: float | None = None,
                  duration: float = 0.03, g: float = 9.81, method: str = "DOP853",
                  rtol: float = 1e-10, atol: float = 1e-13,
                  max_phases: int = 20) -> ReferenceSolution:
    """Solve the contact model with ``solve_ivp`` and event-located contact switches.

    Parameters
    ----------
    m_c, k, c : float
        Child (head) mass kg, contact stiffness N/m, damping N*s/m.
    v0 : float
        Impact velocity m/s (downward positive), > 0.
    surface : (m_f, k_f, c_f) or None
        SDOF surface or rigid ground (None).
    torso : (m_t, k_n, c_n) or None
        Torso behind the head through a neck spring-damper.
    damper : {"clip", "paper"}
    hc_delta_ref : float, optional
        Hunt-Crossley reference compression (m); None: Kelvin-Voigt.
    duration, g : float
        s, m/s^2.
    method, rtol, atol
        Passed to ``solve_ivp``.

    Returns
    -------
    ReferenceSolution
    """
    ref = ReferenceSolution(m_c=m_c, k=k, c=c, surface=surface, torso=torso, hc_ref=hc_delta_ref)
    nt = 2 if torso else 0

    def rhs(on):
        def f(t, y):
            dy = np.empty_like(y)
            F = ref._law(y) if on else 0.0
            N = 0.0
            if torso:
                mt, kn, cn = torso
                N = kn * (y[0] - y[2]) + cn * (y[1] - y[3])
                dy[2] = y[3]
                dy[3] = g + N / mt
            dy[0] = y[1]
            dy[1] = g - (F + N) / m_c
            if surface:
                mf, kf, cf = surface
                dy[-2] = y[-1]
                dy[-1] = (F - kf * y[-2] - cf * y[-1]) / mf
            return dy
        return f

    def end_contact(t, y):
        return ref._law(y) if damper == "clip" else y[0] - (y[-2] if surface else 0.0)
    end_contact.terminal = True
    end_contact.direction = -1

    def start_contact(t, y):
        return y[0] - (y[-2] if surface else 0.0)
    start_contact.terminal = True
    start_contact.direction = 1

    y = np.zeros(2 + nt + (2 if surface else 0))
    y[1] = v0
    if torso:
        y[3] = v0
    t, on = 0.0, True
    for _ in range(max_phases):
        ev = end_contact if on else start_contact
        sol = solve_ivp(rhs(on), (t, duration), y, method=method, rtol=rtol, atol=atol,
                        dense_output=True, events=ev)
        ref.nfev += sol.nfev
        t1 = sol.t[-1]
        ref.phases.append((t, t1, sol.sol, on))
        if sol.status != 1 or t1 >= duration:
            ref.ended_by_event = sol.status == 1
            break
        t, y, on = t1, sol.y_events[0][0].copy(), not on
    return ref

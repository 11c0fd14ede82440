"""One simulation of the child-surface contact model (paper §3), with full histories.

This is the readable reference path: plain Python over time steps, small matrices per
step. The batched kernel (:mod:`pipeline.model.kernel`) implements the same definitions
for millions of parameter sets and is tested against this module to round-off.

Conventions (SI; see ``docs/CONTRACTS.md``)
-------------------------------------------
* Displacements are positive **downward**. The child (head) ``x_c = 0`` at first contact,
  ``v_c(0) = impact_velocity`` (``sqrt(2 g h)`` for a fall from height h); gravity
  ``m g`` acts on the child (and torso) always.
* The surface ``x_f`` is measured from its static equilibrium (so its sensor force is
  tared), ``x_f(0) = v_f(0) = 0``.
* Compression ``delta = x_c - x_f``. The contact (child) force is
  ``F = k delta + c delta_dot`` (Kelvin-Voigt), or with ``contact="hunt_crossley"`` the
  blended law ``F = k delta + c ((1 - s) + s delta / hc_delta_ref) delta_dot`` with
  ``s = hc_blend`` in [0, 1] (default 1): at ``s = 1`` the pure Hunt-Crossley damping
  that vanishes with the compression (``c`` keeps its unit N*s/m and ``hc_delta_ref`` in
  m is the compression at which it reaches ``c``; the standard ``lambda delta delta_dot``
  with ``lambda = c / hc_delta_ref``), at ``s = 0`` exactly Kelvin-Voigt (the law nests
  it), in between a constant part ``(1 - s) c`` plus a compression-proportional part.
* Child: ``m_c a_c = m_c g - F``; surface: ``m_f a_f = F - k_f x_f - c_f v_f``.
  Plate (sensor) force ``k_f x_f + c_f v_f`` (rigid ground: the contact force).
* The child force ``F`` equals ``m_c (g - a_c)``: the paper's "impact force experienced by
  the child, m_c x''_c" differs from it by the weight ``m_c g`` (the paper's displacement
  is measured so that its acceleration excludes gravity).

Unilateral contact and the damper (``damper=``)
-----------------------------------------------
* ``"clip"`` (default): the contact never pulls. The bodies are in contact while
  ``delta > 0`` **and** the contact law gives a compressive force; the force is
  ``max(0, k delta + c delta_dot)`` -- they separate when the damper would turn the force
  tensile (before ``delta`` returns to 0).
* ``"paper"``: the paper's geometric rule only (contact iff ``delta > 0``, eq. 3/5); the
  damper force can be negative near the end of restitution.
At ``delta == 0`` the bodies are in contact iff they are closing (``delta_dot > 0``), so
the first step (``delta = 0``, ``delta_dot = v0``) is a contact step.

Time stepping (``coupling=``)
-----------------------------
Each step is Newmark average acceleration with the contact state and coefficients frozen
over the step and taken from the state at ``t_{i-1}`` (see :mod:`.newmark`); the bilinear
body switches with the previous step's ``|delta|``, ``|delta_dot|`` (secant law).
Hunt-Crossley's compression factor ``(1 - s) + s delta / hc_delta_ref`` is frozen at
the step's midpoint estimate ``delta + dt/2 delta_dot`` from ``t_{i-1}`` (its ``delta``
clipped at 0; keeps second order).

* ``"monolithic"``: the coupled 2-DOF (3 with a torso) Newmark solve per step. If the
  state at the end of the step contradicts the assumed contact state (tensile force under
  "clip" or ``delta < 0`` while in contact; compression with a compressive force while
  separated), the step is recomputed once with the other state.
* ``"staggered"``: exactly the paper's agent-based steps I-IX (§3.2): II contact check on
  the previous step; IV coefficients from the previous step; V the child stepped by
  Newmark with the plate's previous ``x_f, v_f`` as base motion; VI contact re-check with
  ``x_c(t_i) - x_f(t_{i-1})`` (under "clip" also a compressive force); VII the plate loaded
  by the child force ``k (x_c,i - x_f,i-1) + c (v_c,i - v_f,i-1)`` (= the child's inertial
  force net of gravity), or 0; VIII the plate stepped by Newmark. The plate lags the child
  by one step, so the scheme is first order in dt (see the README for measured numbers).
  During the one step in which separation happens the child can feel a small tensile force
  (step II uses the previous state); the plate never receives one under "clip". The
  plate's load at ``t_0`` (needed by its first Newmark step) is the contact force at the
  initial state.

Reported quantities
-------------------
* ``child_force[i]``: the contact law evaluated at the end state of the step ending at
  ``t_i`` with that step's coefficients (Kelvin-Voigt: exactly ``m_c (g - a_c)``; with
  Hunt-Crossley the step's frozen damping makes ``m_c (g - a_c)`` differ from it by
  O(dt)); at ``t_0`` the first step's force at the initial state (``c v0`` for
  Kelvin-Voigt: its known jump at first contact). In the staggered scheme the state is
  ``(x_c,i - x_f,i-1, v_c,i - v_f,i-1)`` (paper step VII) and this force is what the plate
  receives.
* ``contact[i]``: the contact state the law gives at the state of ``t_i``.
* ``contact_duration``: length of the first contact phase, its end located between steps
  by linear interpolation of the (unclipped) contact force ("clip") or of ``delta``
  ("paper"); ``nan`` if the contact has not ended within ``duration``, 0 if none.
* ``peak_*``: the largest value on the step grid and the first time it is reached.
* Sensor: with ``sensor_cutoff_hz`` the plate force passes a 2nd-order Butterworth
  low-pass at the simulation step (zero initial state: the tared plate is at rest before
  contact), before any sampling; ``plate_force_raw`` keeps the unfiltered force.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import ModelError
from . import newmark
from .bodies import BilinearBody, LinearBody
from .surfaces import Rigid, SDOFSurface

COUPLINGS = ("monolithic", "staggered")
DAMPERS = ("clip", "paper")
CONTACTS = ("kelvin_voigt", "hunt_crossley")


@dataclass(frozen=True)
class SimulationResult:
    """Histories (arrays of length n_steps + 1 on the step grid) and summary values, SI.

    ``t`` in s from first contact; ``x_*`` m, ``v_*`` m/s, ``a_*`` m/s^2 (downward
    positive); forces in N (compression positive). Surface arrays are zero on rigid ground;
    ``x_torso``/``v_torso`` are ``None`` for a one-body child.
    """

    t: np.ndarray
    x_child: np.ndarray
    v_child: np.ndarray
    a_child: np.ndarray
    x_surface: np.ndarray
    v_surface: np.ndarray
    a_surface: np.ndarray
    child_force: np.ndarray
    plate_force: np.ndarray
    plate_force_raw: np.ndarray
    contact: np.ndarray
    peak_child_force: float
    peak_plate_force: float
    t_peak_child: float
    t_peak_plate: float
    contact_duration: float
    x_torso: np.ndarray | None = None
    v_torso: np.ndarray | None = None
    settings: dict[str, Any] = field(default_factory=dict)

    def histories(self) -> dict[str, np.ndarray]:
        """The time histories as a name -> array mapping (for CSV/HDF5 output)."""
        out = {k: getattr(self, k) for k in
               ("t", "x_child", "v_child", "a_child", "x_surface", "v_surface", "a_surface",
                "child_force", "plate_force", "plate_force_raw")}
        out["contact"] = self.contact.astype(np.int8)
        if self.x_torso is not None:
            out["x_torso"] = self.x_torso
            out["v_torso"] = self.v_torso
        return out

    def summary(self) -> dict[str, float]:
        """Peak forces (N), their times (s) and the contact duration (s)."""
        return {"peak_child_force": self.peak_child_force,
                "peak_plate_force": self.peak_plate_force,
                "t_peak_child": self.t_peak_child, "t_peak_plate": self.t_peak_plate,
                "contact_duration": self.contact_duration}


# ----------------------------------------------------------------------------- validation
def _choice(name: str, value: str, options: tuple[str, ...]) -> str:
    if value not in options:
        raise ModelError(f"{name} must be one of {', '.join(map(repr, options))}, got {value!r}",
                         field=name)
    return value


def _finite(name: str, value: float, *, positive: bool = False, non_negative: bool = False
            ) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ModelError(f"{name} must be a number, got {value!r}", field=name) from None
    if not math.isfinite(value) or (positive and value <= 0) or (non_negative and value < 0):
        what = "a positive" if positive else "a non-negative" if non_negative else "a"
        raise ModelError(f"{name} must be {what} finite number, got {value!r}", field=name)
    return value


def check_options(*, coupling: str, damper: str, contact: str) -> None:
    """Validate the engine's option strings.

    Raises
    ------
    ModelError
        For an unknown coupling, damper or contact law.
    """
    _choice("coupling", coupling, COUPLINGS)
    _choice("damper", damper, DAMPERS)
    _choice("contact", contact, CONTACTS)


def n_steps_for(duration: float, dt: float) -> int:
    """Number of steps covering ``duration`` (s) at ``dt`` (s): ``ceil(duration/dt)``."""
    return max(1, int(math.ceil(duration / dt - 1e-9)))


# ----------------------------------------------------------------------------- the engine
def _law_force(k: float, c: float, delta: float, ddot: float, *, hunt_crossley: bool,
               hc_ref: float, hc_blend: float = 1.0) -> float:
    """The contact law's (unclipped) force for coefficients k, c at (delta, delta_dot)."""
    if hunt_crossley:
        return k * delta + c * ((1.0 - hc_blend) + hc_blend * delta / hc_ref) * ddot
    return k * delta + c * ddot


def _contact_law(body, delta: float, ddot: float, *, hunt_crossley: bool, hc_ref: float,
                 dt: float, hc_blend: float = 1.0) -> tuple[float, float, float, float]:
    """(k, c, c_step, F_ind): the body's coefficients chosen at this state, the damping
    frozen for the next step, and the law's force at the state (unclipped)."""
    k, c = body.coefficients(delta, ddot)
    if hunt_crossley:
        c_step = c * ((1.0 - hc_blend)
                      + hc_blend * max(0.0, delta + 0.5 * dt * ddot) / hc_ref)
    else:
        c_step = c
    return k, c, c_step, _law_force(k, c, delta, ddot, hunt_crossley=hunt_crossley,
                                    hc_ref=hc_ref, hc_blend=hc_blend)


def _in_contact(delta: float, ddot: float, f_ind: float, clip: bool) -> bool:
    if delta > 0.0:
        return (f_ind > 0.0) if clip else True
    return delta == 0.0 and ddot > 0.0


def _trap(x, v, M, C, K, f0, f1, nm):
    """One Newmark average-acceleration step of ``M a + C v + K x = f`` (f0 at t_{i-1},
    f1 at t_i) from (x, v); returns (x1, v1, a0, a1)."""
    a0 = (f0 - C @ v - K @ x) / M
    xt = x + nm.dt * v + nm.bp * a0
    vt = v + nm.gp * a0
    S = np.diag(M) + nm.g * C + nm.b * K
    a1 = np.linalg.solve(S, f1 - C @ vt - K @ xt)
    return xt + nm.b * a1, vt + nm.g * a1, a0, a1


def _contact_tracking(on, f_ind, delta, dt, clip):
    """Start/end of the first contact phase (interpolated between steps), see module doc."""
    t_start = None
    for i in range(len(on)):
        if t_start is None:
            if on[i]:
                if i == 0:
                    t_start = 0.0
                else:
                    frac = (-delta[i - 1] / (delta[i] - delta[i - 1])
                            if delta[i - 1] <= 0.0 < delta[i] else 1.0)
                    t_start = (i - 1 + frac) * dt
        elif not on[i]:
            if clip and f_ind[i - 1] > 0.0 and f_ind[i] <= 0.0:
                frac = f_ind[i - 1] / (f_ind[i - 1] - f_ind[i])
            elif delta[i - 1] > 0.0 and delta[i] <= 0.0:
                frac = delta[i - 1] / (delta[i - 1] - delta[i])
            else:
                frac = 1.0
            return (i - 1 + frac) * dt - t_start
    return 0.0 if t_start is None else math.nan


def simulate(body: LinearBody | BilinearBody, surface: Rigid | SDOFSurface, /, *,
             impact_velocity: float, dt: float = 1e-5, duration: float = 0.03,
             coupling: str = "monolithic", damper: str = "clip",
             contact: str = "kelvin_voigt", hc_delta_ref: float | None = None,
             hc_blend: float = 1.0, sensor_cutoff_hz: float | None = None, torso_mass: float = 0.0,
             neck_stiffness: float = 0.0, neck_damping: float = 0.0,
             g: float = 9.81) -> SimulationResult:
    """Simulate one impact of ``body`` on ``surface`` (conventions in the module docstring).

    Parameters
    ----------
    body : LinearBody or BilinearBody
        The child's contact mass and contact spring-damper (the head for a two-body child).
    surface : Rigid or SDOFSurface
        Rigid ground (non-interactive model) or a force plate / floor.
    impact_velocity : float
        Child velocity at first contact, m/s, downward positive (``sqrt(2 g h)``).
    dt, duration : float
        Time step and simulated time after first contact, s. ``dt`` must satisfy
        ``dt <= 1/(20 f_max)`` with f_max the highest natural frequency of the coupled
        system with the contact closed.
    coupling : {"monolithic", "staggered"}
        Coupled 2-DOF Newmark solve, or the paper's agent-based scheme (§3.2 I-IX).
    damper : {"clip", "paper"}
        Contact never pulls (``max(0, F)``, separation when the force would turn
        tensile), or the paper's geometric contact rule only.
    contact : {"kelvin_voigt", "hunt_crossley"}
        Contact law; Hunt-Crossley needs ``hc_delta_ref`` (m).
    hc_blend : float
        Hunt-Crossley blend s in [0, 1]: damping ``c ((1 - s) + s delta / hc_delta_ref)``;
        1 (default) the pure Hunt-Crossley law, 0 Kelvin-Voigt. Used only with
        ``contact="hunt_crossley"`` (validated always).
    sensor_cutoff_hz : float, optional
        2nd-order Butterworth low-pass of the plate force (Hz); None: ideal sensor.
    torso_mass, neck_stiffness, neck_damping : float
        Two-body child: a torso (kg) behind the head through a neck spring (N/m) and
        damper (N*s/m); ``torso_mass=0`` (default) is the one-body child.
    g : float
        Gravitational acceleration, m/s^2.

    Returns
    -------
    SimulationResult

    Raises
    ------
    ModelError
        For invalid options or values, or a time step too large for the system.
    TypeError
        For unknown keyword arguments.
    """
    if not isinstance(body, (LinearBody, BilinearBody)):
        raise ModelError(f"body must be a LinearBody or BilinearBody, got {type(body).__name__}",
                         field="body")
    if not isinstance(surface, (Rigid, SDOFSurface)):
        raise ModelError(f"surface must be Rigid or SDOFSurface, got {type(surface).__name__}",
                         field="surface")
    check_options(coupling=coupling, damper=damper, contact=contact)
    v0 = _finite("impact_velocity", impact_velocity)
    dt = newmark.coefficients(dt).dt
    duration = _finite("duration", duration, positive=True)
    g = _finite("g", g, non_negative=True)
    m_t = _finite("torso_mass", torso_mass, non_negative=True)
    k_n = _finite("neck_stiffness", neck_stiffness, non_negative=True)
    c_n = _finite("neck_damping", neck_damping, non_negative=True)
    two_body = m_t > 0
    if two_body and k_n <= 0:
        raise ModelError("a two-body child (torso_mass > 0) needs neck_stiffness > 0",
                         field="neck_stiffness")
    hunt = contact == "hunt_crossley"
    hc_ref = 1.0
    if hunt:
        if hc_delta_ref is None:
            raise ModelError("contact='hunt_crossley' needs hc_delta_ref (m)", field="hc_delta_ref")
        hc_ref = _finite("hc_delta_ref", hc_delta_ref, positive=True)
    hc_s = _finite("hc_blend", hc_blend)
    if not 0.0 <= hc_s <= 1.0:
        raise ModelError(f"hc_blend must be a number in [0, 1] (the Hunt-Crossley blend s), "
                         f"got {hc_s!r}", field="hc_blend")
    rigid = isinstance(surface, Rigid)
    f_max = newmark.max_natural_frequency_hz(
        body.mass, body.max_stiffness,
        m_surface=None if rigid else surface.mass, k_surface=None if rigid else surface.stiffness,
        m_torso=m_t if two_body else None, k_neck=k_n if two_body else None)
    newmark.check_dt(dt, f_max)
    if sensor_cutoff_hz is not None:
        newmark.butter2_coefficients(sensor_cutoff_hz, dt)  # validates the cutoff
    nm = newmark.coefficients(dt)
    clip = damper == "clip"
    n = n_steps_for(duration, dt)

    # DOF layout: 0 head (contact mass), [torso], [surface].
    it = 1 if two_body else None
    jf = (2 if two_body else 1) if not rigid else None
    nd = 1 + two_body + (not rigid)
    M = np.zeros(nd)
    M[0] = body.mass
    Kb = np.zeros((nd, nd))
    Cb = np.zeros((nd, nd))
    fg = np.zeros(nd)
    fg[0] = body.mass * g
    if two_body:
        M[it] = m_t
        fg[it] = m_t * g
        for (a, b, s) in ((0, 0, 1), (it, it, 1), (0, it, -1), (it, 0, -1)):
            Kb[a, b] += s * k_n
            Cb[a, b] += s * c_n
    if not rigid:
        M[jf] = surface.mass
        Kb[jf, jf] += surface.stiffness
        Cb[jf, jf] += surface.damping

    def contact_matrices(kk, cc):
        Kc = np.zeros((nd, nd))
        Cc = np.zeros((nd, nd))
        Kc[0, 0], Cc[0, 0] = kk, cc
        if not rigid:
            Kc[0, jf] = Kc[jf, 0] = -kk
            Kc[jf, jf] = kk
            Cc[0, jf] = Cc[jf, 0] = -cc
            Cc[jf, jf] = cc
        return Kc, Cc

    X = np.zeros((n + 1, nd))
    V = np.zeros((n + 1, nd))
    A = np.zeros((n + 1, nd))
    F = np.zeros(n + 1)          # child (contact) force
    P = np.zeros(n + 1)          # force transmitted to the surface
    on = np.zeros(n + 1, bool)
    f_ind = np.zeros(n + 1)
    V[0, 0] = v0
    if two_body:
        V[0, it] = v0

    def rel(x, v):
        xs = x[jf] if not rigid else 0.0
        vs = v[jf] if not rigid else 0.0
        return x[0] - xs, v[0] - vs

    for i in range(1, n + 2):
        d0, dd0 = rel(X[i - 1], V[i - 1])
        kk, cc, cs, fi = _contact_law(body, d0, dd0, hunt_crossley=hunt, hc_ref=hc_ref, dt=dt,
                                      hc_blend=hc_s)

        def law(d, dd):
            return _law_force(kk, cc, d, dd, hunt_crossley=hunt, hc_ref=hc_ref, hc_blend=hc_s)
        s1 = _in_contact(d0, dd0, fi, clip)
        on[i - 1], f_ind[i - 1] = s1, fi
        if i == 1:
            F[0] = law(d0, dd0) if s1 else 0.0
            P[0] = F[0]
        if i == n + 1:
            break
        if coupling == "monolithic":
            def step(state):
                Kc, Cc = contact_matrices(kk, cs) if state else contact_matrices(0.0, 0.0)
                x1, v1, a0, a1 = _trap(X[i - 1], V[i - 1], M, Cb + Cc, Kb + Kc, fg, fg, nm)
                d1, dd1 = rel(x1, v1)
                return x1, v1, a0, a1, law(d1, dd1)
            x1, v1, a0, a1, f1 = step(s1)
            d1 = rel(x1, v1)[0]
            if s1:
                contra = d1 < 0.0 or (clip and f1 < 0.0)
            else:
                contra = d1 > 0.0 and ((not clip) or f1 > 0.0)
            state = s1
            if contra:
                state = not s1
                x1, v1, a0, a1, f1 = step(state)
            X[i], V[i], A[i] = x1, v1, a1
            if i == 1:
                A[0] = a0
            F[i] = f1 if state else 0.0
            P[i] = F[i]
        else:  # the paper's staggered agent-based scheme, steps I-IX
            xf = X[i - 1, jf] if not rigid else 0.0
            vf = V[i - 1, jf] if not rigid else 0.0
            nc = 1 + two_body
            xc, vc = X[i - 1, :nc], V[i - 1, :nc]
            Kc = Kb[:nc, :nc].copy()
            Cc = Cb[:nc, :nc].copy()
            fc = fg[:nc].copy()
            if s1:  # III/IV: base excitation and this step's coefficients
                Kc[0, 0] += kk
                Cc[0, 0] += cs
                fc[0] += kk * xf + cs * vf
            xc1, vc1, ac0, ac1 = _trap(xc, vc, M[:nc], Cc, Kc, fc, fc, nm)      # V
            Fi = law(xc1[0] - xf, vc1[0] - vf) if s1 else 0.0
            s2 = (xc1[0] - xf > 0.0) and ((not clip) or Fi > 0.0)             # VI
            Pi = Fi if s2 else 0.0                                             # VII
            X[i, :nc], V[i, :nc], A[i, :nc] = xc1, vc1, ac1
            if i == 1:
                A[0, :nc] = ac0
            if not rigid:                                                      # VIII
                xs1, vs1, as0, as1 = _trap(
                    X[i - 1, jf:jf + 1], V[i - 1, jf:jf + 1], M[jf:jf + 1],
                    Cb[jf:jf + 1, jf:jf + 1], Kb[jf:jf + 1, jf:jf + 1],
                    np.array([P[i - 1]]), np.array([Pi]), nm)
                X[i, jf], V[i, jf], A[i, jf] = xs1[0], vs1[0], as1[0]
                if i == 1:
                    A[0, jf] = as0[0]
            F[i], P[i] = Fi, Pi

    t = np.arange(n + 1) * dt
    xs = X[:, jf] if not rigid else np.zeros(n + 1)
    vs = V[:, jf] if not rigid else np.zeros(n + 1)
    as_ = A[:, jf] if not rigid else np.zeros(n + 1)
    plate_raw = P.copy() if rigid else surface.stiffness * xs + surface.damping * vs
    if sensor_cutoff_hz is not None and math.isfinite(sensor_cutoff_hz):
        from scipy import signal  # an independent implementation of the kernel's filter
        b, a = signal.butter(2, sensor_cutoff_hz, fs=1.0 / dt)
        plate = signal.lfilter(b, a, plate_raw)
    else:
        plate = plate_raw.copy()
    delta = X[:, 0] - xs
    ic, ip = int(np.argmax(F)), int(np.argmax(plate))
    settings = dict(coupling=coupling, damper=damper, contact=contact, dt=dt, duration=duration,
                    impact_velocity=v0, g=g, hc_delta_ref=hc_delta_ref if hunt else None,
                    hc_blend=hc_s if hunt else None,
                    sensor_cutoff_hz=sensor_cutoff_hz, torso_mass=m_t,
                    neck_stiffness=k_n, neck_damping=c_n)
    return SimulationResult(
        t=t, x_child=X[:, 0].copy(), v_child=V[:, 0].copy(), a_child=A[:, 0].copy(),
        x_surface=xs.copy(), v_surface=vs.copy(), a_surface=as_.copy(),
        child_force=F, plate_force=plate, plate_force_raw=plate_raw, contact=on,
        peak_child_force=float(F[ic]), peak_plate_force=float(plate[ip]),
        t_peak_child=float(t[ic]), t_peak_plate=float(t[ip]),
        contact_duration=float(_contact_tracking(on, f_ind, delta, dt, clip)),
        x_torso=X[:, it].copy() if two_body else None,
        v_torso=V[:, it].copy() if two_body else None, settings=settings)

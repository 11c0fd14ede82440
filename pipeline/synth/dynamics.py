"""The generator's own continuous-time impact dynamics (never ``pipeline.model``).

A falling infant dummy meets the force plate's top plate. The system is integrated with
classic fourth-order Runge-Kutta at a fine step (default 1 microsecond during and around
contact, 10x the pipeline model's Newmark step and a different scheme), with the instant
of every contact onset located exactly (the state is stepped to the crossing, so the force
jump of a Kelvin-Voigt contact does not cost accuracy). This is deliberately more detailed
than any model the pipeline fits: synthetic data must not come from the fitted model.

Degrees of freedom (SI units, lab z up, metres; the plate surface rests at z = 0)::

    z_h, v_h   head contact point (the undeformed bottom of the head) and its velocity
    q,  dq     neck deformation: torso position minus head position minus rest length
    u,  du     top-plate displacement, positive DOWN, from its static equilibrium
    w,  dw     second plate mode (``plate_second_mode``, ``m_2 > 0``): deflection of the
               plate under the head relative to its rigid-body motion u, positive DOWN
    z_l, v_l   a limb (hand/foot) contact point that may strike the plate after the head
    y_i, dy_i  states of a 2nd-order Butterworth anti-alias filter applied to the three
               force signals [head contact force, limb contact force, plate sensor force]

Forces::

    delta   = -u - w - z_h            (compression of the head contact, m)
    F_c     = contact(delta, d delta) (>= 0, on the head, upward; on the plate, downward)
    F_neck  = k_n q + c_n dq          (pulls the head up when the torso lags above)
    F_l     = max(0, k_l delta_l + c_l d delta_l)   limb contact, Kelvin-Voigt clipped
    F_p     = k_f u + c_f du          plate sensor force, tared (compression positive)

Head contact law (``contact``): stiffness and damping *coefficients* that depend on the
current compression and compression rate, as in paper Fig. 4 (bilinear: k1 below x_bl,
alpha_k*k1 above; c1 below v_bl, alpha_c*c1 above), switched smoothly with a logistic
of relative width ``w_frac`` and evaluated on the current state (not lagged like the paper's
agent-based scheme). The damping term is multiplied by ``(1 - s) + s * delta / x_ref``
(Hunt-Crossley style, ``s`` = tensionless strength): with s = 1 the damping vanishes with
the compression, so the contact cannot pull. The total is clipped at ``-f_pull`` (N, the
pull-off force; 0 by default: no adhesion): while ``delta >= 0`` the contact carries the
law's force as long as it is above ``-f_pull`` -- with ``f_pull > 0`` the (damper's)
tension is transmitted to the plate (``adhesive_contact``) -- and it separates where the
law's force would fall below ``-f_pull`` (the force jumps from ``-f_pull`` to 0) or where
``delta`` returns to 0 (a jump from the law's tension there to 0).

Second plate mode (``m_2 > 0``, SDOF surface only): of the top mass ``m_f`` a share
``m_2`` (kg) under the head moves with ``u + w`` and is joined to the rest (``m_f - m_2``,
on the sensors, moving with ``u``) by a spring-damper ``k_2``, ``c_2`` (the plate's bending
stiffness): ``m_2 (u + w)'' = F_c - F_2`` and ``(m_f - m_2) u'' = F_l + F_2 - k_f u -
c_f du`` with ``F_2 = k_2 w + c_2 dw``. The sensors still measure ``k_f u + c_f du``; the
coupled plate has two modes (the second above the first by about ``sqrt(k_2 / m_2) /
f_1``). The limb strikes the rigid-body part ``u``. With ``m_2 = 0`` (default) w = dw = 0.

If the surface is rigid (``rigid`` flag) u = du = 0 and F_p = F_c + F_l.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ..errors import ModelError

# Parameter vector layout (one row per trial). Names -> column index.
PARAM_NAMES = (
    "m_h", "k1", "c1", "x_bl", "v_bl", "alpha_k", "alpha_c", "bilinear", "w_frac",
    "hc_s", "hc_xref",
    "m_t", "k_n", "c_n",
    "m_f", "k_f", "c_f", "rigid",
    "m_l", "k_l", "c_l", "limb", "z_l0", "v_l0",
    "filt", "w_a", "zeta_a",
    "g", "v0",
    "f_pull",
    "m_2", "k_2", "c_2",
)
P = {name: i for i, name in enumerate(PARAM_NAMES)}
N_STATE = 16
# Output channels recorded at every sample instant.
OUT_NAMES = ("F_c", "F_l", "F_p", "Fc_f", "Fl_f", "Fp_f", "z_h", "z_t_rel", "z_l", "u",
             "v_h", "dq", "v_l", "du", "w", "dw")
N_OUT = len(OUT_NAMES)
# Peaks tracked at every integration step.
PEAK_NAMES = ("F_p_max", "t_F_p_max", "F_c_max", "t_F_c_max", "Fp_f_max", "t_Fp_f_max",
              "delta_max", "t_separation", "F_p_min_after")
N_PEAK = len(PEAK_NAMES)


@numba.njit(cache=True, inline="always")
def _logistic(z):
    if z > 40.0:
        return 1.0
    if z < -40.0:
        return 0.0
    return 1.0 / (1.0 + math.exp(-z))


@numba.njit(cache=True)
def contact_law(delta, ddelta, p):
    """Unclipped head contact law in N (may be negative) at compression ``delta`` >= 0."""
    k = p[1]
    c = p[2]
    if p[7] > 0.0:
        wx = p[8] * p[3]
        wv = p[8] * p[4]
        k = k * (1.0 + (p[5] - 1.0) * _logistic((delta - p[3]) / wx))
        c = c * (1.0 + (p[6] - 1.0) * _logistic((abs(ddelta) - p[4]) / wv))
    s = p[9]
    if s > 0.0:
        c = c * ((1.0 - s) + s * delta / p[10])
    return k * delta + c * ddelta


@numba.njit(cache=True)
def contact_force(delta, ddelta, p):
    """Head contact force in N (>= 0) for compression ``delta`` (m) and rate (m/s)."""
    if delta < 0.0:
        return 0.0
    f = contact_law(delta, ddelta, p)
    return f if f > -p[29] else 0.0


@numba.njit(cache=True)
def _forces(y, p, out):
    """Fill ``out`` with [F_c, F_l, F_p, F_neck] for state ``y``."""
    delta = -y[4] - y[14] - y[0]
    ddelta = -y[5] - y[15] - y[1]
    fc = contact_force(delta, ddelta, p)
    fl = 0.0
    if p[21] > 0.0:
        dl = -y[4] - y[6]
        if dl >= 0.0:
            fl = p[19] * dl + p[20] * (-y[5] - y[7])
            if fl < 0.0:
                fl = 0.0
    if p[17] > 0.0:
        fp = fc + fl
    else:
        fp = p[15] * y[4] + p[16] * y[5]
    fn = 0.0
    if p[11] > 0.0:
        fn = p[12] * y[2] + p[13] * y[3]
    out[0] = fc
    out[1] = fl
    out[2] = fp
    out[3] = fn


@numba.njit(cache=True)
def _rhs(y, p, dy, f):
    _forces(y, p, f)
    fc, fl, fp, fn = f[0], f[1], f[2], f[3]
    g = p[27]
    a_h = -g + (fc + fn) / p[0]
    dy[0] = y[1]
    dy[1] = a_h
    if p[11] > 0.0:
        a_t = -g - fn / p[11]
        dy[2] = y[3]
        dy[3] = a_t - a_h
    else:
        dy[2] = 0.0
        dy[3] = 0.0
    if p[17] > 0.0:
        dy[4] = 0.0
        dy[5] = 0.0
        dy[14] = 0.0
        dy[15] = 0.0
    elif p[30] > 0.0:
        f2 = p[31] * y[14] + p[32] * y[15]
        a_u = (fl + f2 - p[15] * y[4] - p[16] * y[5]) / (p[14] - p[30])
        dy[4] = y[5]
        dy[5] = a_u
        dy[14] = y[15]
        dy[15] = (fc - f2) / p[30] - a_u
    else:
        dy[4] = y[5]
        dy[5] = (fc + fl - p[15] * y[4] - p[16] * y[5]) / p[14]
        dy[14] = 0.0
        dy[15] = 0.0
    if p[21] > 0.0:
        dy[6] = y[7]
        dy[7] = -g + fl / p[18]
    else:
        dy[6] = 0.0
        dy[7] = 0.0
    if p[24] > 0.0:
        w = p[25]
        z = p[26]
        for i in range(3):
            j = 8 + 2 * i
            dy[j] = y[j + 1]
            dy[j + 1] = w * w * (f[i] - y[j]) - 2.0 * z * w * y[j + 1]
    else:
        for j in range(8, 14):
            dy[j] = 0.0


@numba.njit(cache=True)
def _rk4(y, h, p, out, k1, k2, k3, k4, tmp, f):
    n = y.shape[0]
    _rhs(y, p, k1, f)
    for i in range(n):
        tmp[i] = y[i] + 0.5 * h * k1[i]
    _rhs(tmp, p, k2, f)
    for i in range(n):
        tmp[i] = y[i] + 0.5 * h * k2[i]
    _rhs(tmp, p, k3, f)
    for i in range(n):
        tmp[i] = y[i] + h * k3[i]
    _rhs(tmp, p, k4, f)
    for i in range(n):
        out[i] = y[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@numba.njit(cache=True, inline="always")
def _gaps(y, p):
    """Signed compressions of the head and limb contacts (m; >= 0 means touching)."""
    dh = -y[4] - y[14] - y[0]
    dl = -y[4] - y[6] if p[21] > 0.0 else -1.0
    return dh, dl


@numba.njit(cache=True)
def _switch(y, p, which):
    """Continuous switching function of contact ``which`` (0 head, 1 limb), in N.

    min(k * compression, unclipped law + f_pull): positive exactly while the contact
    carries load, so its zero crossings are the onsets (compression reaches 0 while the law
    pushes) and the releases (the law reaches -f_pull: 0 without adhesion; or the
    compression returns to 0) of the contact. It is continuous in the state although the
    force jumps at an adhesive release.
    """
    if which == 0:
        d = -y[4] - y[14] - y[0]
        dd = -y[5] - y[15] - y[1]
        law = contact_law(d if d > 0.0 else 0.0, dd, p) + p[29]
        kd = p[1] * d
    else:
        if p[21] <= 0.0:
            return -1.0
        d = -y[4] - y[6]
        dd = -y[5] - y[7]
        law = p[19] * (d if d > 0.0 else 0.0) + p[20] * dd
        kd = p[19] * d
    return kd if kd < law else law


@numba.njit(cache=True)
def _step_with_events(y, h, p, out, k1, k2, k3, k4, tmp, f, y0, ya):
    """One RK4 step of size ``h``, split at every contact onset or release inside it.

    The switching instant is found by regula falsi (Illinois) on ``_switch``, stepping
    from the start of the sub-step; at an onset the state is snapped onto the contact
    surface (a round-off-level correction) so that the next stage already sees contact.
    Splitting keeps RK4 fourth-order although the contact force jumps (Kelvin-Voigt
    onset) or kinks (release) there.
    """
    n = y.shape[0]
    for i in range(n):
        y0[i] = y[i]
    remaining = h
    for _guard in range(8):
        _rk4(y0, remaining, p, out, k1, k2, k3, k4, tmp, f)
        which = -1
        fa = 0.0
        fb = 0.0
        for w in range(2):
            s0 = _switch(y0, p, w)
            s1 = _switch(out, p, w)
            if (s0 > 0.0) != (s1 > 0.0) and s0 != 0.0:
                which = w
                fa = s0
                fb = s1
                break
        if which < 0:
            return
        a = 0.0
        b = remaining
        tau = b
        side = 0
        for _ in range(80):
            tau = (a * fb - b * fa) / (fb - fa)
            _rk4(y0, tau, p, ya, k1, k2, k3, k4, tmp, f)
            fm = _switch(ya, p, which)
            if abs(fm) < 1e-12 or (b - a) < 1e-16:
                break
            if (fm > 0.0) == (fa > 0.0):
                a, fa = tau, fm
                if side == -1:
                    fb *= 0.5
                side = -1
            else:
                b, fb = tau, fm
                if side == 1:
                    fa *= 0.5
                side = 1
        onset = fa <= 0.0
        if onset:
            # Snap onto the surface if the compression (not the law) is what crossed.
            if which == 0:
                if p[1] * (-ya[4] - ya[14] - ya[0]) <= contact_law(
                        0.0, -ya[5] - ya[15] - ya[1], p) + p[29]:
                    ya[0] = -ya[4] - ya[14]
            else:
                ya[6] = -ya[4]
        for i in range(n):
            y0[i] = ya[i]
        remaining = remaining - tau
        if remaining <= 1e-15:
            for i in range(n):
                out[i] = y0[i]
            return
    _rk4(y0, remaining, p, out, k1, k2, k3, k4, tmp, f)


@numba.njit(cache=True)
def integrate_trial(p, y_init, t0, t_first, n_samples, fs, n_fine, n_coarse,
                    fine_window, out, peaks):
    """Integrate one trial from the contact instant ``t0`` and record it at sample instants.

    Parameters
    ----------
    p : (N_PARAM,) float64 parameters (``PARAM_NAMES``).
    y_init : (N_STATE,) state at ``t0`` (s, recording time; the head just touches).
    t_first : first sample instant >= t0 (s).
    n_samples : number of sample instants t_first + i/fs to record.
    fs : sampling rate (Hz).
    n_fine, n_coarse : RK4 sub-steps per sample interval near/in contact and in flight.
    fine_window : s after t0 during which the fine step is always used.
    out : (n_samples, N_OUT) float64, filled.
    peaks : (N_PEAK,) float64, filled.
    """
    n = y_init.shape[0]
    y = y_init.copy()
    nxt = np.empty(n)
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    tmp = np.empty(n)
    y0 = np.empty(n)
    ya = np.empty(n)
    f = np.empty(4)
    for i in range(N_PEAK):
        peaks[i] = 0.0
    peaks[7] = np.nan
    peaks[8] = 0.0
    in_first_contact = True

    t = t0
    dt_interval = 1.0 / fs
    for i_s in range(n_samples):
        t_target = t_first + i_s * dt_interval
        span = t_target - t
        if span > 0.0:
            # Choose the step: fine while in or near a contact or shortly after impact.
            gh, gl = _gaps(y, p)
            speed = abs(y[1]) + abs(y[5]) + abs(y[7]) + 1.0
            margin = speed * 2.0 * dt_interval
            fine = (t - t0 < fine_window) or (gh > -margin) or (gl > -margin)
            nsub = n_fine if fine else n_coarse
            nsub = max(1, int(math.ceil(nsub * span / dt_interval - 1e-9)))
            h = span / nsub
            for _ in range(nsub):
                _step_with_events(y, h, p, nxt, k1, k2, k3, k4, tmp, f, y0, ya)
                for j in range(n):
                    y[j] = nxt[j]
                t += h
                _forces(y, p, f)
                if f[2] > peaks[0]:
                    peaks[0] = f[2]
                    peaks[1] = t
                if f[0] > peaks[2]:
                    peaks[2] = f[0]
                    peaks[3] = t
                fpf = y[12] if p[24] > 0.0 else f[2]
                if fpf > peaks[4]:
                    peaks[4] = fpf
                    peaks[5] = t
                dlt = -y[4] - y[14] - y[0]
                if in_first_contact:
                    if dlt > peaks[6]:
                        peaks[6] = dlt
                    # released: no head force (with adhesion: the switch says so, the
                    # force itself is tensile before the release)
                    released = (f[0] <= 0.0) if p[29] <= 0.0 else (_switch(y, p, 0) <= 0.0)
                    if released and t > t0:
                        peaks[7] = t
                        in_first_contact = False
                else:
                    if f[2] < peaks[8] and t - peaks[7] < 0.05:
                        peaks[8] = f[2]
            t = t_target
        _forces(y, p, f)
        out[i_s, 0] = f[0]
        out[i_s, 1] = f[1]
        out[i_s, 2] = f[2]
        if p[24] > 0.0:
            out[i_s, 3] = y[8]
            out[i_s, 4] = y[10]
            out[i_s, 5] = y[12]
        else:
            out[i_s, 3] = f[0]
            out[i_s, 4] = f[1]
            out[i_s, 5] = f[2]
        out[i_s, 6] = y[0]
        out[i_s, 7] = y[2]
        out[i_s, 8] = y[6]
        out[i_s, 9] = y[4]
        out[i_s, 10] = y[1]
        out[i_s, 11] = y[3]
        out[i_s, 12] = y[7]
        out[i_s, 13] = y[5]
        out[i_s, 14] = y[14]
        out[i_s, 15] = y[15]


def energy(samples: np.ndarray, p: np.ndarray, /) -> np.ndarray:
    """Mechanical energy (J) at each recorded sample of :func:`run` (rows of ``samples``).

    Kinetic + gravitational (heights from z = 0) + plate spring (the plate's gravity is
    balanced at its static equilibrium, from which ``u`` is measured) + neck spring + the
    *linear* contact springs (k1, k_l) (+ the second plate mode's kinetic and spring
    energy). Exactly conserved only without damping and without
    the bilinear/Hunt-Crossley laws; used by the tests.
    """
    o = {name: samples[:, i] for i, name in enumerate(OUT_NAMES)}
    g = p[P["g"]]
    e = 0.5 * p[P["m_h"]] * o["v_h"] ** 2 + p[P["m_h"]] * g * o["z_h"]
    if p[P["m_t"]] > 0:
        vt = o["v_h"] + o["dq"]
        e = e + (0.5 * p[P["m_t"]] * vt ** 2 + p[P["m_t"]] * g * (o["z_h"] + o["z_t_rel"])
                 + 0.5 * p[P["k_n"]] * o["z_t_rel"] ** 2)
    if p[P["rigid"]] <= 0 and p[P["m_2"]] > 0:
        m2 = p[P["m_2"]]
        e = e + (0.5 * (p[P["m_f"]] - m2) * o["du"] ** 2 + 0.5 * m2 * (o["du"] + o["dw"]) ** 2
                 + 0.5 * p[P["k_f"]] * o["u"] ** 2 + 0.5 * p[P["k_2"]] * o["w"] ** 2)
    elif p[P["rigid"]] <= 0:
        e = e + 0.5 * p[P["m_f"]] * o["du"] ** 2 + 0.5 * p[P["k_f"]] * o["u"] ** 2
    if p[P["limb"]] > 0:
        dl = np.clip(-o["u"] - o["z_l"], 0.0, None)
        e = e + (0.5 * p[P["m_l"]] * o["v_l"] ** 2 + p[P["m_l"]] * g * o["z_l"]
                 + 0.5 * p[P["k_l"]] * dl ** 2)
    d = np.clip(-o["u"] - o["w"] - o["z_h"], 0.0, None)
    return e + 0.5 * p[P["k1"]] * d ** 2


def initial_state(p: np.ndarray) -> np.ndarray:
    """State at the head's contact instant: head on the surface moving down at ``v0``.

    The plate is at rest, the neck undeformed (free fall loads nothing), the limb at
    ``z_l0`` moving with ``v_l0`` (m/s, negative = down), filters at rest.
    """
    y = np.zeros(N_STATE)
    y[0] = 0.0
    y[1] = -p[P["v0"]]
    y[6] = p[P["z_l0"]] if p[P["limb"]] > 0 else 1.0
    y[7] = p[P["v_l0"]] if p[P["limb"]] > 0 else 0.0
    return y


def run(p: np.ndarray, /, *, t0: float, t_first: float, n_samples: int, fs: float,
        dt_fine: float = 1e-6, dt_coarse: float = 5e-5,
        fine_window: float = 0.06) -> tuple[np.ndarray, np.ndarray]:
    """Simulate one trial; return (samples (n_samples, N_OUT), peaks (N_PEAK,)).

    ``dt_fine`` and ``dt_coarse`` are upper bounds on the RK4 step in s (the step is
    adjusted so that each sample interval ``1/fs`` holds a whole number of steps).

    Raises
    ------
    ModelError
        If ``p`` has the wrong length or non-finite entries, a step/rate is not > 0, or
        the second plate mode's mass/stiffness are out of range.
    """
    p = np.ascontiguousarray(p, dtype=np.float64)
    if p.shape != (len(PARAM_NAMES),):
        raise ModelError(f"parameter vector must have {len(PARAM_NAMES)} entries "
                         f"({', '.join(PARAM_NAMES)}), got shape {p.shape}", field="p")
    if not np.all(np.isfinite(p)):
        bad = [n for n, v in zip(PARAM_NAMES, p) if not np.isfinite(v)]
        raise ModelError(f"parameters must be finite, got non-finite {bad}", field="p")
    if dt_fine <= 0 or dt_coarse <= 0 or fs <= 0:
        raise ModelError("dt_fine, dt_coarse and fs must be > 0", field="dt")
    m2 = float(p[P["m_2"]])
    if m2 < 0 or (m2 > 0 and p[P["rigid"]] <= 0 and not (m2 < p[P["m_f"]] and p[P["k_2"]] > 0)):
        raise ModelError(f"second plate mode needs 0 < m_2 < m_f and k_2 > 0, got m_2 = {m2!r} "
                         f"kg, m_f = {float(p[P['m_f']])!r} kg, k_2 = {float(p[P['k_2']])!r} N/m",
                         field="m_2")
    n_fine = max(1, int(round(1.0 / (fs * dt_fine))))
    n_coarse = max(1, int(round(1.0 / (fs * dt_coarse))))
    out = np.zeros((n_samples, N_OUT))
    peaks = np.zeros(N_PEAK)
    integrate_trial(p, initial_state(p), float(t0), float(t_first), int(n_samples), float(fs),
                    n_fine, n_coarse, float(fine_window), out, peaks)
    return out, peaks


def default_params(**overrides: float) -> np.ndarray:
    """A parameter vector with plausible linear-body values (for tests and examples).

    Head 0.21 kg at 70 Hz, zeta 0.25; AMTI BP400600 datasheet plate (15 kg, 370 Hz, 1 %);
    no torso, limb, filter, adhesion or second plate mode; g = 9.81 m/s^2; v0 = sqrt(2 g 0.5 m).
    """
    m, f, z = 0.21, 70.0, 0.25
    w = 2 * np.pi * f
    mf, ff, zf = 15.0, 370.0, 0.01
    wf = 2 * np.pi * ff
    vals = dict(m_h=m, k1=m * w * w, c1=2 * z * m * w, x_bl=2.5e-3, v_bl=1.5, alpha_k=1.0,
                alpha_c=1.0, bilinear=0.0, w_frac=0.02, hc_s=0.0, hc_xref=3e-3,
                m_t=0.0, k_n=0.0, c_n=0.0,
                m_f=mf, k_f=mf * wf * wf, c_f=2 * zf * mf * wf, rigid=0.0,
                m_l=0.02, k_l=0.0, c_l=0.0, limb=0.0, z_l0=1.0, v_l0=0.0,
                filt=0.0, w_a=2 * np.pi * 300.0, zeta_a=1 / np.sqrt(2.0),
                g=9.81, v0=np.sqrt(2 * 9.81 * 0.5), f_pull=0.0, m_2=0.0, k_2=0.0, c_2=0.0)
    for k, v in overrides.items():
        if k not in P:
            raise TypeError(f"unknown parameter {k!r}")
        vals[k] = v
    return np.array([vals[n] for n in PARAM_NAMES], dtype=np.float64)

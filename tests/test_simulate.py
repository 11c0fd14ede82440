"""The single-simulation engine against truth: closed form, solve_ivp, convergence, energy.

Numbers measured here (reference problem: child 0.21 kg, 70 Hz, zeta 0.25, v0 = sqrt(2 g
0.5 m), default plate) are quoted in the README section "The contact model".
"""

import math

import numpy as np
import pytest
from scipy.optimize import brentq, minimize_scalar

from pipeline.errors import ModelError
from pipeline.model import reference
from pipeline.model.bodies import BilinearBody, LinearBody
from pipeline.model.simulate import simulate
from pipeline.model.surfaces import Rigid, SDOFSurface, force_plate

G = 9.81
V0 = math.sqrt(2 * G * 0.5)
CHILD = LinearBody.from_modal(0.21, 70.0, 0.25)
PLATE = force_plate()


# ----------------------------------------------------------------------------- closed form
def analytic_rigid(body, v0, *, damper, g=G):
    """Damped SDOF m x'' + c x' + k x = m g, x(0)=0, x'(0)=v0, on rigid ground: returns
    (contact end, peak force, rebound velocity) from the closed-form solution."""
    m, k, c = body.mass, body.stiffness, body.damping
    w = math.sqrt(k / m)
    z = c / (2 * math.sqrt(k * m))
    wd = w * math.sqrt(1 - z * z)
    xs = m * g / k
    A, B = -xs, (v0 - z * w * xs) / wd

    def x(t):
        return xs + np.exp(-z * w * t) * (A * np.cos(wd * t) + B * np.sin(wd * t))

    def v(t):
        return np.exp(-z * w * t) * ((-z * w * A + wd * B) * np.cos(wd * t)
                                     + (-z * w * B - wd * A) * np.sin(wd * t))

    def F(t):
        return k * x(t) + c * v(t)

    ind = F if damper == "clip" else x
    tt = np.linspace(1e-9, 2 * math.pi / wd, 20001)
    vals = ind(tt)
    i = int(np.argmax(vals < 0))           # first sign change to negative
    t_end = brentq(ind, tt[i - 1], tt[i], xtol=1e-15, rtol=1e-15)
    tf = np.linspace(0, t_end, 20001)
    j = int(np.argmax(F(tf)))
    r = minimize_scalar(lambda s: -F(s), bounds=(tf[max(j - 1, 0)], tf[min(j + 1, 20000)]),
                        method="bounded", options={"xatol": 1e-14})
    return t_end, max(-r.fun, F(0.0)), v(t_end)


@pytest.mark.parametrize("coupling", ["monolithic", "staggered"])
def test_rigid_clip_matches_closed_form(coupling):
    t_end, f_peak, v_reb = analytic_rigid(CHILD, V0, damper="clip")
    T = 0.012
    r = simulate(CHILD, Rigid(), impact_velocity=V0, dt=1e-5, duration=T, coupling=coupling)
    np.testing.assert_allclose(r.contact_duration, t_end, rtol=2e-5)
    np.testing.assert_allclose(r.peak_child_force, f_peak, rtol=1e-5)
    # after separation the child flies under gravity: v(T) = v_rebound + g (T - t_end)
    np.testing.assert_allclose(r.v_child[-1], v_reb + G * (T - t_end), rtol=1e-5)
    assert v_reb < 0 and r.v_child[-1] < 0      # it rebounds (upward)
    assert np.all(r.child_force[r.t > t_end + 2e-5] == 0.0)
    # rigid: the ground gets the contact force, never a pull (staggered: the child can feel
    # one small tensile step at separation, paper step II; the ground does not)
    np.testing.assert_array_equal(r.plate_force, np.maximum(r.child_force, 0.0))


def test_rigid_paper_damper_matches_closed_form():
    # the paper's geometric rule: contact until x returns to 0, tensile damper force allowed
    t_end, f_peak, v_reb = analytic_rigid(CHILD, V0, damper="paper")
    T = 0.012
    r = simulate(CHILD, Rigid(), impact_velocity=V0, dt=2e-6, duration=T, damper="paper")
    np.testing.assert_allclose(r.contact_duration, t_end, rtol=1e-5)
    np.testing.assert_allclose(r.peak_child_force, f_peak, rtol=1e-5)
    # the switch at delta = 0 with a non-zero damper force is first order in dt
    np.testing.assert_allclose(r.v_child[-1], v_reb + G * (T - t_end), rtol=1e-3)
    assert r.child_force[r.contact].min() < -1.0     # the damper did pull at the end


def test_undamped_rigid_rebound_is_elastic():
    body = LinearBody(0.21, CHILD.stiffness, 0.0)
    t_end, _, v_reb = analytic_rigid(body, V0, damper="clip")
    np.testing.assert_allclose(v_reb, -V0, rtol=1e-12)       # truth itself: elastic
    r = simulate(body, Rigid(), impact_velocity=V0, dt=1e-5, duration=0.01)
    np.testing.assert_allclose(r.contact_duration, t_end, rtol=1e-5)
    np.testing.assert_allclose(r.v_child[-1], -V0 + G * (0.01 - t_end), rtol=1e-5)


# --------------------------------------------------------------------- independent solver
@pytest.fixture(scope="module")
def ref_plate():
    return reference.solve_contact(CHILD.mass, CHILD.stiffness, CHILD.damping, V0,
                                   surface=(PLATE.mass, PLATE.stiffness, PLATE.damping),
                                   duration=0.02)


def test_monolithic_matches_dop853_on_the_plate(ref_plate):
    r = simulate(CHILD, PLATE, impact_velocity=V0, dt=1e-5, duration=0.02)
    f_ref, t_ref = ref_plate.peak_child_force()
    np.testing.assert_allclose(r.peak_child_force, f_ref, rtol=1e-4)
    np.testing.assert_allclose(r.peak_plate_force, ref_plate.peak_plate_force()[0], rtol=1e-4)
    np.testing.assert_allclose(r.contact_duration, ref_plate.contact_end, rtol=1e-5)
    assert abs(r.t_peak_child - t_ref) <= 1e-5


def test_two_body_and_hunt_crossley_match_dop853():
    torso = (0.5, 2.0e4, 20.0)
    for kw, rkw in [
        (dict(torso_mass=torso[0], neck_stiffness=torso[1], neck_damping=torso[2]),
         dict(torso=torso)),
        (dict(contact="hunt_crossley", hc_delta_ref=0.002), dict(hc_delta_ref=0.002)),
    ]:
        ref = reference.solve_contact(CHILD.mass, CHILD.stiffness, CHILD.damping, V0,
                                      surface=(PLATE.mass, PLATE.stiffness, PLATE.damping),
                                      duration=0.015, **rkw)
        r = simulate(CHILD, PLATE, impact_velocity=V0, dt=1e-5, duration=0.015, **kw)
        np.testing.assert_allclose(r.peak_child_force, ref.peak_child_force()[0], rtol=1e-4)
        np.testing.assert_allclose(r.peak_plate_force, ref.peak_plate_force()[0], rtol=1e-4)
        np.testing.assert_allclose(r.contact_duration, ref.contact_end, rtol=1e-4)



def _blended_truth(s, d_ref, duration=0.015):
    """solve_ivp (DOP853, tight tolerances) of the blended Hunt-Crossley contact of CHILD
    on PLATE, F = k d + c ((1 - s) + s d / d_ref) d', the contact phase ending where F
    reaches 0 (damper "clip"): (dense solution of the contact phase, its end time)."""
    from scipy.integrate import solve_ivp

    m, k, c = CHILD.mass, CHILD.stiffness, CHILD.damping
    mf, kf, cf = PLATE.mass, PLATE.stiffness, PLATE.damping

    def force(y):
        d, dd = y[0] - y[2], y[1] - y[3]
        return k * d + c * ((1 - s) + s * d / d_ref) * dd

    def rhs(t, y):
        f = force(y)
        return [y[1], G - f / m, y[3], (f - kf * y[2] - cf * y[3]) / mf]

    def release(t, y):
        return force(y) if t > 1e-7 else 1.0
    release.terminal, release.direction = True, -1
    sol = solve_ivp(rhs, (0.0, duration), [0.0, V0, 0.0, 0.0], method="DOP853", rtol=1e-11,
                    atol=1e-14, events=release, dense_output=True)
    return sol.sol, float(sol.t_events[0][0])


@pytest.mark.parametrize("s", [0.3, 1.0])
def test_blended_hunt_crossley_matches_solve_ivp(s):
    """The blended law c ((1 - s) + s d / d_ref) against an independent adaptive solver
    over the whole contact phase (second-order Newmark at dt = 1e-5 s)."""
    d_ref = 0.004
    truth, t_end = _blended_truth(s, d_ref)
    r = simulate(CHILD, PLATE, impact_velocity=V0, dt=1e-5, duration=0.015,
                 contact="hunt_crossley", hc_delta_ref=d_ref, hc_blend=s)
    np.testing.assert_allclose(r.contact_duration, t_end, rtol=2e-5)    # measured 1.7e-6
    inside = r.t < t_end - 2e-5
    y = truth(r.t[inside])
    f_true = CHILD.stiffness * (y[0] - y[2]) + CHILD.damping * (
        (1 - s) + s * (y[0] - y[2]) / d_ref) * (y[1] - y[3])
    p_true = PLATE.stiffness * y[2] + PLATE.damping * y[3]
    np.testing.assert_allclose(r.child_force[inside], f_true, rtol=0,
                               atol=1e-3 * f_true.max())
    np.testing.assert_allclose(r.plate_force[inside], p_true, rtol=0,
                               atol=1e-3 * p_true.max())      # measured 1.9e-4


@pytest.mark.parametrize("coupling", ["monolithic", "staggered"])
@pytest.mark.parametrize("damper", ["clip", "paper"])
def test_hunt_crossley_at_blend_zero_is_kelvin_voigt(coupling, damper):
    """hc_blend = 0 nests Kelvin-Voigt: the same histories, to round-off."""
    body = BilinearBody.from_modal(0.21, 70.0, 0.25, x_bl=0.004, v_bl=1.5, alpha_k=2.0,
                                   alpha_c=0.5)
    kw = dict(impact_velocity=V0, duration=0.02, coupling=coupling, damper=damper)
    kv = simulate(body, PLATE, **kw)
    hc = simulate(body, PLATE, contact="hunt_crossley", hc_delta_ref=0.003, hc_blend=0.0,
                  **kw)
    for name in ("child_force", "plate_force", "x_child", "x_surface"):
        np.testing.assert_allclose(getattr(hc, name), getattr(kv, name), rtol=1e-12,
                                   atol=1e-12 * np.abs(getattr(kv, name)).max(), err_msg=name)
    assert hc.contact_duration == pytest.approx(kv.contact_duration, rel=1e-12)


# ----------------------------------------------------------------------------- convergence
DTS = np.array([4e-5, 2e-5, 1e-5, 5e-6])
T_CHECK = np.arange(1, 38) * 4e-4          # on every grid of DTS, up to 14.8 ms


def _slope(dts, errs):
    return np.polyfit(np.log(dts), np.log(errs), 1)[0]


@pytest.fixture(scope="module")
def convergence_runs():
    runs = {}
    for coupling in ("monolithic", "staggered"):
        runs[coupling] = [simulate(CHILD, PLATE, impact_velocity=V0, dt=dt, duration=0.015,
                                   coupling=coupling) for dt in DTS]
    return runs


def _at(r, dt, t):
    return r.plate_force[np.rint(t / dt).astype(int)]


def test_monolithic_is_second_order(ref_plate, convergence_runs):
    f_ref = ref_plate.plate_force(T_CHECK)
    scale = np.max(np.abs(f_ref))
    errs = [np.max(np.abs(_at(r, dt, T_CHECK) - f_ref)) / scale
            for r, dt in zip(convergence_runs["monolithic"], DTS)]
    slope = _slope(DTS, errs)
    assert 1.9 < slope < 2.1, (slope, errs)
    np.testing.assert_allclose(errs[2], 3.7e-4, rtol=0.2)      # measured at dt = 1e-5


def test_staggered_order_and_lag_error(ref_plate, convergence_runs):
    f_peak_ref = ref_plate.peak_child_force()[0]
    stag, mono = convergence_runs["staggered"], convergence_runs["monolithic"]
    # peak child force: the one-step lag of the plate makes the scheme first order
    err_peak = [abs(r.peak_child_force / f_peak_ref - 1) for r in stag]
    assert 0.85 < _slope(DTS, err_peak) < 1.15, err_peak
    np.testing.assert_allclose(err_peak[2], 1.9e-5, rtol=0.25)   # measured at dt = 1e-5
    # lag error: staggered minus monolithic plate force history, relative to its peak
    scale = np.max(np.abs(ref_plate.plate_force(T_CHECK)))
    lag = [np.max(np.abs(_at(s, dt, T_CHECK) - _at(m, dt, T_CHECK))) / scale
           for s, m, dt in zip(stag, mono, DTS)]
    assert 0.85 < _slope(DTS, lag) < 1.35, lag
    np.testing.assert_allclose(lag[2], 9.4e-5, rtol=0.25)        # measured at dt = 1e-5


# ----------------------------------------------------------------------------- energy
def _energy(r, body, surface, g=G):
    delta = r.x_child - r.x_surface
    e = 0.5 * body.mass * r.v_child ** 2 - body.mass * g * r.x_child
    e = e + np.where(r.contact, 0.5 * body.stiffness * np.maximum(delta, 0) ** 2, 0.0)
    return e + 0.5 * surface.mass * r.v_surface ** 2 + 0.5 * surface.stiffness * r.x_surface ** 2


def test_energy_conserved_without_damping():
    body = LinearBody(CHILD.mass, CHILD.stiffness, 0.0)
    surf = SDOFSurface(PLATE.mass, PLATE.stiffness, 0.0)
    drift = []
    for dt in (2e-5, 1e-5):
        r = simulate(body, surf, impact_velocity=V0, dt=dt, duration=0.012)
        e = _energy(r, body, surf)
        e0 = e[0]
        inside = r.contact & np.roll(r.contact, -1)
        inside[-1] = False
        # within the contact phase the trapezoidal rule conserves it to round-off
        np.testing.assert_allclose(e[inside], e0, rtol=1e-11)
        drift.append(abs(e[-1] - e0) / e0)
    # the only error is the separation step: second order in dt and small
    assert drift[1] < 2e-5          # measured 9.3e-6 at dt = 1e-5
    assert drift[1] < drift[0] / 3


# ----------------------------------------------------------------------------- model rules
def test_bilinear_uses_previous_step_coefficients_secant_force():
    body = BilinearBody.from_modal(0.21, 70.0, 0.25, x_bl=0.004, v_bl=1.5, alpha_k=2.0,
                                   alpha_c=0.5)
    r = simulate(body, PLATE, impact_velocity=V0, dt=1e-5, duration=0.01)
    d = r.x_child - r.x_surface
    dd = r.v_child - r.v_surface
    i = np.nonzero(r.contact[:-1] & (r.child_force[1:] > 0))[0] + 1   # contact steps
    k = np.where(np.abs(d[i - 1]) > body.x_bl, body.k2, body.k1)
    c = np.where(np.abs(dd[i - 1]) > body.v_bl, body.c2, body.c1)
    np.testing.assert_allclose(r.child_force[i], k * d[i] + c * dd[i], rtol=1e-10, atol=1e-9)
    assert np.any(np.abs(d[i - 1]) > body.x_bl) and np.any(np.abs(dd[i - 1]) > body.v_bl)
    assert np.any(np.abs(dd[i - 1]) <= body.v_bl)


def test_bilinear_with_unit_ratios_is_the_linear_body():
    bl = BilinearBody(CHILD.mass, CHILD.stiffness, CHILD.damping, x_bl=0.001, v_bl=0.1,
                      alpha_k=1.0, alpha_c=1.0)
    a = simulate(bl, PLATE, impact_velocity=V0, duration=0.01)
    b = simulate(CHILD, PLATE, impact_velocity=V0, duration=0.01)
    np.testing.assert_array_equal(a.plate_force, b.plate_force)


def test_sensor_filter_lowers_and_delays_the_peak():
    raw = simulate(CHILD, Rigid(), impact_velocity=V0, duration=0.02)
    filt = simulate(CHILD, Rigid(), impact_velocity=V0, duration=0.02, sensor_cutoff_hz=150.0)
    np.testing.assert_array_equal(filt.plate_force_raw, raw.plate_force)
    assert filt.peak_plate_force < 0.95 * raw.peak_plate_force
    assert filt.t_peak_plate > raw.t_peak_plate
    # DC gain 1: the impulse transmitted (integral of the force) is preserved
    np.testing.assert_allclose(np.trapezoid(filt.plate_force, filt.t),
                               np.trapezoid(raw.plate_force, raw.t), rtol=2e-3)


def test_staggered_equals_monolithic_on_rigid_ground_while_in_contact():
    a = simulate(CHILD, Rigid(), impact_velocity=V0, duration=0.006)
    b = simulate(CHILD, Rigid(), impact_velocity=V0, duration=0.006, coupling="staggered")
    np.testing.assert_allclose(a.child_force, b.child_force, rtol=1e-12)


def test_zero_impact_velocity_still_makes_contact_under_gravity():
    r = simulate(CHILD, PLATE, impact_velocity=0.0, duration=0.06)
    # resting contact: the force settles at the weight m g (decay e^-6.6) and never pulls
    assert r.contact[5:].all()
    np.testing.assert_allclose(r.child_force[-1], CHILD.mass * G, rtol=5e-3)
    assert r.child_force.min() >= 0.0
    assert math.isnan(r.contact_duration)        # still in contact at the end


# ----------------------------------------------------------------------------- errors
@pytest.mark.parametrize("kw, match", [
    (dict(dt=2e-4), r"dt = 0.0002 s is too large .* need dt <= 1/\(20 f_max\)"),
    (dict(dt=-1e-5), "time step dt must be a positive"),
    (dict(coupling="implicit"), "coupling must be one of 'monolithic', 'staggered'"),
    (dict(damper="soft"), "damper must be one of 'clip', 'paper'"),
    (dict(contact="hunt_crossley"), "needs hc_delta_ref"),
    (dict(contact="hunt_crossley", hc_delta_ref=0.003, hc_blend=1.5),
     r"hc_blend must be a number in \[0, 1\] .*got 1.5"),
    (dict(hc_blend=float("nan")), "hc_blend must be a finite number"),
    (dict(torso_mass=0.5), "needs neck_stiffness > 0"),
    (dict(sensor_cutoff_hz=60000.0), "below the Nyquist frequency"),
    (dict(duration=0.0), "duration must be a positive"),
    (dict(impact_velocity=float("nan")), "impact_velocity must be a finite"),
])
def test_bad_options_raise_model_error(kw, match):
    args = dict(impact_velocity=V0)
    args.update(kw)
    with pytest.raises(ModelError, match=match):
        simulate(CHILD, PLATE, **args)


def test_unknown_keyword_raises_type_error():
    with pytest.raises(TypeError, match="unexpected keyword argument 'speed'"):
        simulate(CHILD, PLATE, impact_velocity=V0, speed=3.0)


def test_wrong_part_types():
    with pytest.raises(ModelError, match="body must be a LinearBody or BilinearBody"):
        simulate("child", PLATE, impact_velocity=V0)
    with pytest.raises(ModelError, match="surface must be Rigid or SDOFSurface"):
        simulate(CHILD, 15.0, impact_velocity=V0)

"""The exact sampler (pipeline.model.exact) against independent truth.

* Linear contact models against an independent high-accuracy solver written here from the
  model's definitions (scipy DOP853 at rtol 1e-12 with located contact events).
* The paper's parameter ranges: the exact plate force is the limit of the batched Newmark
  kernel as its step goes to 0 (linear bodies: second order; bilinear: first order, the
  kernel switches one step late), within 0.1 of the generator's 0.25 N noise floor.
* Hunt-Crossley contact (RK4 in contact) equals the kernel's converged (Richardson) force.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from pipeline.errors import ModelError
from pipeline.model import exact, kernel

G = 9.81
NOISE_N = 0.25            # the generator's Fz noise sd
BOUND_N = 0.1 * NOISE_N   # issue 16: model error within 0.1 of the noise floor
T = np.arange(-2, 26) * 1e-3 + 0.37e-3   # 1 kHz samples, a sub-sample impact


def _kc(m, f, z):
    k = m * (2 * math.pi * f) ** 2
    return k, 2 * z * math.sqrt(k * m)


def _reference(p, t, *, rigid=False, sensor_hz=None, torso=None):
    """Plate force of the linear (Kelvin-Voigt, clip) model by DOP853 with events."""
    m, k, c, v0 = p["mass"], p["stiffness"], p["damping"], p["impact_velocity"]
    mf = p.get("surface_mass", 1.0)
    kf = p.get("surface_stiffness", 0.0)
    cf = p.get("surface_damping", 0.0)
    mt, kn, cn = torso if torso else (1.0, 0.0, 0.0)
    wc = 2 * math.pi * sensor_hz if sensor_hz else 0.0

    def force(y, on):
        d = y[0] - (0.0 if rigid else y[4])
        dd = y[1] - (0.0 if rigid else y[5])
        return (k * d + c * dd) if on else 0.0

    def plate(y, on):
        return force(y, on) if rigid else kf * y[4] + cf * y[5]

    def rhs(_, y, on):
        F = force(y, on)
        Fn = kn * (y[2] - y[0]) + cn * (y[3] - y[1]) if torso else 0.0
        a_f = 0.0 if rigid else (F - kf * y[4] - cf * y[5]) / mf
        dy = [y[1], G - F / m + Fn / m, y[3], G - Fn / mt if torso else 0.0, y[5], a_f,
              y[7], wc * wc * (plate(y, on) - y[6]) - math.sqrt(2) * wc * y[7]]
        if rigid:
            dy[4] = dy[5] = 0.0
        return dy

    y = np.zeros(8)
    y[1] = v0
    if torso:
        y[3] = v0
    t0, on, segs = 0.0, True, []
    t_end = float(t[-1]) + 1e-6
    while t0 < t_end:
        if on:
            ev = lambda _, y, on: force(y, True)          # noqa: E731
            ev.direction = -1
        else:
            ev = lambda _, y, on: y[0] - (0.0 if rigid else y[4])   # noqa: E731
            ev.direction = 1
        ev.terminal = True
        sol = solve_ivp(rhs, (t0, t_end), y, method="DOP853", rtol=1e-12, atol=1e-14,
                        args=(on,), events=ev, dense_output=True, max_step=2e-5)
        segs.append((t0, sol.t[-1], sol.sol, on))
        t0, y = sol.t[-1], sol.y[:, -1].copy()
        if sol.status == 1:
            on = not on
            t0 += 1e-12
    out = np.zeros(t.size)
    for i, ti in enumerate(t):
        if ti < 0:
            continue
        for a, b, s, o in segs:
            if a <= ti <= b + 1e-12:
                yy = s(min(ti, b))
                out[i] = yy[6] if sensor_hz else plate(yy, o)
                break
    return out


def _plate(m=0.21, f=70.0, z=0.25, *, mf=17.25, ff=350.0, zf=0.05, h=0.5):
    k, c = _kc(m, f, z)
    kf, cf = _kc(mf, ff, zf)
    return dict(mass=m, stiffness=k, damping=c, impact_velocity=math.sqrt(2 * G * h),
                surface_mass=mf, surface_stiffness=kf, surface_damping=cf)


@pytest.mark.parametrize("case", ["plate", "rigid", "two_body", "sensor", "issue16"])
def test_linear_models_equal_an_independent_solver(case):
    kw, ref_kw = {}, {}
    p = _plate()
    if case == "rigid":
        p = {k: v for k, v in p.items() if not k.startswith("surface")}
        kw, ref_kw = {"surface": "rigid"}, {"rigid": True}
    elif case == "two_body":
        kn, cn = _kc(0.12, 35.0, 0.15)
        p.update(torso_mass=0.12, neck_stiffness=kn, neck_damping=cn)
        kw, ref_kw = {"two_body": True}, {"torso": (0.12, kn, cn)}
    elif case == "sensor":
        p["sensor_cutoff_hz"] = 300.0
        kw, ref_kw = {"sensor": True}, {"sensor_hz": 300.0}
    elif case == "issue16":  # the issue's child: 0.1 kg, 150 Hz, 5 %, 1.1 m, datasheet plate
        p = _plate(0.1, 150.0, 0.05, mf=15.0, ff=370.0, zf=0.01, h=1.1)
    got = exact.sample_batch(p, sample_times=T, return_samples=True, **kw).samples[0]
    ref = _reference(p, T, **ref_kw)
    # measured agreement ~1e-6 N; the bound is issue 16's 0.1 x noise
    assert_allclose(got, ref, rtol=0, atol=1e-3)
    assert np.max(np.abs(got - ref)) < BOUND_N


def test_the_issue16_case_shows_the_newmark_error_it_removes():
    p = _plate(0.1, 150.0, 0.05, mf=15.0, ff=370.0, zf=0.01, h=1.1)
    t = T[T >= 0]
    ex = exact.sample_batch(p, sample_times=t, return_samples=True).samples[0]
    errs = []
    for dt in (1e-5, 5e-6, 2.5e-6):
        y = kernel.simulate_batch(p, dt=dt, duration=0.03, sample_times=t,
                                  return_samples=True).samples[0]
        errs.append(float(np.sqrt(np.mean((y - ex) ** 2))))
    assert errs[0] > 0.1               # the issue: 0.23 N rms at 1e-5
    # Newmark converges to the exact solution at second order
    assert_allclose(errs[0] / errs[1], 4.0, rtol=0.15)
    assert_allclose(errs[1] / errs[2], 4.0, rtol=0.15)


def _paper_sets(n, *, seed, bilinear):
    rng = np.random.default_rng(seed)
    dummy = 0.35
    out = []
    plates = [(17.25, 350.0, 0.05), (15.0, 370.0, 0.01), (30.0, 200.0, 0.03)]
    for i in range(n):
        m = dummy * rng.uniform(0.25, 1.0)
        f = math.exp(rng.uniform(math.log(5.0), math.log(200.0)))
        z = rng.uniform(0.01, 0.7)
        mf, ff, zf = plates[i % 3]
        p = _plate(m, f, z, mf=mf, ff=ff, zf=zf, h=rng.uniform(0.1, 1.1))
        if bilinear:
            # break points as fractions of the linear model's scales (as identify does)
            v0 = p["impact_velocity"]
            x_max = v0 / (2 * math.pi * f)
            p.update(x_bl=rng.uniform(0.25, 0.75) * x_max, v_bl=rng.uniform(0.25, 0.75) * v0,
                     alpha_k=math.exp(rng.uniform(math.log(0.25), math.log(5.0))),
                     alpha_c=math.exp(rng.uniform(math.log(0.25), math.log(5.0))))
        out.append(p)
    return {k: np.array([p[k] for p in out]) for k in out[0]}


def test_linear_paper_ranges_are_the_kernels_limit():
    P = _paper_sets(24, seed=3, bilinear=False)
    t = T[T >= 0]
    ex = exact.sample_batch(P, sample_times=t, return_samples=True).samples
    fine = kernel.simulate_batch(P, dt=5e-7, duration=0.03, sample_times=t,
                                 return_samples=True).samples
    coarse = kernel.simulate_batch(P, dt=1e-6, duration=0.03, sample_times=t,
                                   return_samples=True).samples
    e_fine = np.max(np.abs(fine - ex), axis=1)
    e_coarse = np.max(np.abs(coarse - ex), axis=1)
    assert np.all(e_fine < BOUND_N / 4)
    # second order: halving the step quarters the distance to the exact solution
    big = e_coarse > 1e-4
    assert_allclose(e_coarse[big] / e_fine[big], 4.0, rtol=0.25)


def test_bilinear_paper_ranges_are_the_kernels_limit():
    P = _paper_sets(24, seed=5, bilinear=True)
    t = T[T >= 0]
    ex = exact.sample_batch(P, sample_times=t, return_samples=True,
                            body="bilinear").samples
    errs = []
    for dt in (2e-6, 2.5e-7, 3.125e-8):
        y = kernel.simulate_batch(P, body="bilinear", dt=dt, duration=0.03, sample_times=t,
                                  return_samples=True).samples
        errs.append(np.max(np.abs(y - ex), axis=1))
    e1, e2, e3 = errs
    # The kernel switches branches one step late (first order); its distance to the exact
    # solution falls with the step (measured 5-13x per 8x, erratic with the switch's phase
    # in the step). Where the switch makes the
    # force jump hard (stiff children, alpha far from 1) the kernel needs steps far below
    # 1e-6 s to come within the noise: up to 26 N off at 2 us in this draw, which is the
    # case for exact event location.
    moved = e1 > 0.02
    assert moved.sum() >= 10
    assert np.all(e3[moved] < e1[moved] / 8), (e1, e3)
    assert np.median(e2[moved] / e3[moved]) > 4.0
    assert np.all(e3 < NOISE_N), e3.max()


def test_padded_rows_equal_separate_calls():
    p = _plate()
    t1 = np.arange(20) * 1e-3 + 0.2e-3
    t2 = np.arange(25) * 1e-3 + 0.7e-3
    meas1 = np.linspace(0, 100, 20)
    meas2 = np.linspace(0, 50, 25)
    st = np.vstack([np.concatenate([t1, t1[-1] + 1e-3 * np.arange(1, 6)]), t2])
    meas = np.vstack([np.concatenate([meas1, np.zeros(5)]), meas2])
    both = exact.sample_batch(p, sample_times=st, measured=meas, n_valid=[20, 25]).rss
    a = exact.sample_batch(p, sample_times=t1, measured=meas1).rss[0]
    b = exact.sample_batch(p, sample_times=t2, measured=meas2).rss[0]
    assert_allclose(both, [a, b], rtol=1e-12)


def test_parallel_and_serial_paths_agree():
    P = _paper_sets(300, seed=11, bilinear=True)
    t = T[T >= 0]
    big = exact.sample_batch(P, sample_times=t, return_samples=True, body="bilinear").samples
    small = np.vstack([exact.sample_batch({k: v[i:i + 50] for k, v in P.items()},
                                          sample_times=t, return_samples=True,
                                          body="bilinear").samples
                       for i in range(0, 300, 50)])
    assert_allclose(big, small, rtol=0, atol=1e-12)


def test_one_plate_batch_equals_sets_alone():
    # one plate and step: the batch shares its separated mode (exact._shared_separated);
    # alone, each set makes its own. Same operations on the same numbers: equal exactly,
    # on the serial and the parallel loop.
    P = _paper_sets(60, seed=12, bilinear=True)
    for k, v in _plate(mf=15.0, ff=370.0, zf=0.01).items():
        if k.startswith("surface_"):
            P[k] = np.full(60, v)
    t = T[T >= 0]
    u0, first = exact._shared_separated(
        exact.kernel.pack_params(P, rigid=False, bilinear=True, hunt=False, two_body=False,
                                 sensor=False, caller="test")[0],
        np.full(60, 1e-3), np.arange(60) % 3 + 1, rigid=False, two_body=False, sensor=False)
    assert sorted(set(u0)) == [0, 1, 2] and len(first) == 3
    for serial_below in (exact.SERIAL_BELOW, 2):
        both = exact.sample_batch(P, sample_times=t, return_samples=True, body="bilinear",
                                  serial_below=serial_below).samples
        alone = np.vstack([exact.sample_batch({k: v[i:i + 1] for k, v in P.items()},
                                              sample_times=t, return_samples=True,
                                              body="bilinear").samples for i in range(60)])
        assert_allclose(both, alone, rtol=0, atol=0)


def _bilinear_sampler(n_sets: int, seed: int):
    """A bilinear sampler on one plate and drop with paper-range bodies: (sampler, plate,
    body, instants, measured)."""
    P = _paper_sets(n_sets, seed=seed, bilinear=True)
    plate = {k: v for k, v in _plate(mf=15.0, ff=370.0, zf=0.01, h=0.5).items()
             if k.startswith("surface_") or k == "impact_velocity"}
    body = {k: P[k] for k in exact.Sampler.VARYING}
    t = T[T >= 0]
    meas = np.linspace(0.0, 300.0, t.size)
    return exact.Sampler(plate, sample_times=t, body="bilinear", measured=meas), plate, \
        body, t, meas


def test_sampler_equals_sample_batch_and_refuses_alike():
    # the prepared quick path (exact.Sampler) runs the same batch as sample_batch
    s, plate, body, t, meas = _bilinear_sampler(40, seed=13)
    for lo, hi in ((0, 1), (1, 17), (17, 40)):   # the first call checks, the rest reuse
        part = {k: v[lo:hi] for k, v in body.items()}
        got = s(part, return_samples=True)
        ref = exact.sample_batch({**plate, **part}, sample_times=t, body="bilinear",
                                 measured=meas, return_samples=True)
        assert_allclose(got.rss, ref.rss, rtol=0, atol=0)
        assert_allclose(got.samples, ref.samples, rtol=0, atol=0)
    assert s._template is not None
    with pytest.raises(ModelError, match=r"mass must be a positive finite number \(kg\), got -0.1"):
        s({**{k: v[:1] for k, v in body.items()}, "mass": np.array([-0.1])})


def test_sampler_offset_equals_shifted_instants():
    # a nuisance offset on the quick path is sample_batch at the shifted instants (the
    # first instants may then fall before contact: the tared plate at rest). Equal to
    # rounding: the quick path steps by the unshifted instants' spacing, sample_batch by
    # the shifted ones' (an ulp apart)
    s, plate, body, t, meas = _bilinear_sampler(12, seed=15)
    for offset in (0.0, 3.7e-4, -1.3e-3):    # the first call (offset 0) prepares
        got = s(body, return_samples=True, offset=offset)
        ref = exact.sample_batch({**plate, **body}, sample_times=t + offset,
                                 body="bilinear", measured=meas, return_samples=True)
        assert_allclose(got.rss, ref.rss, rtol=1e-11, atol=0)
        assert_allclose(got.samples, ref.samples, rtol=0, atol=1e-9)  # N, of ~1e3
    assert np.all(got.samples[:, 0] == 0.0)    # the instant before contact
    with pytest.raises(ModelError, match="offset must be finite seconds, got nan"):
        s(body, offset=float("nan"))


def test_sampler_stop_above_keeps_every_set_below_it():
    # sets whose RSS exceeds their stop value may stop early: below it the RSS is exact,
    # above it the returned value lies between the stop value and the full RSS
    P = _paper_sets(120, seed=14, bilinear=False)
    plate = {k: v for k, v in _plate(mf=15.0, ff=370.0, zf=0.01, h=0.5).items()
             if k.startswith("surface_") or k == "impact_velocity"}
    body = {k: P[k] for k in ("mass", "stiffness", "damping")}
    t = T[T >= 0]
    meas = np.linspace(0.0, 300.0, t.size)
    s = exact.Sampler(plate, sample_times=t, measured=meas)
    full = s(body).rss
    stop = np.full(120, np.quantile(full, 0.4))
    got = s(body, stop_above=stop).rss
    keep = full <= stop
    assert 30 < keep.sum() < 90
    assert_allclose(got[keep], full[keep], rtol=0, atol=0)
    assert np.all(got[~keep] > stop[~keep]) and np.all(got[~keep] <= full[~keep])
    assert np.mean(got[~keep] < full[~keep]) > 0.5     # most of them stopped early


def test_refusals_name_what_was_expected():
    p = _plate()
    with pytest.raises(ModelError, match="contact must be 'kelvin_voigt' or 'hunt_crossley'"):
        exact.sample_batch(p, sample_times=T, contact="hertz")
    with pytest.raises(ModelError, match="sample_batch needs parameter.*hc_delta_ref"):
        exact.sample_batch(p, sample_times=T, contact="hunt_crossley")
    with pytest.raises(ModelError, match=r"hc_blend must be a finite number in \[0, 1\]"):
        exact.sample_batch({**p, "hc_delta_ref": 1e-3, "hc_blend": 1.5}, sample_times=T,
                           contact="hunt_crossley")
    with pytest.raises(ModelError, match="evenly spaced"):
        exact.sample_batch(p, sample_times=[0.0, 1e-3, 3e-3])
    with pytest.raises(TypeError, match="unknown parameter"):
        exact.sample_batch({**p, "masss": 1.0}, sample_times=T)
    with pytest.raises(ModelError, match="sample_batch needs parameter.*surface_mass"):
        exact.sample_batch({k: v for k, v in p.items() if k != "surface_mass"},
                           sample_times=T)
    with pytest.raises(ModelError, match="mass must be a positive finite number"):
        exact.sample_batch({**p, "mass": -1.0}, sample_times=T)
    with pytest.raises(ModelError, match=r"measured must have shape \(28,\)"):
        exact.sample_batch(p, sample_times=T, measured=np.zeros(3))


def test_hunt_crossley_equals_the_converged_kernel():
    P = _paper_sets(12, seed=7, bilinear=False)
    P["hc_delta_ref"] = 0.5 * P["impact_velocity"] / (2 * math.pi * 70.0)
    P["hc_blend"] = np.linspace(0.0, 1.0, P["mass"].size)
    t = T[T >= 0]
    ex = exact.sample_batch(P, sample_times=t, return_samples=True,
                            contact="hunt_crossley").samples
    kw = dict(contact="hunt_crossley", duration=0.03, sample_times=t, return_samples=True)
    y = kernel.simulate_batch(P, dt=5e-7, **kw).samples
    y2 = kernel.simulate_batch(P, dt=2.5e-7, **kw).samples
    conv = y2 + (y2 - y) / 3          # Richardson: the kernel is second order
    assert np.max(np.abs(ex - conv)) < BOUND_N / 5
    # hc_blend = 0 is the Kelvin-Voigt model, exactly
    kv = exact.sample_batch({k: v[:1] for k, v in P.items()
                             if k not in ("hc_delta_ref", "hc_blend")},
                            sample_times=t, return_samples=True).samples
    assert_allclose(ex[:1], kv, rtol=0, atol=1e-12)


def test_rows_are_the_kernels_parameters_in_order():
    """The sampler reads parameters through the kernel's pack_params: same rows, same order."""
    assert exact._FIELDS[:-1] == kernel.FIELDS
    names = {exact._MH: "mass", exact._V0: "impact_velocity", exact._KF: "surface_stiffness",
             exact._XBL: "x_bl", exact._FC: "sensor_cutoff_hz", exact._CN: "neck_damping",
             exact._HCR: "hc_delta_ref", exact._HCS: "hc_blend"}
    assert all(exact._FIELDS[i] == n for i, n in names.items())
    with pytest.raises(TypeError, match=r"unknown parameter\(s\) \['hc_blend'\]"):
        exact.sample_batch({**_plate(), "hc_blend": 0.5}, sample_times=T)


def test_padded_rows_continue_each_trial_at_its_own_spacing():
    # the one padding of several trials for sample_batch's n_valid (diagnosis, rss_across)
    t = [np.arange(4) * 1e-3 + 2e-4, np.arange(2) * 5e-4, np.array([3e-4])]
    y = [np.array([1.0, 2.0, 3.0, 4.0]), np.array([5.0, 6.0]), np.array([7.0])]
    rows, meas, nk = exact.padded_rows(t, y, single_step=1e-3)
    assert_allclose(rows, [[2e-4, 12e-4, 22e-4, 32e-4], [0.0, 5e-4, 10e-4, 15e-4],
                           [3e-4, 13e-4, 23e-4, 33e-4]], rtol=0, atol=1e-15)
    assert_allclose(meas, [[1, 2, 3, 4], [5, 6, 0, 0], [7, 0, 0, 0]], rtol=0, atol=0)
    assert nk.tolist() == [4, 2, 1] and nk.dtype == np.int64
    # each padded row is a valid sample_batch row: the RSS stops at the trial's length
    p = {"mass": 0.2, "stiffness": 4e4, "damping": 40.0, "impact_velocity": 3.0,
         "surface_mass": 15.0, "surface_stiffness": 8e7, "surface_damping": 700.0}
    r = exact.sample_batch({k: np.full(3, v) for k, v in p.items()}, sample_times=rows,
                           measured=meas, n_valid=nk)
    for j in range(3):
        alone = exact.sample_batch(p, sample_times=t[j], measured=y[j])
        assert_allclose(r.rss[j], alone.rss[0], rtol=1e-12)
    with pytest.raises(ModelError, match=r"trial 2: need matching instants and samples "
                                         r"\(at least 2\), got \(1,\) and \(1,\)"):
        exact.padded_rows(t, y)
    with pytest.raises(ModelError, match=r"trial 0: .* got \(4,\) and \(3,\)"):
        exact.padded_rows([t[0]], [y[0][:3]], single_step=1e-3)
    with pytest.raises(ModelError, match="3 trials' instants but 2 trials' samples"):
        exact.padded_rows(t, y[:2], single_step=1e-3)

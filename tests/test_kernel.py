"""The batched numba kernel agrees with the single-simulation path to round-off."""

import math

import numpy as np
import pytest

from pipeline.errors import ModelError
from pipeline.model import kernel
from pipeline.model.bodies import BilinearBody, LinearBody
from pipeline.model.simulate import simulate
from pipeline.model.surfaces import Rigid, SDOFSurface, force_plate

G = 9.81
V0 = math.sqrt(2 * G * 0.5)
PLATE = force_plate()
RTOL = 1e-9
SAMPLE_T = np.linspace(-0.001, 0.0149, 23) + 3.3e-7     # off the step grid, some before 0
FIELDS = ("peak_child_force", "peak_plate_force", "t_peak_child", "t_peak_plate",
          "contact_duration")

# A few deliberately different sets: reference child, heavy/soft, light/stiff, slow impact
SETS = [
    dict(mass=0.21, f=70.0, z=0.25, v0=V0, surf=(15.0, 370.0, 0.01)),
    dict(mass=0.9, f=25.0, z=0.45, v0=2.0, surf=(40.0, 120.0, 0.03)),
    dict(mass=0.15, f=140.0, z=0.05, v0=4.5, surf=(15.0, 370.0, 0.01)),
    dict(mass=0.3, f=55.0, z=0.3, v0=0.4, surf=(500.0, 20.0, 0.01)),
]
BILIN = [dict(x_bl=0.004, v_bl=1.5, alpha_k=2.0, alpha_c=0.5),
         dict(x_bl=0.01, v_bl=0.8, alpha_k=0.6, alpha_c=1.8),
         dict(x_bl=0.002, v_bl=2.5, alpha_k=1.4, alpha_c=0.9),
         dict(x_bl=np.inf, v_bl=0.2, alpha_k=1.0, alpha_c=0.3)]


def _parts(s, body, b=None):
    if body == "linear":
        child = LinearBody.from_modal(s["mass"], s["f"], s["z"])
    else:
        child = BilinearBody.from_modal(s["mass"], s["f"], s["z"], **b)
    return child, SDOFSurface.from_modal(*s["surf"])


def _params(sets, body, surface, extra=None):
    p = {k: [] for k in ("mass", "stiffness", "damping", "impact_velocity")}
    if surface == "plate":
        p.update(surface_mass=[], surface_stiffness=[], surface_damping=[])
    if body == "bilinear":
        p.update(x_bl=[], v_bl=[], alpha_k=[], alpha_c=[])
    for i, s in enumerate(sets):
        child, surf = _parts(s, body, BILIN[i])
        p["mass"].append(child.mass)
        p["stiffness"].append(child.stiffness)
        p["damping"].append(child.damping)
        p["impact_velocity"].append(s["v0"])
        if surface == "plate":
            p["surface_mass"].append(surf.mass)
            p["surface_stiffness"].append(surf.stiffness)
            p["surface_damping"].append(surf.damping)
        if body == "bilinear":
            for k, v in BILIN[i].items():
                p[k].append(v)
    p = {k: np.array(v) for k, v in p.items()}
    p.update(extra or {})
    return p


def _compare(body, surface, coupling, *, sim_kw=None, batch_kw=None, extra=None, sets=SETS,
             duration=0.015):
    sim_kw, batch_kw, extra = sim_kw or {}, batch_kw or {}, extra or {}
    params = _params(sets, body, surface, extra)
    measured = np.sin(np.arange(SAMPLE_T.size))  # any curve: checks the RSS arithmetic
    br = kernel.simulate_batch(params, body=body, surface=surface, coupling=coupling,
                               duration=duration, sample_times=SAMPLE_T, measured=measured,
                               return_samples=True, chunk=3, **batch_kw)
    for i, s in enumerate(sets):
        child, surf = _parts(s, body, BILIN[i])
        kw = {k: (v[i] if np.ndim(v) else v) for k, v in extra.items()}
        if "sensor_cutoff_hz" in kw:
            sim_kw = dict(sim_kw, sensor_cutoff_hz=kw.pop("sensor_cutoff_hz"))
        r = simulate(child, Rigid() if surface == "rigid" else surf, impact_velocity=s["v0"],
                     coupling=coupling, duration=duration, **sim_kw, **kw)
        for f in FIELDS:
            np.testing.assert_allclose(getattr(br, f)[i], getattr(r, f), rtol=RTOL,
                                       atol=1e-12, err_msg=f"{f} of set {i}")
        samp = np.interp(SAMPLE_T, r.t, r.plate_force, left=0.0)
        np.testing.assert_allclose(br.samples[i], samp, rtol=RTOL, atol=1e-9 * r.peak_plate_force)
        np.testing.assert_allclose(br.rss[i], np.sum((samp - measured) ** 2), rtol=1e-8)
    return br


@pytest.mark.parametrize("coupling", ["monolithic", "staggered"])
@pytest.mark.parametrize("surface", ["plate", "rigid"])
@pytest.mark.parametrize("body", ["linear", "bilinear"])
def test_kernel_equals_single_path(body, surface, coupling):
    _compare(body, surface, coupling)


@pytest.mark.parametrize("coupling", ["monolithic", "staggered"])
def test_effects_equal_single_path(coupling):
    n = len(SETS)
    # paper damper
    _compare("linear", "plate", coupling, sim_kw=dict(damper="paper"),
             batch_kw=dict(damper="paper"))
    # Hunt-Crossley contact with a bilinear body
    _compare("bilinear", "plate", coupling, sim_kw=dict(contact="hunt_crossley"),
             batch_kw=dict(contact="hunt_crossley"),
             extra=dict(hc_delta_ref=np.array([0.002, 0.01, 0.001, 0.004])))
    # sensor low-pass (per-set cutoffs, one of them an ideal sensor)
    _compare("linear", "plate", coupling, batch_kw=dict(sensor=True),
             extra=dict(sensor_cutoff_hz=np.array([300.0, 1000.0, np.inf, 2500.0])))
    # two-body child
    _compare("linear", "plate", coupling, batch_kw=dict(two_body=True),
             extra=dict(torso_mass=np.array([0.5, 2.0, 0.3, 0.6]),
                        neck_stiffness=np.array([2e4, 5e3, 8e4, 1e4]),
                        neck_damping=np.full(n, 15.0)))
    _compare("linear", "rigid", coupling, batch_kw=dict(two_body=True),
             extra=dict(torso_mass=0.5, neck_stiffness=2e4, neck_damping=10.0))



@pytest.mark.parametrize("coupling", ["monolithic", "staggered"])
@pytest.mark.parametrize("surface", ["plate", "rigid"])
def test_blended_hunt_crossley_equals_single_path(coupling, surface):
    """The blended law c ((1 - s) + s d / d_ref), per-set blends 0, 0.3, 1 (and 0.6)."""
    _compare("bilinear", surface, coupling, sim_kw=dict(contact="hunt_crossley"),
             batch_kw=dict(contact="hunt_crossley"),
             extra=dict(hc_delta_ref=np.array([0.002, 0.01, 0.001, 0.004]),
                        hc_blend=np.array([0.0, 0.3, 1.0, 0.6])))


@pytest.mark.parametrize("damper", ["clip", "paper"])
@pytest.mark.parametrize("coupling", ["monolithic", "staggered"])
@pytest.mark.parametrize("surface", ["plate", "rigid"])
def test_hunt_crossley_at_blend_zero_is_kelvin_voigt(surface, coupling, damper):
    """The nesting proof: hc_blend = 0 gives the Kelvin-Voigt run (fast path and general
    kernel) to round-off, whatever hc_delta_ref."""
    p = _params(SETS, "bilinear", surface)
    kw = dict(body="bilinear", surface=surface, coupling=coupling, damper=damper,
              sample_times=SAMPLE_T, measured=np.zeros(SAMPLE_T.size), return_samples=True,
              duration=0.015)
    hc = kernel.simulate_batch(dict(p, hc_delta_ref=np.array([0.002, 0.01, 0.001, 0.004]),
                                    hc_blend=0.0), contact="hunt_crossley", **kw)
    for fast in (True, False):
        kv = kernel.simulate_batch(p, fast=fast, **kw)
        for f in FIELDS + ("rss", "samples"):
            np.testing.assert_allclose(getattr(hc, f), getattr(kv, f), rtol=1e-12, atol=1e-12,
                                       err_msg=f"{f}, fast={fast}")


def test_impact_velocity_any_value():
    sets = [dict(SETS[0], v0=v) for v in (0.0, -0.3, 0.05, 6.0)]
    for coupling in ("monolithic", "staggered"):
        _compare("linear", "plate", coupling, sets=sets, duration=0.03,)


def _reference_batch(n=300, seed=1):
    rng = np.random.default_rng(seed)
    child = LinearBody.from_modal(0.21, 70.0, 0.25)
    return dict(mass=child.mass * rng.uniform(0.5, 2, n), stiffness=child.stiffness * rng.uniform(0.5, 2, n),
                damping=child.damping * rng.uniform(0, 2, n), impact_velocity=rng.uniform(0.5, 5, n),
                surface_mass=PLATE.mass, surface_stiffness=PLATE.stiffness,
                surface_damping=PLATE.damping)


@pytest.mark.parametrize("coupling", ["monolithic", "staggered"])
def test_early_exit_equals_full_length_run(coupling):
    p = _reference_batch()
    for kw in (dict(), dict(sample_times=np.linspace(0.004, 0.012, 9), measured=np.ones(9),
                            return_samples=True)):
        full = kernel.simulate_batch(p, coupling=coupling, early_exit=False, **kw)
        fast = kernel.simulate_batch(p, coupling=coupling, early_exit=True, **kw)
        for f in FIELDS + (("rss", "samples") if kw else ()):
            np.testing.assert_array_equal(getattr(fast, f), getattr(full, f), err_msg=f)
    # the rigid-ground (non-interactive) batch too
    pr = {k: v for k, v in p.items() if not k.startswith("surface")}
    full = kernel.simulate_batch(pr, surface="rigid", coupling=coupling, early_exit=False)
    fast = kernel.simulate_batch(pr, surface="rigid", coupling=coupling)
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(fast, f), getattr(full, f), err_msg=f)


def test_chunking_and_measured_shapes_do_not_change_results():
    p = _reference_batch(n=37)
    st = np.linspace(0.001, 0.01, 5)
    meas = np.linspace(50, 100, 5)
    a = kernel.simulate_batch(p, sample_times=st, measured=meas, chunk=1)
    b = kernel.simulate_batch(p, sample_times=st, measured=np.tile(meas, (37, 1)), chunk=128)
    c = kernel.simulate_batch(p, sample_times=st, measured=meas, chunk=7)
    for f in FIELDS + ("rss",):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
        np.testing.assert_array_equal(getattr(a, f), getattr(c, f))


def test_scalars_broadcast():
    r = kernel.simulate_batch(dict(mass=[0.2, 0.3], stiffness=4e4, damping=40.0,
                                   impact_velocity=3.0), surface="rigid")
    assert r.peak_child_force.shape == (2,) and r.rss is None and r.samples is None
    assert r.peak_child_force[1] > r.peak_child_force[0]   # heavier child, larger force


@pytest.mark.parametrize("params, kw, exc, match", [
    (dict(mass=0.2, stiffness=4e4, damping=1.0, impact_velocity=3.0, speed=1.0),
     dict(surface="rigid"), TypeError, r"unknown parameter\(s\) \['speed'\]"),
    (dict(mass=0.2, stiffness=4e4, damping=1.0, impact_velocity=3.0), dict(),
     ModelError, r"needs parameter\(s\) \['surface_damping', 'surface_mass'"),
    (dict(mass=[0.2, -1.0], stiffness=4e4, damping=1.0, impact_velocity=3.0),
     dict(surface="rigid"), ModelError, r"mass must be a positive finite number \(kg\), got -1.0 \(set 1\)"),
    (dict(mass=0.2, stiffness=4e4, damping=1.0, impact_velocity=3.0, x_bl=0.01),
     dict(surface="rigid"), ModelError, r"need body='bilinear'"),
    (dict(mass=0.2, stiffness=4e4, damping=1.0, impact_velocity=3.0),
     dict(surface="rigid", dt=1e-3), ModelError, "too large for the highest natural frequency"),
    (dict(mass=0.2, stiffness=4e4, damping=1.0, impact_velocity=3.0),
     dict(surface="rigid", sample_times=[0.01, 0.04]), ModelError, "beyond the simulated"),
    (dict(mass=0.2, stiffness=4e4, damping=1.0, impact_velocity=3.0),
     dict(surface="rigid", sample_times=[0.01, 0.02], measured=[1.0, 2.0, 3.0]), ModelError,
     r"measured must have shape \(2,\)"),
    (dict(mass=0.2, stiffness=4e4, damping=1.0, impact_velocity=3.0),
     dict(surface="rigid", coupling="explicit"), ModelError, "coupling must be one of"),
    (dict(mass=0.2, stiffness=4e4, damping=1.0, impact_velocity=3.0),
     dict(surface="rigid", contact="hunt_crossley"), ModelError, r"\['hc_delta_ref'\]"),
    (dict(mass=0.2, stiffness=4e4, damping=1.0, impact_velocity=3.0, hc_delta_ref=0.003,
          hc_blend=[0.5, 1.2]),
     dict(surface="rigid", contact="hunt_crossley"), ModelError,
     r"hc_blend must be a finite number in \[0, 1\] \(the Hunt-Crossley blend s\), got 1.2 "
     r"\(set 1\)"),
    (dict(mass=0.2, stiffness=4e4, damping=1.0, impact_velocity=3.0, hc_delta_ref=0.003,
          hc_blend=np.nan),
     dict(surface="rigid", contact="hunt_crossley"), ModelError, "hc_blend must be a finite"),
    (dict(mass=0.2, stiffness=4e4, damping=1.0, impact_velocity=3.0, hc_blend=0.5),
     dict(surface="rigid"), ModelError, "hc_blend needs contact='hunt_crossley'"),
    (dict(mass=[0.2, 0.3], stiffness=[4e4, 4e4, 4e4], damping=1.0, impact_velocity=3.0),
     dict(surface="rigid"), ModelError, "do not broadcast"),
])
def test_bad_batches(params, kw, exc, match):
    with pytest.raises(exc, match=match):
        kernel.simulate_batch(params, **kw)


@pytest.mark.parametrize("damper", ["clip", "paper"])
@pytest.mark.parametrize("coupling", ["monolithic", "staggered"])
def test_fast_path_equals_general_kernel(coupling, damper):
    p = _params(SETS, "bilinear", "plate")
    kw = dict(body="bilinear", coupling=coupling, damper=damper,
              sample_times=SAMPLE_T, measured=np.zeros(SAMPLE_T.size), duration=0.015)
    a = kernel.simulate_batch(p, fast=True, **kw)
    b = kernel.simulate_batch(p, fast=False, **kw)
    for f in FIELDS + ("rss",):
        np.testing.assert_allclose(getattr(a, f), getattr(b, f), rtol=1e-12, err_msg=f)


def test_general_kernel_early_exit_equals_full_length():
    p = dict(_reference_batch(n=150), hc_delta_ref=0.003)
    kw = dict(contact="hunt_crossley", sample_times=np.linspace(0.002, 0.01, 5),
              measured=np.ones(5))
    full = kernel.simulate_batch(p, early_exit=False, **kw)
    fast = kernel.simulate_batch(p, early_exit=True, **kw)
    for f in FIELDS + ("rss",):
        np.testing.assert_array_equal(getattr(fast, f), getattr(full, f), err_msg=f)


def test_fast_path_refuses_effects():
    p = dict(_reference_batch(n=3), hc_delta_ref=0.003)
    with pytest.raises(ModelError, match="the fast path has no Hunt-Crossley"):
        kernel.simulate_batch(p, contact="hunt_crossley", fast=True)


def test_llvm_options_are_set_at_first_compile_not_at_import():
    """Importing the kernel leaves the process's LLVM options alone; the first batch sets
    them (once, under the kernel's own lock)."""
    import subprocess
    import sys

    code = ("from pipeline.model import kernel as k\n"
            "assert not k._COMPILE_OPTIONS_SET\n"
            "assert not k._LOCK.locked()\n"
            "p = dict(mass=0.2, stiffness=4e4, damping=20.0, impact_velocity=3.0)\n"
            "k.simulate_batch(p, surface='rigid', duration=0.005)\n"
            "assert k._COMPILE_OPTIONS_SET and not k._LOCK.locked()\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr

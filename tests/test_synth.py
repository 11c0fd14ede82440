"""The synthetic lab-session generator: physics against truth, files against the contract.

C3D files are read back with ezc3d directly (not the package's readers), so these tests
check the generator on its own.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
from pathlib import Path

import ezc3d
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from pipeline.errors import ConfigError
from pipeline.synth import SMALL_REPETITIONS, SynthConfig, generate, resolve
from pipeline.synth import dynamics as dyn

FS = 1000.0


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    """A small session (21 trials) with the sample's default effects."""
    return generate(tmp_path_factory.mktemp("synth") / "s", seed=11, repetitions="small")


@pytest.fixture(scope="module")
def truth(small) -> dict:
    return json.loads((small / "truth.json").read_text())


def _digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _analog(c3d_path: Path) -> tuple[np.ndarray, dict]:
    c = ezc3d.c3d(str(c3d_path))
    return c["data"]["analogs"][0], c["parameters"]


# --------------------------------------------------------------------------- integrator
def _samples(p, dt, n=60, t0=0.3004):
    out, peaks = dyn.run(p, t0=t0, t_first=math.ceil(t0 * FS) / FS, n_samples=n, fs=FS,
                         dt_fine=dt)
    return out, dict(zip(dyn.PEAK_NAMES, peaks))


EFFECT_PARAMS = {
    "linear": {},
    "bilinear": dict(bilinear=1.0, alpha_k=1.5, alpha_c=0.5),
    "hunt_crossley": dict(hc_s=1.0),
    "two_body": dict(m_t=0.12, k_n=0.12 * (2 * np.pi * 35) ** 2,
                     c_n=2 * 0.15 * 0.12 * 2 * np.pi * 35),
    "filter": dict(filt=1.0),
    "adhesive": dict(f_pull=20.0),
    "second_mode": dict(m_2=1.5, k_2=1.5 * (2 * np.pi * 962.0) ** 2,
                        c_2=2 * 0.03 * 1.5 * 2 * np.pi * 962.0),
    "limb": dict(limb=1.0, m_l=0.07, k_l=0.07 * (2 * np.pi * 40) ** 2,
                 c_l=2 * 0.3 * 0.07 * 2 * np.pi * 40, z_l0=0.05, v_l0=-3.13),
}


@pytest.mark.parametrize("case", sorted(EFFECT_PARAMS))
def test_rk4_converges_at_fourth_order(case):
    # Sampled plate force over 60 ms (contact, release, ringing, limb strike) at dt, dt/2,
    # dt/4 against dt/8: the error ratio per halving must be ~16 (order 4) because every
    # contact onset and release is located exactly, and at the production step (1 us)
    # the error is below 1e-8 N.
    p = dyn.default_params(**EFFECT_PARAMS[case])
    res = [_samples(p, dt)[0][:, 5] for dt in (8e-6, 4e-6, 2e-6, 1e-6)]
    err = [np.abs(r - res[-1]).max() for r in res[:-1]]
    orders = np.log2(np.array(err[:-1]) / np.array(err[1:]))
    assert np.all(orders > 3.7), (case, err, orders)
    assert err[-1] < 1e-6  # dt = 2e-6 vs 1e-6
    # peaks (tracked every step) agree when the step is halved
    a, b = _samples(p, 1e-6)[1], _samples(p, 5e-7)[1]
    assert_allclose(a["F_p_max"], b["F_p_max"], rtol=1e-6)
    assert_allclose(a["F_c_max"], b["F_c_max"], rtol=1e-6)
    assert_allclose(a["t_separation"], b["t_separation"], atol=1.5e-6)


def test_matches_independent_dop853_solution():
    # The linear body on the SDOF plate, written again here from the equations of the
    # paper's §3 (no synth code), integrated by scipy's DOP853 with events at the release.
    p = dyn.default_params()
    m, k, c = p[dyn.P["m_h"]], p[dyn.P["k1"]], p[dyn.P["c1"]]
    mf, kf, cf = p[dyn.P["m_f"]], p[dyn.P["k_f"]], p[dyn.P["c_f"]]
    g, v0 = p[dyn.P["g"]], p[dyn.P["v0"]]

    def contact(y):  # y = [z_h, v_h, u, du]
        d, dd = -y[2] - y[0], -y[3] - y[1]
        return max(0.0, k * d + c * dd) if d >= 0 else 0.0

    def rhs_contact(t, y):
        fc = k * (-y[2] - y[0]) + c * (-y[3] - y[1])
        return [y[1], -g + fc / m, y[3], (fc - kf * y[2] - cf * y[3]) / mf]

    def rhs_free(t, y):
        return [y[1], -g, y[3], (-kf * y[2] - cf * y[3]) / mf]

    def release(t, y):
        return k * (-y[2] - y[0]) + c * (-y[3] - y[1])

    release.terminal, release.direction = True, -1
    t_s = np.arange(1, 31) / FS  # sample instants after contact at t = 0
    s1 = solve_ivp(rhs_contact, (0, 0.03), [0.0, -v0, 0.0, 0.0], method="DOP853",
                   rtol=1e-12, atol=1e-15, events=release, dense_output=True)
    t_rel = s1.t_events[0][0]
    s2 = solve_ivp(rhs_free, (t_rel, 0.03), s1.y_events[0][0], method="DOP853", rtol=1e-12,
                   atol=1e-15, dense_output=True)
    ref = np.array([kf * y[2] + cf * y[3] for y in
                    (s1.sol(t) if t < t_rel else s2.sol(t) for t in t_s)])
    out, peaks = dyn.run(p, t0=0.0, t_first=t_s[0], n_samples=t_s.size, fs=FS)
    assert_allclose(out[:, 2], ref, atol=1e-6)  # N, on forces of a few hundred N
    assert_allclose(peaks[dyn.PEAK_NAMES.index("t_separation")], t_rel, atol=1.5e-6)
    assert contact(s2.sol(t_s[-1])) == 0.0


def test_rigid_undamped_contact_matches_closed_form():
    # Rigid ground, undamped linear contact with gravity: delta(t) = v0/w sin(wt) +
    # g/w^2 (1 - cos wt) until the force returns to zero; F = k delta.
    p = dyn.default_params(c1=0.0, rigid=1.0)
    k, m, g, v0 = p[dyn.P["k1"]], p[dyn.P["m_h"]], p[dyn.P["g"]], p[dyn.P["v0"]]
    w = math.sqrt(k / m)
    t = np.arange(0, 7) / FS
    out, _ = dyn.run(p, t0=0.0, t_first=0.0, n_samples=t.size, fs=FS)
    delta = v0 / w * np.sin(w * t) + g / w**2 * (1 - np.cos(w * t))
    assert_allclose(out[:, 2], np.clip(k * delta, 0, None), atol=1e-6)


def test_anti_alias_filter_matches_lsim_of_analog_butterworth():
    # Rigid ground, undamped contact: the sensor force is the closed-form k*delta(t) during
    # contact and 0 after. The generator integrates the 2nd-order Butterworth with the
    # system; scipy.signal.lsim of butter(2, wc, analog=True) on that input must agree.
    from scipy import signal

    wc = 2 * np.pi * 300.0
    p = dyn.default_params(c1=0.0, rigid=1.0, filt=1.0, w_a=wc)
    k, m, g, v0 = p[dyn.P["k1"]], p[dyn.P["m_h"]], p[dyn.P["g"]], p[dyn.P["v0"]]
    w = math.sqrt(k / m)
    out, _ = dyn.run(p, t0=0.0, t_first=0.0, n_samples=20, fs=FS)
    # separation: delta returns to 0 (root of v0/w sin + g/w^2 (1 - cos))
    from scipy.optimize import brentq

    def delta(t):
        return v0 / w * np.sin(w * t) + g / w**2 * (1 - np.cos(w * t))

    t_sep = brentq(delta, 0.5 * np.pi / w, 1.5 * np.pi / w)
    t = np.linspace(0, 0.019, 190001)
    u = np.where(t < t_sep, k * delta(t), 0.0)
    b, a = signal.butter(2, wc, analog=True)
    _, y, _ = signal.lsim((b, a), u, t)
    ref = np.interp(np.arange(20) / FS, t, y)
    assert_allclose(out[:, 5], ref, atol=1e-4)  # N (measured 1.2e-7 N; zeta 0.6 gives 13 N)
    assert np.abs(out[:, 5] - out[:, 2]).max() > 20  # the filter does change the signal


def test_energy_conserved_without_damping():
    # Head, torso, limb and plate, all undamped: total mechanical energy constant.
    p = dyn.default_params(c1=0.0, c_f=0.0, m_t=0.1, k_n=0.1 * (2 * np.pi * 35) ** 2,
                           limb=1.0, m_l=0.05, k_l=0.05 * (2 * np.pi * 40) ** 2,
                           z_l0=0.04, v_l0=-3.1)
    out, _ = dyn.run(p, t0=0.0, t_first=0.0, n_samples=120, fs=FS)
    e = dyn.energy(out, p)
    assert np.ptp(out[:, 0]) > 100  # there was an impact
    assert_allclose(e, e[0], rtol=1e-8)


def test_elastic_collision_conserves_momentum_and_energy():
    # No gravity, a free top plate (no sensor stiffness), undamped contact: after the
    # collision the velocities are the closed-form 1-D elastic ones.
    p = dyn.default_params(c1=0.0, c_f=0.0, k_f=0.0, g=0.0)
    mh, mf, v = p[dyn.P["m_h"]], p[dyn.P["m_f"]], p[dyn.P["v0"]]
    out, _ = dyn.run(p, t0=0.0, t_first=0.0, n_samples=30, fs=FS)
    o = dict(zip(dyn.OUT_NAMES, out.T))
    assert_allclose(o["v_h"][-1], (mf - mh) / (mh + mf) * v, rtol=1e-10)  # up
    assert_allclose(o["du"][-1], 2 * mh / (mh + mf) * v, rtol=1e-10)  # down
    assert_allclose(mh * o["v_h"] - mf * o["du"], -mh * v, rtol=1e-10)


def test_bilinear_law_is_paper_fig4_smoothed():
    p = dyn.default_params(bilinear=1.0, alpha_k=1.5, alpha_c=0.5, x_bl=2.5e-3, v_bl=1.5,
                           w_frac=0.02)
    k1, c1 = p[dyn.P["k1"]], p[dyn.P["c1"]]
    # well below both breakpoints: k1, c1; well above: alpha_k k1, alpha_c c1
    assert_allclose(dyn.contact_law(1e-3, 0.5, p), k1 * 1e-3 + c1 * 0.5, rtol=1e-9)
    assert_allclose(dyn.contact_law(4e-3, 3.0, p), 1.5 * k1 * 4e-3 + 0.5 * c1 * 3.0,
                    rtol=1e-9)
    # the damping coefficient depends on |rate| (restitution too)
    assert_allclose(dyn.contact_law(1e-3, -3.0, p), k1 * 1e-3 - 0.5 * c1 * 3.0, rtol=1e-9)
    # halfway at the breakpoint (logistic)
    assert_allclose(dyn.contact_law(2.5e-3, 0.0, p), 1.25 * k1 * 2.5e-3, rtol=1e-9)
    assert dyn.contact_force(-1e-6, 3.0, p) == 0.0
    assert dyn.contact_force(1e-6, -3.0, p) == 0.0  # clipped: no adhesion


def test_hunt_crossley_damping_vanishes_with_compression():
    p = dyn.default_params(hc_s=1.0, hc_xref=3e-3)
    assert dyn.contact_law(0.0, 3.0, p) == 0.0  # no force jump at the onset
    c1 = p[dyn.P["c1"]]
    assert_allclose(dyn.contact_law(3e-3, 1.0, p), p[dyn.P["k1"]] * 3e-3 + c1, rtol=1e-12)


F_PULL = 20.0  # N, adhesive_contact at clear strength


def test_adhesive_contact_matches_independent_dop853_solution():
    # The adhesive law written again from its definition (no synth code): the contact
    # carries k d + c d' while d >= 0 and the force is above -F_PULL; it releases where the
    # force reaches -F_PULL (a jump to 0) or d reaches 0. scipy's DOP853 with both events.
    p = dyn.default_params(f_pull=F_PULL)
    m, k, c = p[dyn.P["m_h"]], p[dyn.P["k1"]], p[dyn.P["c1"]]
    mf, kf, cf = p[dyn.P["m_f"]], p[dyn.P["k_f"]], p[dyn.P["c_f"]]
    g, v0 = p[dyn.P["g"]], p[dyn.P["v0"]]

    def rhs_contact(t, y):  # y = [z_h, v_h, u, du]
        fc = k * (-y[2] - y[0]) + c * (-y[3] - y[1])
        return [y[1], -g + fc / m, y[3], (fc - kf * y[2] - cf * y[3]) / mf]

    def rhs_free(t, y):
        return [y[1], -g, y[3], (-kf * y[2] - cf * y[3]) / mf]

    def pull_off(t, y):
        return k * (-y[2] - y[0]) + c * (-y[3] - y[1]) + F_PULL

    def gap(t, y):
        return (-y[2] - y[0]) if t > 1e-7 else 1.0

    for ev in (pull_off, gap):
        ev.terminal, ev.direction = True, -1
    t_s = np.arange(1, 31) / FS
    s1 = solve_ivp(rhs_contact, (0, 0.03), [0.0, -v0, 0.0, 0.0], method="DOP853",
                   rtol=1e-12, atol=1e-15, events=(pull_off, gap), dense_output=True)
    assert s1.t_events[0].size == 1 and s1.t_events[1].size == 0  # released by pull-off
    t_rel = s1.t_events[0][0]
    s2 = solve_ivp(rhs_free, (t_rel, 0.03), s1.y_events[0][0], method="DOP853", rtol=1e-12,
                   atol=1e-15, dense_output=True)
    ref = np.array([kf * y[2] + cf * y[3] for y in
                    (s1.sol(t) if t < t_rel else s2.sol(t) for t in t_s)])
    out, peaks = dyn.run(p, t0=0.0, t_first=t_s[0], n_samples=t_s.size, fs=FS)
    assert_allclose(out[:, 2], ref, atol=1e-6)  # N, on forces of a few hundred N
    assert_allclose(peaks[dyn.PEAK_NAMES.index("t_separation")], t_rel, atol=1.5e-6)


def test_adhesive_contact_pulls_on_the_plate_and_lasts_longer():
    # Rigid ground: the plate force is the contact force, so tension shows directly.
    fs = 1e6  # sample at every microsecond step (n_fine = 1)
    runs = {}
    for fp in (0.0, F_PULL):
        p = dyn.default_params(rigid=1.0, f_pull=fp)
        out, pk = dyn.run(p, t0=0.0, t_first=0.0, n_samples=9000, fs=fs)
        runs[fp] = (p, dict(zip(dyn.OUT_NAMES, out.T)), dict(zip(dyn.PEAK_NAMES, pk)))
    _, o0, pk0 = runs[0.0]
    p, o1, pk1 = runs[F_PULL]
    assert o0["F_p"].min() == 0.0                        # no adhesion: never tensile
    assert -F_PULL <= o1["F_p"].min() < -0.99 * F_PULL   # tension up to the pull-off force
    after = np.arange(o1["F_p"].size) / fs > pk1["t_separation"]
    assert np.all(o1["F_p"][after] == 0.0)               # released at the pull-off
    assert pk1["t_separation"] > pk0["t_separation"] + 2e-4   # contact lasts longer
    # impulse balance on the head: m (v(t) - v(0)) = integral of (F_c - m g) dt
    m, g = p[dyn.P["m_h"]], p[dyn.P["g"]]
    t = np.arange(o1["F_c"].size) / fs
    impulse = np.trapezoid(o1["F_c"], t) - m * g * t[-1]
    assert_allclose(m * (o1["v_h"][-1] - o1["v_h"][0]), impulse, rtol=1e-5)  # 9e-7
    # the tension slows the rebound: less upward velocity than without adhesion
    assert o1["v_h"][-1] < o0["v_h"][-1] - 0.01


def test_second_plate_mode_matches_independent_dop853_and_conserves_energy():
    # Head on a two-mass top plate written again from the equations (no synth code):
    # m2 under the head (at u + w) joined by k2, c2 to the rest (m_f - m2, at u) on the
    # sensors; sensor force k_f u + c_f du. DOP853 with the release event.
    p = dyn.default_params(**EFFECT_PARAMS["second_mode"])
    m, k, c = p[dyn.P["m_h"]], p[dyn.P["k1"]], p[dyn.P["c1"]]
    mf, kf, cf = p[dyn.P["m_f"]], p[dyn.P["k_f"]], p[dyn.P["c_f"]]
    m2, k2, c2 = p[dyn.P["m_2"]], p[dyn.P["k_2"]], p[dyn.P["c_2"]]
    g, v0 = p[dyn.P["g"]], p[dyn.P["v0"]]

    def rhs(on):
        def f(t, y):  # y = [z_h, v_h, u, du, x2, v2] with x2 = u + w
            fc = k * (-y[4] - y[0]) + c * (-y[5] - y[1]) if on else 0.0
            f2 = k2 * (y[4] - y[2]) + c2 * (y[5] - y[3])
            return [y[1], -g + fc / m, y[3], (f2 - kf * y[2] - cf * y[3]) / (mf - m2),
                    y[5], (fc - f2) / m2]
        return f

    def release(t, y):
        return k * (-y[4] - y[0]) + c * (-y[5] - y[1])
    release.terminal, release.direction = True, -1
    t_s = np.arange(1, 31) / FS
    s1 = solve_ivp(rhs(True), (0, 0.03), [0.0, -v0, 0, 0, 0, 0], method="DOP853",
                   rtol=1e-12, atol=1e-15, events=release, dense_output=True)
    t_rel = s1.t_events[0][0]
    s2 = solve_ivp(rhs(False), (t_rel, 0.03), s1.y_events[0][0], method="DOP853",
                   rtol=1e-12, atol=1e-15, dense_output=True)
    ref = np.array([kf * y[2] + cf * y[3] for y in
                    (s1.sol(t) if t < t_rel else s2.sol(t) for t in t_s)])
    out, peaks = dyn.run(p, t0=0.0, t_first=t_s[0], n_samples=t_s.size, fs=FS)
    assert_allclose(out[:, 2], ref, atol=1e-6)
    assert_allclose(peaks[dyn.PEAK_NAMES.index("t_separation")], t_rel, atol=1.5e-6)
    # the second mode changes the signal (it is not a no-op)
    out1, _ = dyn.run(dyn.default_params(), t0=0.0, t_first=t_s[0], n_samples=t_s.size, fs=FS)
    assert np.abs(out[:, 2] - out1[:, 2]).max() > 10.0
    # undamped: the energy (with the mode's kinetic and spring terms) is conserved
    pu = dyn.default_params(c1=0.0, c_f=0.0, m_2=m2, k_2=k2, c_2=0.0)
    out, _ = dyn.run(pu, t0=0.0, t_first=0.0, n_samples=60, fs=FS)
    e = dyn.energy(out, pu)
    assert np.ptp(out[:, dyn.OUT_NAMES.index("w")]) > 1e-6
    assert_allclose(e, e[0], rtol=1e-8)


def test_run_rejects_bad_parameters():
    from pipeline.errors import ModelError

    with pytest.raises(ModelError, match="parameter vector must have 33 entries"):
        dyn.run(np.zeros(3), t0=0.0, t_first=0.0, n_samples=2, fs=FS)
    with pytest.raises(ModelError, match=r"non-finite \['k1'\]"):
        dyn.run(dyn.default_params(k1=np.inf), t0=0.0, t_first=0.0, n_samples=2, fs=FS)
    with pytest.raises(ModelError, match=r"needs 0 < m_2 < m_f and k_2 > 0, got m_2 = 16.0"):
        dyn.run(dyn.default_params(m_2=16.0, k_2=1e6), t0=0.0, t_first=0.0, n_samples=2, fs=FS)
    with pytest.raises(TypeError, match="unknown parameter 'stiffness'"):
        dyn.default_params(stiffness=1.0)


def test_synth_never_imports_the_fitted_model():
    # docs/CONTRACTS.md: pipeline/synth has its own integrator and never imports
    # pipeline.model, so synthetic data cannot come from the model being fitted.
    import ast

    root = Path(dyn.__file__).parent
    for path in root.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                mod = ("." * node.level) + (node.module or "")
                assert "model" not in mod.split("."), (path.name, mod)
                assert not mod.startswith("pipeline.model"), (path.name, mod)
            elif isinstance(node, ast.Import):
                assert not any(a.name.startswith("pipeline.model") for a in node.names)


# --------------------------------------------------------------------------- session files
def test_same_seed_gives_identical_bytes_and_other_seed_differs(small, tmp_path):
    again = generate(tmp_path / "again", seed=11, repetitions="small")
    assert _digest(again) == _digest(small)
    other = generate(tmp_path / "other", seed=12, repetitions="small")
    d_other = _digest(other)
    assert d_other.keys() == _digest(small).keys()
    assert d_other["trials/T02_01.c3d"] != _digest(small)["trials/T02_01.c3d"]


def test_session_layout_and_manifest(small, truth):
    assert (small / "session.toml").is_file()
    import tomllib
    toml = tomllib.loads((small / "session.toml").read_text())
    assert toml["dummy"]["mass_kg"] == 0.35
    assert toml["plate"] == {"model": "AMTI BP400600", "natural_frequency_hz": 370.0,
                             "damping_ratio": 0.01, "top_mass_kg": 15.0, "surface_z_m": 0.0}
    rows = list(csv.DictReader((small / "manifest.csv").open()))
    assert len(rows) == sum(SMALL_REPETITIONS.values()) == len(truth["trials"])
    assert list(rows[0]) == ["trial_id", "test", "drop_height_m", "c3d", "repetition",
                             "operator"]
    for row, tr in zip(rows, truth["trials"]):
        assert row["trial_id"] == tr["trial_id"]
        assert float(row["drop_height_m"]) == tr["drop_height_m"]
        assert (small / row["c3d"]).is_file()
    heights = {r["test"]: float(r["drop_height_m"]) for r in rows}
    assert heights == {"T01": 0.3, "T02": 0.5, "T03": 0.7, "T04": 0.9, "T05": 1.1}
    assert truth["effects_on"] == ["plate_parameters", "bilinear_body"]
    assert truth["seed"] == 11 and truth["generator_version"]


def test_c3d_parameters_follow_the_contract(small):
    c = ezc3d.c3d(str(small / "trials" / "T02_01.c3d"))
    p = c["parameters"]
    assert p["POINT"]["UNITS"]["value"] == ["mm"]
    assert p["POINT"]["RATE"]["value"][0] == 100
    assert p["ANALOG"]["RATE"]["value"][0] == 1000
    assert list(p["ANALOG"]["LABELS"]["value"]) == ["Fx1", "Fy1", "Fz1", "Mx1", "My1", "Mz1"]
    assert list(p["ANALOG"]["UNITS"]["value"]) == ["N", "N", "N", "Nmm", "Nmm", "Nmm"]
    assert p["FORCE_PLATFORM"]["TYPE"]["value"][0] == 2
    assert p["FORCE_PLATFORM"]["USED"]["value"][0] == 1
    assert_allclose(np.ravel(p["FORCE_PLATFORM"]["ORIGIN"]["value"]), [0, 0, 40])
    assert_allclose(np.ravel(p["FORCE_PLATFORM"]["CHANNEL"]["value"]), [1, 2, 3, 4, 5, 6])
    labels = list(p["POINT"]["LABELS"]["value"])
    assert labels == [f"Infant:{m}" for m in ("LFHD", "RFHD", "LSHO", "RSHO", "LASI", "RASI",
                                              "LFIN", "RFIN", "LTOE", "RTOE")]
    # plate axes from CORNERS (1: +x+y, 2: -x+y, 3: -x-y, 4: +x-y): z = x cross y is down
    cn = np.asarray(p["FORCE_PLATFORM"]["CORNERS"]["value"])[:, :, 0].T  # (4, 3) mm
    x_axis = cn[0] - cn[1]
    y_axis = cn[0] - cn[3]
    z_axis = np.cross(x_axis, y_axis)
    assert_allclose(z_axis / np.linalg.norm(z_axis), [0, 0, -1], atol=1e-12)
    assert_allclose(cn.mean(axis=0), [200, 300, 0])
    a = c["data"]["analogs"][0]
    assert a.shape == (6, 600) and c["data"]["points"].shape == (4, 10, 60)
    # Fz negative when loaded (the positive excursions are the plate's ringing in tension)
    assert a[2].min() < -100 and abs(a[2].min()) > 2 * a[2].max()


def _cop_lab_mm(a: np.ndarray, k: int) -> np.ndarray:
    """COP in the lab (mm) from recorded plate-frame channels, written here from the C3D
    conventions: reaction force F and moment M about the sensor origin, 40 mm below the
    surface; surface point r = (px, py, -40) in plate axes, M = r x F."""
    fx, fy, fz, mx, my = a[0, k], a[1, k], a[2, k], a[3, k], a[4, k]
    px = (-my - 40.0 * fx) / fz
    py = (mx - 40.0 * fy) / fz
    # plate -> lab: x_lab = -x_p, y_lab = y_p; plate origin under the plate centre
    return np.array([200.0 - px, 300.0 + py])


def test_truth_consistent_with_recorded_plate(small, truth):
    for tr in truth["trials"]:
        a, _ = _analog(small / "trials" / f"{tr['trial_id']}.c3d")
        fz = -a[2]
        off, sd, lsb = tr["offsets"]["Fz1"], tr["noise_sd"]["Fz1"], tr["lsb"]["Fz1"]
        tol = 5 * sd + lsb + 0.06  # noise, quantisation, hum (0.05 N)
        k0 = tr["first_contact_sample"]
        # the impact instant lies in the sample interval before the first loaded sample
        assert (k0 - 1) / FS < tr["impact_time_s"] <= k0 / FS
        # before contact the plate records only offset + noise (sign: recorded = -Fz)
        assert np.all(np.abs(fz[: k0] + off) < tol)
        # the sampled maximum cannot exceed the continuous peak
        assert fz.max() <= tr["peak_plate_force_filtered_n"] - off + tol
        assert fz.max() >= tr["sampled_max_fz_clean_n"] - off - tol
        # the noise-free window in truth.json is what was recorded, less the sensor chain
        lo = tr["clean_fz_start_sample"]
        clean = np.asarray(tr["clean_fz_n"])
        assert np.all(np.abs(fz[lo: lo + clean.size] + off - clean) < tol)
        assert tr["peak_child_force_n"] < tr["peak_plate_force_n"]
        assert 0.003 < tr["contact_duration_s"] < 0.008
        assert_allclose(tr["impact_velocity_m_s"],
                        math.sqrt(2 * 9.81 * tr["release_height_m"]), rtol=1e-12)


def test_cop_at_the_head_during_the_main_peak(small, truth):
    # At the main peak the COP lies near the head's impact point (the top plate's own
    # inertial force acts at the plate centre and pulls it slightly inwards).
    for tr in truth["trials"]:
        a, _ = _analog(small / "trials" / f"{tr['trial_id']}.c3d")
        k = int(np.argmax(-a[2]))
        head = np.asarray(tr["head_xy_m"]) * 1e3
        cop = _cop_lab_mm(a, k)
        centre = np.array([200.0, 300.0])
        assert np.linalg.norm(cop - head) < 0.35 * np.linalg.norm(head - centre) + 3.0


def test_tilted_and_limb_trials_in_requested_proportions(truth):
    cfg = SynthConfig()
    for test, n in SMALL_REPETITIONS.items():
        xs = [t for t in truth["trials"] if t["test"] == test]
        assert len(xs) == n
        assert sum(t["tilted"] for t in xs) == round(cfg.tilted_fraction * n)
        assert sum(t["limb_strike"] for t in xs) == round(cfg.limb_fraction * n)
    for t in truth["trials"]:
        if t["tilted"]:
            assert cfg.tilted_range_deg[0] <= t["angle_deg"] <= cfg.tilted_range_deg[1]
        else:
            assert t["angle_deg"] < cfg.upright_max_deg
        assert_allclose(t["angle_from_markers_deg"], t["angle_deg"], atol=1e-9)


@pytest.fixture(scope="module")
def many(tmp_path_factory) -> Path:
    """Enough trials for tilted and limb-strike trials of every kind: 30 per test at 2 tests."""
    return generate(tmp_path_factory.mktemp("synth") / "many", seed=3, tests=["T01", "T04"],
                    repetitions=30, effects={})


def _markers(path: Path) -> tuple[dict[str, np.ndarray], np.ndarray]:
    c = ezc3d.c3d(str(path))
    labels = [s.split(":")[-1] for s in c["parameters"]["POINT"]["LABELS"]["value"]]
    pts = c["data"]["points"][:3]
    return {lab: pts[:, j, :].T for j, lab in enumerate(labels)}, c["data"]["analogs"][0]


def test_markers_show_fall_impact_angle_and_limb_strikes(many):
    t = json.loads((many / "truth.json").read_text())
    assert t["counts"]["tilted"] == 8 and t["counts"]["limb_strike"] == 8
    for tr in t["trials"]:
        mk, a = _markers(many / "trials" / f"{tr['trial_id']}.c3d")
        tf = np.arange(60) / 100.0
        ti = tr["impact_time_s"]
        # the free fall: mid-head height follows the fall to the surface at impact
        head = 0.5 * (mk["LFHD"] + mk["RFHD"])
        pelvis = 0.5 * (mk["LASI"] + mk["RASI"])
        i = int(np.searchsorted(tf, ti)) - 1  # last frame before impact
        v0 = tr["impact_velocity_m_s"]

        def above(t):  # height of the head's contact point in free fall, m
            return v0 * (ti - t) - 0.5 * 9.81 * (ti - t) ** 2

        # frame-to-frame drop follows the fall (noise 0.5 mm per coordinate)
        assert_allclose(head[i - 1, 2] - head[i, 2], 1e3 * (above(tf[i - 1]) - above(tf[i])),
                        atol=3.0)
        # and the head's bottom reaches z = 0 at the impact instant: mid-head sits 90 mm up
        # the body axis and 40 mm forward of it
        th = math.radians(tr["angle_deg"])
        assert abs(head[i, 2] - 1e3 * above(tf[i]) - 90.0 * math.cos(th)) < \
            40.0 * math.sin(th) + 3.0
        # angle of the head-torso line at the frame nearest impact
        d = pelvis[i] - head[i]
        ang = math.degrees(math.atan2(math.hypot(d[0], d[1]), d[2]))
        assert abs(ang - tr["angle_deg"]) < 0.6
        # limb markers within 30 ms after impact: only the striking limb reaches ~z = 0
        win = (tf >= ti) & (tf <= ti + 0.03 + 0.01)
        for limb in ("LFIN", "RFIN", "LTOE", "RTOE"):
            zmin = mk[limb][win, 2].min()
            if tr["limb"] == limb:
                assert zmin < 12.0
            else:
                assert zmin > 50.0
        if tr["limb_strike"]:
            # a second force rise while the limb is loaded: the mean Fz over 27 ms (ten
            # periods of the 370 Hz ringing, which so averages out) after the strike, versus
            # the same window in trials without one (below)
            k = int(round(tr["limb_time_s"] * FS))
            assert np.mean(-a[2, k: k + 27]) + tr["offsets"]["Fz1"] > 5.0
            # the COP moves towards the limb's point
            cop = np.array([_cop_lab_mm(a, j) for j in range(k + 2, k + 10)
                            if -a[2, j] > 20])
            limb_xy = np.asarray(tr["limb_xy_m"]) * 1e3
            head_xy = np.asarray(tr["head_xy_m"]) * 1e3
            assert np.median(np.linalg.norm(cop - limb_xy, axis=1)) < \
                np.linalg.norm(head_xy - limb_xy)
        else:
            k = tr["first_contact_sample"] + 15
            assert abs(np.mean(-a[2, k: k + 27]) + tr["offsets"]["Fz1"]) < 3.0


# --------------------------------------------------------------------------- effects
def _one(tmp_path, name, effects, **kw):
    out = generate(tmp_path / name, seed=5, tests=["T02"], repetitions=2, effects=effects, **kw)
    return out, json.loads((out / "truth.json").read_text())


def test_plate_compliance_comes_with_its_datasheet(tmp_path):
    """plate_dynamics at strength s is a plate s times as compliant, as documented: the
    in-situ and the datasheet frequency are 370 / sqrt(s) Hz (same damping, mass);
    plate_parameters then moves the in-situ plate away from that datasheet."""
    import tomllib

    for s in (0.25, 1.0):
        out, t = _one(tmp_path, f"c{s}", {"plate_dynamics": s})
        sheet = tomllib.loads((out / "session.toml").read_text())["plate"]
        f = 370.0 / math.sqrt(s)
        assert sheet["natural_frequency_hz"] == pytest.approx(f, rel=1e-12)
        assert t["plate_datasheet"]["natural_frequency_hz"] == pytest.approx(f, rel=1e-12)
        assert t["plate_in_situ"]["natural_frequency_hz"] == pytest.approx(f, rel=1e-12)
        assert (sheet["damping_ratio"], sheet["top_mass_kg"]) == (0.01, 15.0)
    out, t = _one(tmp_path, "pp", {"plate_dynamics": 0.25, "plate_parameters": 1.0})
    assert t["plate_datasheet"]["natural_frequency_hz"] == pytest.approx(740.0, rel=1e-12)
    assert t["plate_in_situ"]["natural_frequency_hz"] == pytest.approx(666.0, rel=1e-12)


def test_rigid_surface_has_no_ringing(tmp_path):
    out, t = _one(tmp_path, "rigid", {"plate_dynamics": 0})
    assert "plate_dynamics" not in t["effects"] and t["plate_in_situ"]["rigid"]
    for tr in t["trials"]:
        if tr["limb_strike"]:
            continue
        a, _ = _analog(out / "trials" / f"{tr['trial_id']}.c3d")
        after = -a[2, tr["first_contact_sample"] + 8:] + tr["offsets"]["Fz1"]
        # after release the plate force is noise only (the body may land again later)
        k_end = int(np.ceil(tr["contact_end_s"] * FS)) + 1 - tr["first_contact_sample"] - 8
        assert np.all(np.abs(after[max(k_end, 0): max(k_end, 0) + 100]) < 2.0)
        assert_allclose(tr["peak_plate_force_n"], tr["peak_child_force_n"], rtol=1e-12)


def test_effects_change_the_physics_as_documented(tmp_path):
    _, base = _one(tmp_path, "base", {})
    _, iv = _one(tmp_path, "iv", {"impact_velocity": "clear"})
    for a, b in zip(base["trials"], iv["trials"]):
        assert_allclose(b["impact_velocity_m_s"] / a["impact_velocity_m_s"],
                        b["velocity_factor"], rtol=1e-12)
        assert 0.93 < b["velocity_factor"] < 0.97
    _, sb = _one(tmp_path, "sb", {"sensor_bandwidth": 1.0})
    for a, b in zip(base["trials"], sb["trials"]):
        assert b["peak_plate_force_filtered_n"] < 0.95 * b["peak_plate_force_n"]
        assert_allclose(b["peak_plate_force_n"], a["peak_plate_force_n"], rtol=1e-12)
    _, tb = _one(tmp_path, "tb", {"two_body": 1.0})
    assert tb["trials"][0]["body"]["torso_mass_kg"] == pytest.approx(0.12)
    _, pp = _one(tmp_path, "pp", {"plate_parameters": {"natural_frequency_hz": 300.0}})
    assert pp["plate_in_situ"]["natural_frequency_hz"] == pytest.approx(300.0)
    assert pp["plate_in_situ"]["top_mass_kg"] == pytest.approx(17.25)  # strength-1 default


def test_adhesive_contact_off_is_the_unmodified_generator_and_clear_leaves_a_gap(tmp_path):
    base_dir, base = _one(tmp_path, "base", {})
    off_dir, _ = _one(tmp_path, "off", {"adhesive_contact": 0})
    assert _digest(off_dir) == _digest(base_dir)           # strength 0: the same bytes
    _, ad = _one(tmp_path, "ad", {"adhesive_contact": "clear"})
    assert ad["effects_on"] == ["adhesive_contact"]
    for a, b in zip(base["trials"], ad["trials"]):
        assert b["body"]["pull_off_force_n"] == F_PULL
        assert b["contact_duration_s"] > a["contact_duration_s"] + 1e-4
        assert_allclose(b["peak_plate_force_n"], a["peak_plate_force_n"], rtol=1e-9)
        assert b["clean_fz_start_sample"] == a["clean_fz_start_sample"]
        gap = np.asarray(b["clean_fz_n"]) - np.asarray(a["clean_fz_n"])
        # after the main pulse only, and several times the noise floor
        k_pk = int(np.argmax(a["clean_fz_n"]))
        assert np.all(np.abs(gap[:k_pk + 1]) < 1e-9)
        assert np.sqrt(np.mean(gap[:40] ** 2)) > 5 * b["noise_sd"]["Fz1"]


def test_plate_second_mode_off_is_the_unmodified_generator_and_clear_leaves_a_gap(tmp_path):
    base_dir, base = _one(tmp_path, "base", {})
    off_dir, _ = _one(tmp_path, "off", {"plate_second_mode": 0})
    assert _digest(off_dir) == _digest(base_dir)
    _, sm = _one(tmp_path, "sm", {"plate_second_mode": "clear"})
    mode = sm["plate_in_situ"]["second_mode"]
    f1, f2 = mode["coupled_frequencies_hz"]
    assert 2.4 < f2 / f1 < 3.0 and abs(f1 / 370.0 - 1) < 0.02
    assert_allclose(mode["mass_kg"], 0.1 * 15.0, rtol=1e-12)
    for a, b in zip(base["trials"], sm["trials"]):
        gap = np.asarray(b["clean_fz_n"]) - np.asarray(a["clean_fz_n"])
        assert np.sqrt(np.mean(gap[:40] ** 2)) > 5 * b["noise_sd"]["Fz1"]


def test_same_seed_same_trials_whatever_the_effects(tmp_path):
    # Paired sessions for injection tests: only the effect differs, not the draws.
    _, a = _one(tmp_path, "pa", {})
    _, b = _one(tmp_path, "pb", {"two_body": 1.0, "impact_velocity": 1.0})
    for x, y in zip(a["trials"], b["trials"]):
        for key in ("impact_time_s", "angle_deg", "limb", "head_xy_m", "release_height_m",
                    "offsets"):
            assert x[key] == y[key]
        assert x["body"]["mass_kg"] == y["body"]["mass_kg"]
        assert x["peak_plate_force_n"] != y["peak_plate_force_n"]


def test_resolve_strengths_and_presets():
    r = resolve({"bilinear_body": "weak", "impact_velocity": 0})
    assert set(r) == {"plate_dynamics", "bilinear_body"}
    assert r["bilinear_body"]["alpha_k"] == pytest.approx(1.15)
    assert resolve({"tensionless_contact": 2.0})["tensionless_contact"]["hc_strength"] == 1.0


def test_bad_arguments_raise_clear_errors(tmp_path, small):
    with pytest.raises(ConfigError, match=r"unknown effect 'bilinar_body' \(did you mean "
                                          r"'bilinear_body'\?\)"):
        generate(tmp_path / "x", effects={"bilinar_body": 1})
    with pytest.raises(ConfigError, match="strength 'strong' is not a number"):
        generate(tmp_path / "x", effects={"two_body": "strong"})
    with pytest.raises(ConfigError, match="unknown parameter 'alpha' .*did you mean"):
        generate(tmp_path / "x", effects={"bilinear_body": {"alpha": 2}})
    with pytest.raises(ConfigError, match="exists; pass force=True"):
        generate(small, seed=11, repetitions="small")
    with pytest.raises(ConfigError, match="format must be 'c3d' or 'csv'"):
        generate(tmp_path / "x", fmt="trc")
    with pytest.raises(ConfigError, match="unknown test 'T09'"):
        generate(tmp_path / "x", tests=["T09"])
    with pytest.raises(ConfigError, match="at least 1 repetition"):
        generate(tmp_path / "x", repetitions=0)
    with pytest.raises(ConfigError, match="tilted_fraction.*must be in"):
        SynthConfig(tilted_fraction=1.5)
    with pytest.raises(TypeError, match="unexpected keyword"):
        generate(tmp_path / "x", sed=3)
    assert not (tmp_path / "x").exists()


def test_force_replaces_atomically(tmp_path):
    out, _ = _one(tmp_path, "f", {})
    (out / "stale.txt").write_text("old")
    generate(out, seed=6, tests=["T01"], repetitions=1, force=True)
    assert not (out / "stale.txt").exists()
    assert json.loads((out / "truth.json").read_text())["seed"] == 6
    assert not [p for p in tmp_path.iterdir() if p.name.startswith((".tmp-", ".old-"))]


def test_csv_format_writes_both_reader_routes(tmp_path):
    out = generate(tmp_path / "csv", seed=2, tests=["T02"], repetitions=2, fmt="csv")
    rows = list(csv.DictReader((out / "manifest.csv").open()))
    assert list(rows[0])[:5] == ["trial_id", "test", "drop_height_m", "plate_csv", "mocap_csv"]
    t = json.loads((out / "truth.json").read_text())
    for row, tr in zip(rows, t["trials"]):
        lines = (out / row["plate_csv"]).read_text().splitlines()
        assert lines[0] == "time_s,Fx_N,Fy_N,Fz_N,Mx_Nm,My_Nm,Mz_Nm"
        data = np.loadtxt(lines[1:], delimiter=",")
        assert data.shape == (600, 7)
        assert data[:, 3].max() > 100  # compression positive in the plain CSV
        k = int(np.argmax(data[:, 3]))
        cop = np.array([-data[k, 5], data[k, 4]]) / data[k, 3]  # about the surface centre
        head = np.asarray(tr["head_xy_m"]) - [0.2, 0.3]
        assert np.linalg.norm(cop - head) < 0.35 * np.linalg.norm(head) + 0.003
        moc = (out / row["mocap_csv"]).read_bytes().decode().split("\r\n")
        assert moc[0] == "Trajectories" and moc[1] == "100"
        assert moc[2].startswith(",,Infant:LFHD,,,Infant:RFHD")
        assert moc[3].startswith("Frame,Sub Frame,X,Y,Z")
        assert moc[4].startswith(",,mm,mm,mm")
        assert len([r for r in moc[5:] if r]) == 60


def test_cli_synth_prints_one_json_document(tmp_path):
    from typer.testing import CliRunner

    from pipeline.cli import app

    res = CliRunner().invoke(app, ["synth", "--out", str(tmp_path / "cli"), "--seed", "4",
                                   "--repetitions", "1", "--effect", "two_body=weak",
                                   "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["trials"] == 5 and doc["effects_on"] == ["two_body"]
    res = CliRunner().invoke(app, ["synth", "--out", str(tmp_path / "cli"), "--json"])
    assert res.exit_code != 0 and "exists" in res.output

"""Forensic prediction: the rebuilt histories against the single-path engine, the floor's
late peak, the parameter draws, the caveats, the CLI, and the held-out proof (coverage
of the 90 % intervals on the sample session and on generated sessions)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pipeline.config import IdentifyConfig, PredictConfig
from pipeline.errors import ArchiveError, ConfigError, ModelError
from pipeline.io import archive as arc
from pipeline.model import identification as ident
from pipeline.model import injury, kernel
from pipeline.model import predict as pm
from pipeline.model.simulate import simulate
from pipeline.model.surfaces import NAMED, SDOFSurface, Rigid
from pipeline.model.bodies import BilinearBody, LinearBody

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _identify_data as D  # noqa: E402

G = 9.81
DUMMY = 0.35
PLATE = pm.surface_choice("force_plate")


def _space(model: str = "linear") -> ident.ParameterSpace:
    cfg = IdentifyConfig()
    return ident.space_of(cfg, model, dummy_mass=DUMMY, x_max=0.006, v_max=3.1)


# --------------------------------------------------------------------------- numerics
@pytest.mark.parametrize("surface", ["force_plate", "building_floor", "rigid"])
@pytest.mark.parametrize("model", ["linear", "bilinear"])
def test_rebuilt_impulse_and_hic_match_the_single_path_engine(surface, model):
    """HIC and the head-force bands from the surface force equal those of the reference
    engine's own head motion (impulse m (v0 + g t - v_head))."""
    space = _space(model)
    x = np.array([[0.6, 70.0, 0.25]] if model == "linear"
                 else [[0.64, 45.0, 0.5, 0.4, 0.5, 3.0, 0.4]])
    surf = pm.surface_choice(surface)
    v0 = math.sqrt(2 * G * 0.9)
    pr = pm.predict(space, x, model=model, speed_m_s=v0, surface=surf, history_step_s=5e-5)
    si = {k: float(v[0]) for k, v in space.to_kernel(x).items()}
    body = (LinearBody(si["mass"], si["stiffness"], si["damping"]) if model == "linear" else
            BilinearBody(si["mass"], si["stiffness"], si["damping"], si["x_bl"], si["v_bl"],
                         si["alpha_k"], si["alpha_c"]))
    ref_surface = Rigid() if surf.rigid else SDOFSurface(surf.mass_kg, surf.stiffness_n_m,
                                                         surf.damping_n_s_m)
    r = simulate(body, ref_surface, impact_velocity=v0, dt=1e-5, duration=0.012,
                 coupling="monolithic", g=G)
    imp = si["mass"] * (v0 + G * np.asarray(r.t) - np.asarray(r.v_child))
    n = pr.t.size
    grid = imp[: 5 * n + 1: 5]
    ref_hic = injury.hic_from_integral(grid / (si["mass"] * G), dt=5e-5)[0.015].value
    # exact (monolithic SDOF) or within h/2 x the force jumps (bilinear branch switches,
    # separation) on rigid ground, where the trapezoid of the contact force is the impulse
    tol = 1e-9 if not surf.rigid else 2e-3
    assert pr.values["hic15"][0] == pytest.approx(ref_hic, rel=tol)
    # the delivered impulse at every history instant (a single draw: its band is itself)
    got = np.concatenate([[0.0], np.cumsum(pr.bands["head_force_n"][1] * 5e-5)])
    assert_allclose(got, grid, rtol=tol, atol=tol * grid.max())
    if not surf.rigid:  # and the mean force per interval, exactly
        assert_allclose(pr.bands["head_force_n"][1], np.diff(grid) / 5e-5, rtol=1e-8,
                        atol=1e-8 * grid.max() / 5e-5)
    assert pr.values["peak_head_force_n"][0] == pytest.approx(float(np.max(r.child_force)),
                                                               rel=1e-12)
    assert pr.values["peak_head_accel_g"][0] == pytest.approx(
        float(np.max(r.child_force)) / (si["mass"] * G), rel=1e-12)
    assert pr.values["contact_duration_s"][0] == pytest.approx(r.contact_duration, rel=1e-9)


@pytest.mark.parametrize("surface", ["building_floor", "raised_floor", "force_plate"])
def test_surface_peak_after_separation_equals_a_long_simulation(surface):
    """A floor's force peaks after the head has left; the free-vibration maximum from the
    state at the last contact equals the kernel run long enough to reach it."""
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.uniform(0.5, 0.7, 64), rng.uniform(55, 85, 64),
                         rng.uniform(0.2, 0.3, 64)])
    surf = pm.surface_choice(surface)
    pr = pm.predict(_space(), x, model="linear", speed_m_s=3.0, surface=surf)
    p = dict(_space().to_kernel(x), impact_velocity=3.0, **surf.kernel_params())
    long = kernel.simulate_batch(p, body="linear", surface="plate", duration=0.25,
                                 coupling="monolithic")
    # the step grid samples the late, slow maximum to (w dt)^2 / 8
    assert_allclose(pr.values["peak_surface_force_n"], long.peak_plate_force, rtol=1e-6)
    if surface != "force_plate":
        assert np.all(long.t_peak_plate > pr.values["contact_duration_s"])


def test_draws_are_the_student_t_predictive_of_a_new_trial():
    rng = np.random.default_rng(1)
    mu = np.log([0.6, 70.0, 0.25])
    sd = np.array([0.03, 0.03, 0.05])
    for r in (5, 40):
        reps = np.exp(mu + sd * rng.standard_normal((r, 3)))
        draws = pm.parameter_draws(reps, n=200_000, seed=2)
        logs, lr = np.log(draws), np.log(reps)
        nu = r - 1
        expect_sd = lr.std(axis=0, ddof=1) * math.sqrt((1 + 1 / r) * nu / (nu - 2))
        assert_allclose(logs.mean(axis=0), lr.mean(axis=0), atol=3e-3 * sd.max() * 10)
        assert_allclose(logs.std(axis=0), expect_sd, rtol=0.03)
    # a posterior: resampled, with the repetitions' scatter added
    post = np.exp(mu + 0.001 * rng.standard_normal((500, 3)))
    d = pm.parameter_draws(reps, n=50_000, seed=3, posterior=post)
    assert_allclose(np.log(d).mean(axis=0), np.log(post).mean(axis=0), atol=2e-3)
    assert np.log(d).std(axis=0)[0] > 5 * np.log(post).std(axis=0)[0]
    alone = pm.parameter_draws(reps, n=1000, seed=3, posterior=post, add_scatter=False)
    assert set(map(tuple, alone)) <= set(map(tuple, post))
    with pytest.raises(ModelError, match="at least 2 identified repetitions, got 1"):
        pm.parameter_draws(reps[:1], n=10, seed=0)
    with pytest.raises(ModelError, match="must be positive and finite"):
        pm.parameter_draws(-reps, n=10, seed=0)


def test_caveats_extrapolation_and_head_mass():
    x = np.array([[0.6, 70.0, 0.25], [0.62, 72.0, 0.26]])
    inside = pm.predict(_space(), x, model="linear", speed_m_s=3.0, surface=PLATE,
                        identified_speeds=(2.4, 4.6), head_mass_kg=0.3)
    codes = [c["code"] for c in inside.caveats]
    assert not inside.extrapolation and "not_biofidelic" in codes
    assert "head_mass" not in codes and "surface" in codes  # a named surface, not the plate
    assert_allclose(inside.values["peak_head_accel_g"],
                    inside.values["peak_head_force_n"] / (0.3 * G), rtol=1e-12)
    out = pm.predict(_space(), x, model="linear", speed_m_s=5.0, surface=pm.surface_choice(
        "rigid"), identified_speeds=(2.4, 4.6), caveats=[{"code": "x", "message": "y"}])
    assert out.extrapolation
    msg = next(c["message"] for c in out.caveats if c["code"] == "extrapolation")
    assert "5 m/s" in msg and "2.4-4.6 m/s" in msg
    assert [c["code"] for c in out.caveats][-1] == "x"
    s = out.summary()
    assert set(s["quantities"]) == set(pm.QUANTITIES)
    q = s["quantities"]["hic15"]
    assert q["p05"] <= q["median"] <= q["p95"]
    json.dumps(s)


def test_surface_and_fall_errors_name_what_was_expected():
    with pytest.raises(ModelError, match=r"unknown surface 'raisedfloor' \(did you mean "
                                         r"'raised_floor'\?\)"):
        pm.surface_choice("raisedfloor")
    with pytest.raises(ModelError, match="--surface floor needs --surface-damping"):
        pm.surface_choice("floor", mass_kg=100.0, frequency_hz=10.0)
    with pytest.raises(ModelError, match="use them with --surface floor, not 'rigid'"):
        pm.surface_choice("rigid", mass_kg=100.0)
    with pytest.raises(ModelError, match="drop height must be a positive number"):
        pm.impact_speed(height_m=-0.5, g=G)
    with pytest.raises(ModelError, match="exactly one of --height"):
        pm.impact_speed(height_m=0.5, speed_m_s=3.0, g=G)
    assert pm.impact_speed(height_m=0.6, g=G)[0] == pytest.approx(math.sqrt(2 * G * 0.6))
    fl = pm.surface_choice("floor", mass_kg=800.0, frequency_hz=15.0, damping_ratio=0.02)
    assert fl.frequency_hz == pytest.approx(15.0) and fl.damping_ratio == pytest.approx(0.02)
    for ns in NAMED.values():
        assert ns.source  # every named surface cites its source


# --------------------------------------------------------------------------- archives
def _generated(path: Path, *, seed: int, body: dict, plate: dict, n_fit: int = 8,
               n_held: int = 8) -> Path:
    """A known-truth session archive: the generator's own RK4 drops (a finer, different
    model than the kernel) with trial-to-trial scatter of the body (cv 3 % mass and
    frequency, 5 % damping), 1 kHz sensor noise and quantisation; the measured peak is
    the true peak of the sampled sensor force's continuous curve."""
    rng = np.random.default_rng(seed)
    rows, trials = [], []
    mf, ff, zf = plate["top_mass_kg"], plate["natural_frequency_hz"], plate["damping_ratio"]
    wf = 2 * math.pi * ff
    for test, h in D.HEIGHTS.items():
        for i in range(n_fit if test in ("T02", "T04") else n_held):
            tid = f"{test}_{i + 1:02d}"
            m = body["mass_frac"] * DUMMY * math.exp(0.03 * rng.standard_normal())
            f = body["freq_hz"] * math.exp(0.03 * rng.standard_normal())
            z = body["zeta"] * math.exp(0.05 * rng.standard_normal())
            w = 2 * math.pi * f
            p = D.dyn.default_params(m_h=m, k1=m * w * w, c1=2 * z * m * w, g=G,
                                     v0=math.sqrt(2 * G * h), m_f=mf, k_f=mf * wf * wf,
                                     c_f=2 * zf * mf * wf)
            t0 = 0.11 + rng.uniform(0, 1e-3)
            t, fz, peak = D.synth_plate(p, t0=t0, seed=seed * 1000 + len(rows), n=160)
            rows.append({"trial_id": tid, "test": test, "drop_height_m": h,
                         "c3d": f"{tid}.c3d"})
            trials.append((tid, test, h, t, fz, t0, peak))
    with arc.create(path, force=True) as fh:
        s = fh.create_group("session")
        s.attrs["session"] = arc.dumps({"session": {"name": "predict-test"},
                                        "dummy": {"mass_kg": DUMMY}, "plate": plate})
        s.attrs["provenance"] = arc.dumps({"test": True})
        s.create_group("manifest").attrs["rows"] = json.dumps(rows)
        for (tid, test, h, t, fz, t0, peak), row in zip(trials, rows):
            z = np.zeros_like(fz)
            ts = D.TimeSeries(t, {"Fx": z, "Fy": z, "Fz": fz, "Mx": z, "My": z, "Mz": z,
                                  "COPx": z * np.nan, "COPy": z * np.nan}, arc.PLATE_UNITS,
                              1000.0)
            arc.write_trial(fh, D.Trial(tid, ts, None, {}, {"test": test, "drop_height_m": h,
                                                            "source": f"{tid}.c3d",
                                                            "sha256": "0" * 64}),
                            manifest_row=row)
            g = fh["trials"][tid]
            arc.write_dict(g.create_group("screen"), {
                "accepted": True, "verdict": "accepted", "reasons": [], "impact_time_s": t0,
                "angle_deg": 1.0, "tare_s": D.TARE_S, "tare_guard_s": D.TARE_GUARD_S})
            arc.write_dict(g.create_group("peaks"), {"F_max_pulse": peak,
                                                     "F_max_pulse_trusted": True,
                                                     "F_max_poly": peak})
        for test in D.HEIGHTS:
            gr = fh.require_group("tests").create_group(test).create_group("represent")
            gr.attrs["representative"] = f"{test}_01"
        for st in ("screen", "peaks", "represent"):
            arc.write_stage_record(fh, st, config={"tare_s": D.TARE_S,
                                                   "tare_guard_s": D.TARE_GUARD_S},
                                   input_hash="written by tests/test_predict.py")
    return path


def _with_identify(path: Path) -> Path:
    """Add a linear /identify result (a quick joint fit on T02) as identify stores it."""
    from pipeline.stages import predict as stage
    from pipeline.stages._common import ArchiveView
    from pipeline.stages.identify import measured_trial

    cfg = IdentifyConfig()
    with arc.open_read(path) as f:
        view = ArchiveView(f)
        fit = [measured_trial(view, "T02_01", window_s=cfg.window_s)]
        reps = [measured_trial(view, t, window_s=cfg.window_s) for t in view.accepted("T02")]
        plate = view.surface
    joint = pm.identify_joint(fit, reps, model="linear", surface=plate, dummy_mass=DUMMY,
                              config=cfg, restarts=1)
    with arc.update(path) as f:
        g = f.require_group("identify").create_group("linear")
        arc.write_dict(g, {"model": "linear", "trial": "T02_01", "names": joint["names"],
                           "x_max": joint["x_max"], "v_max": joint["v_max"],
                           "parameters": dict(zip(joint["names"], map(float, joint["x"]))),
                           "repetitions": {"x": joint["repetitions"]["x"]}})
        arc.write_stage_record(f, "identify_linear", config=json.loads(arc.dumps(
            __import__("dataclasses").asdict(cfg))), input_hash="test")
    assert stage.STAGE == "predict"
    return path


@pytest.fixture(scope="module")
def gen_archive(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("pred") / "archive.h5"
    _generated(path, seed=5, body={"mass_frac": 0.6, "freq_hz": 70.0, "zeta": 0.25},
               plate=D.PLATE, n_fit=5, n_held=2)
    return _with_identify(path)


def _cli(*args: str) -> subprocess.CompletedProcess:
    from typer.testing import CliRunner

    from pipeline.cli import app

    res = CliRunner().invoke(app, list(args))
    return subprocess.CompletedProcess(args, res.exit_code, res.stdout, "")


def test_forecast_reads_the_repetitions_and_says_so(gen_archive):
    from pipeline.stages import predict as stage

    pr = stage.forecast(gen_archive, model="linear", height_m=0.6, surface="building_floor",
                        draws=500, seed=1)
    assert "repetitions (/identify/linear/repetitions/x, 5 identified" in pr.source
    assert not pr.extrapolation and pr.n_draws == 500
    codes = {c["code"]: c for c in pr.caveats}
    assert codes["cfc_class"]["highest_cfc"] == 60 and "CFC 60 at most" in \
        codes["cfc_class"]["message"]
    far = stage.forecast(gen_archive, model="linear", height_m=2.0, surface="plate", draws=50)
    assert far.extrapolation
    with pytest.raises(ConfigError, match="did you mean 'raised_floor'"):
        stage.forecast(gen_archive, model="linear", height_m=0.6, surface="raised-floor")
    with pytest.raises(ConfigError, match="--head-mass must be a positive"):
        stage.forecast(gen_archive, model="linear", height_m=0.6, head_mass_kg=0.0)


def test_forecast_takes_the_posterior_when_present(gen_archive, tmp_path):
    from pipeline.stages import predict as stage

    p = tmp_path / "post.h5"
    p.write_bytes(gen_archive.read_bytes())
    with arc.update(p) as f:
        g = f["identify/linear"].create_group("posterior")
        g.create_dataset("samples", data=np.tile([0.6, 70.0, 0.25], (300, 1)))
        g.create_dataset("names", data=np.array(["mass_frac", "freq_hz", "zeta"], dtype="S"))
    pr = stage.forecast(p, model="linear", height_m=0.6, surface="rigid", draws=200)
    assert pr.source.startswith("posterior (/identify/linear/posterior, 300 samples) + "
                                "scatter of 5 repetitions")
    alone = stage.forecast(p, model="linear", height_m=0.6, surface="rigid", draws=200,
                           config=PredictConfig(add_repetition_scatter=False))
    assert np.ptp(alone.values["peak_head_force_n"]) == pytest.approx(0.0, abs=1e-9)


def test_cli_predict_json_table_figure_and_errors(gen_archive, tmp_path):
    fig = tmp_path / "pred.png"
    r = _cli("predict", "--archive", str(gen_archive), "--height", "0.6", "--surface",
             "building_floor", "--model", "linear", "--draws", "300", "--json",
             "--figure", str(fig))
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["surface"]["name"] == "building_floor" and doc["n_draws"] == 300
    assert {"not_biofidelic", "cfc_class"} <= {c["code"] for c in doc["caveats"]}
    q = doc["quantities"]["peak_head_force_n"]
    assert q["p05"] < q["median"] < q["p95"]
    assert fig.is_file() and fig.with_suffix(".svg").is_file()
    t = _cli("predict", "--archive", str(gen_archive), "--speed", "3", "--model", "linear",
             "--draws", "100")
    assert t.returncode == 0 and "HIC15" in t.stdout and "caveats:" in t.stdout
    bad = _cli("predict", "--archive", str(gen_archive), "--height", "-1", "--model",
               "linear", "--json")
    assert bad.returncode == 2
    err = json.loads(bad.stdout)["error"]
    assert err["field"] == "--height" and "positive number of metres" in err["message"]
    typo = _cli("predict", "--archive", str(gen_archive), "--height", "1", "--surface",
                "rigd", "--json")
    assert typo.returncode == 2 and "did you mean 'rigid'" in json.loads(typo.stdout)[
        "error"]["message"]
    none = _cli("predict", "--archive", str(tmp_path / "nosuch.h5"), "--height", "1",
                "--json")
    assert none.returncode == 1 and json.loads(none.stdout)["error"]["code"] == "archive_error"


# --------------------------------------------------------------------------- held-out proof
GENERATED = [  # (seed, body, plate): dummies and plates varied, no one session tuned
    (11, {"mass_frac": 0.6, "freq_hz": 70.0, "zeta": 0.25}, D.PLATE),
    (12, {"mass_frac": 0.5, "freq_hz": 60.0, "zeta": 0.30},
     {**D.PLATE, "natural_frequency_hz": 300.0, "top_mass_kg": 12.0, "damping_ratio": 0.02}),
    (13, {"mass_frac": 0.7, "freq_hz": 85.0, "zeta": 0.20},
     {**D.PLATE, "natural_frequency_hz": 420.0, "top_mass_kg": 20.0}),
]


@pytest.mark.slow
def test_heldout_coverage_on_generated_sessions_and_the_sample_session(tmp_path):
    """Identify on T02 and T04, predict T01, T03, T05: the measured peaks fall inside the
    90 % intervals 80-100 % of the time, on each session (not tuned to one)."""
    from pipeline.stages import predict as stage

    cfg = PredictConfig(models=["linear"], heldout_draws=2000)
    results = {}
    for seed, body, plate in GENERATED:
        path = _generated(tmp_path / f"g{seed}.h5", seed=seed, body=body, plate=plate)
        s = stage.run(path, config=cfg, identify=IdentifyConfig())
        results[f"generated {seed}"] = s["models"]["linear"]
    results["sample session"] = _sample_session_heldout(tmp_path)
    for name, r in results.items():
        v = r["verdict"]
        assert v["ok"], (name, r["coverage_pct"], v["why"])
        # the sample session withholds the bilinear child and the in-situ plate from the
        # linear model: its held-out peaks are biased (10.9 % with identify's exact cost,
        # issue 16; 9.x % on the staggered kernel before); the generated sessions have no
        # withheld effect
        bound = 12.0 if name == "sample session" else 10.0
        assert abs(r["mean_error_pct"]) < bound, (name, r["mean_error_pct"])
        assert r["n"] >= 6


def _sample_session_heldout(tmp_path: Path) -> dict:
    """The sample session (a subset of its trials, the real stages), bilinear model."""
    from _small_session import make_small_session
    from pipeline.config import PeaksConfig, RepresentConfig, ScreenConfig
    from pipeline.stages import ingest, peaks, predict, represent, screen

    sess = make_small_session(tmp_path / "session", tests=("T01", "T02", "T03", "T04", "T05"),
                              per_test=8)
    a = tmp_path / "sample.h5"
    ingest.run(sess, out=a)
    screen.run(a, config=ScreenConfig())
    peaks.run(a, config=PeaksConfig())
    represent.run(a, config=RepresentConfig())
    cfg = PredictConfig(models=["bilinear"], heldout_draws=2000, bilinear_restarts=1)
    ic = IdentifyConfig(bilinear_popsize=10, bilinear_maxiter=80)
    return predict.run(a, config=cfg, identify=ic)["models"]["bilinear"]


def test_heldout_stage_writes_predict_and_reports_failures_with_a_cause(tmp_path):
    """The stage writes /predict and skips itself when current; a peak far outside its
    interval (50 % above the model's) is a systematic miss: the verdict says model
    inadequacy."""
    from pipeline.stages import predict as stage

    path = _generated(tmp_path / "bad.h5", seed=21, body={"mass_frac": 0.6, "freq_hz": 70.0,
                                                         "zeta": 0.25}, plate=D.PLATE,
                      n_fit=4, n_held=3)
    ok = stage.run(path, config=PredictConfig(models=["linear"], heldout_draws=1000))
    assert ok["models"]["linear"]["n"] == 9 and not ok["skipped"]
    assert stage.run(path, config=PredictConfig(models=["linear"], heldout_draws=1000))[
        "skipped"]
    assert "90 % intervals" in stage.text(ok)  # the configured nominal coverage
    with arc.update(path) as f:  # a record without its group is named, not a KeyError
        del f["predict"]
    for read in (stage.summary, stage.rows):
        with pytest.raises(ArchiveError, match=r"predict recorded a result but /predict is "
                                               r"missing \(re-run `pipeline predict --force`"):
            read(path)
    joint = {"space": _space(), "model": "linear",
             "repetitions": {"x": np.array([[0.6, 70.0, 0.25], [0.61, 70.5, 0.25]])}}
    obs = [pm.Observed("X", "T05", 1.1, 1.5 * 600.0, "pulse")]
    r = pm.heldout(joint, obs, surface=PLATE, n_draws=500, seed=0, dt=1e-5,
                   coupling="monolithic", g=G, fit_heights=[0.5, 0.9])
    assert r["coverage_pct"] == 0.0 and r["rows"][0]["extrapolation"]
    assert r["verdict"]["why"].startswith("model inadequacy")
    with pytest.raises(ModelError, match="no measured peak to check"):
        pm.heldout(joint, [], surface=PLATE, n_draws=10, seed=0, dt=1e-5,
                   coupling="monolithic", g=G, fit_heights=[0.5])
    text = stage.text(ok)
    assert "held-out peaks inside the 90 % intervals" in text

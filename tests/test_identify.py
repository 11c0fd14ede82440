"""Known-truth recovery and the stage contract of pipeline.stages.identify.

Synthetic drops come from the generator's own integrator (``pipeline.synth.dynamics``:
RK4 at 1 microsecond, exact contact onset, smooth bilinear switching on the current
state) plus a sensor chain (tare offset, noise 0.15 N, 0.061 N quantisation, impact at a
random sub-sample instant); see ``tests/_identify_data.py``. The fitted model is the
exact sampler (``[identify] exact_cost``, the default: the monolithic model without step
error); the histories and curves keep the kernel's coupling at dt = 1e-5 s.

For speed the grids are *reduced* around plausible values (the full 1 %/1 Hz/1 % grid
over the paper's ranges is ~1e6 simulations and lives in benchmarks/bench_identify.py):
linear mass 35-55 % of the dummy, 70-100 Hz, zeta 10-30 %, same 1 %/1 Hz/1 % steps.

Tolerances reached (and asserted): linear mass and frequency within 0.5 % (aim was 2 %),
zeta within 2 %; bilinear: m within 2 %, x_bl within 5 %, alpha_k within 10 %, f1 within
6 %; zeta1, v_bl and alpha_c are not identifiable from ten 1 kHz samples (they trade off at
equal cost; see /work/notes/readme_identify.md), so for them the test asserts that the fit
beats the true parameters and stays within the noise level.
"""

from __future__ import annotations

import json
from pathlib import Path
import shutil

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from pipeline.config import IdentifyConfig
from pipeline.errors import ArchiveError, ConfigError
from pipeline.io import archive as arc
from pipeline.model import identification as ident
from pipeline.stages import identify as idm

import _identify_data as data

LIN_TRUTH = dict(mass_frac=0.45, freq_hz=85.0, zeta=0.18)
BIL_TRUTH = dict(mass_frac=0.45, freq_hz=85.0, zeta=0.18,
                 bilinear=dict(x_bl=2.5e-3, v_bl=1.5, alpha_k=1.5, alpha_c=0.5))

SMALL = dict(mass_range_frac=(0.35, 0.55), freq_range_hz=(70.0, 100.0),
             zeta_range=(0.10, 0.30), rep_mass_step_frac=0.04, rep_freq_step_hz=4.0,
             rep_zeta_step=0.04)


@pytest.fixture(scope="module")
def linear_archive(tmp_path_factory):
    path = tmp_path_factory.mktemp("ident") / "lin.h5"
    truth = data.make_archive(path, body=LIN_TRUTH, reps=3, tests=("T02",), seed=11)
    summ = idm.run(path, config=IdentifyConfig(**SMALL), model="linear")
    return path, truth, summ


def test_linear_recovers_known_truth(linear_archive):
    path, _, s = linear_archive
    p = s["parameters"]
    assert_allclose(p["mass_frac"], LIN_TRUTH["mass_frac"], rtol=0.005)
    assert_allclose(p["freq_hz"], LIN_TRUTH["freq_hz"], rtol=0.005)
    assert_allclose(p["zeta"], LIN_TRUTH["zeta"], rtol=0.02)
    assert s["n_samples"] == 10
    assert s["scheduler"] == "inprocess"  # pipeline.parallel's name of "this process"
    assert s["grid"]["n_evaluations"] == 21 * 31 * 21
    # Refinement never worsens the grid optimum.
    assert s["cost_n2"] <= s["grid"]["best_cost_n2"]
    r = idm.load_result(path, model="linear")
    # Stored fitted samples reproduce the stored cost (kernel samples at the instants).
    assert_allclose(np.sum(r["fit"]["residual"] ** 2), r["cost"], rtol=1e-9)
    # The single-path engine sampled by interpolation agrees with the kernel's samples.
    assert_allclose(r["fit"]["rss_single_path"], r["cost"], rtol=0.05, atol=0.05)
    # x_max / v_max: positive, v_max close to the impact velocity (relative speed peaks at
    # first contact for a plate at rest).
    assert 1e-3 < s["x_max_m"] < 2e-2
    assert_allclose(s["v_max_m_s"], np.sqrt(2 * 9.81 * 0.5), rtol=0.02)


def test_cost_samples_are_the_archive_views_tared_window(linear_archive):
    from pipeline.stages._common import ArchiveView

    path, truth, _ = linear_archive
    r = idm.load_result(path, model="linear")
    with arc.open_read(path) as f:
        view = ArchiveView(f)
        w = view.window(r["trial"], start_s=0.0, stop_s=IdentifyConfig().window_s,
                        open_start=True)
        tare = view.tare(r["trial"])
    assert_array_equal(r["fit"]["sample_times"], w.t)
    assert_array_equal(r["fit"]["measured"], w.force)
    assert r["tare_n"] == tare.level and r["noise_sd_n"] == tare.noise_sd
    # the generator's tare offset (2.5 N) is what the tare removes
    assert_allclose(tare.level, 2.5, atol=0.1)
    assert np.all(w.t > 0) and w.t[-1] <= 0.010


def test_linear_repetitions_give_spread_and_correlations(linear_archive):
    _, _, s = linear_archive
    u = s["uncertainty"]
    assert u["n_repetitions"] == 3
    for n in ("mass_frac", "freq_hz", "zeta"):
        assert_allclose(u[n]["mean"], LIN_TRUTH[n], rtol=0.02)
        assert 0 < u[n]["std"] < 0.02 * LIN_TRUTH[n]
    c = np.asarray(u["correlation"])
    assert c.shape == (3, 3)
    assert_allclose(np.diag(c), 1.0, atol=1e-12)


def test_rerun_is_skipped_and_force_reruns(linear_archive):
    path, _, s = linear_archive
    again = idm.run(path, config=IdentifyConfig(**SMALL), model="linear")
    assert again["skipped"] is True and again["parameters"] == s["parameters"]
    # A changed config is not current.
    other = IdentifyConfig(**{**SMALL, "repetitions": False})
    with arc.open_read(path) as f:
        ih = idm.hash_groups(f, idm.inputs(f, model="linear", config=other))
        assert not arc.stage_is_current(f, "identify_linear",
                                        config={**idm.cfgmod.as_dict(other), "model": "linear"},
                                        input_hash=ih)


def test_fitted_time_offset_recovers_a_biased_onset(tmp_path):
    path = tmp_path / "off.h5"
    bias = 2e-4  # the "screen" reports the impact 0.2 ms late
    data.make_archive(path, body=LIN_TRUTH, reps=1, tests=("T02",), seed=5,
                      impact_error_s=bias)
    cfg = IdentifyConfig(**SMALL, repetitions=False, fit_time_offset=True)
    s = idm.run(path, config=cfg, model="linear")
    assert s["time_offset_fitted"] is True
    assert_allclose(s["time_offset_s"], bias, atol=2e-5)
    assert_allclose(s["parameters"]["mass_frac"], LIN_TRUTH["mass_frac"], rtol=0.01)
    assert_allclose(s["parameters"]["freq_hz"], LIN_TRUTH["freq_hz"], rtol=0.01)
    off = s["offset_study"]
    assert off["cost_with_offset"] < 0.5 * off["cost_without_offset"]


def test_bilinear_recovers_known_truth(tmp_path):
    path = tmp_path / "bil.h5"
    data.make_archive(path, body=BIL_TRUTH, reps=2, tests=("T02",), seed=3)
    cfg = IdentifyConfig(mass_range_frac=(0.3, 0.6), freq_range_hz=(60.0, 110.0),
                         zeta_range=(0.05, 0.35), bilinear_restarts=2, bilinear_popsize=12,
                         bilinear_maxiter=120, rep_bilinear_popsize=5, rep_bilinear_maxiter=10,
                         rep_mass_step_frac=0.05, rep_freq_step_hz=5.0, rep_zeta_step=0.05,
                         posterior=False)  # the point estimate is under test here; the
    # posterior has its own tests (tests/test_posterior.py)
    idm.run(path, config=cfg, model="linear")
    s = idm.run(path, config=cfg, model="bilinear")
    p, si = s["parameters"], s["parameters_si"]
    b = BIL_TRUTH["bilinear"]
    # Well-determined by ten samples: the mass, the stiffness break point and ratio, f1.
    assert_allclose(p["mass_frac"], BIL_TRUTH["mass_frac"], rtol=0.02)
    assert_allclose(si["x_bl"], b["x_bl"], rtol=0.05)
    assert_allclose(p["alpha_k"], b["alpha_k"], rtol=0.10)
    assert_allclose(p["freq_hz"], BIL_TRUTH["freq_hz"], rtol=0.06)
    # zeta1, v_bl and alpha_c trade off along a flat valley (restarts disagree on them at
    # equal cost): the generator's smooth, current-state switching is not the model's
    # lagged step switch, so "truth" is not even the model's optimum. What must hold: the
    # fit beats the true parameters pushed through the model, and stays in the noise.
    with arc.open_read(path) as f:
        prob = idm.load_problem(f, config=cfg, model="bilinear")
    cost = ident.cost_for(prob.representative, body="bilinear", surface=prob.surface,
                          config=cfg)
    m = BIL_TRUTH["mass_frac"] * data.DUMMY
    w = 2 * np.pi * BIL_TRUTH["freq_hz"]
    at_truth = cost({"mass": np.array([m]), "stiffness": np.array([m * w * w]),
                     "damping": np.array([2 * BIL_TRUTH["zeta"] * m * w]),
                     **{k: np.array([v]) for k, v in b.items()}})[0]
    assert s["cost_n2"] < at_truth
    noise_rss = 10 * (0.15 ** 2 + 0.061 ** 2 / 12)
    assert s["cost_n2"] < 3 * noise_rss
    # The bilinear model nests the linear one: it must fit at least as well.
    lin = idm.summary(path, model="linear")
    assert s["cost_n2"] < lin["cost_n2"]
    g = s["global"]
    assert len(g["restart_costs_n2"]) == 2 and min(g["restart_costs_n2"]) >= s["cost_n2"] - 1e-12
    assert s["uncertainty"]["n_repetitions"] == 2


@pytest.mark.parametrize("model", ["linear", "bilinear"])
def test_repetitions_refined_side_by_side_equal_one_at_a_time(tmp_path, model):
    # in this process the repetitions' refinements run side by side (one kernel call a
    # round); a mapper that is not this process's refines each in its unit: same results
    path = tmp_path / "r.h5"
    data.make_archive(path, body=BIL_TRUTH if model == "bilinear" else LIN_TRUTH, reps=4,
                      tests=("T02",), seed=5)
    cfg = IdentifyConfig(mass_range_frac=(0.3, 0.6), freq_range_hz=(60.0, 110.0),
                         zeta_range=(0.05, 0.35), bilinear_restarts=2, bilinear_popsize=8,
                         bilinear_maxiter=40, rep_bilinear_popsize=5, rep_bilinear_maxiter=8,
                         rep_mass_step_frac=0.05, rep_freq_step_hz=5.0, rep_zeta_step=0.05,
                         posterior=False)
    if model == "bilinear":
        idm.run(path, config=cfg, model="linear")
    with arc.open_read(path) as f:
        prob = idm.load_problem(f, config=cfg, model=model)
    together = ident.identify_problem(prob, config=cfg, model=model)
    one_by_one = ident.identify_problem(prob, config=cfg, model=model,
                                        mapper=lambda fn, items: [fn(i) for i in items])
    a, b = together["repetitions"], one_by_one["repetitions"]
    assert len(a["trials"]) == 4 and a["trials"] == b["trials"]
    assert_array_equal(a["x"], b["x"])
    assert_array_equal(a["cost"], b["cost"])
    assert_array_equal(a["cost_at_representative_optimum"],
                       b["cost_at_representative_optimum"])
    assert together["parameters"] == one_by_one["parameters"]


def test_distributed_search_is_identical_on_loopback(tmp_path):
    from distributed import LocalCluster

    path = tmp_path / "a.h5"
    data.make_archive(path, body=LIN_TRUTH, reps=2, tests=("T02",), seed=2)
    copy = tmp_path / "b.h5"
    shutil.copyfile(path, copy)
    cfg = IdentifyConfig(**{**SMALL, "chunk_size": 2000})
    local = idm.run(path, config=cfg, model="linear")
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp",
                      host="127.0.0.1", dashboard_address=None) as cluster:
        remote = idm.run(copy, config=cfg, model="linear", scheduler=cluster.scheduler_address)
    assert remote["scheduler"].startswith("tcp://127.0.0.1:")
    assert remote["parameters"] == local["parameters"]
    assert remote["cost_n2"] == local["cost_n2"]
    a, b = idm.load_result(path, model="linear"), idm.load_result(copy, model="linear")
    for k in ("profile_mass_frac", "profile_freq_hz", "profile_zeta"):
        assert_array_equal(a["grid"][k], b["grid"][k])
    assert_array_equal(a["repetitions"]["x"], b["repetitions"]["x"])


def test_errors_name_what_is_missing(tmp_path, linear_archive):
    path = tmp_path / "e.h5"
    data.make_archive(path, body=LIN_TRUTH, reps=1, tests=("T02",), seed=1)
    with pytest.raises(ArchiveError, match=r"needs /identify/linear \(run `pipeline identify "
                                           r"--model linear` first\)"):
        idm.run(path, config=IdentifyConfig(**SMALL), model="bilinear")
    with pytest.raises(ConfigError, match="unknown model 'cubic'"):
        idm.run(path, model="cubic")
    with pytest.raises(ConfigError, match="unknown scheduler 'cluster'"):
        idm.run(path, config=IdentifyConfig(**SMALL, repetitions=False), model="linear",
                scheduler="cluster")
    with pytest.raises(ArchiveError, match=r"identify: no accepted trial of test T04: the "
                                           r"archive has no trials of test 'T04' \(check the "
                                           r"manifest's test column\)"):
        idm.run(path, config=IdentifyConfig(identification_test="T04"), model="linear")
    with pytest.raises(ArchiveError, match="archive not found"):
        idm.run(tmp_path / "none.h5", model="linear")


def test_cli_json_is_one_document(linear_archive, tmp_path):
    from typer.testing import CliRunner

    from pipeline.cli import app

    path, _, s = linear_archive
    cfg = tmp_path / "c.toml"
    cfg.write_text("[identify]\nmass_range_frac = [0.35, 0.55]\nfreq_range_hz = [70.0, 100.0]\n"
                   "zeta_range = [0.10, 0.30]\nrep_mass_step_frac = 0.04\n"
                   "rep_freq_step_hz = 4.0\nrep_zeta_step = 0.04\n")
    res = CliRunner().invoke(app, ["identify", str(path), "--model", "linear", "--json",
                                   "--config", str(cfg)])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["skipped"] is True
    assert_allclose(doc["parameters"]["freq_hz"], s["parameters"]["freq_hz"], rtol=1e-12)
    bad = CliRunner().invoke(app, ["identify", str(tmp_path / "x.h5"), "--model", "linear"])
    assert bad.exit_code == 1 and "archive not found" in bad.output


def test_archive_group_matches_schema(linear_archive):
    import jsonschema

    from pipeline.io.layout import describe

    path, _, _ = linear_archive
    schema = json.loads((Path(__file__).resolve().parents[1] / "schemas" /
                         "identify_validate.schema.json").read_text())
    with arc.open_read(path) as f:
        doc = describe(f)
    jsonschema.validate(doc, schema)
    # The schema can fail: a group without its cost is rejected.
    del doc["members"]["identify"]["members"]["linear"]["attrs"]["cost"]
    with pytest.raises(jsonschema.ValidationError, match="'cost' is a required property"):
        jsonschema.validate(doc, schema)

"""End-to-end tests of the diagnose stage on small synthetic sessions (known, withheld cause).

The sessions come from pipeline.synth (its own RK4 integrator at 1 us, smooth contact
switches, per-trial body scatter, sensor noise, hum, quantisation, sub-sample impact
instants) and go through the real stage functions. The diagnosis never reads truth.json:
the test knows which effect was switched on.
"""

import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from typer.testing import CliRunner

from pipeline import config as cfgmod
from pipeline.cli import app
from pipeline.errors import ArchiveError, ConfigError
from pipeline.reporting.diagnose import format_verdict
from pipeline.stages import diagnose, ingest, peaks, represent, screen
from pipeline.synth import SynthConfig, generate
from pipeline.workflows import diagnose_check

SCHEMA = json.loads((Path(__file__).parents[1] / "schemas" / "diagnose.schema.json")
                    .read_text())
# Smaller searches than the defaults keep the tests fast; the full settings run in
# `make check-diagnosis`.
FAST_TOML = """[diagnose]
popsize = 8
maxiter = 30
refine_maxiter = 200
max_effects = 1
jobs = 1
"""
FAST = cfgmod.from_dict({"diagnose": {"popsize": 8, "maxiter": 30, "refine_maxiter": 200,
                                      "max_effects": 1, "jobs": 1}})
pytestmark = pytest.mark.timeout(900)


@pytest.fixture(scope="module")
def null_case(tmp_path_factory):
    work = tmp_path_factory.mktemp("diag")
    case = diagnose_check.Case("null", (), "clear", 11, "linear")
    return diagnose_check.run_case(case, work=work, config=FAST, repetitions=(6, 3),
                                   keep=True), work / "none-clear-11" / "archive.h5"


@pytest.fixture(scope="module")
def plate_case(tmp_path_factory):
    work = tmp_path_factory.mktemp("diag")
    case = diagnose_check.Case("single", ("plate_parameters",), "clear", 12, "linear")
    return diagnose_check.run_case(case, work=work, config=FAST, repetitions=(6, 3),
                                   keep=True), work / "plate_parameters-clear-12" / "archive.h5"


def test_null_case_names_no_effect(null_case):
    result, archive = null_case
    assert result["named"] == []
    s = diagnose.summary(archive, baseline="linear")
    jsonschema.validate(s, SCHEMA)
    assert s["verdict"]["effects"] == []
    assert "no named effect explains the gap" in format_verdict(s)
    # every accepted trial is located, phases and bands are complete partitions
    loc = s["located"]
    assert loc["n_trials"] + len(s["excluded_trials"]) == s["n_accepted"]
    assert sum(loc["phase"].values()) == pytest.approx(1.0)
    assert sum(loc["band"].values()) == pytest.approx(1.0)
    assert sum(h["energy_share"] for h in loc["height"].values()) == pytest.approx(1.0)
    # the held-out set never contains an identification trial
    assert not set(s["identification_trials"]) & set(s["heldout_trials"])
    # the baseline fit lands near the generator's nominal head (0.21 kg = 60 %, 70 Hz):
    # loose bounds, the fit sees per-trial scatter (3 % cv) and a finite sample
    p = s["baseline_fit"]["params"]
    assert 0.45 < p["mass_frac"] < 0.75 and 60.0 < p["freq_hz"] < 80.0


def test_clear_plate_parameters_are_named_first(plate_case):
    result, archive = plate_case
    assert result["first"] == "plate_parameters", result
    s = diagnose.summary(archive, baseline="linear")
    jsonschema.validate(s, SCHEMA)
    top = s["ranking"][0]
    assert top["effect"] == "plate_parameters" and top["shrink_pct"] > 20.0
    # the generator's clear preset: in-situ 333 Hz (ratio 0.9); the fit must move towards it
    assert top["params"]["plate_freq_ratio"] < 0.97
    assert s["verdict"]["remaining_gap"] < s["gap"]["value"]
    # not-applicable effects are reported with their reason
    pd = next(e for e in s["ranking"] if e["effect"] == "plate_dynamics")
    assert pd["status"] == "not applicable" and pd["reason"] == "already in the model"


def test_cli_json_report_and_skip(plate_case, tmp_path):
    _, archive = plate_case
    runner = CliRunner()
    (tmp_path / "fast.toml").write_text(FAST_TOML)
    res = runner.invoke(app, ["diagnose", str(archive), "--baseline", "linear", "--json",
                              "--config", str(tmp_path / "fast.toml"),
                              "--report", str(tmp_path / "rep")])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    jsonschema.validate(doc, SCHEMA)
    assert doc["skipped"] is True  # unchanged inputs and config: not recomputed
    for name in ("curves", "residual_map", "ranking"):
        png = tmp_path / "rep" / f"diagnose_linear_{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_input_errors(plate_case, tmp_path):
    _, archive = plate_case
    with pytest.raises(ConfigError, match="unknown baseline 'soft'"):
        diagnose.run(archive, baseline="soft")
    with pytest.raises(ConfigError, match="unknown effect 'bilinear'"):
        diagnose.run(archive, config=cfgmod.DiagnoseConfig(candidates=["bilinear"]))
    with pytest.raises(ArchiveError, match="no /diagnose/rigid"):
        diagnose.summary(archive, baseline="rigid")
    with pytest.raises(ArchiveError, match="archive not found"):
        diagnose.run(tmp_path / "missing.h5")
    res = CliRunner().invoke(app, ["diagnose", str(archive), "--baseline", "soft"])
    assert res.exit_code != 0 and "unknown baseline" in res.output


def test_check_cases_and_confusion_matrix():
    cs = diagnose_check.cases(strengths=["weak", "clear"], seeds=3)
    singles = [c for c in cs if c.kind == "single"]
    assert len(singles) == 7 * 2 * 3
    assert {c.baseline for c in singles if c.effects == ("plate_dynamics",)} == {"rigid"}
    assert sum(c.kind == "null" for c in cs) == 3
    assert len({c.seed for c in singles}) == len(singles)  # independent sessions
    fake = [{"kind": "single", "injected": "two_body", "first": "two_body", "correct": True},
            {"kind": "single", "injected": "two_body", "first": "none", "correct": False},
            {"kind": "null", "injected": "none", "first": "none", "correct": True}]
    conf = diagnose_check._confusion(fake, ["two_body"])
    assert conf["counts"]["two_body"] == {"two_body": 1, "none": 1}
    assert diagnose_check._accuracy(fake)["accuracy"] == pytest.approx(2 / 3)
    with pytest.raises(ConfigError, match="unknown effect 'twobody'"):
        diagnose_check.cases(effects=["twobody"])


def test_a_2khz_session_is_diagnosed_at_2khz(tmp_path):
    """The plate's real rate reaches the diagnosis: on a 2 kHz session the bands end at
    its Nyquist frequency (1 kHz) and the ISO/TS 18571 step is 0.5 ms (not 1 kHz's)."""
    session = generate(tmp_path / "session", seed=21, effects={}, tests=["T02", "T04"],
                       repetitions=4, config=SynthConfig(plate_rate_hz=2000.0))
    archive = tmp_path / "archive.h5"
    cfg = cfgmod.from_dict({"diagnose": {"popsize": 6, "maxiter": 15, "refine_maxiter": 60,
                                         "max_effects": 1, "jobs": 1, "ident_trials": 2,
                                         "candidates": ["sensor_bandwidth"]}})
    ingest.run(session, out=archive, config=cfg.ingest, force=True)
    screen.run(archive, config=cfg.screen, force=True)
    peaks.run(archive, config=cfg.peaks, force=True)
    represent.run(archive, config=cfg.represent, force=True)
    s = diagnose.run(archive, config=cfg.diagnose, identify=cfg.identify, force=True)
    jsonschema.validate(s, SCHEMA)
    loc = s["located"]
    assert s["settings"]["rate"] == 2000.0
    assert loc["rate_hz"] == 2000.0 and loc["sample_step_s"] == pytest.approx(5e-4)
    edges = [hi for bands in loc["bands_hz"].values() for _, hi in bands]
    assert max(edges) == pytest.approx(1000.0)
    # the window holds the 2 kHz samples: (pre + eval) * rate + 1 per trial
    n_per_trial = (cfg.diagnose.pre_s + cfg.diagnose.eval_window_s) * 2000.0
    assert s["gap"]["n_samples"] / s["gap"]["n_trials"] == pytest.approx(n_per_trial, abs=1)
    # the [identify] ranges are the searched ones, recorded with the settings
    assert s["settings"]["freq_range_hz"] == list(cfg.identify.freq_range_hz)


def test_mixed_plate_rates_are_refused(plate_case, monkeypatch):
    """Trials at different plate rates: a clear error naming the rates, not a silent one."""
    _, archive = plate_case
    real = diagnose.trial_data
    seen = []

    def fake(view, tid, **kw):
        tr, rate = real(view, tid, **kw)
        seen.append(tid)
        return tr, (2000.0 if len(seen) == 1 else rate)

    monkeypatch.setattr(diagnose, "trial_data", fake)
    with pytest.raises(ArchiveError, match=r"different plate rates \(1000 Hz: .*; 2000 Hz: "):
        diagnose.run(archive, config=FAST.diagnose, force=True)


def test_identification_data_alternate_between_the_joint_tests(plate_case):
    """ident_trials are taken in turn from T02 and [diagnose] joint_tests (each test's
    representative first, then its repetitions closest to its average), never held out;
    a joint test the session lacks is left out with a warning that names it."""
    from pipeline.io import archive as arc

    _, archive = plate_case
    with arc.open_read(archive) as f:
        prob, _, _, _, warnings = diagnose.load_problem(f, config=FAST.diagnose,
                                                        identify=FAST.identify)
        reps = {t: str(arc.read_dict(f[f"tests/{t}/represent"])["representative"])
                for t in ("T02", "T04")}
        cfg = cfgmod.from_dict({"diagnose": {"joint_tests": ["T04", "T09"],
                                             "ident_trials": 3}}).diagnose
        prob3, _, _, _, warnings3 = diagnose.load_problem(f, config=cfg,
                                                          identify=FAST.identify)
        alone = cfgmod.from_dict({"diagnose": {"joint_tests": []}}).diagnose
        prob1, *_ = diagnose.load_problem(f, config=alone, identify=FAST.identify)
    assert warnings == []
    tests = [t.test for t in prob.ident]
    assert tests == ["T02", "T04", "T02", "T04", "T02"]
    assert [prob.ident[0].trial_id, prob.ident[1].trial_id] == [reps["T02"], reps["T04"]]
    assert not {t.trial_id for t in prob.ident} & {t.trial_id for t in prob.heldout}
    assert [t.test for t in prob3.ident] == ["T02", "T04", "T02"]
    assert warnings3 == ["[diagnose] joint_tests: T09 has no usable represented trial in "
                         "this session; identified without it"]
    n_t02 = sum(t.test == "T02" for t in prob1.trials)
    assert {t.test for t in prob1.ident} == {"T02"} and len(prob1.ident) == min(5, n_t02)

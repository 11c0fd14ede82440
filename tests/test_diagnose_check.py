"""The proof workflow's pieces (pipeline diagnose-check): the logistic detection-limit
estimator against known truth, the oracle's statistic, the null-grid design, the
calibration table, the aggregation and the docs-block rewrite. No session is generated
here (a diagnosis takes about a minute); the end-to-end matrix is `make check-diagnosis`.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy import stats
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.errors import ConfigError, ModelError
from pipeline.model import diagnosis as dg
from pipeline.synth.session import SynthConfig
from pipeline.workflows import diagnose_check as dc
from pipeline.workflows import diagnose_oracle as orc
from pipeline.workflows import diagnose_stats as ds
from pipeline.workflows import diagnose_tables as dt

SWEEP = np.array([0.1, 0.2, 0.35, 0.5, 0.7, 1.0])


# --------------------------------------------------------------------------- limits
def test_psychometric_curve_is_0_9_at_s90_and_logistic_in_log_strength():
    p = ds.probability(np.array([0.4, 0.4 * math.e]), s90=0.4, slope=2.0)
    assert_allclose(p[0], 0.9, rtol=1e-12)
    # one log unit further the log-odds grow by the slope: logit(0.9) + 2
    assert_allclose(math.log(p[1] / (1 - p[1])), math.log(9.0) + 2.0, rtol=1e-12)


def test_limit_recovers_a_known_90_percent_point():
    """Simulated sessions from a known curve (s90 = 0.4, slope 4 per log unit), 40 per
    strength: the median estimate within 6 %, every one within 35 % (the estimate's
    sampling spread at 240 sessions is about 10 %), and the 95 % profile interval covers
    the truth in at least 16 of 20 replicates (binomial: 19 expected; 15 or fewer has
    probability < 0.003 for a correct interval)."""
    s = np.repeat(SWEEP, 40)
    est, cover = [], 0
    for k in range(20):
        rng = np.random.default_rng(1000 + k)
        y = rng.random(s.size) < ds.probability(s, s90=0.4, slope=4.0)
        r = ds.detection_limit(s, y)
        assert r["status"] == "fitted" and r["lo"] < r["s90"] < r["hi"]
        est.append(r["s90"])
        cover += r["lo"] <= 0.4 <= r["hi"]
    assert_allclose(np.median(est), 0.4, rtol=0.06)
    assert_allclose(est, 0.4, rtol=0.35)
    assert cover >= 16


def test_limit_lies_between_the_grid_points_not_on_them():
    # failures up to 0.35, successes from 0.5 on (perfect separation): a finite limit
    # between 0.35 and 0.5 (the slope's bound keeps it finite), not the grid point 0.5
    s = np.repeat(SWEEP, 3)
    y = s >= 0.5
    r = ds.detection_limit(s, y)
    assert r["status"] == "fitted"
    assert 0.35 < r["s90"] < 0.5 and r["lo"] > 0.2


def test_limit_beyond_the_sweep_is_reported_open():
    s = np.repeat(SWEEP, 3)
    above = ds.detection_limit(s, np.zeros(s.size, bool))
    assert above["status"] == "above" and above["lo"] == 1.0 and above["s90"] is None
    below = ds.detection_limit(s, np.ones(s.size, bool))
    assert below["status"] == "below" and below["hi"] == 0.1
    assert dc.format_limit(above) == "> 1" and dc.format_limit(below) == "<= 0.1"
    assert ds.detection_limit([], [])["status"] == "empty"


def test_limit_errors():
    with pytest.raises(ConfigError, match="need one outcome per strength, got 2 strengths "
                                          "and 1 outcomes"):
        ds.detection_limit([0.1, 0.2], [True])
    with pytest.raises(ConfigError, match="strengths must be positive and finite"):
        ds.detection_limit([0.0, 0.2], [True, False])
    with pytest.raises(ConfigError, match=r"level must be in \(0, 1\), got 1.5"):
        ds.detection_limit([0.1, 0.2], [True, False], level=1.5)


# --------------------------------------------------------------------------- oracle
def _trial(i: int, measured: np.ndarray, t: np.ndarray) -> dg.TrialData:
    return dg.TrialData(f"T{i}", "T02", 0.5, t, measured, 0.0, 0.005, 0.01,
                        np.zeros(10))


def test_paired_statistic_is_the_paired_t_of_per_trial_sse_reductions():
    rng = np.random.default_rng(3)
    t = np.arange(-3, 25) * 1e-3
    trials, base, true, masks = [], [], [], []
    for i in range(6):
        clean = np.where(t > 0, 100 * np.sin(np.pi * np.clip(t, 0, 0.02) / 0.02), 0.0)
        meas = clean + rng.normal(0, 1.0, t.size)
        trials.append(_trial(i, meas, t))
        true.append(clean)
        base.append(clean * (1.0 + 0.02 * rng.standard_normal()) + 0.5)
        masks.append(t <= 0.02)
    r = orc.paired_statistic(trials, base, true, masks=masks, sigma=1.0, tau=2.0)
    d = [np.sum((tr.measured - b)[m] ** 2) - np.sum((tr.measured - p)[m] ** 2)
         for tr, b, p, m in zip(trials, base, true, masks)]
    assert_allclose(r["t"], stats.ttest_1samp(d, 0.0).statistic, rtol=1e-10)
    assert_allclose(r["lr_gauss"], np.sum(d) / (1.0 ** 2 * 2.0), rtol=1e-12)
    assert r["t"] > 0 and r["trials_improved"] == sum(x > 0 for x in d)
    # the same model against itself: no evidence; swapped: the sign flips
    same = orc.paired_statistic(trials, true, true, masks=masks, sigma=1.0, tau=1.0)
    assert same["t"] == 0.0 and same["lr_gauss"] == 0.0
    swapped = orc.paired_statistic(trials, true, base, masks=masks, sigma=1.0, tau=2.0)
    assert_allclose(swapped["t"], -r["t"], rtol=1e-12)


def test_paired_statistic_errors():
    t = np.arange(5) * 1e-3
    one = [_trial(0, np.zeros(5), t)]
    with pytest.raises(ModelError, match="at least 2 held-out trials, got 1"):
        orc.paired_statistic(one, [np.zeros(5)], [np.zeros(5)], masks=[t > 0], sigma=1,
                             tau=1)
    two = one * 2
    with pytest.raises(ModelError, match="one prediction of each model and one mask per "
                                         "trial, got 2 trials, 1, 2, 2"):
        orc.paired_statistic(two, [np.zeros(5)], [np.zeros(5)] * 2, masks=[t > 0] * 2,
                             sigma=1, tau=1)
    with pytest.raises(ModelError, match="noise sigma and tau must be positive"):
        orc.paired_statistic(two, [np.zeros(5)] * 2, [np.zeros(5)] * 2, masks=[t > 0] * 2,
                             sigma=0.0, tau=1)


# --------------------------------------------------------------------------- null grid
def test_null_design_covers_the_stated_ranges_as_a_latin_hypercube():
    n = 30
    pts = ds.null_design(n, seed=16)
    assert len(pts) == n and pts == ds.null_design(n, seed=16)
    assert pts != ds.null_design(n, seed=17)
    for name, (lo, hi, scale) in ds.NULL_RANGES.items():
        if name == "head_mass_frac":
            v = np.array([p["head_mass_kg"] for p in pts]) / 0.35
        elif name == "force_noise_n":
            v = np.array([p["force_noise_n"][2] for p in pts])
        else:
            v = np.array([p[name] for p in pts])
        assert np.all((v >= lo * (1 - 1e-6)) & (v <= hi * (1 + 1e-6))), name
        u = (np.log(v / lo) / math.log(hi / lo)) if scale == "log" else (v - lo) / (hi - lo)
        # one point in each of the n strata of every dimension
        strata = np.floor(np.clip(u, 0, 1 - 1e-9) * n).astype(int)
        assert sorted(strata) == list(range(n)), name
    # the paper's child range: 25-100 % of the dummy, 5-200 Hz, zeta 1-70 %
    assert ds.NULL_RANGES["head_mass_frac"][:2] == (0.25, 1.0)
    assert ds.NULL_RANGES["head_frequency_hz"][:2] == (5.0, 200.0)
    assert ds.NULL_RANGES["head_damping_ratio"][:2] == (0.01, 0.70)
    for p in pts:  # every point is a valid generator configuration
        SynthConfig(**p)


def test_null_design_errors():
    with pytest.raises(ConfigError, match="at least one session, got 0"):
        ds.null_design(0, seed=1)
    with pytest.raises(ConfigError, match=r"bad range 0.0..1.0 \(log\)"):
        ds.null_design(2, seed=1, ranges={"head_damping_ratio": (0.0, 1.0, "log")})


def test_matrix_cases():
    cs = dc.cases(strengths=dc.DEFAULT_SWEEP, null_grid=30, pair_seeds=3)
    kinds = [c.kind for c in cs]
    assert kinds.count("single") == 7 * 6 * 3 and kinds.count("null") == 30
    assert kinds.count("pair") == 9
    assert len({c.seed for c in cs if c.kind == "single"}) == 7 * 6 * 3
    nulls = [c for c in cs if c.kind == "null"]
    assert len({c.seed for c in nulls}) == 30 and all(c.synth for c in nulls)
    assert {c.strength for c in cs if c.kind == "pair"} == {"clear"}
    with pytest.raises(ConfigError, match="'two_body' is a registered effect"):
        dc.cases(unregistered=["two_body"])
    with pytest.raises(ConfigError, match="unknown generator effect 'glue'"):
        dc.cases(unregistered=["glue"])
    with pytest.raises(ConfigError, match="strength 'strong' is not a number"):
        dc.cases(strengths=["strong"])
    assert set(dc.unregistered_effects()).isdisjoint(dc.fx.names())


# --------------------------------------------------------------------------- calibration
def test_calibration_bins_and_fraction_right():
    entries = ([{"confidence": 0.95, "right": True}] * 9 + [{"confidence": 0.92,
                                                            "right": False}]
               + [{"confidence": 0.6, "right": True}, {"confidence": 0.55, "right": False},
                  {"confidence": 1.0, "right": True}, {"confidence": 0.0, "right": False},
                  {"confidence": None, "right": True}])
    cal = ds.calibration(entries)
    b = {(r["lo"], r["hi"]): r for r in cal["bins"]}
    assert b[(0.9, 1.0)]["n"] == 11 and b[(0.9, 1.0)]["right"] == 10  # 1.0 is in the last
    assert_allclose(b[(0.9, 1.0)]["fraction_right"], 10 / 11, rtol=1e-12)
    assert b[(0.5, 0.7)]["n"] == 2 and b[(0.5, 0.7)]["fraction_right"] == 0.5
    assert b[(0.0, 0.5)]["n"] == 1 and b[(0.7, 0.9)]["fraction_right"] is None
    assert cal["no_confidence"] == {"n": 1, "right": 1}
    with pytest.raises(ConfigError, match=r"confidence must be in \[0, 1\], got 1.2"):
        ds.calibration([{"confidence": 1.2, "right": True}])
    with pytest.raises(ConfigError, match="confidence bins must increase"):
        ds.calibration([], bins=(0.0, 0.7, 0.5))


def test_critical_value_is_the_empirical_quantile():
    v = list(range(1, 101))
    assert ds.critical_value(v, alpha=0.05) == 96
    assert ds.critical_value([1.0, float("nan")], alpha=0.05) == math.inf
    assert ds.critical_value([]) is None


# --------------------------------------------------------------------------- aggregation
def _case(kind, effects, strength, seed, named, t=None, conf=None, **kw):
    first = named[0] if named else dc.NONE
    r = {"kind": kind, "injected": "+".join(effects) or dc.NONE, "effects": list(effects),
         "strength": strength, "seed": seed, "baseline": "linear", "named": named,
         "named_detail": [{"effect": n, "confidence": conf} for n in named],
         "first": first, "correct": (first in effects) if effects else not named,
         "all_found": set(effects) <= set(named) if effects else not named,
         "false_effects": [n for n in named if n not in effects],
         "stopped_because": "best candidate two_body shrinks the held-out gap by 3.6 % < 5 %",
         "seconds": 1.0, **kw}
    if t is not None:
        r["oracle"] = t
    return r


def fake_results():
    rs = []
    rng = np.random.default_rng(0)
    for i in range(40):  # null grid: oracle t ~ N(0, 1) per effect
        rs.append(_case("null", (), "grid", i, [] if i else ["two_body"], conf=0.3,
                        t={"two_body": {"status": "fitted", "t": float(rng.normal())},
                           "sensor_bandwidth": {"status": "fitted",
                                                "t": float(rng.normal())}}))
    for s in SWEEP:
        for k in range(3):
            named = ["two_body"] if s >= 0.5 else []
            rs.append(_case("single", ("two_body",), f"{s:g}", k, named, conf=0.95,
                            t={"two_body": {"status": "fitted", "t": 40.0 * s}}))
    for k in range(3):
        rs.append(_case("pair", ("two_body", "sensor_bandwidth"), "clear", k,
                        ["two_body", "sensor_bandwidth"] if k else ["two_body"], conf=0.8))
    rs.append(_case("unregistered", ("adhesive_contact",), "clear", 1, [],
                    unexplained={"statement": "a structured gap remains"},
                    remaining_gap_to_noise=12.0))
    rs.append(_case("unregistered", ("adhesive_contact",), "clear", 2, ["plate_parameters"],
                    unexplained=None, remaining_gap_to_noise=30.0))
    rs.append({**_case("null", (), "grid", 99, []), "error": "ArchiveError: no trial"})
    return rs


def test_summarize_limits_null_grid_pairs_and_unregistered():
    out = dc.summarize(fake_results(), effects=["two_body"])
    on = out["oracle_null"]
    assert on["n"] == 80 and on["n_sessions"] == 40
    pooled = [r["oracle"][e]["t"] for r in fake_results() if r["kind"] == "null"
              and "oracle" in r for e in r["oracle"]]
    assert on["critical_t"] == ds.critical_value(pooled)
    L = out["limits"]["two_body"]
    # named first from 0.5 on; the oracle (t = 40 s) detects from 0.1 on: its limit is at
    # most 0.1, so the ratio is at least s90 / 0.1 > 2 and the goal is not met
    assert 0.35 < L["diagnosis"]["s90"] < 0.5
    assert L["oracle"]["status"] == "below" and L["goal_met"] is False
    assert L["ratio"] is None
    assert L["ratio_text"] == f">= {L['diagnosis']['s90'] / 0.1:.2f}"
    assert L["reason"].startswith("the diagnosis needs a larger effect than the oracle")
    assert L["by_strength"]["0.35"] == {"n": 3, "named_first": 0, "oracle": 3}
    assert L["misses"] == {"below min shrink": 9}
    ng = out["null_grid"]
    assert ng["n"] == 40 and ng["sessions_with_effects"] == 1 and ng["errors"] == 1
    assert_allclose(ng["false_effect_rate"], 1 / 40, rtol=1e-12)
    assert out["pairs"]["first_in_pair"] == 3 and out["pairs"]["both_named"] == 2
    u, claimed = out["unregistered"]["sessions"]
    assert u["ok"] and u["unexplained"] and u["statement"] == "a structured gap remains"
    # plate_parameters named and no unexplained gap stated: it claims the whole gap
    assert not claimed["ok"] and claimed["named"] == ["plate_parameters"]
    assert out["calibration"]["no_confidence"] == {"n": 1, "right": 0}
    cal = {(b["lo"], b["hi"]): b for b in out["calibration"]["bins"]}
    assert cal[(0.9, 1.0)]["n"] == 9 and cal[(0.9, 1.0)]["fraction_right"] == 1.0
    assert cal[(0.0, 0.5)]["n"] == 1 and cal[(0.0, 0.5)]["right"] == 0  # the null's
    assert out["errors"][0]["error"] == "ArchiveError: no trial"


def _fake_run_one(args):
    """A case's record without a session: the diagnosis names two_body from 0.5 on, the
    oracle's t is 40 x strength (null sessions: t ~ N(0, 1), seeded by the case)."""
    case = args[0]
    if case.kind == "null":
        t = float(np.random.default_rng(case.seed).normal())
        return _case("null", (), "grid", case.seed, [],
                     t={"two_body": {"status": "fitted", "t": t}})
    s = float(case.strength)
    return _case("single", case.effects, case.strength, case.seed,
                 ["two_body"] if s >= 0.5 else [],
                 t={"two_body": {"status": "fitted", "t": 40.0 * s}})


def test_bracket_cases_halve_the_smallest_strength_where_the_oracle_is_below():
    limits = dc.summarize(fake_results(), effects=["two_body"])["limits"]
    assert limits["two_body"]["oracle"]["status"] == "below"
    extra = dc.bracket_cases(limits, seeds=2)
    assert [(c.kind, c.effects, c.strength) for c in extra] == [
        ("single", ("two_body",), "0.05")] * 2
    assert [c.seed for c in extra] == [dc._seed("two_body", "0.05", i) for i in range(2)]
    # an oracle limit inside the sweep, or none, adds nothing
    inside = {"two_body": {**limits["two_body"], "oracle": {
        **limits["two_body"]["diagnosis"]}}, "x": {"oracle": None}}
    assert dc.bracket_cases(inside, seeds=2) == []


def test_check_extends_the_sweep_down_until_the_oracle_limit_is_inside(monkeypatch):
    monkeypatch.setattr(dc, "_run_one", _fake_run_one)
    kw = dict(strengths=(0.1, 1.0), seeds=3, effects=["two_body"], pairs=(), null_grid=30,
              unregistered=())
    out = dc.check(bracket=4, **kw)
    # the oracle (critical t ~ 1.7) detects 0.1 and 0.05 (t 4, 2), not 0.025 (t 1): two
    # rounds below the sweep, then its limit lies inside and the third adds nothing
    assert out["settings"]["bracketed"] == {"two_body": ["0.05", "0.025"]}
    assert out["n_sessions"] == 30 + 6 + 6
    L = out["limits"]["two_body"]
    assert list(L["by_strength"]) == ["0.025", "0.05", "0.1", "1"]
    assert L["oracle"]["status"] == "fitted" and 0.025 < L["oracle"]["s90"] < 0.05
    assert L["by_strength"]["0.025"] == {"n": 3, "named_first": 0, "oracle": 0}
    assert set(out["accuracy"]) == {"0.1", "1", "0.05", "0.025"}
    assert out["settings"]["strengths"] == ["0.1", "1"]
    # bracket 0 (and no oracle) is the plain sweep
    plain = dc.check(bracket=0, **kw)
    assert plain["n_sessions"] == 30 + 6 and plain["settings"]["bracketed"] == {}
    assert dc.check(bracket=4, oracle=False, **kw)["n_sessions"] == 36


def test_a_refused_case_is_recorded_not_dropped(monkeypatch, capsys):
    def refuse(case, **kw):
        raise ConfigError("no trial accepted", field="screen")

    monkeypatch.setattr(dc, "run_case", refuse)
    case = dc.Case("null", (), "grid", 5, "linear", synth=(("head_mass_kg", 0.1),), index=0)
    r = dc._run_one((case, "/nonexistent", None, (6, 3), True, 0, 2, True))
    assert r["error"] == "ConfigError: field screen: no trial accepted"
    assert r["kind"] == "null" and r["named"] == [] and r["synth"] == {"head_mass_kg": 0.1}
    assert "diagnose-check 1/2: null none grid seed 5 -> ConfigError" in capsys.readouterr().err


# --------------------------------------------------------------------------- docs block
DOC = ("# Title\r\n\nprose before, with trailing spaces   \n### Proof\n\n"
       f"{dt.BEGIN}\nold table\n{dt.END}\n\nprose after\n")


def _result():
    return {"date": "2026-12-12", "n_sessions": 87, "wall_seconds": 1234.5,
            "case_seconds": 2400.0, "settings": {"strengths": ["0.1", "1"], "seeds": 3,
                                                 "repetitions": [8, 4],
                                                 "scheduler": "processes"},
            **dc.summarize(fake_results(), effects=["two_body"])}


def test_docs_block_rewrite_is_idempotent_and_leaves_the_rest_byte_identical(tmp_path):
    p = tmp_path / "diagnose.md"
    p.write_bytes(DOC.encode())
    dt.write_docs(p, _result(), command="pipeline diagnose-check --docs x")
    once = p.read_bytes()
    dt.write_docs(p, _result(), command="pipeline diagnose-check --docs x")
    assert p.read_bytes() == once
    head, tail = DOC.split(dt.BEGIN)[0], DOC.split(dt.END)[1]
    text = once.decode()
    assert text.startswith(head + dt.BEGIN + "\n") and text.endswith(dt.END + tail)
    block = text[len(head) + len(dt.BEGIN):-len(dt.END + tail)]
    assert "old table" not in block
    for part in ("`pipeline diagnose-check --docs x` on 2026-12-12: 87 sessions, 1234 s wall",
                 "| two_body (linear) |", "**Null grid**: 40 sessions", "| 0.9-1.0 | 9 | 9 |",
                 "| **all** | 3 | 3 | **2** (goal >= 8 of 9) |", "| adhesive_contact | 1 |"):
        assert part in block, part
    assert not list(tmp_path.glob(".diagnose.md.*"))  # no temporary file left


def test_docs_marker_errors(tmp_path):
    p = tmp_path / "d.md"
    p.write_text("no markers\n")
    with pytest.raises(ConfigError, match="expected exactly one '<!-- check-diagnosis:begin "
                                          "-->' and one '<!-- check-diagnosis:end -->' "
                                          "marker, found 0 and 0"):
        dt.write_docs(p, _result(), command="c")
    assert p.read_text() == "no markers\n"
    p.write_text(f"{dt.END}\n{dt.BEGIN}\n")
    with pytest.raises(ConfigError, match="comes before"):
        dt.write_docs(p, _result(), command="c")
    with pytest.raises(ConfigError, match="docs file not found"):
        dt.write_docs(tmp_path / "missing.md", _result(), command="c")


def test_the_real_docs_file_has_one_block_under_the_proof_heading():
    from pathlib import Path

    text = (Path(__file__).parents[1] / "docs" / "diagnose.md").read_text()
    assert text.count(dt.BEGIN) == 1 and text.count(dt.END) == 1
    proof = text.index("### Proof")
    assert proof < text.index(dt.BEGIN) < text.index(dt.END)
    assert text.index(dt.END) < text.index("###", proof + 4)


def test_cli_docs_file_missing_is_a_config_error(tmp_path):
    res = CliRunner().invoke(app, ["diagnose-check", "--docs", str(tmp_path / "no.md"),
                                   "--json"])
    assert res.exit_code != 0
    err = json.loads(res.stdout)["error"]
    assert err["code"] == "config_error" and "docs file not found" in err["message"]
    assert err["field"] == "--docs"


# --------------------------------------------------------------------------- oracle fits
def _problem(true_effect: bool, seed: int) -> tuple[dg.Problem, dg.Settings]:
    """A tiny known-truth problem: plate force of the linear model (m 60 %, 70 Hz, zeta
    25 %, datasheet plate), with a 2.5 ms (400 Hz) sensor low-pass if ``true_effect``,
    plus 0.25 N white noise and a 2 % per-trial force scatter; 2 identification trials
    at 0.5 m, 6 held out at 0.3-1.1 m."""
    from pipeline.config import DiagnoseConfig, IdentifyConfig
    from pipeline.model import effects as fx
    from pipeline.model import residuals as res

    ctx = fx.ModelContext(dummy_mass=0.35, plate_mass=15.0, plate_freq_hz=370.0,
                          plate_zeta=0.01, g=9.81, dt=1e-5, search=IdentifyConfig())
    st = dg.settings(DiagnoseConfig(popsize=6, maxiter=15, refine_maxiter=120, restarts=1,
                                    max_shift_s=0.0, jobs=1), IdentifyConfig(),
                     rate_hz=1000.0)
    spec = fx.ModelSpec(("plate_dynamics",) + (("sensor_bandwidth",) if true_effect else ()))
    x = np.array([0.6, 70.0, 0.25] + ([2.5] if true_effect else []))
    rng = np.random.default_rng(seed)
    heights = [0.5, 0.5, 0.3, 0.5, 0.7, 0.9, 1.1, 0.7]
    shells = []
    for i, h in enumerate(heights):
        t = (np.arange(-3, 26) + rng.uniform(0, 1)) * 1e-3
        shells.append(dg.TrialData(f"T{i}", "T02" if h == 0.5 else "TX", h, t,
                                   np.zeros(t.size), 0.0, 0.005, 0.012,
                                   rng.normal(0, 0.25, 50)))
    clean = dg.Simulator(spec, ctx, st).predict(x, shells)
    trials = [dataclasses.replace(tr, measured=c * (1 + 0.02 * rng.standard_normal())
                                  + rng.normal(0, 0.25, c.size))
              for tr, c in zip(shells, clean)]
    noise = res.noise_floor([tr.noise for tr in trials])
    return dg.Problem(ctx, tuple(trials[:2]), tuple(trials[2:]), tuple(trials), noise), st


def test_oracle_detects_the_true_effect_and_not_its_absence():
    prob, st = _problem(True, 1)
    out = orc.statistics(prob, effects=["sensor_bandwidth", "plate_dynamics"],
                         baseline="linear", settings=st, scales=(3e-3, 1.5))
    assert out["plate_dynamics"]["status"] == "not applicable"
    hit = out["sensor_bandwidth"]
    assert hit["status"] == "fitted" and hit["n_trials"] == 6
    assert hit["t"] > 5.0 and hit["trials_improved"] == 6
    assert hit["ident_rss_true_N2"] < hit["ident_rss_base_N2"]
    # the refitted low-pass lands near the truth (2.5 ms; the fit sees 2 % scatter)
    assert_allclose(hit["params"]["sensor_period_ms"], 2.5, rtol=0.05)
    prob0, st0 = _problem(False, 1)
    miss = orc.statistics(prob0, effects=["sensor_bandwidth"], baseline="linear",
                          settings=st0, scales=(3e-3, 1.5))["sensor_bandwidth"]
    assert miss["t"] < 3.0 and miss["t"] < hit["t"] / 3


@pytest.mark.parametrize("diag, oracle, text, met", [
    ({"status": "fitted", "s90": 0.3}, {"status": "fitted", "s90": 0.2}, "1.50", True),
    ({"status": "fitted", "s90": 0.5}, {"status": "fitted", "s90": 0.2}, "2.50", False),
    ({"status": "below", "hi": 0.1}, {"status": "fitted", "s90": 0.2}, "<= 0.50", True),
    ({"status": "above", "lo": 1.0}, {"status": "fitted", "s90": 0.3}, ">= 3.33", False),
    ({"status": "above", "lo": 1.0}, {"status": "fitted", "s90": 0.6}, ">= 1.67", None),
    ({"status": "below", "hi": 0.1}, {"status": "below", "hi": 0.1}, "n/a", None),
])
def test_limit_ratio_and_goal(diag, oracle, text, met):
    ratio, txt, ok, why = dc._ratio_reason("two_body", diag, oracle, {"within noise": 2})
    assert txt == text and ok is met
    assert (ratio is not None) == (diag["status"] == oracle["status"] == "fitted")
    if met is not True:
        assert why.endswith("(misses: 2x within noise)")


def test_a_limit_extrapolated_beyond_the_sweep_is_a_bound_not_a_ratio():
    """Logistic fits whose s90 lies above the largest swept strength (no strength reached
    90 %) are shown as '> s_max' and give no ratio; one within the sweep still does."""
    sw = [0.2, 0.5, 1.0]
    d = {"status": "fitted", "s90": 3.2, "lo": 0.98, "hi": None, "strengths": sw}
    o = {"status": "fitted", "s90": 4.1, "lo": 0.93, "hi": None, "strengths": sw}
    ratio, txt, ok, why = dc._ratio_reason("bilinear_body", d, o, {})
    assert (ratio, txt, ok) == (None, "n/a", None)
    assert why == "the oracle does not reach 90 % at the swept strengths"
    assert dc.format_limit(d) == "> 1 (fit 3.2 [0.98, ?])"
    inside = {"status": "fitted", "s90": 0.4, "lo": 0.3, "hi": 0.6, "strengths": sw}
    assert dc._ratio_reason("two_body", inside, {**inside, "s90": 0.25}, {})[1] == "1.60"
    low = {"status": "fitted", "s90": 0.1, "lo": None, "hi": 0.15, "strengths": sw}
    assert dc.format_limit(low) == "<= 0.2 (fit 0.1 [?, 0.15])"


def test_impact_velocity_limit_names_its_physics():
    _, _, ok, why = dc._ratio_reason("impact_velocity", {"status": "fitted", "s90": 0.3},
                                     {"status": "above", "lo": 1.0}, {})
    assert ok is True and "not identifiable from the plate force" in why


def test_cases_run_alike_in_process_and_in_spawned_workers(tmp_path):
    """The matrix's unit of work pickles and returns the same record on every scheduler
    (cases a generator refuses at once, so no session is simulated here)."""
    from pipeline import parallel

    bad = [dc.Case("null", (), "grid", 7 + i, "linear", synth=(("head_mass_kg", -0.1 * i),),
                   index=i) for i in (1, 2)]
    args = [(c, str(tmp_path), None, (6, 3), True, i, 2, False) for i, c in enumerate(bad)]
    runs = []
    for sched in ("inprocess", "processes"):
        with parallel.mapper(sched, jobs=2) as m:
            runs.append([{k: v for k, v in r.items() if k != "seconds"}
                         for r in m.map(dc._run_one, args)])
    assert runs[0] == runs[1]
    assert runs[0][0]["error"] == ("ConfigError: field synth.head_mass_kg: must be > 0, "
                                   "got -0.1")

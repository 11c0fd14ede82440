"""The diagnosis' statistics (issue 16): the calibrated held-out gap floor, the bootstrap
confidence of a named effect and the unexplained-gap statement, on small synthetic trials
built here from a known curve, known repetition scatter and known noise (no pipeline run).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pipeline.config import DiagnoseConfig, IdentifyConfig
from pipeline.errors import ModelError
from pipeline.model import diagnosis as dg
from pipeline.model import effects as fx
from pipeline.model import residuals as res

RATE = 1000.0
K = 28
SIGMA = 0.3
T = np.arange(K) / RATE
#: three known shapes of the repetition scatter (rank 3), amplitudes N(0, S_AMP^2)
SHAPES = np.array([np.sin(2 * np.pi * 150 * T) * np.exp(-T / 0.01),
                   np.exp(-((T - 0.006) / 0.002) ** 2),
                   np.cos(2 * np.pi * 60 * T)])
S_AMP = 1.5
NOISE = res.NoiseFloor(sigma=SIGMA, tau=1.0, n=5000)
ST = dg.settings(DiagnoseConfig(), IdentifyConfig(), rate_hz=RATE)
CTX = fx.ModelContext(dummy_mass=0.35, plate_mass=15.0, plate_freq_hz=370.0, plate_zeta=0.01)


def _residuals(rng, heights, per_height, *, bias=None, scatter=S_AMP):
    """Residuals of an exact model: repetition scatter + white noise (+ a shared bias)."""
    rs, keys, groups = [], [], []
    for h in heights:
        for _ in range(per_height):
            r = scatter * rng.standard_normal(3) @ SHAPES + SIGMA * rng.standard_normal(K)
            if bias is not None:
                r = r + bias
            rs.append(r)
            keys.append(np.arange(K))
            groups.append(h)
    return rs, keys, groups


def test_floor_recovers_the_known_repetition_floor_and_estimation_error():
    """Closed form: per trial E|e|^2 = K sigma^2 + s^2 sum |phi_k|^2; the estimation part
    is the scatter's share / n_ident; an exact model leaves no structured excess."""
    rng = np.random.default_rng(1)
    heights, n_h = (0.2, 0.5, 0.8, 1.1, 1.4), 200
    rs, keys, groups = _residuals(rng, heights, n_h)
    fl = res.gap_floor(rs, keys, groups, noise=NOISE, n_ident=5, z=3.0)
    scat = S_AMP ** 2 * float(np.sum(SHAPES ** 2))           # per trial, N^2
    n_tr = len(heights) * n_h
    # repetition rms: 1000 trials, rank-3 scatter: sd of the scatter energy ~2.6 %
    assert_allclose(fl.repetition_sse / fl.n, SIGMA ** 2 + scat / K, rtol=0.06)
    assert_allclose(fl.estimation_sse, n_tr * scat / 5, rtol=0.12)
    assert_allclose(fl.sse, fl.repetition_sse + fl.estimation_sse, rtol=1e-12)
    assert_allclose(fl.summary()["white_rms_n"], SIGMA, rtol=1e-12)
    assert fl.n == n_tr * K
    assert abs(fl.structured_sse) < 4 * fl.structured_sd and not fl.exceeds
    # a bias shared by every repetition is the structured gap; it is declared when it
    # exceeds what an exact baseline's estimation error can leave (scat / 5 per trial,
    # which fluctuates like chi^2 with 3 dof here): 1.4 x scat is, 0.02 x scat is not
    for amp, found in ((4.0, True), (0.4, False)):
        bias = amp * np.exp(-((T - 0.015) / 0.003) ** 2)
        rs, keys, groups = _residuals(np.random.default_rng(2), heights, n_h, bias=bias)
        fb = res.gap_floor(rs, keys, groups, noise=NOISE, n_ident=5, z=3.0)
        assert_allclose(fb.structured_sse, n_tr * float(np.sum(bias ** 2)),
                        rtol=0.1 if found else 1.0)
        assert fb.exceeds is found
    assert_allclose(fb.repetition_sse / fb.n, SIGMA ** 2 + scat / K, rtol=0.06)


def test_structured_statistic_is_calibrated_on_white_noise():
    """Pure white noise at the floor: the structured statistic divided by its stated sd
    has mean 0 and sd 1 (Gaussian U-statistic), and rule 1 never fires at z = 3."""
    rng = np.random.default_rng(3)
    zs, alarms = [], 0
    for _ in range(400):
        rs, keys, groups = _residuals(rng, (0.2, 0.5, 0.8, 1.1, 1.4), 8, scatter=0.0)
        fl = res.gap_floor(rs, keys, groups, noise=NOISE, n_ident=5, z=3.0)
        zs.append(fl.structured_sse / fl.structured_sd)
        alarms += fl.exceeds
    assert abs(np.mean(zs)) < 0.15          # 4 standard errors of the mean of 400
    assert 0.85 < np.std(zs) < 1.15
    assert alarms <= 2                      # z = 3: 0.13 % expected, 0.5 at most by chance


def test_rule_1_false_alarms_with_repetition_scatter_are_rare():
    """An exact model with scatter far above the noise (the null session's situation):
    the white-noise rule always fires, the floor rule at most in 1 % of sessions."""
    rng = np.random.default_rng(4)
    white, floor = 0, 0
    for _ in range(200):
        rs, keys, groups = _residuals(rng, (0.2, 0.5, 0.8, 1.1, 1.4), 8)
        fl = res.gap_floor(rs, keys, groups, noise=NOISE, n_ident=5, z=3.0)
        white += res.gap_exceeds_noise(float(sum(np.sum(r ** 2) for r in rs)), fl.n,
                                       noise=NOISE, z=3.0)
        floor += fl.exceeds
    assert white == 200
    assert floor <= 2


def test_floor_variances_and_threshold_closed_forms():
    """v_i = delta' Sigma delta: white noise gives sigma^2 |delta|^2 (then the threshold
    is the white rule's), scatter along delta adds s^2 (phi . delta)^2."""
    rng = np.random.default_rng(5)
    rs, keys, groups = _residuals(rng, (0.5,), 400)
    fl = res.gap_floor(rs, keys, groups, noise=NOISE, n_ident=5)
    delta = SHAPES[1] * 0.2
    v, vs = fl.variances([delta] * len(rs), keys)
    scat = S_AMP ** 2 * float(np.sum((SHAPES @ delta) ** 2))  # the shapes overlap delta
    assert_allclose(v, SIGMA ** 2 * np.sum(delta ** 2) + scat, rtol=0.15)
    assert_allclose(vs, scat, rtol=0.15)
    white = np.full(10, SIGMA ** 2 * float(np.sum(delta ** 2)))
    assert_allclose(res.shrink_threshold_floor(white, np.zeros(10), n_ident=5, z=3.0),
                    res.shrink_threshold(10 * float(np.sum(delta ** 2)), noise=NOISE, z=3.0),
                    rtol=1e-12)
    # the shared estimation error: (sum sqrt(vs))^2 / n_ident on top
    assert_allclose(res.shrink_threshold_floor([1.0, 1.0], [1.0, 1.0], n_ident=4, z=1.0),
                    2.0 * math.sqrt(2.0 + 4.0 / 4), rtol=1e-12)


def _ringing(t):
    """A model misfit of the plate's band (350 Hz ringing from the impact), N: band-limited
    below the 500 Hz Nyquist frequency once sampled."""
    return 3.0 * np.sin(2 * np.pi * 350.0 * t) * np.exp(-t / 0.012) * (t >= 0)


def test_floor_compares_repetitions_on_one_time_grid():
    """Known truth: every repetition carries the same misfit (a shared model error, what a
    better model removes) sampled at its own sub-sample impact instant, plus white noise.
    Matched by sample index the 350 Hz misfit decorrelates between repetitions and
    inflates the repetition floor four-fold; delayed onto one grid by the offsets, the
    repetition floor is the noise and the shared part the misfit's energy (which needs
    the delay to keep each residual's energy: the split compares the delayed residuals'
    products with the undelayed SSE)."""
    rng = np.random.default_rng(12)
    k = np.arange(-3, 29)
    rs, keys, groups, offs = [], [], [], []
    for h in (0.5, 1.1):
        for _ in range(40):
            o = rng.uniform(-0.5, 0.5)
            rs.append(_ringing((k + o) / RATE) + SIGMA * rng.standard_normal(k.size))
            keys.append(k)
            groups.append(h)
            offs.append(o)
    e2 = float(np.mean([np.sum(_ringing((k + o) / RATE) ** 2) for o in offs]))
    by_index = res.gap_floor(rs, keys, groups, noise=NOISE, n_ident=5)
    aligned = res.gap_floor(rs, keys, groups, noise=NOISE, n_ident=5, offsets=offs)
    # noise only: sigma^2 per sample (sd of the mean of 2560 chi^2 terms ~3 %; the
    # band-limited delay of the ringing's onset leaves a few % of its energy unshared)
    assert_allclose(aligned.repetition_sse / aligned.n, SIGMA ** 2, rtol=0.15)
    assert by_index.repetition_sse / by_index.n > 3 * SIGMA ** 2
    assert_allclose(aligned.structured_sse / len(rs), e2, rtol=0.05)
    # a model change along the misfit: its floor variance is the noise's alone
    delta = [_ringing((k + o) / RATE) for o in offs]
    v, vs = aligned.variances(delta, keys)
    assert_allclose(v, SIGMA ** 2 * np.array([np.sum(d ** 2) for d in delta]), rtol=0.3)
    assert np.all(by_index.variances(delta, keys)[0] > 5 * v)
    with pytest.raises(ModelError, match=r"need one offset in \[-0.5, 0.5\] samples per trial"):
        res.gap_floor(rs, keys, groups, noise=NOISE, n_ident=5, offsets=[0.7] * len(rs))


def test_floor_errors():
    r = [np.zeros(4)]
    with pytest.raises(ModelError, match="one residual, key array and group per held-out"):
        res.gap_floor(r, [], [0.5], noise=NOISE, n_ident=5)
    with pytest.raises(ModelError, match="n_ident must be >= 1, got 0"):
        res.gap_floor(r, [np.arange(4)], [0.5], noise=NOISE, n_ident=0)
    with pytest.raises(ModelError, match="trial 0: residual has 4 samples, keys 3"):
        res.gap_floor(r, [np.arange(3)], [0.5], noise=NOISE, n_ident=5)
    fl = res.gap_floor(r, [np.arange(4)], [0.5], noise=NOISE, n_ident=5)
    with pytest.raises(ModelError, match="2 changes for 1 held-out trials"):
        fl.variances([np.zeros(4)] * 2, [np.arange(4)] * 2)
    with pytest.raises(ModelError, match="variances must be >= 0"):
        res.shrink_threshold_floor([-1.0], [0.0], n_ident=5)
    with pytest.raises(ModelError, match="need one residual, time axis and event triple"):
        res.residual_signature([], [], [], rate=RATE, sigma=SIGMA)
    # a single trial per height: no shared part, its whole SSE is floor
    assert fl.structured_sse == 0.0 and fl.repetition_sse == 0.0 and not fl.exceeds


# --------------------------------------------------------------------------- confidence
def _conf(effect, names, after, before, groups, var=1e-3, **kw):
    n = len(before)
    args = dict(n_ident=5, z=3.0, min_shrink_pct=5.0, resamples=1000, seed=7)
    args.update(kw)
    v = np.full((len(names), n), var)
    return dg.selection_confidence(effect, names, after, before, v, np.zeros_like(v),
                                   groups, **args)


def test_confidence_is_one_for_an_overwhelming_effect_and_a_coin_flip_for_a_tie():
    rng = np.random.default_rng(8)
    groups = [h for h in (0.2, 0.5, 0.8, 1.1) for _ in range(8)]
    before = 100.0 + rng.normal(0, 5, 32)
    big = before * 0.5 * (1 + 0.02 * rng.standard_normal(32))
    small = before * 0.99
    assert _conf("a", ["a", "b"], np.array([big, small]), before, groups) == 1.0
    # the small one never wins: confidence 0
    assert _conf("b", ["a", "b"], np.array([big, small]), before, groups) == 0.0
    # a tie: a and b shrink the gap alike on average, each better on half the trials
    eps = rng.normal(0, 3, 32)
    eps -= eps.mean()
    a, b = 0.7 * before + eps, 0.7 * before - eps
    ca = _conf("a", ["a", "b"], np.array([a, b]), before, groups)
    cb = _conf("b", ["a", "b"], np.array([a, b]), before, groups)
    assert 0.35 <= ca <= 0.65 and 0.35 <= cb <= 0.65
    assert_allclose(ca + cb, 1.0, atol=1e-12)   # both pass the rules; one wins each time
    # the rules count: a shrink within what the floor explains (32 trials' drop ~1600
    # N^2 against 2 x 3 x sqrt(32 x 1e5) ~ 1e4 N^2) in every resample gives confidence 0
    assert _conf("a", ["a", "b"], np.array([big, small]), before, groups,
                 var=1e5) == 0.0
    # seeded: the same call gives the same value
    assert ca == _conf("a", ["a", "b"], np.array([a, b]), before, groups)


def test_confidence_errors_and_the_kinematic_confidence():
    before = np.ones(3)
    with pytest.raises(ModelError, match="effect 'c' is not among the candidates"):
        _conf("c", ["a"], np.ones((1, 3)), before, [1, 1, 1])
    with pytest.raises(ModelError, match=r"per-trial arrays must be \(2 candidates, 3 trials\)"):
        _conf("a", ["a", "b"], np.ones((1, 3)), before, [1, 1, 1])
    with pytest.raises(ModelError, match="resamples must be >= 1, got 0"):
        _conf("a", ["a"], np.ones((1, 3)), before, [1, 1, 1], resamples=0)
    # P(|ratio - 1| > 1 %) for a normal estimate: 0.95 +- 0.004 is certain, 1.0 +- 0.01 not
    assert dg.kinematic_confidence({"speed_ratio": 0.95, "sem": 0.004}) > 0.999999
    assert_allclose(dg.kinematic_confidence({"speed_ratio": 1.0, "sem": 0.01}),
                    2 * (1 - 0.8413447460685429), rtol=1e-9)
    assert dg.kinematic_confidence({"speed_ratio": 0.985, "sem": 0.0}) == 1.0


# --------------------------------------------------------------------------- unexplained
def _trials(rng, *, tension=0.0, scatter=0.5):
    """Held-out trials of an exact model curve at sub-sample impact offsets, scatter and
    noise; ``tension`` N pulls the measured force down after D (an adhesive contact)."""
    trials, preds = [], []
    for h in (0.3, 0.6, 0.9):
        for j in range(8):
            phi = rng.uniform(0, 1 / RATE)
            t = (np.arange(-3, 26) / RATE) - phi
            curve = np.where((t > 0) & (t < 0.012), 150 * h * np.sin(np.pi * t / 0.012), 0.0)
            meas = curve + scatter * rng.standard_normal() * np.where(curve > 0, curve / 50, 0) \
                + SIGMA * rng.standard_normal(t.size)
            meas = meas - tension * ((t > 0.012) & (t < 0.02))
            trials.append(dg.TrialData(f"T{h}_{j}", f"T{h}", h, t, meas, 0.0, 0.006, 0.012,
                                       SIGMA * rng.standard_normal(100)))
            preds.append(curve)
    return trials, preds


def _problem(trials):
    """Held-out ``trials``, five identification repetitions (their data unused here)."""
    ident = tuple(dg.TrialData(f"id{i}", "T0.6", 0.6, np.zeros(3), np.zeros(3), 0, 0, 0,
                               np.zeros(4)) for i in range(5))
    return dg.Problem(CTX, ident, tuple(trials), tuple(trials), NOISE)


FIT = dg.Fit(fx.ModelSpec.baseline("rigid"), ("mass_frac", "freq_hz", "zeta"),
             np.array([0.6, 70.0, 0.2]), 0.0, 1, {"mass_frac": 0.6, "freq_hz": 70.0,
                                                 "zeta": 0.2}, {}, 0, 0.0)


def test_unexplained_statement_is_set_for_a_structured_gap_only():
    rng = np.random.default_rng(9)
    trials, preds = _trials(rng)
    prob = _problem(trials)
    fl = dg.heldout_floor(prob, preds, settings=ST)
    assert not fl.exceeds
    # repetition scatter: above the white noise, within the floor -> the weaker statement
    un0 = dg.unexplained_gap(prob, FIT, preds, fl, [], settings=ST)
    assert un0["level"] == "within_floor"
    assert "within the held-out gap floor" in un0["statement"]
    assert "it is not attributed to any effect" in un0["statement"]
    # white noise only: nothing to state
    trials, preds = _trials(rng, scatter=0.0)
    prob = _problem(trials)
    fl = dg.heldout_floor(prob, preds, settings=ST)
    assert dg.unexplained_gap(prob, FIT, preds, fl, [], settings=ST) is None
    trials, preds = _trials(rng, tension=1.5)
    prob = _problem(trials)
    fl = dg.heldout_floor(prob, preds, settings=ST)
    un = dg.unexplained_gap(prob, FIT, preds, fl, ["two_body"], settings=ST)
    assert un is not None
    assert un["statement"].startswith("a structured gap remains")
    assert un["level"] == "beyond_floor"
    assert "the named effects (two_body) explain only part of the gap" in un["statement"]
    assert "tension the model lacks" in un["statement"]
    assert un["phase"] == "plate_oscillation"
    assert un["signature"]["tension_after_D"] and un["signature"]["sign_after_D"] == "negative"
    # the planted -1.5 N over 7-8 of the samples after D
    assert_allclose(un["signature"]["mean_by_phase_n"]["plate_oscillation"], -1.5 * 7.5 / 13,
                    rtol=0.15)
    assert un["ratio"] > 1 and un["floor_rms_n"] == pytest.approx(fl.rms)
    assert un["height_m"] in (0.3, 0.6, 0.9)
    none = dg.unexplained_gap(prob, FIT, preds, fl, [], settings=ST)
    assert "no registered effect explains it" in none["statement"]


def test_selected_uses_the_floor():
    rng = np.random.default_rng(10)
    trials, preds = _trials(rng)
    fl = dg.heldout_floor(_problem(trials), preds, settings=ST)
    good = {"status": "fitted", "effect": "x", "beyond_noise": True, "beyond_floor": True,
            "consistent": True, "shrink_pct": 30.0, "trial_t": 8.0, "sse_reduction_N2": 5e3,
            "noise_threshold_N2": 10.0, "floor_threshold_N2": 40.0}
    gap = {"sse": 1e4, "n": 500}
    assert not fl.exceeds
    # the omnibus rule 1 does not see a gap, but the candidate's own shrink is beyond the
    # floor (the directed test): the shrink is the evidence, rules 3-4 still apply
    ok, why = dg.selected(good, gap, noise=NOISE, settings=ST, floor=fl)
    assert ok and "beyond the floor (5e+03 > 40 N^2)" in why
    ok, why = dg.selected({**good, "beyond_floor": False}, gap, noise=NOISE, settings=ST,
                          floor=fl)
    assert not ok and "within the held-out gap floor (" in why
    ok, why = dg.selected({**good, "consistent": False}, gap, noise=NOISE, settings=ST,
                          floor=fl)
    assert not ok and "not consistently over the held-out trials" in why
    trials, preds = _trials(rng, tension=1.5)
    fb = dg.heldout_floor(_problem(trials), preds, settings=ST)
    ok, why = dg.selected(good, gap, noise=NOISE, settings=ST, floor=fb)
    assert ok and "beyond the floor (5e+03 > 40 N^2)" in why
    ok, why = dg.selected({**good, "beyond_floor": False}, gap, noise=NOISE, settings=ST,
                          floor=fb)
    assert not ok and "within what the held-out gap floor explains" in why
    assert dg.named({"effects": [{"effect": "a"}, "b"]}) == ["a", "b"]


def test_schema_documents_the_new_verdict_keys_and_the_text_shows_them():
    """A verdict with floor, confidences and an unexplained statement validates against
    schemas/diagnose.schema.json (a confidence outside [0, 1] does not) and
    format_verdict prints the floor, the confidence and the statement."""
    import copy
    import json
    from pathlib import Path

    import jsonschema

    from pipeline.reporting.diagnose import format_verdict

    schema = json.loads((Path(__file__).parents[1] / "schemas" / "diagnose.schema.json")
                        .read_text())
    rng = np.random.default_rng(11)
    trials, preds = _trials(rng, tension=1.5)
    prob = _problem(trials)
    fl = dg.heldout_floor(prob, preds, settings=ST)
    un = dg.unexplained_gap(prob, FIT, preds, fl, ["two_body"], settings=ST)
    eff = {"effect": "two_body", "basis": dg.GAP_BASIS, "confidence": 0.8,
           "confidence_method": dg.CONFIDENCE_METHOD}
    doc = json.loads(json.dumps({
        "baseline": "linear",
        "gap": {"metric": "rms_residual_N", "value": 2.0, "noise_floor": SIGMA,
                "ratio_to_noise": 2.0 / SIGMA, "n_trials": len(trials)},
        "located": {"height_trend": {"amplitude_dependent": False}},
        "ranking": [{"effect": "two_body", "status": "fitted", "gap_before": 2.0,
                     "gap_after": 1.0, "shrink_pct": 50.0, "params": {}}],
        "verdict": {"effects": [eff], "remaining_gap": un["gap_rms_n"],
                    "remaining_gap_to_noise": un["gap_rms_n"] / SIGMA,
                    "steps": [{"effect": "two_body", "gap_after": un["gap_rms_n"],
                               "gap_to_noise": un["gap_rms_n"] / SIGMA, "confidence": 0.8,
                               "confidence_method": dg.CONFIDENCE_METHOD}],
                    "floor": fl.summary(), "baseline_floor": fl.summary(),
                    "unexplained": un, "stopped_because": "maximum number of effects reached",
                    "where": {"phase": "compression", "phase_share": 0.5, "band": "body",
                              "band_share": 0.6}, "evidence": []}}, default=float))
    verdict = {"$defs": schema["$defs"], **schema["properties"]["verdict"]}
    jsonschema.validate(doc["verdict"], verdict)
    bad = copy.deepcopy(doc["verdict"])
    bad["effects"][0]["confidence"] = 1.5
    with pytest.raises(jsonschema.ValidationError, match="1.5 is greater than the maximum of 1"):
        jsonschema.validate(bad, verdict)
    bad = copy.deepcopy(doc["verdict"])
    del bad["unexplained"]["signature"]
    with pytest.raises(jsonschema.ValidationError, match="'signature' is a required property"):
        jsonschema.validate(bad, verdict)
    assert jsonschema.validators.Draft202012Validator(verdict).is_valid(
        {**doc["verdict"], "effects": ["two_body"], "unexplained": None})  # older form
    text = format_verdict(doc)
    assert f"held-out gap floor {fl.rms:.3g} N" in text
    assert "confidence 0.80" in text
    assert "UNEXPLAINED: a structured gap remains" in text
    assert "explain only part of the gap" in text
    assert "warning" not in text
    joint = "[diagnose] joint_tests: T04 has no usable represented trial in this session"
    assert format_verdict({**doc, "warnings": [joint]}).endswith(f"\n  warning: {joint}")
    # a selected effect's fitted parameters follow its verdict line
    fitted = {**doc, "rounds": [{"selected": "two_body", "ranking": [
        {"effect": "two_body", "effect_params": {"neck_freq_hz": 41.25, "neck_zeta": 0.3}}]}]}
    assert "\n       fitted: neck_freq_hz 41.25, neck_zeta 0.3\n" in format_verdict(fitted)


def _round(selected, effect, values, bounds, limits=None):
    entry = {"effect": effect, "effect_params": values, "bounds": bounds}
    if limits is not None:
        entry["limits"] = limits
    return {"selected": selected, "ranking": [entry]}


def test_bound_warnings_name_a_selected_effect_fitted_at_a_search_bound():
    b = {"plate_zeta": [0.002, 0.15], "plate_freq_ratio": [0.6, 1.3]}
    at = _round("plate_parameters", "plate_parameters",
                {"plate_zeta": 0.14999, "plate_freq_ratio": 0.6002}, b)
    w = dg.bound_warnings([at])
    assert w == [
        "plate_parameters: plate_zeta = 0.15 is at the upper bound 0.15 of its search range "
        "[0.002, 0.15]: the best value may lie beyond it, so the shrink of plate_parameters "
        "may be understated and 0.15 is not an estimate of plate_zeta",
        "plate_parameters: plate_freq_ratio = 0.6002 is at the lower bound 0.6 of its "
        "search range [0.6, 1.3]: the best value may lie beyond it, so the shrink of "
        "plate_parameters may be understated and 0.6002 is not an estimate of "
        "plate_freq_ratio"]
    # inside the range (beyond 0.5 % of it from either end): nothing
    inside = _round("plate_parameters", "plate_parameters",
                    {"plate_zeta": 0.149, "plate_freq_ratio": 0.61}, b)
    assert dg.bound_warnings([inside]) == []
    # a limit of the quantity itself (a pure Hunt-Crossley blend of 1) is a value
    hc = _round("tensionless_contact", "tensionless_contact", {"hc_blend": 1.0},
                {"hc_blend": [0.0, 1.0]}, {"hc_blend": [True, True]})
    assert dg.bound_warnings([hc]) == []
    # only selected effects: a round that selected nothing, or another effect, is quiet
    assert dg.bound_warnings([_round(None, "plate_parameters", at["ranking"][0]
                                     ["effect_params"], b)]) == []
    assert dg.bound_warnings([_round("two_body", "plate_parameters", at["ranking"][0]
                                     ["effect_params"], b)]) == []

"""The plate's own rate reaches every rate-dependent computation (issues 11 and 12): a
2 kHz session through screen, peaks, represent and identify; known pulses from 100 Hz to
20 kHz through the peak estimators and the stages.

Issue 12 found that at 20 kHz (a real headform drop converted to a plate CSV) peaks put
both estimates ~35 % below the sampled maximum with a confident sigma and no warning.
Reproduced here with a 1 ms half-sine (no plate under it) fitted with the datasheet plate
(-15.8 % at sigma 3.8 % before the fix; the pulse model could not leave 0.5-1.5x the
datasheet plate frequency) and a 10 ms pulse through a 370 Hz plate, where the 6th-order
polynomial over 202 samples cannot follow the ringing (-10.7 % at sigma 0.95 %). Now the
pulse fit may find a stiffer plate where the rate can show it, and every estimate that
disagrees with the samples is flagged with the reason.
"""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from numpy.testing import assert_allclose

from pipeline import dsp
from pipeline.config import IdentifyConfig, PeaksConfig, RepresentConfig, ScreenConfig
from pipeline.errors import ArchiveError
from pipeline.io import archive as arc
from pipeline.stages import identify, peaks, represent, screen
from pipeline.stages._common import ArchiveView

from trial_factory import make_pulse_trial, make_trial, write_archive

FAST = PeaksConfig(bootstrap_n=4)


@pytest.fixture(scope="module")
def khz2(tmp_path_factory):
    trials, truths = [], {}
    for i in range(5):
        test, h = ("T02", 0.5) if i < 3 else ("T04", 0.9)
        tr, truth = make_trial(f"{test}_{i:02d}", seed=30 + i, height=h, test=test,
                               rate=2000.0)
        trials.append(tr)
        truths[tr.trial_id] = truth
    path = tmp_path_factory.mktemp("rate") / "a.h5"
    write_archive(path, trials)
    screen.run(path, config=ScreenConfig())
    peaks.run(path, config=PeaksConfig(bootstrap_n=4))
    represent.run(path, config=RepresentConfig())
    return path, truths


def test_screen_and_tare_at_2khz(khz2):
    path, truths = khz2
    with arc.open_read(path) as f:
        v = ArchiveView(f)
        assert len(v.accepted()) == 5
        for tid in v.accepted():
            # the impact instant within a quarter of a 2 kHz sample interval
            assert abs(v.impact_time_s(tid) - truths[tid].impact_time) < 0.25 / 2000.0
            ta = v.tare(tid)
            assert ta.n in (200, 201)  # 100 ms at 2 kHz
            w = v.window(tid, start_s=0.0, stop_s=0.010, open_start=True)
            assert w.rate_hz == 2000.0 and w.force.size == 20


def test_represent_grid_is_the_plate_interval(khz2):
    path, _ = khz2
    with h5py.File(path, "r") as f:
        t = f["tests"]["T02"]["represent"]["t"][()]
    assert_allclose(np.diff(t), 1 / 2000.0, rtol=1e-9)
    assert_allclose([t[0], t[-1]], [-0.005, 0.030], atol=1e-12)


def test_identify_fits_the_2khz_samples(khz2, tmp_path):
    path, _ = khz2
    cfg = IdentifyConfig(mass_range_frac=(0.4, 0.8), freq_range_hz=(40.0, 100.0),
                         zeta_range=(0.1, 0.4), mass_step_frac=0.02, freq_step_hz=2.0,
                         zeta_step=0.02, repetitions=False)
    s = identify.run(path, config=cfg, model="linear")
    assert s["n_samples"] == 20  # the 10 ms cost window holds 20 samples at 2 kHz
    # the factory's child: 0.21 kg of a 0.35 kg dummy, 70 Hz, zeta 0.25 (a more detailed
    # exact 2-DOF model with gravity and quantisation, so recovered within grid steps)
    p = s["parameters"]
    assert_allclose(p["mass_frac"], 0.6, atol=0.06)
    assert_allclose(p["freq_hz"], 70.0, atol=8.0)


# --------------------------------------------------------------------------- issue 12
def _measure(tr, *, config=FAST, plate_hz=370.0):
    """screen's onset (pulse-fit t0) and peaks' measurement, as the stages chain them."""
    t, fz = tr.plate.time, tr.plate["Fz"]
    on = dsp.find_onset(t, fz)
    ph = dsp.impact_phases(t, fz, onset=on)
    pf = dsp.fit_pulse(t, fz, phases=ph, level=on.level, noise_sigma=on.sigma,
                       plate_hz=plate_hz, plate_zeta=0.01)
    if np.isfinite(pf.value):
        on = dsp.Onset(**{**on.__dict__, "time": pf.params["t0"]})
    return peaks.measure(t, fz, onset=on, config=config, plate_hz=plate_hz, plate_zeta=0.01,
                         k_sigma=6.0)


@pytest.mark.parametrize("rate", [2000.0, 5000.0, 20000.0])
@pytest.mark.parametrize("ringing", [None, 370.0])
def test_known_pulse_estimators_agree_with_truth_and_samples(rate, ringing):
    """A 5 ms, 400 N half-sine (closed-form peak) alone, and through a 370 Hz plate (peak
    from scipy's lsim), sampled at 2, 5 and 20 kHz with 0.3 N noise.

    Measured (estimate/truth - 1): pulse fit within 0.05 % through the plate; on the bare
    half-sine -0.5 % at 5 kHz, -0.1 % at 20 kHz and -2.7 % at 2 kHz, where the plate may not leave
    0.5-1.5x its datasheet (inside its 3.2 % sigma); polynomial -0.5 .. -7 % (the ringing case: it cannot follow the plate's
    crest over 28-102 samples), flagged at 20 kHz where its sigma (0.7 %) is small.
    """
    tr, truth = make_pulse_trial(rate=rate, seed=3, tension=0.0 if ringing else 20.0,
                                 ringing_hz=ringing)
    m = _measure(tr)
    tp, fb = truth.peak_plate, m["F_B"]
    assert_allclose(fb, tp, rtol=0.025)  # from 2 kHz the sampled maximum is close
    for est in ("poly", "pulse"):
        v, s_, ok = m[f"F_max_{est}"], m[f"F_max_{est}_sigma"], m[f"F_max_{est}_trusted"]
        assert np.isfinite(v) and s_ > 0
        if ok:
            # a trusted estimate agrees with the samples within its stated uncertainty
            # (3 sigma, plus what the sampling can hide above F_B) and with the truth
            tol = 3 * np.hypot(s_, 0.3)
            assert fb - tol <= v <= fb + 2 * m["sampled_peak_excess_N"] + tol
            assert abs(v - tp) < tol + 2 * m["sampled_peak_excess_N"] + 0.003 * tp
        else:
            # ... or it says why not
            assert any(w.startswith(f"{est}:") and "sampled maximum" in w
                       for w in m["warnings"]), m["warnings"]
    assert m["F_max_pulse_trusted"]
    # the bare half-sine's 20 N of tension after the pulse is not in the pulse model
    assert_allclose(m["F_max_pulse"], tp, rtol=0.002 if ringing else
                    0.03 if rate == 2000.0 else 0.01)
    if ringing and rate == 20000.0:
        assert not m["F_max_poly_trusted"]  # -4.3 % at sigma 0.7 %: said, not hidden


@pytest.mark.parametrize("rate", [100.0, 500.0])
def test_low_rates_estimators_improve_or_say_they_cannot(rate):
    """At 100 Hz a 5 ms pulse has 0-2 samples: the sampled maximum misses the peak by
    ~90 % and neither estimate may pretend to know it (measured: pulse -87 % at 100 Hz,
    +2 % at 500 Hz, both on 2 samples inside the impulse)."""
    tr, truth = make_pulse_trial(rate=rate, seed=3, ringing_hz=370.0)
    m = _measure(tr)
    tp = truth.peak_plate
    assert np.isnan(m["F_max_poly"]) and not m["F_max_poly_trusted"]
    assert any(n.startswith("poly: ") and "coefficients" in n for n in m["notes"])
    if m["F_max_pulse_trusted"]:
        assert abs(m["F_max_pulse"] - tp) < 3 * m["F_max_pulse_sigma"]
    else:
        assert any(w.startswith("pulse: only") and f"at {rate:g} Hz" in w
                   for w in m["warnings"]), m["warnings"]
    if rate == 100.0:
        assert m["F_B"] < 0.2 * tp and not m["F_max_pulse_trusted"]


def test_20khz_headform_like_pulse_is_right_or_flagged():
    """The issue's case: a 1 ms, 5 kN pulse with no plate under it, at 20 kHz with 5 N noise.
    With the plate held at the datasheet's 0.5-1.5x (fit_plate_frequency = false keeps it
    at the datasheet) the pulse fit is 16-100 % low and is flagged; with the plate free it
    finds a stiff plate and the peak within 0.5 %."""
    tr, truth = make_pulse_trial(rate=20000.0, seed=3, duration_s=0.001, amplitude=5000.0,
                                 noise=5.0)
    free = _measure(tr)
    assert free["F_max_pulse_trusted"] and free["F_max_poly_trusted"]
    assert_allclose(free["F_max_pulse"], truth.peak_plate, rtol=0.005)
    assert_allclose(free["F_max_poly"], truth.peak_plate, rtol=0.02)
    held = _measure(tr, config=PeaksConfig(bootstrap_n=4, fit_plate_frequency=False))
    assert held["F_max_pulse"] < 0.9 * truth.peak_plate
    assert not held["F_max_pulse_trusted"]
    (w,) = [w for w in held["warnings"] if w.startswith("pulse:")]
    assert "below the sampled maximum" in w and "does not describe this pulse" in w
    assert "residual RMS" in w


@pytest.fixture(scope="module")
def ringing_20khz(tmp_path_factory):
    """Two plate-only 10 ms, 5 kN drops through a 370 Hz plate at 20 kHz."""
    trials = [make_pulse_trial(f"T02_0{i}", rate=20000.0, seed=i, duration_s=0.010,
                               amplitude=5000.0, noise=5.0, ringing_hz=370.0)[0]
              for i in range(2)]
    path = tmp_path_factory.mktemp("ring") / "a.h5"
    write_archive(path, trials)
    screen.run(path, config=ScreenConfig(require_markers=False))
    return path, peaks.run(path, config=FAST)


def test_peaks_stage_flags_what_it_cannot_trust(ringing_20khz):
    path, s = ringing_20khz
    assert s["n_trials"] == 2
    for r in s["trials"]:
        assert_allclose(r["rate_hz"], 20000.0, rtol=1e-9)
        assert not r["F_max_poly_trusted"] and r["F_max_pulse_trusted"]
        assert r["F_max_poly"] < 0.95 * r["F_B"]  # the paper's polynomial: ~-10 %
        assert_allclose(r["F_max_pulse"], r["F_B"], rtol=0.005)
        (w,) = r["warnings"]
        assert w.startswith("poly: ") and "cannot follow this pulse" in w
    row = s["table"]["T02"]["F_max_poly"]
    assert row["mean"] is None and row["n"] == 0 and row["n_untrusted"] == 2
    assert s["table"]["T02"]["F_max_pulse"]["n"] == 2
    assert len(s["warnings"]) == 2 and s["warnings"][0].startswith("T02_00: poly: ")
    txt = peaks.text(s)
    assert "(2 not trusted)" in txt and "warnings (2;" in txt
    with h5py.File(path, "r") as f:
        a = f["trials/T02_00/peaks"].attrs
        assert not a["F_max_poly_trusted"] and a["peak_resolved"]


@pytest.fixture(scope="module")
def high_rates(tmp_path_factory):
    """The factory's exact 2-DOF drops at 5 and 20 kHz (two each, short records)."""
    out = {}
    for rate in (5000.0, 20000.0):
        trials, truths = [], {}
        for i in range(2):
            tr, truth = make_trial(f"T02_0{i}", seed=50 + i, rate=rate, pre_s=0.15,
                                   post_s=0.06)
            trials.append(tr)
            truths[tr.trial_id] = truth
        path = tmp_path_factory.mktemp(f"r{int(rate)}") / "a.h5"
        write_archive(path, trials)
        screen.run(path, config=ScreenConfig())
        out[rate] = (path, truths, peaks.run(path, config=FAST),
                     represent.run(path, config=RepresentConfig()))
    return out


@pytest.mark.parametrize("rate", [5000.0, 20000.0])
def test_stages_at_5_and_20_khz(high_rates, rate):
    path, truths, s, rep = high_rates[rate]
    assert s["n_trials"] == 2 and s["warnings"] == []
    for r in s["trials"]:
        tru = truths[r["id"]]
        assert r["F_max_poly_trusted"] and r["F_max_pulse_trusted"]
        assert_allclose(r["F_max_pulse"], tru.peak_plate, rtol=0.005)
        assert abs(r["F_max_poly"] - tru.peak_plate) < 3 * r["F_max_poly_sigma"]
        assert_allclose(r["F_B"], tru.peak_plate, rtol=0.015)
    with arc.open_read(path) as f:
        v = ArchiveView(f)
        for tid in v.accepted():
            assert abs(v.impact_time_s(tid) - truths[tid].impact_time) < 0.25 / rate
            assert v.tare(tid).n in (int(0.1 * rate), int(0.1 * rate) + 1)
    with h5py.File(path, "r") as f:
        t = f["tests"]["T02"]["represent"]["t"][()]
    assert_allclose(np.diff(t), 1 / rate, rtol=1e-9)


def test_100hz_stages_flag_the_pulse_and_identify_refuses_one_sample(tmp_path):
    trials = [make_trial(f"T02_0{i}", seed=80 + i, rate=100.0)[0] for i in range(2)]
    path = write_archive(tmp_path / "a.h5", trials)
    screen.run(path, config=ScreenConfig())
    s = peaks.run(path, config=FAST)
    for r in s["trials"]:
        assert not r["F_max_pulse_trusted"] and not r["F_max_poly_trusted"]
    assert any("at 100 Hz" in w for w in s["warnings"])
    represent.run(path, config=RepresentConfig())
    with pytest.raises(ArchiveError, match=r"the 0.01 s cost window holds 1 samples at 100 "
                                           r"Hz, fewer than the 3 parameters"):
        identify.run(path, config=IdentifyConfig(repetitions=False), model="linear")


@pytest.mark.parametrize("rate", [5000.0, 20000.0])
def test_identify_and_diagnose_at_5_and_20_khz(tmp_path, rate):
    """The whole chain at the plate's own rate (issue 12): a synthetic session (a more
    detailed generator than the fitted model: in-situ plate, trial-to-trial body scatter,
    quantisation) through ingest ... identify and diagnose, every window in seconds."""
    import json

    from pipeline import config as cfgmod
    from pipeline.stages import diagnose, ingest
    from pipeline.synth import SynthConfig, generate

    session = generate(tmp_path / "session", seed=21, effects={}, tests=["T02", "T04"],
                       repetitions=4, config=SynthConfig(plate_rate_hz=rate))
    archive = tmp_path / "archive.h5"
    cfg = cfgmod.from_dict({"diagnose": {"popsize": 6, "maxiter": 15, "refine_maxiter": 60,
                                         "max_effects": 1, "jobs": 1, "ident_trials": 2,
                                         "candidates": ["sensor_bandwidth"]},
                            "peaks": {"bootstrap_n": 4}})
    ingest.run(session, out=archive, config=cfg.ingest)
    assert screen.run(archive, config=cfg.screen)["accepted"] == 8
    s = peaks.run(archive, config=cfg.peaks)
    assert s["warnings"] == []  # every estimate agrees with the sampled maximum
    represent.run(archive, config=cfg.represent)
    ic = IdentifyConfig(mass_range_frac=(0.3, 0.9), freq_range_hz=(20.0, 150.0),
                        zeta_range=(0.05, 0.5), mass_step_frac=0.05, freq_step_hz=5.0,
                        zeta_step=0.05, repetitions=False)
    si = identify.run(archive, config=ic, model="linear")
    assert si["n_samples"] == round(ic.window_s * rate)
    body = json.loads((session / "truth.json").read_text())["body_nominal"]
    p = si["parameters"]  # within a grid step (and the trial-to-trial scatter)
    assert_allclose(p["mass_frac"], body["mass_kg"] / 0.35, atol=0.05)
    assert_allclose(p["freq_hz"], body["frequency_hz"], atol=5.0)
    assert_allclose(p["zeta"], body["damping_ratio"], atol=0.05)
    d = diagnose.run(archive, config=cfg.diagnose, identify=cfg.identify)
    assert d["settings"]["rate"] == rate and d["located"]["rate_hz"] == rate
    per_trial = (cfg.diagnose.pre_s + cfg.diagnose.eval_window_s) * rate
    assert d["gap"]["n_samples"] / d["gap"]["n_trials"] == pytest.approx(per_trial, abs=1)

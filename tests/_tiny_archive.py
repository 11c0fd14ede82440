"""A tiny hand-built archive for the export/report/run tests.

Built with the archive's own writers (not through ingest), so that the tests of the
consumers of the archive do not depend on the readers and know every value exactly.
Stage groups are optional: ``stages`` lists which ones to add. Each group has the layout
the real stage writes (the keys its readers use), with small known values.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pipeline.io import archive as arc
from pipeline.trial import PLATE_UNITS, TimeSeries, Trial

MARKERS = ("LFHD", "RFHD", "LSHO", "RSHO", "LASI", "RASI", "LFIN", "RFIN", "LTOE", "RTOE")
SESSION = {"session": {"name": "tiny"}, "dummy": {"mass_kg": 0.35},
           "plate": {"model": "AMTI BP400600", "natural_frequency_hz": 370.0,
                     "damping_ratio": 0.01, "top_mass_kg": 15.0}}


def make_trial(tid: str, test: str, height: float, *, impact_s: float, seed: int,
               n_plate: int = 400, n_frames: int = 40) -> Trial:
    """A 1 kHz plate record with a half-sine impact and 100 Hz markers (known values)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_plate) / 1000.0
    fz = np.where((t >= impact_s) & (t < impact_s + 0.008),
                  300.0 * height * np.sin(np.pi * (t - impact_s) / 0.008), 0.0)
    fz = fz + rng.normal(0, 0.2, n_plate)
    loaded = fz > 5.0
    cop = np.where(loaded, 0.01, np.nan)
    plate = TimeSeries(t, {"Fx": 0.01 * fz, "Fy": -0.01 * fz, "Fz": fz, "Mx": 0.001 * fz,
                           "My": 0.002 * fz, "Mz": 0 * fz, "COPx": cop, "COPy": -cop},
                       PLATE_UNITS, 1000.0)
    tm = np.arange(n_frames) / 100.0
    data = {}
    for k, name in enumerate(MARKERS):
        z = np.maximum(0.3 + 0.01 * k - 2.0 * np.clip(tm - 0.05, 0, None), 0.02 * k)
        arr = np.column_stack([0.01 * k + 0 * tm, 0.02 + 0 * tm, z])
        data[name] = arr
    data["LFIN"] = data["LFIN"].copy()
    data["LFIN"][3] = np.nan  # a gap
    markers = TimeSeries(tm, data, {k: "m" for k in data}, 100.0)
    return Trial(tid, plate, markers, {}, {"test": test, "drop_height_m": height,
                                           "source": f"{tid}.c3d", "sha256": "0" * 64})


#: A diagnosis document with every key its readers use (schemas/diagnose.schema.json).
DIAGNOSIS = {
    "baseline": "linear",
    "gap": {"metric": "rms", "value": 6.0, "ratio_to_noise": 30.0, "noise_floor": 0.2,
            "n_trials": 2},
    "located": {"height_trend": {"amplitude_dependent": False},
                "phase_by_height": {"0.5": {"before_A": 0.0, "compression": 0.6,
                                            "restitution": 0.3, "plate_oscillation": 0.1}},
                "height": {"0.5": {"energy_share": 1.0}}},
    "ranking": [{"effect": "plate_parameters", "status": "fitted", "gap_before": 6.0,
                 "gap_after": 1.2, "shrink_pct": 80.0, "effect_params": {"scale": 1.1}},
                {"effect": "bilinear_body", "status": "fitted", "gap_before": 6.0,
                 "gap_after": 5.0, "shrink_pct": 16.7, "effect_params": {}}],
    "verdict": {"effects": ["plate_parameters"], "remaining_gap": 1.2,
                "remaining_gap_to_noise": 6.0, "stopped_because": "no candidate shrinks more",
                "where": {"phase": "compression", "phase_share": 0.6, "band": "low",
                          "band_share": 0.7},
                "steps": [{"effect": "plate_parameters", "gap_after": 1.2, "gap_to_noise": 6.0}],
                "evidence": []},
    "final_fit": {"effects": ["plate_parameters"]},
    "settings": {"min_shrink_pct": 10.0}}


def make_archive(path: Path, *, stages: tuple[str, ...] = ("screen", "peaks", "represent",
                                                           "identify", "diagnose")) -> Path:
    """Write the tiny archive: 3 read trials (T01, T02 x2) and one failed trial."""
    rows = [{"trial_id": "T01_01", "test": "T01", "drop_height_m": 0.3, "c3d": "a.c3d"},
            {"trial_id": "T02_01", "test": "T02", "drop_height_m": 0.5, "c3d": "b.c3d"},
            {"trial_id": "T02_02", "test": "T02", "drop_height_m": 0.5, "c3d": "c.c3d"},
            {"trial_id": "T02_03", "test": "T02", "drop_height_m": 0.5, "c3d": "bad.c3d"}]
    trials = [make_trial(r["trial_id"], r["test"], r["drop_height_m"], impact_s=0.1 + 0.0003 * i,
                         seed=i) for i, r in enumerate(rows[:3])]
    with arc.create(path, force=True) as f:
        s = f.create_group("session")
        s.attrs["session"] = arc.dumps(SESSION)
        s.attrs["provenance"] = arc.dumps(arc.provenance(["test"]))
        s.create_group("manifest").attrs["rows"] = json.dumps(rows)
        for tr, row in zip(trials, rows):
            arc.write_trial(f, tr, manifest_row=row)
        arc.write_failed_trial(f, "T02_03", reason="file bad.c3d: not a C3D file",
                               manifest_row=rows[3], source="bad.c3d")
        arc.write_stage_record(f, "ingest", config={}, input_hash="h-ingest")
        for i, tr in enumerate(trials):
            g = f["trials"][tr.trial_id]
            if "screen" in stages:
                ok = i != 2
                arc.write_dict(arc.replace_group(g, "screen"), {
                    "accepted": ok, "verdict": "accepted" if ok else "rejected",
                    "reasons": [] if ok else ["angle 7.2 deg > 5 deg"],
                    "impact_time_s": 0.1 + 0.0003 * i, "angle_deg": 1.0 + 3.1 * i,
                    "limb_evidence": {}, "tare_s": 0.09, "tare_guard_s": 0.002})
            if "peaks" in stages and i != 2:
                imp = 0.1 + 0.0003 * i
                arc.write_dict(arc.replace_group(g, "peaks"), {
                    "t_A": imp, "t_B": imp + 0.004, "t_C": imp + 0.006, "t_D": imp + 0.008,
                    "F_B": float(tr.plate["Fz"].max()), "F_max_poly": 151.0,
                    "F_max_poly_sigma": 2.0, "F_max_pulse": 150.5, "F_max_pulse_sigma": 1.0})
        for st in ("screen", "peaks"):
            if st in stages:
                arc.write_stage_record(f, st, config={}, input_hash=f"h-{st}")
        if "represent" in stages:
            for test, rep, imp in (("T01", "T01_01", 0.1), ("T02", "T02_02", 0.1003)):
                tt = np.arange(-0.005, 0.030, 0.001)
                mean = 100 * np.exp(-((tt - 0.004) / 0.003) ** 2)
                arc.write_dict(f.require_group("tests").require_group(test).require_group(
                    "represent"), {"t": tt, "mean": mean, "lower": mean - 5, "upper": mean + 5,
                                   "traces": np.vstack([mean + 1.0]), "trials": [rep],
                                   "n_trials": 1, "representative": rep, "impact_time_s": imp,
                                   "distances": {rep: 1.5}})
            arc.write_stage_record(f, "represent", config={}, input_hash="h-represent")
        if "identify" in stages:
            for model, scale in (("linear", 1.0), ("bilinear", 1.05)):
                g = f.require_group("identify").require_group(model)
                arc.write_dict(g, {
                    "test": "T02", "trial": "T02_02", "names": ["mass", "stiffness", "damping"],
                    "parameters": {"mass": 0.21, "stiffness": 4.0e4, "damping": 12.0},
                    "cost": 10.0 * scale, "n_samples": 12, "time_offset_fitted": False,
                    "time_offset_s": 0.0, "offset_study": {"fitted": False}, "x_max": 0.004,
                    "v_max": 2.9, "seconds": 0.5, "rms_residual_n": 0.9, "noise_sd_n": 0.2,
                    "at_bounds": [], "offset_at_bound": False})
                th = np.arange(0, 0.0151, 0.0005)
                for test, h_m in (("T01", 0.3), ("T02", 0.5)):  # a stored history per test
                    h = g.require_group("history").require_group(test)
                    arc.write_dict(h, {"t": th, "plate_force": h_m / 0.5 * scale * 140 * np.sin(
                        np.pi * np.clip(th / 0.008, 0, 1)),
                        "child_force": h_m / 0.5 * scale * 150 * np.sin(
                            np.pi * np.clip(th / 0.008, 0, 1))})
                arc.write_stage_record(f, f"identify_{model}", config={"model": model},
                                       input_hash="h-identify")
        if "diagnose" in stages:  # the diagnose stage's layout: /diagnose/<baseline>
            g = f.require_group("diagnose").require_group("linear")
            g.attrs["summary__json"] = arc.dumps(DIAGNOSIS)
            th = np.arange(-0.002, 0.0101, 0.001)
            c = g.require_group("curves").require_group("0.5")
            c.attrs["trial_id"] = "T02_02"
            pulse = np.sin(np.pi * np.clip(th / 0.008, 0, 1))
            arc.write_dict(c, {"t": th, "measured": 150 * pulse + 0.5,
                               "baseline": 130 * pulse, "augmented": 145 * pulse})
            arc.write_stage_record(f, "diagnose_linear", config={}, input_hash="h-diagnose")
    return path

"""Known-truth drops for the identify/validate tests, from the generator's own integrator.

The plate force comes from :mod:`pipeline.synth.dynamics` (classic RK4 at 1 microsecond
with the contact onset located exactly, smooth bilinear switching evaluated on the current
state): a different, finer model than the Newmark kernel being fitted. On top of it a
sensor chain: a tare offset, white noise, 16-bit-style quantisation, and the impact at a
random instant between the 1 kHz samples. The archive is written with the archive's own
writers (screen/peaks/represent groups and a screen stage record by hand), so these tests do not depend on the
readers or the screen/represent stages.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from pipeline.io import archive as arc
from pipeline.synth import dynamics as dyn
from pipeline.trial import TimeSeries, Trial

G = 9.81
DUMMY = 0.35
PLATE = {"model": "AMTI BP400600", "natural_frequency_hz": 370.0, "damping_ratio": 0.01,
         "top_mass_kg": 15.0}
#: The tare screen records per trial (the defaults of ``[screen] tare_s, tare_guard_s``).
TARE_S, TARE_GUARD_S = 0.1, 0.002
HEIGHTS = {"T01": 0.3, "T02": 0.5, "T03": 0.7, "T04": 0.9, "T05": 1.1}


def truth_params(*, mass_frac: float = 0.6, freq_hz: float = 70.0, zeta: float = 0.25,
                 height: float = 0.5, bilinear: dict | None = None) -> np.ndarray:
    """Generator parameter vector for a one-body child on the datasheet plate."""
    m = mass_frac * DUMMY
    w = 2 * math.pi * freq_hz
    kw = dict(m_h=m, k1=m * w * w, c1=2 * zeta * m * w, v0=math.sqrt(2 * G * height), g=G)
    if bilinear:
        kw.update(bilinear=1.0, **bilinear)
    return dyn.default_params(**kw)


def synth_plate(p: np.ndarray, *, t0: float, seed: int, fs: float = 1000.0, n: int = 400,
                noise_sd: float = 0.15, offset: float = 2.5, lsb: float = 0.061
                ) -> tuple[np.ndarray, np.ndarray, float]:
    """Sampled, tared-by-nobody plate force: (time, Fz, true peak of the sensor force)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fs
    i0 = int(math.ceil(t0 * fs + 1e-12))
    out, peaks = dyn.run(p, t0=t0, t_first=t[i0], n_samples=n - i0, fs=fs)
    fz = np.zeros(n)
    fz[i0:] = out[:, 2]
    fz = fz + offset + rng.normal(0.0, noise_sd, n)
    return t, np.round(fz / lsb) * lsb, float(peaks[0])


def make_archive(path: Path, *, body: dict | None = None, reps: int = 3, seed: int = 0,
                 impact_error_s: float = 0.0, tests=tuple(HEIGHTS)) -> dict:
    """Archive with one trial per test and ``reps`` accepted repetitions at T02.

    Returns the truth: ``{"mass_frac", "freq_hz", "zeta", ..., "impact_times", "peaks"}``.
    ``impact_error_s`` is added to the screen's impact time (a biased onset detector).
    """
    body = dict(body or {})
    bil = body.pop("bilinear", None)
    rng = np.random.default_rng(seed)
    rows, trials, truth = [], [], {"impact_times": {}, "peaks": {}, **body}
    for test in tests:
        n_t = reps if test == "T02" else 1
        for i in range(n_t):
            tid = f"{test}_{i + 1:02d}"
            t0 = 0.2 + rng.uniform(0.0, 1e-3)
            p = truth_params(height=HEIGHTS[test], bilinear=bil, **body)
            t, fz, peak = synth_plate(p, t0=t0, seed=seed * 1000 + len(rows))
            rows.append({"trial_id": tid, "test": test, "drop_height_m": HEIGHTS[test],
                         "c3d": f"{tid}.c3d"})
            z = np.zeros_like(fz)
            plate = TimeSeries(t, {"Fx": z, "Fy": z, "Fz": fz, "Mx": z, "My": z, "Mz": z,
                                   "COPx": z * np.nan, "COPy": z * np.nan},
                               arc.PLATE_UNITS, 1000.0)
            trials.append((Trial(tid, plate, None, {}, {"test": test,
                                                        "drop_height_m": HEIGHTS[test],
                                                        "source": f"{tid}.c3d",
                                                        "sha256": "0" * 64}),
                           rows[-1], t0, peak, fz))
            truth["impact_times"][tid] = t0
            truth["peaks"][tid] = peak
    with arc.create(path, force=True) as f:
        s = f.create_group("session")
        s.attrs["session"] = arc.dumps({"session": {"name": "identify-test"},
                                        "dummy": {"mass_kg": DUMMY}, "plate": PLATE})
        s.attrs["provenance"] = arc.dumps({"test": True})
        s.create_group("manifest").attrs["rows"] = json.dumps(rows)
        for tr, row, t0, peak, fz in trials:
            arc.write_trial(f, tr, manifest_row=row)
            g = f["trials"][tr.trial_id]
            arc.write_dict(g.create_group("screen"), {
                "accepted": True, "verdict": "accepted", "reasons": [],
                "impact_time_s": t0 + impact_error_s, "angle_deg": 1.0,
                "tare_s": TARE_S, "tare_guard_s": TARE_GUARD_S})
            arc.write_dict(g.create_group("peaks"), {
                "F_max_poly": peak, "F_B": float(np.max(fz)), "F_max_pulse": peak})
        arc.write_stage_record(f, "screen", config={"tare_s": TARE_S,
                                                    "tare_guard_s": TARE_GUARD_S},
                               input_hash="written by tests/_identify_data.py")
        for test in tests:
            tid = f"{test}_01"
            g = f.require_group("tests").create_group(test).create_group("represent")
            g.attrs["representative"] = tid
            g.attrs["impact_time_s"] = truth["impact_times"][tid] + impact_error_s
    return truth

"""Drop-like trials with known truth, for the screen/peaks/represent tests.

The plate force comes from the **exact** solution of a coupled 2-DOF system (child
mass-spring-damper on the SDOF top plate, with gravity, tensionless contact), obtained with
matrix exponentials and a root-found separation instant: a different and more detailed
model than the pulse fit in ``pipeline.dsp.pulse`` (which neglects the plate's motion
under the child and gravity). It is then sampled at 1 kHz at an impact instant falling at
a random point between samples, with Gaussian noise, an offset and 16-bit-like
quantisation. Markers are 100 Hz with noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm
from scipy.optimize import brentq

from pipeline.trial import PLATE_UNITS, TimeSeries, Trial

G = 9.81
MARKERS = ("LFHD", "RFHD", "LSHO", "RSHO", "LASI", "RASI", "LFIN", "RFIN", "LTOE", "RTOE")


@dataclass(frozen=True)
class Truth:
    impact_time: float
    peak_plate: float
    peak_time: float
    tilt_deg: float
    limb: str | None


def _coupled(m, k, c, mp, kp, cp, v0, *, duration, h=1e-5):
    """Exact coupled response: returns fine time (from contact) and plate force."""
    # state: xc, vc, xp, vp (down positive, from the plate's static equilibrium) + const 1
    A = np.array([
        [0, 1, 0, 0, 0],
        [-k / m, -c / m, k / m, c / m, G],
        [0, 0, 0, 1, 0],
        [k / mp, c / mp, -(k + kp) / mp, -(c + cp) / mp, 0],
        [0, 0, 0, 0, 0]], float)
    Af = A.copy()  # free flight: child decoupled
    Af[1] = [0, 0, 0, 0, G]  # the child flies off under gravity; it no longer loads the plate
    Af[3] = [0, 0, -kp / mp, -cp / mp, 0]
    x0 = np.array([0.0, v0, 0.0, 0.0, 1.0])
    E = expm(A * h)
    tf = np.arange(0.0, duration, h)
    X = np.empty((tf.size, 5))
    X[0] = x0
    sep = None
    for i in range(1, tf.size):
        X[i] = E @ X[i - 1]
        fc = k * (X[i, 0] - X[i, 2]) + c * (X[i, 1] - X[i, 3])
        if fc <= 0.0:
            def fcon(s, xs=X[i - 1]):
                xx = expm(A * s) @ xs
                return k * (xx[0] - xx[2]) + c * (xx[1] - xx[3])
            s = brentq(fcon, 0.0, h, xtol=1e-14)
            xs = expm(A * s) @ X[i - 1]
            Ef = expm(Af * h)
            X[i] = expm(Af * (h - s)) @ xs
            for j in range(i + 1, tf.size):
                X[j] = Ef @ X[j - 1]
            sep = tf[i - 1] + s
            break
    Fp = kp * X[:, 2] + cp * X[:, 3]
    Fc = np.clip(k * (X[:, 0] - X[:, 2]) + c * (X[:, 1] - X[:, 3]), 0.0, None)
    if sep is not None:
        Fc[tf > sep] = 0.0
    return tf, Fp, Fc


def make_trial(trial_id: str = "T02_01", *, seed: int = 0, height: float = 0.5,
               test: str = "T02", mass: float = 0.21, freq_hz: float = 70.0,
               zeta: float = 0.25, plate_hz: float = 370.0, plate_zeta: float = 0.01,
               plate_mass: float = 15.0, noise: float = 0.3, offset: float = 0.8,
               lsb: float = 0.05, tilt_deg: float = 1.0, limb: str | None = None,
               limb_delay: float = 0.012, markers: bool = True,
               drop_markers: tuple[str, ...] = (), rate: float = 1000.0,
               pre_s: float = 0.25, post_s: float = 0.15) -> tuple[Trial, Truth]:
    """One synthetic drop; returns the Trial and its truth.

    ``limb`` names a limb marker (e.g. 'LFIN') that strikes the plate ``limb_delay`` s after
    the head, 0.22 m from the head: it shows in the markers, the force and the COP.
    """
    rng = np.random.default_rng(seed)
    v0 = np.sqrt(2 * G * height)
    k = mass * (2 * np.pi * freq_hz) ** 2
    c = 2 * zeta * np.sqrt(k * mass)
    kp = plate_mass * (2 * np.pi * plate_hz) ** 2
    cp = 2 * plate_zeta * np.sqrt(kp * plate_mass)
    dur = post_s
    tf, Fp, Fc = _coupled(mass, k, c, plate_mass, kp, cp, v0, duration=dur)
    Fl = np.zeros_like(Fp)
    Fcl = np.zeros_like(Fp)
    limb_xy = np.array([0.22, 0.0])
    if limb is not None:
        ml, fl, zl = 0.03, 60.0, 0.3
        kl = ml * (2 * np.pi * fl) ** 2
        cl = 2 * zl * np.sqrt(kl * ml)
        tfl, Fpl, Fcl_ = _coupled(ml, kl, cl, plate_mass, kp, cp, 2.0, duration=dur)
        n0 = int(round(limb_delay / 1e-5))
        Fl[n0:] = Fpl[: Fl.size - n0]
        Fcl[n0:] = Fcl_[: Fl.size - n0]
    n = int(round((pre_s + post_s) * rate))
    t = np.arange(n) / rate
    t_imp = pre_s + rng.uniform(0.0, 1.0 / rate)
    tau = t - t_imp
    Fh = np.interp(tau, tf, Fp, left=0.0, right=0.0)
    Flimb = np.interp(tau, tf, Fl, left=0.0, right=0.0)
    F = Fh + Flimb
    # COP: contact forces act where the bodies touch, the rest (the top plate's inertia,
    # its ringing) at the plate centre (0, 0)
    Ch = np.interp(tau, tf, Fc, left=0.0, right=0.0)
    Cl = np.interp(tau, tf, Fcl, left=0.0, right=0.0)
    j = int(np.argmax(Fp))
    truth_peak = float(Fp[j])
    Fz = F + offset + rng.normal(0.0, noise, n)
    Fz = np.round(Fz / lsb) * lsb
    head_xy = np.array([0.01, -0.02])
    loaded = np.abs(F) > 1.0
    Fs = np.where(loaded, F, 1.0)
    copx = np.where(loaded, (Ch * head_xy[0] + Cl * limb_xy[0]) / Fs, np.nan)
    copy = np.where(loaded, (Ch * head_xy[1] + Cl * limb_xy[1]) / Fs, np.nan)
    copx = copx + np.where(np.isfinite(copx), rng.normal(0, 5e-4, n), 0)
    copy = copy + np.where(np.isfinite(copy), rng.normal(0, 5e-4, n), 0)
    zeros = np.zeros(n)
    plate = TimeSeries(t, {"Fx": rng.normal(0, noise, n), "Fy": rng.normal(0, noise, n),
                           "Fz": Fz, "Mx": zeros, "My": zeros, "Mz": zeros,
                           "COPx": copx, "COPy": copy}, PLATE_UNITS, rate)
    mk = None
    if markers:
        tm = np.arange(int(round((pre_s + post_s) * 100))) / 100.0
        # head contact point moves down at v0 until impact, then stays (simplified rebound)
        zc = np.where(tm < t_imp, v0 * (t_imp - tm) - 0.5 * G * (t_imp - tm) ** 2, 0.0)
        th = np.radians(tilt_deg)
        axis = np.array([np.sin(th), 0.0, np.cos(th)])
        head = np.column_stack([np.full_like(tm, head_xy[0]), np.full_like(tm, head_xy[1]),
                                zc + 0.04])
        y = np.array([0.0, 0.04, 0.0])
        pelvis = head + 0.25 * axis
        sho = head + 0.10 * axis
        feet = pelvis + 0.15 * axis
        pos = {"LFHD": head + y, "RFHD": head - y, "LSHO": sho + 2 * y, "RSHO": sho - 2 * y,
               "LASI": pelvis + y, "RASI": pelvis - y, "LFIN": sho + 3 * y + 0.05 * axis,
               "RFIN": sho - 3 * y + 0.05 * axis, "LTOE": feet + y, "RTOE": feet - y}
        if limb is not None:
            # the limb swings down onto the plate at (limb_xy) by t_imp + limb_delay
            p0 = pos[limb].copy()
            t_hit = t_imp + limb_delay
            for i, ti in enumerate(tm):
                if ti >= t_imp:
                    s = min((ti - t_imp) / limb_delay, 1.0)
                    tgt = np.array([limb_xy[0], limb_xy[1], 0.008])
                    start = np.array([p0[i, 0], p0[i, 1], p0[i, 2]])
                    pos[limb][i] = start + s * (tgt - start)
            del t_hit
        data = {}
        for name, p in pos.items():
            if name in drop_markers:
                continue
            data[name] = p + rng.normal(0.0, 5e-4, p.shape)
        mk = TimeSeries(tm, data, {k_: "m" for k_ in data}, 100.0)
    info = {"test": test, "drop_height_m": height, "source": f"{trial_id}.c3d",
            "sha256": "0" * 64}
    trial = Trial(trial_id, plate, mk, {}, info)
    return trial, Truth(t_imp, truth_peak, t_imp + float(tf[j]), tilt_deg, limb)


def write_archive(path, trials, *, failed: tuple[str, ...] = (), plate_hz: float = 370.0):
    """Store trials (and failed ids) in a new archive the way ingest does."""
    import json

    from pipeline.io import archive as arc

    rows = [{"trial_id": tr.trial_id, "test": tr.info["test"],
             "drop_height_m": tr.info["drop_height_m"], "c3d": tr.info["source"]}
            for tr in trials]
    rows += [{"trial_id": f, "test": "T02", "drop_height_m": 0.5, "c3d": f"{f}.c3d"}
             for f in failed]
    session = {"session": {"name": "factory"}, "dummy": {"mass_kg": 0.35},
               "plate": {"model": "AMTI BP400600", "natural_frequency_hz": plate_hz,
                         "damping_ratio": 0.01, "top_mass_kg": 15.0}}
    with arc.create(path, force=True) as f:
        g = f.create_group("session")
        g.attrs["session"] = json.dumps(session)
        g.attrs["provenance"] = json.dumps({})
        g.create_group("manifest").attrs["rows"] = json.dumps(rows)
        for tr, row in zip(trials, rows):
            arc.write_trial(f, tr, manifest_row=row)
        for fid, row in zip(failed, rows[len(trials):]):
            arc.write_failed_trial(f, fid, reason="truncated C3D", manifest_row=row)
    return path


def make_pulse_trial(trial_id: str = "T02_01", *, rate: float, seed: int = 0,
                     duration_s: float = 0.005, amplitude: float = 400.0,
                     ringing_hz: float | None = None, ringing_zeta: float = 0.02,
                     noise: float = 0.3, offset: float = 0.8, tension: float = 0.0,
                     height: float = 0.5, test: str = "T02", pre_s: float = 0.15,
                     post_s: float = 0.06) -> tuple[Trial, Truth]:
    """A half-sine impact pulse of known peak, optionally through a ringing SDOF plate.

    Without ``ringing_hz`` the plate force is ``amplitude * sin(pi tau / duration_s)`` for
    ``0 <= tau <= duration_s``: its peak is ``amplitude`` at ``duration_s / 2`` (closed
    form). With ``ringing_hz`` the half-sine is passed through the SDOF plate
    ``(2 zeta w s + w^2) / (s^2 + 2 zeta w s + w^2)`` by scipy's ``lsim`` on a 1 us grid
    (an independent solver, not the package's Tustin filter), and the truth is that
    response's maximum. ``tension`` (N) pulls the plate below the baseline for 2 ms after
    the pulse (a point D without a plate). Sampled at ``rate`` from a random phase, with
    Gaussian noise of ``noise`` N and an offset; no markers (a plate-only trial), COP at a
    fixed point while loaded.
    """
    from scipy import signal as sps

    rng = np.random.default_rng(seed)
    h = 1e-6
    tf = np.arange(0.0, post_s, h)
    F = np.where(tf <= duration_s, amplitude * np.sin(np.pi * tf / duration_s), 0.0)
    F = F - tension * ((tf > duration_s) & (tf <= duration_s + 0.002))
    if ringing_hz is not None:
        w = 2 * np.pi * ringing_hz
        sys_ = sps.lti([2 * ringing_zeta * w, w ** 2], [1.0, 2 * ringing_zeta * w, w ** 2])
        _, F, _ = sps.lsim(sys_, F, tf)
        j = int(np.argmax(F))
        peak, t_peak = float(F[j]), float(tf[j])
    else:
        peak, t_peak = float(amplitude), duration_s / 2
    n = int(round((pre_s + post_s) * rate))
    t = np.arange(n) / rate
    t_imp = pre_s + rng.uniform(0.0, 1.0 / rate)
    Fs = np.interp(t - t_imp, tf, F, left=0.0, right=0.0)
    Fz = Fs + offset + rng.normal(0.0, noise, n)
    loaded = np.abs(Fs) > 1.0
    zeros = np.zeros(n)
    plate = TimeSeries(t, {"Fx": rng.normal(0, noise, n), "Fy": rng.normal(0, noise, n),
                           "Fz": Fz, "Mx": zeros, "My": zeros, "Mz": zeros,
                           "COPx": np.where(loaded, 0.01, np.nan),
                           "COPy": np.where(loaded, -0.02, np.nan)}, PLATE_UNITS, rate)
    info = {"test": test, "drop_height_m": height, "source": f"{trial_id}.csv",
            "sha256": "0" * 64}
    return (Trial(trial_id, plate, None, {}, info),
            Truth(t_imp, peak, t_imp + t_peak, float("nan"), None))

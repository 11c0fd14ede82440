"""A synthetic lab session like the paper's experiment (Shahabpoor & Pavic 2017, §2).

A 0.35 kg infant dummy is dropped head-first from 0.3-1.1 m (T01-T05) onto an AMTI
BP400600 force plate, recorded by a 1 kHz plate and 100 Hz motion capture. For every trial
the generator draws the dummy's parameters, posture and (sometimes) a limb strike,
integrates the continuous-time impact (:mod:`pipeline.synth.dynamics`, RK4 at 1 us), passes
the plate's forces and moments through the sensor chain (optional analog anti-alias
low-pass integrated with the system, sampling at 1 kHz with the impact at a random instant
between samples, white noise, mains hum, offsets, 16-bit quantisation over the plate's
range, clipping) and writes what a Vicon Nexus lab would have on disk: one C3D per trial
(or a plate CSV + a Nexus trajectories CSV), ``manifest.csv``, ``session.toml``, and, beside
them, ``truth.json`` (which no pipeline stage reads).

Conventions of the written files (see docs/CONTRACTS.md, "C3D as the synthetic generator
writes it"): lab z up, plate surface at z = 0, plate centre at (200, 300) mm; plate axes
x = -lab x, y = lab y, z = -lab z (CORNERS like the real Vicon file's plate 2);
FORCE_PLATFORM:ORIGIN (0, 0, +40) mm (the sensor origin 40 mm below the surface);
analog channels are the reaction force on the body and its moment about the sensor origin
in plate axes (N, N*mm), so Fz is negative under load. Recording time t = 0 s is the first
sample (first frame 1). Times in truth.json are recording times in s.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from .. import __version__
from ..errors import ConfigError
from ..progress import progress
from . import dynamics as dyn
from .effects import SAMPLE_EFFECTS, resolve

GENERATOR_VERSION = "3"
"""Bumped whenever the same seed would give different files."""

DEFAULT_TESTS: dict[str, float] = {"T01": 0.3, "T02": 0.5, "T03": 0.7, "T04": 0.9, "T05": 1.1}
DEFAULT_REPETITIONS: dict[str, int] = {"T01": 8, "T02": 50, "T03": 8, "T04": 50, "T05": 8}
SMALL_REPETITIONS: dict[str, int] = {"T01": 3, "T02": 6, "T03": 3, "T04": 6, "T05": 3}
"""The small preset for tests: 6 repetitions at T02/T04, 3 at the others (21 trials)."""

MARKERS = ("LFHD", "RFHD", "LSHO", "RSHO", "LASI", "RASI", "LFIN", "RFIN", "LTOE", "RTOE")
LIMBS = ("LFIN", "RFIN", "LTOE", "RTOE")
# Body-frame marker positions in mm: x lateral (left negative), y forward, z along the body
# from the head's contact point (top of the head) towards the feet. Mid-head and mid-ASIS
# share x = 0 and y = 40 mm, so the head-torso line is exactly the body axis and the true
# impact angle is the body's tilt.
_LOCAL_MM = {
    "LFHD": (-30.0, 40.0, 90.0), "RFHD": (30.0, 40.0, 90.0),
    "LSHO": (-60.0, 0.0, 150.0), "RSHO": (60.0, 0.0, 150.0),
    "LASI": (-35.0, 40.0, 300.0), "RASI": (35.0, 40.0, 300.0),
    "LFIN": (-75.0, 10.0, 240.0), "RFIN": (75.0, 10.0, 240.0),
    "LTOE": (-30.0, 40.0, 520.0), "RTOE": (30.0, 40.0, 520.0),
}
_HEAD_MARKERS = ("LFHD", "RFHD")
ANALOG_LABELS = ("Fx1", "Fy1", "Fz1", "Mx1", "My1", "Mz1")
ANALOG_UNITS = ("N", "N", "N", "Nmm", "Nmm", "Nmm")
# Plate frame <- lab frame: x_p = -x, y_p = y, z_p = -z (a proper rotation: 180 deg about y).
_LAB_TO_PLATE = np.diag([-1.0, 1.0, -1.0])


@dataclass(frozen=True)
class SynthConfig:
    """Every knob of the generator, with units. Defaults describe the paper's lab.

    All lengths in m, times in s, masses in kg, forces in N unless the name says otherwise.
    """

    # --- experiment
    dummy_mass_kg: float = 0.35
    """Total dummy mass (written to session.toml)."""
    g: float = 9.81
    """Gravitational acceleration, m/s^2."""
    height_sd_m: float = 0.002
    """Per-trial spread of the actual release height around the nominal drop height."""
    operators: tuple[str, ...] = ("EA", "AP")
    """Operator initials, alternating in blocks of 10 repetitions (an extra manifest column)."""
    subject_prefix: str = "Infant:"
    """Prefix of the marker labels (Nexus style ``Name:LFHD``); '' for none."""
    # --- body (head contact DOF) nominal values and per-trial spread
    head_mass_kg: float = 0.21
    """Effective mass of the head contact DOF (about 60 % of the dummy)."""
    head_frequency_hz: float = 70.0
    """Natural frequency of the head contact on a rigid ground, sqrt(k1/m)/(2 pi)."""
    head_damping_ratio: float = 0.25
    """Damping ratio of the head contact, c1 / (2 sqrt(k1 m))."""
    mass_cv: float = 0.03
    """Coefficient of variation (sd/mean) of the head mass between trials."""
    frequency_cv: float = 0.03
    """Coefficient of variation of the head frequency between trials."""
    damping_cv: float = 0.05
    """Coefficient of variation of the head damping ratio between trials."""
    # --- plate (datasheet; effects change the in-situ values)
    plate_model: str = "AMTI BP400600"
    plate_frequency_hz: float = 370.0
    plate_damping_ratio: float = 0.01
    plate_top_mass_kg: float = 15.0
    plate_size_mm: tuple[float, float] = (400.0, 600.0)
    """Plate surface size along lab x and y, mm; its corner 4 is at the lab origin."""
    origin_depth_mm: float = 40.0
    """Depth of the sensor origin below the surface (FORCE_PLATFORM:ORIGIN z), mm."""
    drop_point_sd_mm: float = 15.0
    """Spread of the head's impact point around the plate centre, mm (each axis)."""
    # --- posture
    tilted_fraction: float = 0.12
    """Fraction of trials per test tilted beyond the 5 deg acceptance angle."""
    upright_max_deg: float = 4.5
    """Upright trials have a head-torso angle below this (half-normal, sd upright_sd_deg)."""
    upright_sd_deg: float = 1.8
    tilted_range_deg: tuple[float, float] = (5.5, 15.0)
    """Tilted trials: uniform angle in this range."""
    tilt_rate_sd_deg_s: float = 3.0
    """Slow rotation of the falling dummy (sd of the angular rate), deg/s."""
    shear_coefficient: float = 0.3
    """Horizontal contact force = coefficient * tan(angle) * vertical head force."""
    # --- limb strikes
    limb_fraction: float = 0.12
    """Fraction of trials per test where a hand or foot strikes the plate after the head."""
    limb_delay_range_s: tuple[float, float] = (0.005, 0.028)
    """Delay of the limb's contact after the head's (uniform), s."""
    limb_mass_range_kg: tuple[float, float] = (0.05, 0.09)
    """Effective mass of the striking limb (arm or leg plus the share of the trunk rotating
    with it), kg; with its contact at 40 Hz this gives a 40-100 N second force rise."""
    limb_frequency_hz: float = 40.0
    limb_damping_ratio: float = 0.3
    limb_distance_range_mm: tuple[float, float] = (80.0, 150.0)
    """Horizontal distance of the limb's contact point from the head's, mm."""
    limb_weights: tuple[float, float, float, float] = (0.35, 0.35, 0.15, 0.15)
    """Probabilities of LFIN, RFIN, LTOE, RTOE being the striking limb."""
    marker_radius_mm: float = 7.0
    # --- recording
    plate_rate_hz: float = 1000.0
    mocap_rate_hz: float = 100.0
    pre_impact_s: float = 0.3
    """Nominal recording time before impact."""
    post_impact_s: float = 0.3
    """Recording time after the nominal impact instant."""
    impact_jitter_s: float = 0.02
    """The impact falls uniformly within +-jitter of pre_impact_s (so between samples)."""
    # --- sensor chain
    force_noise_n: tuple[float, float, float] = (0.15, 0.15, 0.25)
    """White noise sd of Fx, Fy, Fz, N."""
    moment_noise_nmm: tuple[float, float, float] = (30.0, 30.0, 15.0)
    """White noise sd of Mx, My, Mz, N*mm."""
    force_offset_sd_n: float = 1.0
    """Per-trial, per-channel constant offset (amplifier zero drift) sd, N."""
    moment_offset_sd_nmm: float = 100.0
    mains_hum_n: float = 0.05
    """Amplitude of a 50 Hz hum on the force channels (Fz; half on Fx, Fy), N."""
    mains_hz: float = 50.0
    force_range_n: tuple[float, float, float] = (2225.0, 2225.0, 4450.0)
    """Full scale (+-) of Fx, Fy, Fz for the 16-bit quantisation, N (assumed, not datasheet)."""
    moment_range_nmm: tuple[float, float, float] = (5.0e5, 5.0e5, 5.0e5)
    """Full scale (+-) of Mx, My, Mz, N*mm (assumed)."""
    adc_bits: int = 16
    marker_noise_mm: float = 0.5
    """White noise sd of every marker coordinate, mm."""
    # --- integration
    dt_fine_s: float = 1e-6
    """RK4 step in and around contacts (and for fine_window_s after impact)."""
    dt_coarse_s: float = 5e-5
    """RK4 step in flight, far from any contact."""
    fine_window_s: float = 0.06
    clean_window: tuple[int, int] = (-3, 40)
    """Samples around the first post-impact sample whose noise-free values go in truth.json."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and not math.isfinite(v):
                raise ConfigError(f"must be finite, got {v!r}", field=f"synth.{f.name}")
        positive = ("dummy_mass_kg", "g", "head_mass_kg", "head_frequency_hz", "plate_rate_hz",
                    "mocap_rate_hz", "plate_frequency_hz", "plate_top_mass_kg", "dt_fine_s",
                    "dt_coarse_s", "pre_impact_s", "post_impact_s")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ConfigError(f"must be > 0, got {getattr(self, name)!r}",
                                  field=f"synth.{name}")
        for name in ("tilted_fraction", "limb_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"must be in [0, 1], got {getattr(self, name)!r}",
                                  field=f"synth.{name}")
        ratio = self.plate_rate_hz / self.mocap_rate_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError("plate_rate_hz must be an integer multiple of mocap_rate_hz",
                              field="synth.plate_rate_hz")
        if self.impact_jitter_s >= self.pre_impact_s:
            raise ConfigError("impact_jitter_s must be smaller than pre_impact_s",
                              field="synth.impact_jitter_s")


def _repetitions(repetitions: Any, tests: Mapping[str, float]) -> dict[str, int]:
    if repetitions is None:
        reps = {t: DEFAULT_REPETITIONS.get(t, 8) for t in tests}
    elif isinstance(repetitions, str) and repetitions.strip().lower() == "small":
        reps = {t: SMALL_REPETITIONS.get(t, 3) for t in tests}
    elif isinstance(repetitions, Mapping):
        unknown = [t for t in repetitions if t not in tests]
        if unknown:
            raise ConfigError(f"repetitions given for unknown tests {unknown}; tests are "
                              f"{list(tests)}", field="repetitions")
        reps = {t: int(repetitions.get(t, DEFAULT_REPETITIONS.get(t, 8))) for t in tests}
    elif isinstance(repetitions, Sequence) and len(repetitions) == 2:
        main, other = (int(x) for x in repetitions)
        reps = {t: (main if t in ("T02", "T04") else other) for t in tests}
    elif isinstance(repetitions, (int, np.integer)) and not isinstance(repetitions, bool):
        reps = {t: int(repetitions) for t in tests}
    else:
        raise ConfigError(f"repetitions must be None, 'small', an int, (n_T02_T04, n_other) or "
                          f"a mapping test -> n; got {repetitions!r}", field="repetitions")
    bad = {t: n for t, n in reps.items() if n < 1}
    if bad:
        raise ConfigError(f"every test needs at least 1 repetition, got {bad}",
                          field="repetitions")
    return reps


def _tests(tests: Any) -> dict[str, float]:
    if tests is None:
        return dict(DEFAULT_TESTS)
    if isinstance(tests, Mapping):
        out = {str(k): float(v) for k, v in tests.items()}
    else:
        out = {}
        for t in tests:
            if t not in DEFAULT_TESTS:
                raise ConfigError(f"unknown test {t!r}; the paper's tests are "
                                  f"{list(DEFAULT_TESTS)} (pass a mapping name -> height_m for "
                                  "others)", field="tests")
            out[t] = DEFAULT_TESTS[t]
    if not out:
        raise ConfigError("no tests given", field="tests")
    for t, h in out.items():
        if not (0.0 < h <= 5.0):
            raise ConfigError(f"drop height of {t} must be in (0, 5] m, got {h}", field="tests")
    return out


# --------------------------------------------------------------------------- geometry
def _rotation(theta: float, phi: float, psi: float) -> np.ndarray:
    """Body -> lab rotation: face towards psi, then tilt by theta towards azimuth phi (rad)."""
    cz, sz = math.cos(psi), math.sin(psi)
    rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    a = np.array([-math.sin(phi), math.cos(phi), 0.0])
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    rt = np.eye(3) + math.sin(theta) * k + (1 - math.cos(theta)) * (k @ k)
    return rt @ rz


def _angle_deg(points: Mapping[str, np.ndarray]) -> np.ndarray:
    """Angle between vertical and the mid-head -> mid-ASIS line (deg), per row."""
    head = 0.5 * (points["LFHD"] + points["RFHD"])
    pelvis = 0.5 * (points["LASI"] + points["RASI"])
    d = pelvis - head
    return np.degrees(np.arctan2(np.hypot(d[..., 0], d[..., 1]), d[..., 2]))


# --------------------------------------------------------------------------- one trial
@dataclass
class _TrialPlan:
    trial_id: str
    test: str
    height_m: float
    repetition: int
    operator: str
    tilted: bool
    limb: str | None
    draws: dict[str, Any] = field(default_factory=dict)


def _plan(cfg: SynthConfig, tests: dict[str, float], reps: dict[str, int],
          rng: np.random.Generator) -> list[_TrialPlan]:
    """Trial list with exact tilted / limb-strike counts per test (random which ones)."""
    plans = []
    for test, h in tests.items():
        n = reps[test]
        n_tilt = int(round(cfg.tilted_fraction * n))
        n_limb = int(round(cfg.limb_fraction * n))
        tilted = np.zeros(n, bool)
        tilted[rng.permutation(n)[:n_tilt]] = True
        limb = np.zeros(n, bool)
        limb[rng.permutation(n)[:n_limb]] = True
        for r in range(n):
            which = None
            if limb[r]:
                which = LIMBS[int(rng.choice(4, p=np.asarray(cfg.limb_weights) /
                                             np.sum(cfg.limb_weights)))]
            plans.append(_TrialPlan(trial_id=f"{test}_{r + 1:02d}", test=test, height_m=h,
                                    repetition=r + 1,
                                    operator=cfg.operators[(r // 10) % len(cfg.operators)],
                                    tilted=bool(tilted[r]), limb=which))
    return plans


def _draw(plan: _TrialPlan, cfg: SynthConfig, eff: dict[str, dict[str, float]],
          rng: np.random.Generator) -> None:
    """Draw this trial's random quantities (fixed order: reproducible)."""
    d = plan.draws
    d["mass"] = cfg.head_mass_kg * (1 + cfg.mass_cv * rng.standard_normal())
    d["freq"] = cfg.head_frequency_hz * (1 + cfg.frequency_cv * rng.standard_normal())
    d["zeta"] = cfg.head_damping_ratio * (1 + cfg.damping_cv * rng.standard_normal())
    d["height"] = plan.height_m + cfg.height_sd_m * rng.standard_normal()
    iv = eff.get("impact_velocity")
    z = rng.standard_normal()
    d["vfactor"] = (iv["velocity_factor"] + iv["factor_sd"] * z) if iv else 1.0
    d["t_impact"] = cfg.pre_impact_s + rng.uniform(-cfg.impact_jitter_s, cfg.impact_jitter_s)
    if plan.tilted:
        d["theta"] = math.radians(rng.uniform(*cfg.tilted_range_deg))
    else:
        t = abs(rng.standard_normal()) * cfg.upright_sd_deg
        while t >= cfg.upright_max_deg:
            t = abs(rng.standard_normal()) * cfg.upright_sd_deg
        d["theta"] = math.radians(t)
    d["phi"] = rng.uniform(0, 2 * math.pi)
    d["psi"] = rng.uniform(0, 2 * math.pi)
    d["theta_rate"] = math.radians(cfg.tilt_rate_sd_deg_s) * rng.standard_normal()
    cx, cy = cfg.plate_size_mm[0] / 2, cfg.plate_size_mm[1] / 2
    d["head_xy_mm"] = (cx + cfg.drop_point_sd_mm * rng.standard_normal(),
                       cy + cfg.drop_point_sd_mm * rng.standard_normal())
    # limb draws are made for every trial (used only if it strikes): same stream for all
    d["limb_delay"] = rng.uniform(*cfg.limb_delay_range_s)
    d["limb_mass"] = rng.uniform(*cfg.limb_mass_range_kg)
    dist = rng.uniform(*cfg.limb_distance_range_mm)
    ang = rng.uniform(0, 2 * math.pi)
    lx = min(max(d["head_xy_mm"][0] + dist * math.cos(ang), 20.0), cfg.plate_size_mm[0] - 20)
    ly = min(max(d["head_xy_mm"][1] + dist * math.sin(ang), 20.0), cfg.plate_size_mm[1] - 20)
    d["limb_xy_mm"] = (lx, ly)
    d["noise_seed"] = int(rng.integers(0, 2**63 - 1))


def _plate_datasheet(cfg: SynthConfig, eff: dict[str, dict[str, float]]) -> dict[str, float]:
    """The plate as its datasheet (session.toml) gives it. ``plate_dynamics`` at strength
    ``s`` is a plate ``s`` times as compliant as the reference, as built and documented
    (f_n / sqrt(s), same damping ratio and top mass): how far the in-situ plate departs
    from its datasheet is ``plate_parameters``' alone."""
    pd = eff.get("plate_dynamics")
    comp = pd["compliance_factor"] if pd else 1.0
    return {"natural_frequency_hz": cfg.plate_frequency_hz / math.sqrt(comp),
            "damping_ratio": cfg.plate_damping_ratio, "top_mass_kg": cfg.plate_top_mass_kg}


def _plate_insitu(cfg: SynthConfig, eff: dict[str, dict[str, float]]) -> dict[str, Any]:
    pp = eff.get("plate_parameters")
    f = pp["natural_frequency_hz"] if pp else cfg.plate_frequency_hz
    z = pp["damping_ratio"] if pp else cfg.plate_damping_ratio
    m = pp["top_mass_kg"] if pp else cfg.plate_top_mass_kg
    pd = eff.get("plate_dynamics")
    rigid = pd is None
    comp = pd["compliance_factor"] if pd else 1.0
    w = 2 * math.pi * f
    k = m * w * w / comp if not rigid else math.inf
    c = 2 * z * m * w / math.sqrt(comp) if not rigid else math.inf
    f_eff = math.sqrt(k / m) / (2 * math.pi) if not rigid else math.inf
    out = {"rigid": rigid, "top_mass_kg": m, "natural_frequency_hz": f_eff,
           "damping_ratio": z, "stiffness_n_m": k, "damping_n_s_m": c}
    sm = eff.get("plate_second_mode")
    if sm and sm["mass_share"] > 0 and not rigid:
        m2 = sm["mass_share"] * m
        w2 = 2 * math.pi * sm["frequency_ratio"] * f_eff
        k2 = m2 * w2 * w2
        # undamped modes of [u, u + w]: (m - m2) on k, m2 joined to it by k2
        mm = np.diag([m - m2, m2])
        kk = np.array([[k + k2, -k2], [-k2, k2]])
        lam = np.sort(np.linalg.eigvals(np.linalg.solve(mm, kk)).real)
        out["second_mode"] = {"mass_kg": m2, "stiffness_n_m": k2,
                              "damping_n_s_m": 2 * sm["damping_ratio"] * m2 * w2,
                              "coupled_frequencies_hz": (np.sqrt(lam) / (2 * math.pi)).tolist()}
    return out


def _params(plan: _TrialPlan, cfg: SynthConfig, eff: dict[str, dict[str, float]],
            plate: dict[str, Any]) -> tuple[np.ndarray, dict[str, Any]]:
    d = plan.draws
    m, f, z = d["mass"], d["freq"], d["zeta"]
    w = 2 * math.pi * f
    v0 = d["vfactor"] * math.sqrt(2 * cfg.g * d["height"])
    vals: dict[str, float] = dict(m_h=m, k1=m * w * w, c1=2 * z * m * w, x_bl=1.0, v_bl=1.0,
                                  alpha_k=1.0, alpha_c=1.0, bilinear=0.0, w_frac=0.02,
                                  hc_s=0.0, hc_xref=1.0, m_t=0.0, k_n=0.0, c_n=0.0,
                                  m_f=plate["top_mass_kg"], k_f=0.0, c_f=0.0, rigid=1.0,
                                  m_l=d["limb_mass"], k_l=0.0, c_l=0.0, limb=0.0, z_l0=1.0,
                                  v_l0=0.0, filt=0.0, w_a=1.0, zeta_a=1 / math.sqrt(2),
                                  g=cfg.g, v0=v0, f_pull=0.0, m_2=0.0, k_2=0.0, c_2=0.0)
    body: dict[str, Any] = {"mass_kg": m, "frequency_hz": f, "damping_ratio": z,
                            "stiffness_n_m": vals["k1"], "damping_n_s_m": vals["c1"]}
    if not plate["rigid"]:
        vals.update(k_f=plate["stiffness_n_m"], c_f=plate["damping_n_s_m"], rigid=0.0)
    bl = eff.get("bilinear_body")
    if bl:
        # the paper's break points are fractions of each drop's maxima: scale with v0
        scale = v0 / bl["v_ref_m_s"] if bl["breaks_per_drop"] else 1.0
        x_bl, v_bl = bl["x_bl_m"] * scale, bl["v_bl_m_s"] * scale
        vals.update(bilinear=1.0, x_bl=x_bl, v_bl=v_bl, alpha_k=bl["alpha_k"],
                    alpha_c=bl["alpha_c"], w_frac=bl["switch_width"])
        body.update(x_bl_m=x_bl, v_bl_m_s=v_bl, alpha_k=bl["alpha_k"], alpha_c=bl["alpha_c"])
    hc = eff.get("tensionless_contact")
    if hc:
        vals.update(hc_s=hc["hc_strength"], hc_xref=hc["x_ref_m"])
        body.update(hc_strength=hc["hc_strength"], hc_x_ref_m=hc["x_ref_m"])
    sm = plate.get("second_mode")
    if sm:
        vals.update(m_2=sm["mass_kg"], k_2=sm["stiffness_n_m"], c_2=sm["damping_n_s_m"])
    ad = eff.get("adhesive_contact")
    if ad and ad["pull_off_force_n"] > 0:
        vals.update(f_pull=ad["pull_off_force_n"])
        body.update(pull_off_force_n=ad["pull_off_force_n"])
    tb = eff.get("two_body")
    if tb and tb["torso_mass_kg"] > 0:
        mt = tb["torso_mass_kg"]
        wn = 2 * math.pi * tb["neck_frequency_hz"]
        vals.update(m_t=mt, k_n=mt * wn * wn, c_n=2 * tb["neck_damping_ratio"] * mt * wn)
        body.update(torso_mass_kg=mt, neck_stiffness_n_m=vals["k_n"],
                    neck_damping_n_s_m=vals["c_n"])
    sb = eff.get("sensor_bandwidth")
    if sb and math.isfinite(sb["cutoff_hz"]):
        vals.update(filt=1.0, w_a=2 * math.pi * sb["cutoff_hz"])
    if plan.limb:
        ml = d["limb_mass"]
        wl = 2 * math.pi * cfg.limb_frequency_hz
        tau = d["limb_delay"]
        vals.update(limb=1.0, k_l=ml * wl * wl, c_l=2 * cfg.limb_damping_ratio * ml * wl,
                    z_l0=v0 * tau + 0.5 * cfg.g * tau * tau, v_l0=-v0)
    p = np.array([vals[n] for n in dyn.PARAM_NAMES], dtype=np.float64)
    return p, body


def _channel_basis(cfg: SynthConfig, d: dict[str, Any], theta: float, phi: float,
                   has_limb: bool) -> np.ndarray:
    """(3, 6) matrix: recorded [Fx Fy Fz Mx My Mz] (N, N*mm, plate frame, reaction on the
    body, moments about the sensor origin) per unit of [head force, limb force, plate
    inertial force] (N, vertical, pushing the plate down)."""
    cx, cy = cfg.plate_size_mm[0] / 2, cfg.plate_size_mm[1] / 2
    origin = np.array([cx, cy, -cfg.origin_depth_mm])
    mu = cfg.shear_coefficient * math.tan(theta)
    points = [np.array([*d["head_xy_mm"], 0.0]), np.array([*d["limb_xy_mm"], 0.0]),
              np.array([cx, cy, 0.0])]
    forces = [np.array([mu * math.cos(phi), mu * math.sin(phi), -1.0]),
              np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, -1.0])]
    basis = np.zeros((3, 6))
    for j in range(3):
        if j == 1 and not has_limb:
            continue
        f_lab = forces[j]
        m_lab = np.cross(points[j] - origin, f_lab)
        basis[j, :3] = -(_LAB_TO_PLATE @ f_lab)
        basis[j, 3:] = -(_LAB_TO_PLATE @ m_lab)
    return basis


def _quantise(x: np.ndarray, full_scale: float, bits: int) -> tuple[np.ndarray, float]:
    lsb = 2.0 * full_scale / 2**bits
    q = np.round(x / lsb) * lsb
    return np.clip(q, -full_scale, full_scale - lsb), lsb


def _simulate_trial(plan: _TrialPlan, cfg: SynthConfig, eff: dict[str, dict[str, float]],
                    plate: dict[str, Any]) -> dict[str, Any]:
    d = plan.draws
    p, body = _params(plan, cfg, eff, plate)
    fs = cfg.plate_rate_hz
    n = int(round((cfg.pre_impact_s + cfg.post_impact_s) * fs))
    t_imp = d["t_impact"]
    k0 = int(math.ceil(t_imp * fs - 1e-12))
    out, peaks = dyn.run(p, t0=t_imp, t_first=k0 / fs, n_samples=n - k0, fs=fs,
                         dt_fine=cfg.dt_fine_s, dt_coarse=cfg.dt_coarse_s,
                         fine_window=cfg.fine_window_s)
    o = {name: out[:, i] for i, name in enumerate(dyn.OUT_NAMES)}
    pk = dict(zip(dyn.PEAK_NAMES, peaks))
    # ----- plate channels: noise-free, then the sensor chain
    theta_imp = d["theta"]
    basis = _channel_basis(cfg, d, theta_imp, d["phi"], plan.limb is not None)
    sig = np.zeros((n, 3))
    sig[k0:, 0] = o["Fc_f"]
    sig[k0:, 1] = o["Fl_f"]
    sig[k0:, 2] = o["Fp_f"] - o["Fc_f"] - o["Fl_f"]
    clean = sig @ basis  # (n, 6) recorded, noise-free
    nrng = np.random.default_rng(d["noise_seed"])
    t = np.arange(n) / fs
    sd = np.array([*cfg.force_noise_n, *cfg.moment_noise_nmm])
    offsets = np.concatenate([cfg.force_offset_sd_n * nrng.standard_normal(3),
                              cfg.moment_offset_sd_nmm * nrng.standard_normal(3)])
    hum_phase = nrng.uniform(0, 2 * math.pi)
    hum = cfg.mains_hum_n * np.sin(2 * math.pi * cfg.mains_hz * t + hum_phase)
    noisy = clean + offsets + sd * nrng.standard_normal((n, 6))
    noisy[:, 0] += 0.5 * hum
    noisy[:, 1] += 0.5 * hum
    noisy[:, 2] += hum
    ranges = [*cfg.force_range_n, *cfg.moment_range_nmm]
    recorded = np.empty_like(noisy)
    lsbs = []
    for j in range(6):
        recorded[:, j], lsb = _quantise(noisy[:, j], ranges[j], cfg.adc_bits)
        lsbs.append(lsb)
    saturated = bool(np.any(np.abs(noisy) >= np.asarray(ranges) - np.asarray(lsbs)))
    # ----- markers
    markers, angle_at_impact = _markers(plan, cfg, o, k0, n, p)
    fz_clean = -clean[:, 2]
    a, b = cfg.clean_window
    lo, hi = max(0, k0 + a), min(n, k0 + b)
    truth = {
        "trial_id": plan.trial_id, "test": plan.test, "drop_height_m": plan.height_m,
        "repetition": plan.repetition,
        "release_height_m": d["height"],
        "impact_time_s": t_imp,
        "impact_sample_fraction": t_imp * fs - math.floor(t_imp * fs),
        "first_contact_sample": k0,
        "impact_velocity_m_s": float(p[dyn.P["v0"]]),
        "velocity_factor": d["vfactor"],
        "body": body,
        "angle_deg": math.degrees(theta_imp),
        "angle_from_markers_deg": angle_at_impact,
        "tilt_azimuth_deg": math.degrees(d["phi"]),
        "tilted": plan.tilted,
        "limb_strike": plan.limb is not None,
        "limb": plan.limb,
        "limb_time_s": (t_imp + d["limb_delay"]) if plan.limb else None,
        "limb_delay_s": d["limb_delay"] if plan.limb else None,
        "limb_mass_kg": d["limb_mass"] if plan.limb else None,
        "head_xy_m": [d["head_xy_mm"][0] / 1e3, d["head_xy_mm"][1] / 1e3],
        "limb_xy_m": ([d["limb_xy_mm"][0] / 1e3, d["limb_xy_mm"][1] / 1e3]
                      if plan.limb else None),
        "peak_plate_force_n": pk["F_p_max"],
        "peak_plate_force_time_s": pk["t_F_p_max"],
        "peak_plate_force_filtered_n": pk["Fp_f_max"],
        "peak_plate_force_filtered_time_s": pk["t_Fp_f_max"],
        "peak_child_force_n": pk["F_c_max"],
        "peak_child_force_time_s": pk["t_F_c_max"],
        "max_compression_m": pk["delta_max"],
        "contact_end_s": pk["t_separation"],
        "contact_duration_s": pk["t_separation"] - t_imp,
        "min_plate_force_after_release_n": pk["F_p_min_after"],
        "sampled_max_fz_clean_n": float(fz_clean.max()),
        "clean_fz_start_sample": lo,
        "clean_fz_n": fz_clean[lo:hi].tolist(),
        "offsets": dict(zip(ANALOG_LABELS, offsets.tolist())),
        "noise_sd": dict(zip(ANALOG_LABELS, sd.tolist())),
        "lsb": dict(zip(ANALOG_LABELS, lsbs)),
        "saturated": saturated,
    }
    return {"analog": recorded, "markers": markers, "truth": truth}


def _markers(plan: _TrialPlan, cfg: SynthConfig, o: dict[str, np.ndarray], k0: int, n: int,
             p: np.ndarray) -> tuple[dict[str, np.ndarray], float]:
    """Marker trajectories (mm, lab) at the mocap rate, with noise; and the noise-free
    head-torso angle at the impact instant (deg)."""
    d = plan.draws
    fs, fm = cfg.plate_rate_hz, cfg.mocap_rate_hz
    step = int(round(fs / fm))
    nf = n // step
    tf = np.arange(nf) / fm
    t_imp = d["t_impact"]
    v0 = p[dyn.P["v0"]]
    a_eff = v0 * v0 / (2 * d["height"])  # constant-deceleration fall reaching v0 after h
    t_fall = math.sqrt(2 * d["height"] / a_eff)
    # contact-point height (m) of head and torso at each frame
    zc = np.empty(nf)
    zt = np.empty(nf)
    zl = np.empty(nf)
    pre = tf < t_imp
    tau = np.clip(tf[pre] - (t_imp - t_fall), 0.0, None)
    # free fall measured back from the impact: z = h - a tau^2 / 2 (held still before release)
    zc[pre] = np.maximum(d["height"] - 0.5 * a_eff * tau**2, 0.0)
    zt[pre] = zc[pre]
    idx = np.arange(nf)[~pre] * step - k0
    zc[~pre] = o["z_h"][idx]
    zt[~pre] = o["z_h"][idx] + o["z_t_rel"][idx]
    if plan.limb:
        zl[pre] = zc[pre] + p[dyn.P["z_l0"]]
        zl[~pre] = o["z_l"][idx]
    theta = d["theta"] + d["theta_rate"] * (tf - t_imp)
    hx, hy = d["head_xy_mm"]
    nrng = np.random.default_rng(d["noise_seed"] + 1)
    pts: dict[str, np.ndarray] = {}
    clean_at_impact: dict[str, np.ndarray] = {}
    for name in MARKERS:
        local = np.array(_LOCAL_MM[name])
        xyz = np.empty((nf, 3))
        for i in range(nf):
            r = _rotation(theta[i], d["phi"], d["psi"])
            z0 = zc[i] if name in _HEAD_MARKERS else zt[i]
            xyz[i] = np.array([hx, hy, z0 * 1e3]) + r @ local
        clean_at_impact[name] = np.array([hx, hy, 0.0]) + _rotation(
            d["theta"], d["phi"], d["psi"]) @ local
        if name == plan.limb:
            lx, ly = d["limb_xy_mm"]
            xyz[:, 0] = lx
            xyz[:, 1] = ly
            xyz[:, 2] = zl * 1e3 + cfg.marker_radius_mm
        pts[name] = xyz + cfg.marker_noise_mm * nrng.standard_normal((nf, 3))
    return pts, float(_angle_deg(clean_at_impact))


# --------------------------------------------------------------------------- writers
def _write_c3d(path: Path, cfg: SynthConfig, trial: dict[str, Any]) -> None:
    import ezc3d

    c = ezc3d.c3d()
    labels = [cfg.subject_prefix + m for m in MARKERS]
    markers = trial["markers"]
    nf = next(iter(markers.values())).shape[0]
    pts = np.ones((4, len(MARKERS), nf))
    for j, m in enumerate(MARKERS):
        pts[:3, j, :] = markers[m].T
    c["parameters"]["POINT"]["RATE"]["value"] = [cfg.mocap_rate_hz]
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(labels)
    c["parameters"]["POINT"]["DESCRIPTIONS"]["value"] = tuple("" for _ in labels)
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    c["data"]["points"] = pts
    analog = trial["analog"]
    c["parameters"]["ANALOG"]["RATE"]["value"] = [cfg.plate_rate_hz]
    c["parameters"]["ANALOG"]["LABELS"]["value"] = ANALOG_LABELS
    axis = ("X", "Y", "Z")
    desc = tuple(f"{axis[j % 3]}-axis {'force' if j < 3 else 'moment'} component of "
                 "forceplate #1" for j in range(6))
    c["parameters"]["ANALOG"]["DESCRIPTIONS"]["value"] = desc
    c["parameters"]["ANALOG"]["UNITS"]["value"] = ANALOG_UNITS
    c["data"]["analogs"] = analog.T[None, :, :].astype(np.float64)
    sx, sy = cfg.plate_size_mm
    # Corner 1 in the plate's (+x, +y) quadrant, 2 (-x, +y), 3 (-x, -y), 4 (+x, -y);
    # with x_p = -x_lab, y_p = y_lab this is the real Vicon file's plate 2 layout.
    corners = np.array([[0.0, sy, 0.0], [sx, sy, 0.0], [sx, 0.0, 0.0], [0.0, 0.0, 0.0]]).T
    c.add_parameter("FORCE_PLATFORM", "USED", [1])
    c.add_parameter("FORCE_PLATFORM", "TYPE", [2])
    c.add_parameter("FORCE_PLATFORM", "ZERO", [1, 0])
    c.add_parameter("FORCE_PLATFORM", "CORNERS", corners[:, :, None].tolist())
    c.add_parameter("FORCE_PLATFORM", "ORIGIN", [[0.0], [0.0], [cfg.origin_depth_mm]])
    c.add_parameter("FORCE_PLATFORM", "CHANNEL", [[1], [2], [3], [4], [5], [6]])
    c.add_parameter("TRIAL", "ACTUAL_START_FIELD", [1, 0])
    c.add_parameter("TRIAL", "ACTUAL_END_FIELD", [nf, 0])
    c.add_parameter("TRIAL", "CAMERA_RATE", [cfg.mocap_rate_hz])
    if cfg.subject_prefix:
        c.add_parameter("SUBJECTS", "USED", [1])
        c.add_parameter("SUBJECTS", "USES_PREFIXES", [1])
        c.add_parameter("SUBJECTS", "NAMES", [cfg.subject_prefix.rstrip(":")])
        c.add_parameter("SUBJECTS", "MARKER_SETS", ["PlugInGait"])
    c.add_parameter("MANUFACTURER", "COMPANY", ["pipeline (synthetic)"])
    c.add_parameter("MANUFACTURER", "SOFTWARE", ["pipeline synth"])
    c.add_parameter("MANUFACTURER", "VERSION_LABEL", [f"{__version__}/gen{GENERATOR_VERSION}"])
    c.write(str(path))


def plate_csv_text(analog: np.ndarray, /, *, cfg: SynthConfig) -> str:
    """The plain plate CSV of one trial.

    Columns ``time_s,Fx_N,Fy_N,Fz_N,Mx_Nm,My_Nm,Mz_Nm``: the ground reaction force on the
    body in lab axes (z up, so Fz > 0 under load), N, and its moment about the centre of
    the plate's top surface in lab axes, N*m; time from the first sample, s. Converted
    from the recorded plate-frame channels (N, N*mm about the sensor origin).
    """
    f_plate = analog[:, :3]
    m_plate = analog[:, 3:] * 1e-3
    f_lab = f_plate @ _LAB_TO_PLATE.T  # R^T = R for this rotation
    m_lab_o = m_plate @ _LAB_TO_PLATE.T
    o_minus_c = np.array([0.0, 0.0, -cfg.origin_depth_mm * 1e-3])
    m_lab_c = m_lab_o + np.cross(o_minus_c, f_lab)
    t = np.arange(analog.shape[0]) / cfg.plate_rate_hz
    buf = io.StringIO()
    buf.write("time_s,Fx_N,Fy_N,Fz_N,Mx_Nm,My_Nm,Mz_Nm\n")
    for i in range(analog.shape[0]):
        buf.write(f"{t[i]:.4f}," + ",".join(f"{v:.6f}" for v in (*f_lab[i], *m_lab_c[i]))
                  + "\n")
    return buf.getvalue()


def mocap_csv_text(markers: Mapping[str, np.ndarray], /, *, cfg: SynthConfig) -> str:
    """Vicon Nexus "Trajectories" CSV (CRLF, mm, frames from 1, sub-frame 0).

    A plate CSV carries no plate position, so its centre of pressure is relative to the
    centre of the plate's surface; to keep markers and COP in one frame, CSV sessions put
    the lab origin at that centre (markers shifted by minus the plate centre in x, y).
    """
    names = [cfg.subject_prefix + m for m in MARKERS]
    nf = next(iter(markers.values())).shape[0]
    shift = np.array([cfg.plate_size_mm[0] / 2, cfg.plate_size_mm[1] / 2, 0.0])
    markers = {m: markers[m] - shift for m in MARKERS}
    rows = ["Trajectories", f"{cfg.mocap_rate_hz:g}",
            ",," + ",".join(f"{nm},," for nm in names).rstrip(","),
            "Frame,Sub Frame," + ",".join("X,Y,Z" for _ in names),
            ",," + ",".join("mm,mm,mm" for _ in names)]
    for i in range(nf):
        vals = ",".join(f"{v:.5f}" for m in MARKERS for v in markers[m][i])
        rows.append(f"{i + 1},0,{vals}")
    return "\r\n".join(rows) + "\r\n"


def _session_toml(name: str, notes: str, cfg: SynthConfig, datasheet: dict[str, float]
                  ) -> str:
    return (
        "[session]\n"
        f"name = {json.dumps(name)}\n"
        f"notes = {json.dumps(notes)}\n\n"
        "[dummy]\n"
        f"mass_kg = {cfg.dummy_mass_kg!r}\n\n"
        "[plate]\n"
        f"model = {json.dumps(cfg.plate_model)}\n"
        f"natural_frequency_hz = {datasheet['natural_frequency_hz']!r}\n"
        f"damping_ratio = {datasheet['damping_ratio']!r}\n"
        f"top_mass_kg = {datasheet['top_mass_kg']!r}\n"
        "surface_z_m = 0.0\n\n"
        "[mocap]\n"
        f"rate_hz = {cfg.mocap_rate_hz!r}\n"
    )


def _csv_rows(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else (None if math.isnan(v) else
                                           ("inf" if v > 0 else "-inf"))
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


# --------------------------------------------------------------------------- API
def generate(out_dir: str | os.PathLike, /, *, seed: int = 2017,
             effects: Mapping[str, Any] | None = None,
             tests: Sequence[str] | Mapping[str, float] | None = None,
             repetitions: Any = None, fmt: str = "c3d", force: bool = False,
             config: SynthConfig | None = None, name: str | None = None) -> Path:
    """Generate a synthetic lab session folder and return its path.

    Parameters
    ----------
    out_dir : the session folder to create (must not exist unless ``force``).
    seed : seed of the random draws; the same seed and arguments give byte-identical files.
    effects : ``{effect: strength | {param: value}}`` (see :mod:`pipeline.synth.effects`);
        None means the sample session's set (``SAMPLE_EFFECTS``: bilinear_body and
        plate_parameters, clear); ``{}`` means none but the plate's dynamics (the null
        case); ``{"plate_dynamics": 0}`` makes the surface rigid.
    tests : test names (subset of T01-T05) or a mapping name -> drop height in m.
    repetitions : None (50 at T02/T04, 8 elsewhere), ``"small"`` (6/3), an int for every
        test, ``(n_T02_T04, n_other)``, or a mapping test -> n.
    fmt : ``"c3d"`` (one C3D per trial) or ``"csv"`` (a plain plate CSV and a Nexus
        trajectories CSV per trial).
    force : replace an existing ``out_dir``.
    config : every other knob (:class:`SynthConfig`).
    name : the session's name in session.toml (default ``synthetic-<seed>``).

    Returns
    -------
    Path of the written session folder (``session.toml``, ``manifest.csv``, ``truth.json``,
    ``trials/``). The folder is written to a temporary sibling and renamed into place, so
    an interrupted run leaves no partial session.

    Raises
    ------
    ConfigError
        Unknown effects/parameters/tests, bad repetitions or format, or ``out_dir`` exists
        and ``force`` is False.
    """
    cfg = config if config is not None else SynthConfig()
    if fmt not in ("c3d", "csv"):
        raise ConfigError(f"format must be 'c3d' or 'csv', got {fmt!r}", field="format")
    try:
        seed = int(seed)
    except (TypeError, ValueError):
        raise ConfigError(f"seed must be an integer, got {seed!r}", field="seed") from None
    if seed < 0:
        raise ConfigError(f"seed must be >= 0, got {seed}", field="seed")
    eff = resolve(SAMPLE_EFFECTS if effects is None else effects)
    test_heights = _tests(tests)
    reps = _repetitions(repetitions, test_heights)
    out = Path(out_dir)
    if out.exists() and not force:
        raise ConfigError(f"{out} exists; pass force=True (--force) to replace it",
                          file=str(out))
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out} exists and is not a folder", file=str(out))

    rng = np.random.default_rng(seed)
    plans = _plan(cfg, test_heights, reps, rng)
    for plan in plans:
        _draw(plan, cfg, eff, rng)
    plate = _plate_insitu(cfg, eff)

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{out.name}.", dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes it private; a session is a normal folder
    try:
        (tmp / "trials").mkdir()
        manifest_rows = []
        truths = []
        for plan in progress(plans, label="synth"):
            trial = _simulate_trial(plan, cfg, eff, plate)
            truths.append(trial["truth"])
            base = f"trials/{plan.trial_id}"
            if fmt == "c3d":
                _write_c3d(tmp / f"{base}.c3d", cfg, trial)
                files = [f"{base}.c3d"]
            else:
                (tmp / f"{base}_plate.csv").write_text(plate_csv_text(trial["analog"], cfg=cfg),
                                                       encoding="utf-8")
                (tmp / f"{base}_mocap.csv").write_bytes(
                    mocap_csv_text(trial["markers"], cfg=cfg).encode("utf-8"))
                files = [f"{base}_plate.csv", f"{base}_mocap.csv"]
            manifest_rows.append([plan.trial_id, plan.test, plan.height_m, *files,
                                  plan.repetition, plan.operator])
        header = ["trial_id", "test", "drop_height_m",
                  *(["c3d"] if fmt == "c3d" else ["plate_csv", "mocap_csv"]),
                  "repetition", "operator"]
        (tmp / "manifest.csv").write_text(_csv_rows(header, manifest_rows), encoding="utf-8")
        sname = name or f"synthetic-{seed}"
        on = [k for k in eff if k != "plate_dynamics"]
        notes = (f"Synthetic session from pipeline synth (generator {GENERATOR_VERSION}), seed "
                 f"{seed}. Dummy dropped head-first; {len(plans)} trials. Ground truth in "
                 "truth.json (not read by the pipeline).")
        (tmp / "session.toml").write_text(_session_toml(sname, notes, cfg, _plate_datasheet(cfg, eff)), encoding="utf-8")
        truth = {
            "generator": "pipeline.synth", "generator_version": GENERATOR_VERSION,
            "package_version": __version__, "seed": seed, "format": fmt,
            "time_origin": "recording time: the first sample (frame 1) is t = 0 s",
            "channels_note": ("offsets, noise_sd and lsb are those of the recorded C3D "
                              "channels (plate frame, reaction on the body: Fz1 = -Fz + "
                              "offset, N; moments N*mm about the sensor origin); clean_fz_n "
                              "and the peaks are compression-positive vertical force, N"),
            "same_seed_note": ("every random draw (bodies, postures, timing, limb strikes, "
                               "noise) is made whatever the effects, so sessions with one "
                               "seed and different effects have the same trials"),
            "effects": eff, "effects_on": on, "plate_in_situ": plate,
            "plate_datasheet": _plate_datasheet(cfg, eff),
            "body_nominal": {"mass_kg": cfg.head_mass_kg,
                             "frequency_hz": cfg.head_frequency_hz,
                             "damping_ratio": cfg.head_damping_ratio,
                             "mass_cv": cfg.mass_cv, "frequency_cv": cfg.frequency_cv,
                             "damping_cv": cfg.damping_cv},
            "config": dataclasses.asdict(cfg),
            "repetitions": reps, "tests": test_heights,
            "counts": {"trials": len(plans), "tilted": sum(p.tilted for p in plans),
                       "limb_strike": sum(p.limb is not None for p in plans)},
            "trials": truths,
        }
        (tmp / "truth.json").write_text(json.dumps(_jsonable(truth), indent=1) + "\n",
                                        encoding="utf-8")
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".old-{out.name}.", dir=out.parent))
            os.replace(out, old / out.name)
            try:
                os.replace(tmp, out)
            except BaseException:
                os.replace(old / out.name, out)
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return out


def summary(session_dir: str | os.PathLike, /) -> dict[str, Any]:
    """A short summary of a generated session (from its truth.json), for the CLI."""
    p = Path(session_dir)
    t = json.loads((p / "truth.json").read_text(encoding="utf-8"))
    return {"session": str(p), "seed": t["seed"], "format": t["format"],
            "generator_version": t["generator_version"], "effects_on": t["effects_on"],
            "plate_dynamics": "plate_dynamics" in t["effects"],
            "trials": t["counts"]["trials"], "tilted": t["counts"]["tilted"],
            "limb_strike": t["counts"]["limb_strike"], "repetitions": t["repetitions"]}

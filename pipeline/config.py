"""Typed, documented defaults for every stage, and strict loading of a user's config file.

A user config is a TOML file with one table per stage (``[screen]``, ``[peaks]``, ...).
Unknown tables or keys are rejected with a "did you mean" suggestion; values are checked
against the type of the default. Units are SI unless the key's name says otherwise
(``*_deg``, ``*_hz``, ``*_pct``).

Each stage owns its section: the dataclass named ``<Stage>Config`` below. Add fields only
to your own stage's section.
"""

from __future__ import annotations

import dataclasses
import difflib
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_type_hints

from .errors import ConfigError


@dataclass(frozen=True)
class SimulateConfig:
    """Defaults of the contact-model engine (paper §3)."""

    dt: float = 1e-5
    """Integration time step in s."""
    duration: float = 0.03
    """Simulated time after first contact in s."""
    coupling: str = "monolithic"
    """'monolithic' (coupled 2-DOF Newmark) or 'staggered' (the paper's ABM, §3.2)."""
    g: float = 9.81
    """Gravitational acceleration in m/s^2."""


@dataclass(frozen=True)
class IngestConfig:
    """How raw recordings are read."""

    plate_index: int = 0
    """Which force platform of a multi-plate C3D holds the drop (0-based)."""
    saturation_run: int = 3
    """A plate channel sitting at its extreme value for this many samples is 'clipped'."""
    max_nan_run_s: float = 0.0
    """Longest NaN run allowed in the plate's vertical force, in s (0: none allowed)."""
    cop_min_fz_n: float = 2.0
    """Centre of pressure is masked (NaN) where |Fz| is below this, in N (the 0.35 kg
    dummy weighs 3.4 N, so the threshold sits below its static load and above plate noise)."""
    saturation_min_ratio: float = 50.0
    """A pinned run counts as clipping only if its distance from the channel's median is
    this many robust noise standard deviations (so quiet channels at a few LSB never do)."""
    read_timeout_s: float = 60.0
    """Longest time reading one file may take, in s. Files are parsed in an isolated worker
    process (pipeline.io.isolated); past this the worker is stopped and the trial fails
    with 'reader_timeout' (a damaged C3D can make the native parser loop)."""
    read_memory_mb: int = 4096
    """Address-space cap of that worker process, in MiB (2**20 bytes). A runaway
    allocation on a damaged file then fails the trial ('reader_out_of_memory' or
    'reader_crashed') instead of exhausting the machine. It counts virtual memory, of
    which the interpreter and libraries take a few hundred MiB: raise it for files whose
    decoded data approach it."""

    def __post_init__(self) -> None:
        t = self.read_timeout_s
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not 0 < t < float("inf"):
            raise ConfigError(f"read_timeout_s must be a positive number of seconds, got "
                              f"{self.read_timeout_s!r}", field="ingest.read_timeout_s")
        if isinstance(self.read_memory_mb, bool) or not isinstance(self.read_memory_mb, int) \
                or self.read_memory_mb <= 0:
            raise ConfigError(f"read_memory_mb must be a positive whole number of MiB, got "
                              f"{self.read_memory_mb!r}", field="ingest.read_memory_mb")


@dataclass(frozen=True)
class ScreenConfig:
    """Trial screening (paper §2)."""

    max_angle_deg: float = 5.0
    """Largest accepted angle between the head-torso line and vertical, in degrees."""
    limb_window_s: float = 0.030
    """A limb striking the plate within this time after the head impact rejects the trial."""
    limb_height_m: float = 0.02
    """A limb marker below plate surface + this height counts as touching, in m."""
    onset_k_sigma: float = 6.0
    """Onset threshold: this many baseline noise standard deviations above the baseline."""
    baseline_s: float = 0.1
    """Length of the pre-impact baseline window used to measure noise, in s."""
    tare_s: float = 0.1
    """The tare: every stage after screen subtracts the mean vertical force over this
    pre-impact stretch (ending ``tare_guard_s`` before the impact instant), in s."""
    tare_guard_s: float = 0.002
    """Gap between the end of the tare stretch and the impact instant, in s, so that
    neither the onset nor an anti-alias filter's pre-ringing leaks into the tare."""
    edge_order: int = 2
    """Order of the rising-edge polynomial back-extrapolated to the baseline (fallback onset)."""
    edge_samples: int = 3
    """Samples above the noise band used for the rising-edge fit."""
    pulse_max_rms_frac: float = 0.05
    """Use the pulse fit's t0 as impact instant if its residual RMS is below this fraction
    of the sampled peak (else the rising-edge estimate)."""
    rise_frac: float = 0.05
    """Plate limb evidence: smoothed force after D above this fraction of the head peak
    (also the load above which the COP is trusted)."""
    cop_jump_m: float = 0.05
    """Plate limb evidence: COP farther than this from the head's COP, in m."""
    limb_plate_rule: str = "both"
    """When the plate alone rejects for limb contact: 'both' (second rise and COP jump),
    'either', or 'none' (markers only). Markers touching the plate always reject. For a
    plate-only trial (see ``require_markers``) on a plate without COP channels, 'both'
    means the second rise alone, the only evidence there is."""
    require_markers: bool = True
    """A trial without motion capture is 'cannot_judge' (reason ``missing_markers``): the
    paper's screen needs the head-torso angle. False accepts such plate-only trials, with
    the reason 'angle not judged: no markers; limb contact judged from the plate alone'
    recorded, the angle NaN and limb contact judged from the plate (second rise, COP
    jump) under ``limb_plate_rule``. Trials that have motion capture but lack some
    markers are still 'cannot_judge'."""


@dataclass(frozen=True)
class PeaksConfig:
    """Impact phases A-D and the peak force estimate (paper §2, Fig. 1, Table 1)."""

    poly_order: int = 6
    """Order of the polynomial fitted to the impulse maxima (paper: 6)."""
    poly_samples: str = "all"
    """Samples fitted by the polynomial: 'all' (every sample from A's to D's, both
    included) or 'upper' (interior local minima dropped)."""
    pulse_post_s: float = 0.002
    """The pulse-model fit also uses this much signal after D (plate ringing), in s."""
    fit_plate_frequency: bool = True
    """Fit the plate frequency in the pulse model (start: session.toml's datasheet value)."""
    fit_plate_damping: bool = True
    """Fit the plate damping ratio in the pulse model (start: the datasheet value)."""
    bootstrap_n: int = 32
    """Re-samplings of the fitted pulse used for the polynomial estimate's spread."""
    seed: int = 2017
    """Seed of that parametric bootstrap."""
    agreement_k: float = 3.0
    """An estimate is flagged as not trusted (with the reason, and left out of the Table 1
    means) when it lies more than this many combined standard deviations (its own and the
    baseline noise) below the sampled maximum, or, where the samples resolve the peak,
    above it by more than the sampling can hide plus as many deviations."""
    resolved_frac: float = 0.15
    """The samples resolve the peak when twice the parabolic excess of the largest sample
    over its neighbours, ``(2 F_B - F_(B-1) - F_(B+1)) / 4``, is at most this fraction of
    F_B (for the factory's 5 ms drops: 0.11-0.13 at 2 kHz, 0.23-0.36 at 1 kHz, where the
    true peak exceeded F_B by up to 0.67 and 1.0 times that bound); only then is an
    estimate above the sampled maximum checked."""
    pulse_min_samples: int = 4
    """Fewest samples strictly between A and D for the pulse fit's peak to be trusted: the
    body pulse has 4 parameters (onset, amplitude, frequency, damping). At 100 Hz a 5 ms
    pulse has 0-1 such samples: its fitted peak is reported but flagged as not trusted."""


@dataclass(frozen=True)
class RepresentConfig:
    """Representative trial per drop height (paper §2, Fig. 2)."""

    window_s: float = 0.030
    """Length of the aligned window after impact used for averaging, in s."""
    pre_s: float = 0.005
    """Time kept before the impact instant, in s."""
    interpolation: str = "sinc"
    """How trials are resampled onto the common grid: 'sinc' (band-limited, Hann-windowed),
    'cubic' (spline) or 'linear'."""


@dataclass(frozen=True)
class IdentifyConfig:
    """Identification of the child model (paper §4, eq. 7)."""

    identification_test: str = "T02"
    """The test (drop height) whose representative trial the model is identified on
    (paper: 0.2 m); the other tests validate it."""
    window_s: float = 0.010
    """Cost window after impact start, in s (paper: the first 10 ms, 10 samples at 1 kHz)."""
    mass_range_frac: tuple[float, float] = (0.25, 1.0)
    """Child mass range as fractions of the dummy mass (session.toml [dummy] mass_kg)."""
    freq_range_hz: tuple[float, float] = (5.0, 200.0)
    """Child natural frequency range searched, in Hz."""
    zeta_range: tuple[float, float] = (0.01, 0.70)
    """Child damping ratio range searched (-)."""
    mass_step_frac: float = 0.01
    """Step of the exhaustive linear grid in child mass, as a fraction of the dummy mass."""
    freq_step_hz: float = 1.0
    """Step of the exhaustive linear grid in child natural frequency, in Hz."""
    zeta_step: float = 0.01
    """Step of the exhaustive linear grid in child damping ratio (-)."""
    x_bl_range_frac: tuple[float, float] = (0.25, 0.75)
    """Bilinear stiffness break point as fractions of the linear model's x_max."""
    v_bl_range_frac: tuple[float, float] = (0.25, 0.75)
    """Bilinear damping break point as fractions of the linear model's v_max."""
    alpha_k_range: tuple[float, float] = (0.25, 5.0)
    """Bilinear stiffness ratio range (stiffness past x_bl over k1, -)."""
    alpha_c_range: tuple[float, float] = (0.25, 5.0)
    """Bilinear damping ratio range (damping past v_bl over c1, -)."""
    dt: float = 1e-5
    """Newmark time step of the identification simulations, in s."""
    coupling: str = "staggered"
    """The paper's agent-based scheme by default; 'monolithic' also available."""
    g: float = 9.81
    """Gravitational acceleration in m/s^2 (impact velocity sqrt(2 g h))."""
    seed: int = 20170101
    """Seed of the first bilinear restart (restart i uses seed + i)."""
    bilinear_restarts: int = 4
    """Independent differential-evolution restarts on the identification trial."""
    bilinear_popsize: int = 20
    """Population per restart = popsize x 7 parameters."""
    bilinear_maxiter: int = 300
    """Largest number of differential-evolution generations per restart (the joint
    identification's, pipeline.model.predict; identify's run ``bilinear_generations``)."""
    bilinear_generations: int = 20
    """Differential-evolution generations of each identify restart (at most
    ``bilinear_maxiter``) before its polish: the basin a restart ends in is settled by
    then (sample session and benchmark), the Nelder-Mead polish does the rest."""
    bilinear_polish_starts: int = 4
    """Best distinct members of each restart's last generation polished by Nelder-Mead
    (no two within 15 % of every coordinate's range); the restart keeps the best."""
    exact_cost: bool = True
    """Evaluate eq. 7 (the fit to the data) on the exact sampler (pipeline/model/exact.py:
    the converged solution of the monolithic model, issue 16) rather than on the kernel at
    ``dt`` with ``coupling``; the histories, curves and validation keep ``coupling``."""
    fit_time_offset: bool = False
    """Also fit a shift of the impact instant in the local refinement (the reported
    parameters then come from that fit; the effect is reported either way)."""
    time_offset_bound_s: float = 0.0005
    """Bound of the fitted impact-time shift, in s (half a 1 kHz sample)."""
    repetitions: bool = True
    """Identify on every accepted repetition of the test too (spread, correlations)."""
    rep_mass_step_frac: float = 0.04
    """Coarser linear grid used per repetition (then refined locally)."""
    rep_freq_step_hz: float = 4.0
    """Frequency step of that coarser per-repetition grid, in Hz."""
    rep_zeta_step: float = 0.04
    """Damping-ratio step of that coarser per-repetition grid (-)."""
    rep_bilinear_popsize: int = 6
    """Bilinear differential-evolution population per repetition (x 7 parameters)."""
    rep_bilinear_maxiter: int = 60
    """Bilinear differential-evolution generations per repetition."""
    chunk_size: int = 65536
    """Parameter sets per unit of work (identical chunks locally and on a cluster)."""
    posterior: bool = True
    """Sample the posterior of the parameters on the identification trial (MCMC, emcee;
    pipeline.model.identification.posterior): the intervals and not-identifiable flags."""
    posterior_walkers: int = 32
    """Walkers of the ensemble sampler (even, at least twice the model's parameters)."""
    posterior_burn_in: int = 1000
    """Sampler steps discarded before the kept ones."""
    posterior_steps: int = 3000
    """Most kept sampler steps; the sampler stops earlier (checked every 250 steps) once
    the kept chain is 50 autocorrelation times long and their estimate has settled."""
    posterior_thin: int = 10
    """Every this many kept steps of each walker go into the stored samples."""
    posterior_seed: int = 20170102
    """Seed of the walkers' starting ball and of the sampler's moves."""
    posterior_level: float = 0.90
    """Probability inside each reported (equal-tailed) interval."""


@dataclass(frozen=True)
class ValidateConfig:
    """Validation on the other heights (paper §4, Figs. 5-8)."""

    window_s: float = 0.015
    """NRMSE window after impact start, in s."""
    duration_s: float = 0.030
    """Simulated time after first contact for the time histories, in s."""
    history_step_s: float = 1e-4
    """Spacing of the stored (decimated) simulated time histories, in s."""


@dataclass(frozen=True)
class DiagnoseConfig:
    """Sim-to-real gap diagnosis (``pipeline diagnose``; see pipeline/stages/diagnose.py).

    The only source of the diagnosis' settings (:func:`pipeline.model.diagnosis.settings`).
    It also uses the ``[identify]`` search ranges and ``g``, the ``[screen]`` tare and the
    plate's own sample rate."""

    baseline: str = "linear"
    """Model the gap is measured against: 'rigid', 'linear' or 'bilinear'."""
    max_effects: int = 3
    """Forward selection stops after this many effects at the latest."""
    seed: int = 7
    """Seed of the global searches and of the held-out subset draw."""
    fit_window_s: float = 0.020
    """Samples after the impact start the models are fitted on (identification trial), in s.
    Longer than identify's 10 ms so that the plate oscillation after D is in the fit."""
    eval_window_s: float = 0.025
    """Samples after the impact start the gap is measured on (every trial), in s."""
    pre_s: float = 0.003
    """Samples before the impact start included in the gap (phase 'before A'), in s."""
    ident_trials: int = 5
    """Identification data, this many trials in all, taken in turn from the identification
    test and each of ``joint_tests``: each test's representative trial first, then its
    accepted repetitions closest to the test's average (1: the identification test's
    representative only, as identify)."""
    joint_tests: list[str] = field(default_factory=lambda: ["T04"])
    """Tests identified jointly with the identification test (another drop height, as
    ``[predict] fit_tests``). One height does not pin what changes with the impact: a
    bilinear child fitted on T02 alone has equally good optima that predict the other
    heights several times worse than the truth. A listed test the session lacks (no
    accepted trial) is left out with a warning; [] fits on the identification test alone."""
    heldout_per_test: int = 8
    """Held-out trials drawn per drop height (0: all accepted ones not used to fit)."""
    dt: float = 1e-5
    """Kernel time step in s (couplings 'monolithic' and 'staggered'; with 'exact' the
    step of the break-point scales only)."""
    max_shift_s: float = 0.001
    """Largest shift of the model curve against a trial's detected impact instant when the
    gap is measured, in s (the instant is a nuisance: its detection bias depends on the
    rise of the force); 0 disables the alignment."""
    coupling: str = "exact"
    """How the fitted models are solved: 'exact' (pipeline/model/exact.py: state-transition
    steps between located contact events, Hunt-Crossley contact phases by RK4 at 10 us:
    the converged solution, no step error), or the time-stepping kernel at ``dt``:
    'monolithic' or 'staggered' (the paper's scheme, one-step lag)."""
    z: float = 3.0
    """Significance (in noise standard deviations) of a held-out shrink and of a gap."""
    min_shrink_pct: float = 5.0
    """Smallest held-out shrink worth naming an effect for, in percent."""
    confidence_resamples: int = 1000
    """Bootstrap resamples of the held-out trials (stratified by drop height, seeded by
    ``seed``) behind each named effect's confidence: the fraction of resamples in which
    it is still the round's best candidate and passes the stopping rule (no refit)."""
    popsize: int = 8
    """Differential evolution population per coordinate (issue 16: 8, was 20; with the
    exact sampler and the nested start the sample session's verdict and gaps are the same
    as with 20 x 120 x 2 restarts, at a tenth of the cost)."""
    maxiter: int = 40
    """Differential evolution generations per fit (at most; was 120)."""
    max_population: int = 64
    """Cap of the differential evolution population (popsize x coordinates)."""
    de_tol: float = 1e-3
    """Differential evolution convergence tolerance (relative spread of the population's
    costs)."""
    restarts: int = 1
    """Independent differential-evolution runs per fit (seeds ``seed``, ``seed + 1``, ...),
    each refined locally; the best is kept. With the time-stepping kernel one run could
    stall in a worse basin (a bilinear refit 12 % above a point it could reach), hence 2
    until issue 16; every run starts from the nested previous optimum."""
    jobs: int = 1
    """Worker processes fitting a round's candidates in parallel (1: in this process, whose
    kernel already uses both cores for large batches; worker start-up costs seconds; the
    result is the same, every fit is seeded)."""
    refine_maxiter: int = 150
    """Nelder-Mead iterations of the local refinement per fit (was 400)."""
    candidates: list[str] = field(default_factory=list)
    """Effects tried as candidates (empty: every registered effect)."""
    effect_modules: list[str] = field(default_factory=list)
    """Extra importable modules registering user effects (pipeline.model.effects)."""


def _steps(start: float, stop: float, step: float) -> list[float]:
    """Evenly spaced grid ``start, start+step, ..., stop`` (inclusive), as floats."""
    n = int(round((stop - start) / step))
    return [float(start + i * step) for i in range(n + 1)]


@dataclass(frozen=True)
class FloorsConfig:
    """The paper's parametric study of falls on floors (paper §5, Fig. 9).

    Six sweeps, each over the human grid (mass x frequency) and one swept parameter:
    (a, b) human damping ratio, (c, d) floor mass, (e, f) floor frequency, for the
    lightweight building floor (a, c, e) and the raised floor (b, d, f). Checked by
    :func:`pipeline.model.floors.validate`.
    """

    height_m: float = 0.5
    """Fall height in m; impact velocity sqrt(2 g h)."""
    dt: float = 2e-5
    """Integration time step in s."""
    coupling: str = "monolithic"
    """'monolithic' (coupled 2-DOF Newmark) or 'staggered' (the paper's ABM)."""
    g: float = 9.81
    """Gravitational acceleration in m/s^2."""
    human_mass_kg: list[float] = field(default_factory=lambda: [3.0] + _steps(10, 100, 10))
    """Human model masses in kg (paper: 3-100 kg, 10 kg interval; here 3, 10, 20, ..., 100)."""
    human_freq_hz: list[float] = field(default_factory=lambda: _steps(5, 100, 5))
    """Human model natural frequencies in Hz (paper: 5-100 Hz, 5 Hz interval)."""
    human_zeta: list[float] = field(default_factory=lambda: [0.05, 0.10, 0.20, 0.30])
    """Human damping ratios of sweeps (a, b) (paper: 5, 10, 20, 30 %)."""
    human_zeta_fixed: float = 0.10
    """Human damping ratio of sweeps (c)-(f) (paper: 10 %)."""
    building_floor: tuple[float, float, float] = (3500.0, 10.0, 0.01)
    """Lightweight building floor: mass kg, natural frequency Hz, damping ratio."""
    raised_floor: tuple[float, float, float] = (500.0, 20.0, 0.01)
    """Raised floor: mass kg, natural frequency Hz, damping ratio."""
    building_mass_sweep_kg: list[float] = field(default_factory=lambda: _steps(1000, 8000, 1000))
    """Sweep (c): building floor masses in kg (paper: 1000-8000 kg)."""
    raised_mass_sweep_kg: list[float] = field(default_factory=lambda: _steps(100, 1000, 100))
    """Sweep (d): raised floor masses in kg (paper: 100-1000 kg)."""
    building_freq_sweep_hz: list[float] = field(default_factory=lambda: _steps(5, 40, 5))
    """Sweep (e): building floor natural frequencies in Hz (paper: 5-40 Hz)."""
    raised_freq_sweep_hz: list[float] = field(default_factory=lambda: _steps(5, 40, 5))
    """Sweep (f): raised floor natural frequencies in Hz (paper: 5-40 Hz)."""
    window_periods: float = 1.0
    """First simulated window per case, in periods of the human's natural frequency."""
    min_window_s: float = 0.005
    """Shortest simulated window in s."""
    max_window_s: float = 2.0
    """Longest window in s; the window doubles up to this until the contact has ended."""
    chunk_size: int = 2048
    """Parameter sets per kernel call (and per dask task with --scheduler)."""
    evidence: bool = True
    """Also rerun the sweeps with the other coupling schemes / time steps below."""
    evidence_couplings: list[str] = field(default_factory=lambda: ["monolithic", "staggered"])
    """Coupling schemes of the evidence reruns."""
    evidence_dt: list[float] = field(default_factory=lambda: [1e-5, 2e-5, 1e-4, 2e-4])
    """Time steps (s) of the evidence reruns."""


@dataclass(frozen=True)
class SensitivityConfig:
    """Global sensitivity: Sobol indices (SALib) of the peak child force, the peak plate
    force and the floors IPE over the paper's parameter ranges (issue 14). Checked by
    :func:`pipeline.model.sensitivity.validate`; the numerics are
    :mod:`pipeline.model.sensitivity`, the stage ``pipeline sensitivity``."""

    n_base: int = 512
    """Base samples N of Saltelli's scheme, a power of 2. An analysis of D factors costs
    N (D + 2) simulations (first-order and total indices, no second order); the
    confidence intervals narrow as 1/sqrt(N) (512: 55,296 simulations for the sample
    session's five heights, 2.7-6 s on the project's 2-core machine depending on its
    load; 95 % half-widths up to 0.10 for the child forces and 0.14 for the IPE)."""
    seed: int = 2017
    """Seed of the scrambled Sobol' sequence and of the bootstrap of the intervals."""
    conf_level: float = 0.95
    """Level of the bootstrap confidence intervals of S1 and ST."""
    num_resamples: int = 200
    """Bootstrap resamples behind each confidence interval."""
    models: list[str] = field(default_factory=lambda: ["linear", "bilinear"])
    """Child models analysed on the plate: 'linear' (mass, frequency, damping) and/or
    'bilinear' (also x_bl, v_bl, alpha_k, alpha_c; paper §4)."""
    heights_m: list[float] = field(default_factory=list)
    """Drop heights of the child analyses, m (impact velocity sqrt(2 g h)); empty: every
    drop height of the session's manifest."""
    mass_range_frac: tuple[float, float] = (0.25, 1.0)
    """Child mass range, fractions of the dummy mass (paper §4: 25-100 %)."""
    freq_range_hz: tuple[float, float] = (5.0, 200.0)
    """Child natural frequency range (bilinear: f1 of k1), Hz (paper §4)."""
    zeta_range: tuple[float, float] = (0.01, 0.70)
    """Child damping ratio range (bilinear: of c1) (paper §4: 1-70 %)."""
    x_bl_range_frac: tuple[float, float] = (0.25, 0.75)
    """Bilinear stiffness break point, fractions of x_max (paper §4). x_max here is the
    closed-form peak compression of the same linear child on rigid ground without gravity,
    (v0/w) exp(-zeta arccos(zeta) / sqrt(1 - zeta^2)), the stand-in for the simulated
    x_max identify uses (it needs no simulation per sample)."""
    v_bl_range_frac: tuple[float, float] = (0.25, 0.75)
    """Bilinear damping break point, fractions of v_max = v0 (the largest compression rate
    of that linear child, reached at first contact) (paper §4)."""
    alpha_k_range: tuple[float, float] = (0.25, 5.0)
    """Bilinear stiffness ratio k2/k1 range (paper §4)."""
    alpha_c_range: tuple[float, float] = (0.25, 5.0)
    """Bilinear damping ratio c2/c1 range (paper §4)."""
    plate_mass_range_frac: tuple[float, float] = (0.1, 2.0)
    """Plate (top) mass range, fractions of the session's datasheet mass (15 kg: 1.5-30 kg;
    the low end covers the 1.3-3 kg effective mass a 3-7 % interaction would need)."""
    plate_freq_range_frac: tuple[float, float] = (0.4, 1.6)
    """Plate natural frequency range, fractions of the datasheet's (370 Hz: 148-592 Hz;
    in-situ mountings lower it, a stiffer rig raises it)."""
    plate_zeta_range: tuple[float, float] = (0.005, 0.05)
    """Plate damping ratio range (datasheet 1 %)."""
    ipe: bool = True
    """Also analyse the floors IPE (paper §5, eq. 10) over the human and floor ranges below."""
    ipe_height_m: float = 0.5
    """Fall height of the IPE analysis, m (paper §5: 0.5 m)."""
    human_mass_range_kg: tuple[float, float] = (3.0, 100.0)
    """Human mass range of the IPE analysis, kg (paper §5)."""
    human_freq_range_hz: tuple[float, float] = (5.0, 100.0)
    """Human natural frequency range of the IPE analysis, Hz (paper §5)."""
    human_zeta_range: tuple[float, float] = (0.05, 0.30)
    """Human damping ratio range of the IPE analysis (paper §5)."""
    floor_mass_range_kg: tuple[float, float] = (100.0, 8000.0)
    """Floor modal mass range, kg (paper §5: raised floors 100-1000, building floors
    1000-8000)."""
    floor_freq_range_hz: tuple[float, float] = (5.0, 40.0)
    """Floor natural frequency range, Hz (paper §5)."""
    floor_zeta_range: tuple[float, float] = (0.005, 0.03)
    """Floor damping ratio range (paper §5 uses 1 %; this range is around it)."""
    log_uniform: list[str] = field(default_factory=lambda: ["plate_mass_frac",
                                                            "floor_mass_kg"])
    """Factors sampled log-uniformly (uniform in log10) instead of uniformly: those whose
    range spans more than a decade and has no natural linear scale."""
    dt: float = 2e-5
    """Newmark time step of the simulations, s (at least 20 steps per period of the highest
    coupled natural frequency over the ranges, checked by the kernel)."""
    coupling: str = "monolithic"
    """'monolithic' (coupled Newmark, second order) or 'staggered' (the paper's ABM)."""
    g: float = 9.81
    """Gravitational acceleration, m/s^2."""
    window_periods: float = 1.0
    """First simulated window per sample, in periods of its lowest contact frequency."""
    min_window_s: float = 0.005
    """Shortest simulated window, s; windows are this times a power of 2."""
    max_window_s: float = 2.0
    """Longest window, s; a window doubles up to this until the contact has ended (and, on
    the plate, one plate period more has passed, so that the plate peak is in it)."""


@dataclass(frozen=True)
class PredictConfig:
    """Forensic prediction (``pipeline predict``) and its held-out proof (the ``predict``
    stage, ``/predict``); see pipeline/model/predict.py and docs/predict.md."""

    draws: int = 10000
    """Parameter draws propagated through the kernel per prediction (``--draws``)."""
    seed: int = 15
    """Seed of the parameter draws (``--seed``)."""
    dt: float = 1e-5
    """Kernel time step of the predictions, in s."""
    coupling: str = "monolithic"
    """Time stepping of the predictions: 'monolithic' (second order; its head-force
    history is rebuilt exactly) or 'staggered'."""
    duration_s: float = 0.01
    """First simulated time after contact, in s (doubled until every contact has ended)."""
    history_step_s: float = 5e-5
    """Spacing of the history bands and of the exact HIC search, in s (whole kernel steps)."""
    add_repetition_scatter: bool = True
    """With a posterior in the archive: add the repetitions' trial-to-trial scatter to the
    posterior draws (False: the posterior alone)."""
    fit_tests: list[str] = field(default_factory=lambda: ["T02", "T04"])
    """Held-out proof: the drop heights (tests) the model is identified on jointly."""
    heldout_tests: list[str] = field(default_factory=lambda: ["T01", "T03", "T05"])
    """Held-out proof: the tests predicted and compared with their measured peaks."""
    models: list[str] = field(default_factory=lambda: ["linear", "bilinear"])
    """Held-out proof: the child models checked ('linear', 'bilinear')."""
    heldout_draws: int = 4000
    """Held-out proof: parameter draws per predicted height."""
    bilinear_restarts: int = 2
    """Held-out proof: differential-evolution restarts of the joint bilinear fit (each with
    ``[identify] bilinear_popsize`` and ``bilinear_maxiter``)."""
    heldout_repetitions: int = 12
    """Held-out proof: at most this many accepted repetitions per fit test are refitted
    alone for the trial-to-trial scatter, evenly spaced in repetition order (each refit is
    a Nelder-Mead run; 0 = all)."""
    peak_estimator: str = "pulse"
    """Held-out proof: the measured peak compared, 'pulse' (the pulse-model fit, the
    continuous peak the model predicts) or 'poly' (the paper's polynomial); an untrusted
    estimate falls back to the other one if that is trusted, else the trial is left out."""
    nominal_pct: float = 90.0
    """Held-out proof: the intervals' nominal coverage, in percent (the 5-95 % interval)."""
    tolerance_pct: float = 10.0
    """Held-out proof: accepted distance of the measured coverage from nominal, in points."""

    def __post_init__(self) -> None:
        if isinstance(self.draws, bool) or not isinstance(self.draws, int) or self.draws < 2:
            raise ConfigError(f"draws must be a whole number >= 2, got {self.draws!r}",
                              field="predict.draws")
        if self.coupling not in ("monolithic", "staggered"):
            raise ConfigError(f"coupling must be 'monolithic' or 'staggered', got "
                              f"{self.coupling!r}", field="predict.coupling")
        if (isinstance(self.heldout_repetitions, bool)
                or not isinstance(self.heldout_repetitions, int)
                or self.heldout_repetitions < 0):
            raise ConfigError(f"heldout_repetitions must be a whole number >= 0, got "
                              f"{self.heldout_repetitions!r}", field="predict.heldout_repetitions")
        if self.peak_estimator not in ("pulse", "poly"):
            raise ConfigError(f"peak_estimator must be 'pulse' or 'poly', got "
                              f"{self.peak_estimator!r}", field="predict.peak_estimator")
        bad = [m for m in self.models if m not in ("linear", "bilinear")]
        if bad:
            raise ConfigError(f"unknown model(s) {bad}: expected 'linear', 'bilinear'",
                              field="predict.models")


@dataclass(frozen=True)
class ExportConfig:
    """The MCAP log of a session (``pipeline export-mcap``)."""

    markers: bool = True
    """Write one marker message per motion-capture frame."""
    trial_gap_s: float = 1.0
    """Gap in s between consecutive trials on the log's time axis (trials never overlap)."""
    sim_dt: float = 1e-5
    """Time step in s of the model simulations written for representative trials."""
    compression: str = "zstd"
    """Chunk compression: 'zstd', 'lz4' or 'none'."""


@dataclass(frozen=True)
class ReportConfig:
    """The HTML report (``pipeline report``)."""

    dpi: int = 150
    """Resolution of the PNG figures, dpi (at least 150; an SVG is written beside each)."""
    max_trials_table: int = 400
    """At most this many rows in the per-trial screening table."""

    def __post_init__(self) -> None:
        # 150 dpi is the floor for figures a reader can zoom into (reporting.plotting.MIN_DPI)
        if isinstance(self.dpi, bool) or not isinstance(self.dpi, int) or self.dpi < 150:
            raise ConfigError(f"dpi must be a whole number of at least 150, got {self.dpi!r}",
                              field="report.dpi")


@dataclass(frozen=True)
class Config:
    """All stage sections."""

    simulate: SimulateConfig = field(default_factory=SimulateConfig)
    ingest: IngestConfig = field(default_factory=IngestConfig)
    screen: ScreenConfig = field(default_factory=ScreenConfig)
    peaks: PeaksConfig = field(default_factory=PeaksConfig)
    represent: RepresentConfig = field(default_factory=RepresentConfig)
    identify: IdentifyConfig = field(default_factory=IdentifyConfig)
    validate: ValidateConfig = field(default_factory=ValidateConfig)
    diagnose: DiagnoseConfig = field(default_factory=DiagnoseConfig)
    floors: FloorsConfig = field(default_factory=FloorsConfig)
    sensitivity: SensitivityConfig = field(default_factory=SensitivityConfig)
    predict: PredictConfig = field(default_factory=PredictConfig)
    export: ExportConfig = field(default_factory=ExportConfig)
    report: ReportConfig = field(default_factory=ReportConfig)


def _suggest(name: str, options: list[str]) -> str:
    close = difflib.get_close_matches(name, options, n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else f" (known: {', '.join(sorted(options))})"


def _coerce(value: Any, typ: Any, where: str, file: str | None) -> Any:
    origin = getattr(typ, "__origin__", None)
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"expected a number, got {value!r}", file=file, field=where)
        return float(value)
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"expected an integer, got {value!r}", file=file, field=where)
        return value
    if typ is str:
        if not isinstance(value, str):
            raise ConfigError(f"expected a string, got {value!r}", file=file, field=where)
        return value
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"expected true or false, got {value!r}", file=file, field=where)
        return value
    if origin is tuple:
        args = typ.__args__
        if not isinstance(value, (list, tuple)) or len(value) != len(args):
            raise ConfigError(f"expected a list of {len(args)} values, got {value!r}",
                              file=file, field=where)
        return tuple(_coerce(v, a, where, file) for v, a in zip(value, args))
    if origin is list:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"expected a list, got {value!r}", file=file, field=where)
        return [_coerce(v, typ.__args__[0], where, file) for v in value]
    return value


def section_from_dict(cls: type, data: dict[str, Any], *, where: str = "",
                      file: str | None = None) -> Any:
    """Build a config dataclass from ``data``, rejecting unknown keys and wrong types.

    Raises
    ------
    ConfigError
        On an unknown key (with a "did you mean") or a value of the wrong type.
    """
    hints = get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    kwargs = {}
    for key, value in data.items():
        if key not in names:
            raise ConfigError(f"unknown key {key!r}{_suggest(key, names)}", file=file,
                              field=f"{where}{key}")
        kwargs[key] = _coerce(value, hints[key], f"{where}{key}", file)
    return cls(**kwargs)


def load(path: str | Path | None = None) -> Config:
    """Load the defaults, overridden by a user TOML file if given.

    Raises
    ------
    ConfigError
        If the file is missing, not TOML, or has unknown sections/keys or wrong types.
    """
    if path is None:
        return Config()
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError("config file not found", file=str(path)) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"not valid TOML: {exc}", file=str(path)) from None
    return from_dict(data, file=str(path))


def from_dict(data: dict[str, Any], *, file: str | None = None) -> Config:
    """Like :func:`load` for an already parsed mapping."""
    hints = get_type_hints(Config)
    sections = [f.name for f in dataclasses.fields(Config)]
    kwargs = {}
    for name, table in data.items():
        if name not in sections:
            raise ConfigError(f"unknown section [{name}]{_suggest(name, sections)}", file=file,
                              field=name)
        if not isinstance(table, dict):
            raise ConfigError("expected a table", file=file, field=name)
        kwargs[name] = section_from_dict(hints[name], table, where=f"{name}.", file=file)
    return Config(**kwargs)


def as_dict(section: Any) -> dict[str, Any]:
    """Plain dict of a config section (recorded in the archive with each stage)."""
    return dataclasses.asdict(section)

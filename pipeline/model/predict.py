"""Forensic prediction: what a stated fall does to the head, with prediction intervals.

Pure numerics (no I/O): the identified contact model, a cloud of parameter draws, a fall
and a surface in; medians and 5-95 % intervals of the peak head (contact) force, the peak
surface force, the contact duration, the peak head acceleration, HIC15 and HIC36, and
bands of the force and acceleration histories out (:class:`Prediction`). The held-out
proof (identify on some drop heights, predict the others, count how often the measured
peaks fall inside the intervals) is :func:`heldout`.

Parameter draws (:func:`parameter_draws`)
----------------------------------------
The intervals propagate two things through the batched kernel:

* **trial-to-trial scatter**: the identified parameters of the repetitions (every
  accepted trial of the identification test, each fitted on its own). A new drop is a new
  draw from the population they sample. In log coordinates (all coordinates are
  positive) the predictive distribution of a new trial's parameters, for ``n``
  repetitions with mean ``mu`` and covariance ``S``, is the multivariate Student t with
  ``n - 1`` degrees of freedom, centre ``mu`` and scale ``S (1 + 1/n)``: the scatter
  plus the uncertainty of the mean, with the small-sample tails (a 90 % interval from 6
  repetitions is not their range). Draws are ``mu + sqrt(1 + 1/n) D^T w / sqrt(n - 1)
  * sqrt(nu / chi2_nu)`` with ``D`` the centred log repetitions and ``w ~ N(0, I_n)``:
  exactly that distribution, without factorising ``S`` (which is singular when there are
  fewer repetitions than parameters).
* **parameter uncertainty** of the identification (issue 14's posterior, when the
  archive has one): posterior samples are resampled and the repetitions' scatter (the
  centred part of the draw above) is added to them, so a new trial's parameters carry
  both. Without a posterior the repetitions alone are used (their mean's uncertainty is
  the ``1/n`` term).

Histories from the kernel (:func:`predict`)
-------------------------------------------
The kernel (:mod:`pipeline.model.kernel`) returns the peak child (head) force, the peak
surface force and the contact duration of every draw, and the surface (sensor) force at
chosen instants. Head-force histories are not among its outputs, so they are rebuilt
from the surface force sampled at every time step: the surface's position and velocity
follow from its force ``P = k_f x_f + c_f v_f`` and the trapezoidal rule ``x_n - x_{n-1}
= h (v_n + v_{n-1}) / 2`` that Newmark's average-acceleration step obeys, an exactly
invertible linear recursion (an IIR filter of P, stable for ``c_f > 0``; scipy's
``lfilter``). The impulse the head has delivered by ``t_n`` is then the surface's
momentum plus the impulse passed to the ground, ``I_n = m_f v_f,n + sum h (P_{k-1} +
P_k) / 2``, which for the monolithic scheme equals the integrator's own impulse
``m_h (v0 + g t_n - v_h,n)`` to round-off (tests: 1e-14). On rigid ground (and with the
staggered scheme) ``I`` is the trapezoid of the contact force itself; it then differs from
the integrator's impulse by ``h / 2`` times the force jump at each bilinear branch switch
(measured <= 1e-3 of the impulse at dt = 1e-5 s). From ``I``:

* the head's velocity change ``V = I / (m_head g)`` (g s) at every history instant,
  which is all HIC needs (:func:`pipeline.model.injury.hic_from_integral`: exact search
  over every pair of history instants ``history_step_s`` apart, a multiple of the step);
* the mean head force over each history interval ``(I_{k+1} - I_k) / step`` and the
  acceleration ``F / (m_head g)`` (the accelerometer's reading: contact force per unit
  mass, in g; it excludes gravity, as a head accelerometer does).

The peak head acceleration is the kernel's peak head force over ``m_head g`` (exact on
the step grid). ``m_head`` is the given effective head mass, or each draw's identified
effective mass.

Units: SI inside (N, m, s, kg); accelerations in g where named ``*_g``.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ..config import IdentifyConfig
from ..errors import ModelError
from . import kernel
from .identification import (DE_TOL, KernelCost, MeasuredTrial, ParameterSpace, cost_for,
                             grid_search, linear_axes, make_body, make_plate,
                             population_search, refine, refine_each, relative_maxima,
                             space_of)
from .injury import HIC15_S, HIC36_S, hic_from_integral
from .surfaces import NAMED, SDOFSurface

#: The predicted quantities: name -> (unit, label).
QUANTITIES: dict[str, tuple[str, str]] = {
    "peak_head_force_n": ("N", "peak head (contact) force"),
    "peak_surface_force_n": ("N", "peak surface force"),
    "contact_duration_s": ("s", "contact duration"),
    "peak_head_accel_g": ("g", "peak head acceleration"),
    "hic15": ("", "HIC15"),
    "hic36": ("", "HIC36"),
}
#: Percentiles of the reported interval and its centre (a 90 % prediction interval).
LOW_PCT, MID_PCT, HIGH_PCT = 5.0, 50.0, 95.0
#: Surface kinds besides the named ones.
SURFACE_KINDS = ("rigid", "plate", "floor")
#: Longest simulated time when the contact has not ended, s.
MAX_DURATION_S = 1.0
#: The dummy caveat every prediction carries.
NOT_BIOFIDELIC = ("the dummy is not biofidelic: the contact model was identified on a "
                  "drop dummy (the paper's 0.35 kg scaled infant dummy, non-biofidelic "
                  "joints and tissue), so the forces, accelerations and HIC describe that "
                  "dummy's head, not a person's; human injury thresholds do not transfer")


# =========================================================================== inputs
@dataclass(frozen=True)
class Surface:
    """The impacted surface: rigid, or one SDOF mode (modal mass, stiffness, damping).

    Attributes
    ----------
    name : str
        'rigid', 'plate' (the session's), 'floor' (user numbers) or a name of
        :data:`pipeline.model.surfaces.NAMED`.
    mass_kg, stiffness_n_m, damping_n_s_m : float
        SI; NaN for rigid ground.
    source : str
        Where the numbers come from.
    """

    name: str
    mass_kg: float = math.nan
    stiffness_n_m: float = math.nan
    damping_n_s_m: float = math.nan
    source: str = ""

    @property
    def rigid(self) -> bool:
        return self.name == "rigid"

    @property
    def frequency_hz(self) -> float:
        """Undamped natural frequency, Hz (NaN for rigid ground)."""
        if self.rigid:
            return math.nan
        return math.sqrt(self.stiffness_n_m / self.mass_kg) / (2.0 * math.pi)

    @property
    def damping_ratio(self) -> float:
        """Damping ratio (NaN for rigid ground)."""
        if self.rigid:
            return math.nan
        return self.damping_n_s_m / (2.0 * math.sqrt(self.stiffness_n_m * self.mass_kg))

    def kernel_params(self) -> dict[str, float]:
        """The kernel's ``surface_*`` parameters (empty for rigid ground)."""
        if self.rigid:
            return {}
        return {"surface_mass": self.mass_kg, "surface_stiffness": self.stiffness_n_m,
                "surface_damping": self.damping_n_s_m}

    def describe(self) -> dict[str, Any]:
        """JSON-ready description (modal values too)."""
        out: dict[str, Any] = {"name": self.name, "rigid": self.rigid, "source": self.source}
        if not self.rigid:
            out.update(mass_kg=self.mass_kg, frequency_hz=self.frequency_hz,
                       damping_ratio=self.damping_ratio, stiffness_n_m=self.stiffness_n_m,
                       damping_n_s_m=self.damping_n_s_m)
        return out


def surface_choice(name: str, /, *, plate: Mapping[str, float] | None = None,
                   mass_kg: float | None = None, frequency_hz: float | None = None,
                   damping_ratio: float | None = None) -> Surface:
    """The surface called ``name``.

    Parameters
    ----------
    name : str
        'rigid'; 'plate' (needs ``plate``: the session's ``surface_mass``,
        ``surface_stiffness``, ``surface_damping``); 'floor' (needs ``mass_kg``,
        ``frequency_hz``, ``damping_ratio``); or a name of
        :data:`pipeline.model.surfaces.NAMED`.
    plate : mapping, keyword-only
    mass_kg, frequency_hz, damping_ratio : float, keyword-only
        A floor's modal mass (kg), natural frequency (Hz) and damping ratio; only with
        'floor'.

    Raises
    ------
    ModelError
        For an unknown name (with a "did you mean"), missing or invalid floor numbers,
        floor numbers given with another surface, or 'plate' without the session plate.
    """
    given = {k: v for k, v in (("surface_mass", mass_kg), ("surface_frequency", frequency_hz),
                               ("surface_damping", damping_ratio)) if v is not None}
    if name != "floor" and given:
        raise ModelError(f"--{', --'.join(k.replace('_', '-') for k in given)} describe a "
                         f"floor: use them with --surface floor, not {name!r}",
                         field="surface")
    if name == "rigid":
        return Surface("rigid", source="rigid ground (no surface dynamics)")
    if name == "plate":
        if plate is None:
            raise ModelError("the session plate is not known", field="surface")
        return Surface("plate", float(plate["surface_mass"]),
                       float(plate["surface_stiffness"]), float(plate["surface_damping"]),
                       "the session's force plate (session.toml [plate])")
    if name == "floor":
        missing = [k for k in ("surface_mass", "surface_frequency", "surface_damping")
                   if k not in given]
        if missing:
            raise ModelError("--surface floor needs " + ", ".join(
                f"--{k.replace('_', '-')}" for k in missing) + " (modal mass kg, natural "
                "frequency Hz, damping ratio)", field="surface")
        for key, v, lo_ok in (("surface_mass", mass_kg, False),
                              ("surface_frequency", frequency_hz, False),
                              ("surface_damping", damping_ratio, True)):
            if not (math.isfinite(v) and (v >= 0 if lo_ok else v > 0)):
                raise ModelError(f"--{key.replace('_', '-')} must be "
                                 f"{'>= 0' if lo_ok else 'positive'}, got {v!r}",
                                 field=key)
        s = SDOFSurface.from_modal(float(mass_kg), float(frequency_hz), float(damping_ratio))
        return Surface("floor", s.mass, s.stiffness, s.damping, "given by the user")
    if name in NAMED:
        ns = NAMED[name]
        s = ns.surface()
        return Surface(name, s.mass, s.stiffness, s.damping, ns.source)
    options = [*SURFACE_KINDS, *NAMED]
    close = difflib.get_close_matches(name, options, n=1, cutoff=0.5)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise ModelError(f"unknown surface {name!r}{hint}; known: {', '.join(options)}",
                     field="surface")


def impact_speed(*, height_m: float | None = None, speed_m_s: float | None = None,
                 g: float) -> tuple[float, float]:
    """``(speed m/s, height m)`` of a fall given by exactly one of height and speed.

    ``v = sqrt(2 g h)`` (free fall from rest, no drag); the height of a given speed is
    ``v^2 / (2 g)``.

    Raises
    ------
    ModelError
        If neither or both are given, or the value is not a positive finite number.
    """
    if (height_m is None) == (speed_m_s is None):
        raise ModelError("give the fall as exactly one of --height (m) and --speed (m/s)",
                         field="height")
    if height_m is not None:
        if not (math.isfinite(height_m) and height_m > 0):
            raise ModelError(f"the drop height must be a positive number of metres, got "
                             f"{height_m!r}", field="height")
        return math.sqrt(2.0 * g * height_m), float(height_m)
    if not (math.isfinite(speed_m_s) and speed_m_s > 0):
        raise ModelError(f"the impact speed must be a positive number of m/s, got "
                         f"{speed_m_s!r}", field="speed")
    return float(speed_m_s), speed_m_s ** 2 / (2.0 * g)


def parameter_draws(repetitions: np.ndarray, /, *, n: int, seed: int,
                    posterior: np.ndarray | None = None,
                    add_scatter: bool = True) -> np.ndarray:
    """``n`` parameter vectors of a new trial (module docstring, "Parameter draws").

    Parameters
    ----------
    repetitions : ndarray, shape (r, d)
        Identified parameters of the repetitions (search coordinates, all positive).
    n : int, keyword-only
        Draws wanted.
    seed : int, keyword-only
    posterior : ndarray, shape (p, d), optional, keyword-only
        Posterior samples of the identified parameters; resampled, with the repetitions'
        scatter added.
    add_scatter : bool, keyword-only
        With a posterior: add the repetitions' scatter (False: the posterior alone).

    Returns
    -------
    ndarray, shape (n, d)

    Raises
    ------
    ModelError
        For fewer than 2 repetitions, non-positive or non-finite values, mismatched
        widths or ``n < 1``.
    """
    reps = np.atleast_2d(np.asarray(repetitions, dtype=float))
    if int(n) < 1:
        raise ModelError(f"the number of draws must be >= 1, got {n}", field="draws")
    if reps.shape[0] < 2:
        raise ModelError(f"the repetition scatter needs at least 2 identified repetitions, "
                         f"got {reps.shape[0]}", field="repetitions")
    if not (np.all(np.isfinite(reps)) and np.all(reps > 0)):
        raise ModelError("identified repetitions must be positive and finite (they are "
                         "drawn in log coordinates)", field="repetitions")
    rng = np.random.default_rng(seed)
    logs = np.log(reps)
    r, d = logs.shape
    mu = logs.mean(axis=0)
    dev = logs - mu
    nu = r - 1
    w = rng.standard_normal((int(n), r))
    t_scale = np.sqrt(nu / rng.chisquare(nu, size=int(n)))
    scatter = math.sqrt(1.0 + 1.0 / r) * (w @ dev) / math.sqrt(nu) * t_scale[:, None]
    if posterior is None:
        return np.exp(mu + scatter)
    post = np.atleast_2d(np.asarray(posterior, dtype=float))
    if post.shape[1] != d:
        raise ModelError(f"posterior samples have {post.shape[1]} coordinates, the "
                         f"repetitions {d}", field="posterior")
    if not (np.all(np.isfinite(post)) and np.all(post > 0)):
        raise ModelError("posterior samples must be positive and finite", field="posterior")
    pick = rng.integers(0, post.shape[0], size=int(n))
    if not add_scatter:
        return post[pick].copy()
    # the repetitions' centred scatter, without the 1/n term (the posterior carries the
    # uncertainty of the identified values)
    return post[pick] * np.exp(scatter / math.sqrt(1.0 + 1.0 / r))


# =========================================================================== the result
@dataclass(frozen=True)
class Interval:
    """A median with its 5-95 % prediction interval, in ``unit``."""

    median: float
    low: float
    high: float
    unit: str
    label: str

    def as_dict(self) -> dict[str, Any]:
        return {"median": self.median, "p05": self.low, "p95": self.high,
                "unit": self.unit, "label": self.label}


@dataclass(frozen=True)
class Prediction:
    """What a fall does to the head, over the parameter draws (one object, like
    python-control's response objects: the data, its intervals and a summary).

    Attributes
    ----------
    model : str
    speed_m_s, height_m : float
        The fall.
    surface : Surface
    head_mass_kg : float or None
        The given effective head mass (None: each draw's identified mass).
    source : str
        Where the draws come from ('posterior' or 'repetitions') and how many.
    values : dict of ndarray
        Per-draw values of every :data:`QUANTITIES` name (SI; HIC dimensionless).
    t : ndarray
        History instants (midpoints of the history intervals), s from first contact.
    bands : dict of ndarray
        ``head_force_n``, ``surface_force_n``, ``head_accel_g``: shape (3, len(t)),
        rows p05, p50, p95 over the draws.
    caveats : tuple of dict
        ``{"code", "message"}`` each.
    extrapolation : bool
        The fall's speed lies outside the identified range.
    settings : dict
        dt, coupling, history step, durations, identified range.
    """

    model: str
    speed_m_s: float
    height_m: float
    surface: Surface
    head_mass_kg: float | None
    source: str
    values: dict[str, np.ndarray]
    t: np.ndarray
    bands: dict[str, np.ndarray]
    caveats: tuple[dict[str, Any], ...]
    extrapolation: bool
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def n_draws(self) -> int:
        return int(len(self.values["peak_head_force_n"]))

    def interval(self, name: str, /) -> Interval:
        """The median and 5-95 % interval of one quantity (NaN draws left out).

        Raises
        ------
        ModelError
            For an unknown quantity.
        """
        if name not in QUANTITIES:
            raise ModelError(f"unknown quantity {name!r}; known: {', '.join(QUANTITIES)}",
                             field="quantity")
        x = np.asarray(self.values.get(name, []), dtype=float)
        x = x[np.isfinite(x)]
        unit, label = QUANTITIES[name]
        if x.size == 0:
            return Interval(math.nan, math.nan, math.nan, unit, label)
        lo, mid, hi = np.percentile(x, [LOW_PCT, MID_PCT, HIGH_PCT])
        return Interval(float(mid), float(lo), float(hi), unit, label)

    @property
    def quantities(self) -> dict[str, Interval]:
        """Every quantity's :class:`Interval` (those computed)."""
        return {k: self.interval(k) for k in QUANTITIES if k in self.values}

    def summary(self) -> dict[str, Any]:
        """JSON-ready: the fall, surface, draws, intervals, caveats (no histories)."""
        return {"model": self.model, "speed_m_s": self.speed_m_s, "height_m": self.height_m,
                "surface": self.surface.describe(), "head_mass_kg": self.head_mass_kg,
                "n_draws": self.n_draws, "parameter_source": self.source,
                "interval": f"{LOW_PCT:g}-{HIGH_PCT:g} % (median p50)",
                "quantities": {k: v.as_dict() for k, v in self.quantities.items()},
                "extrapolation": self.extrapolation,
                "caveats": [dict(c) for c in self.caveats], "settings": dict(self.settings)}


# =========================================================================== the prediction
def _impulses(P: np.ndarray, surface: Surface, h: float, stride: int
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """From the surface force ``P`` (N) sampled at every step, shape (m, n_int * stride + 1):
    the head's delivered impulse ``I`` and the surface's ``int P dt`` (N s) at every
    ``stride``-th step (module docstring), and the surface's displacement (m) and
    velocity (m/s) at the last sample (zeros on rigid ground)."""
    m = P.shape[0]
    n_int = (P.shape[1] - 1) // stride
    # trapezoid over each block of `stride` steps: h (sum of the block's samples, the
    # end samples halved), then accumulated over the blocks
    inner = P[:, 0:n_int * stride:stride].copy()
    for j in range(1, stride):
        inner += P[:, j:n_int * stride:stride]
    block = h * (inner - 0.5 * P[:, :-1:stride] + 0.5 * P[:, stride::stride])
    trap = np.zeros((m, n_int + 1))
    np.cumsum(block, axis=1, out=trap[:, 1:])
    if surface.rigid:
        return trap, trap, np.zeros(m), np.zeros(m)
    k, c, mf = surface.stiffness_n_m, surface.damping_n_s_m, surface.mass_kg
    from scipy import signal  # here: its import is ~0.8 s of every stage's start

    v = signal.lfilter([2.0 / h, -2.0 / h], [k + 2.0 * c / h, k - 2.0 * c / h], P, axis=1)
    v_end = v[:, -1]
    return mf * v[:, ::stride] + trap, trap, (P[:, -1] - c * v_end) / k, v_end


def free_peak(x0: np.ndarray, v0: np.ndarray, surface: Surface, /) -> np.ndarray:
    """Largest surface force ``k x + c v`` (N) over ``t >= 0`` of the free, underdamped
    surface mode starting from ``x0`` (m), ``v0`` (m/s): after the head has left it.

    The force obeys the mode's own equation, so ``P(t) = A exp(-s t) cos(w_d t - phi)``
    with ``s = zeta w``; its maxima are where ``tan(w_d t - phi) = -s / w_d``, the first
    at or after ``t = 0`` being the largest (the envelope decays), unless ``P(0)`` is.
    """
    k, c, m = surface.stiffness_n_m, surface.damping_n_s_m, surface.mass_kg
    w = math.sqrt(k / m)
    zeta = c / (2.0 * m * w)
    sig = zeta * w
    wd = w * math.sqrt(1.0 - zeta * zeta)
    p0 = k * np.asarray(x0, float) + c * np.asarray(v0, float)
    pd0 = k * np.asarray(v0, float) - c * p0 / m
    b = (pd0 + sig * p0) / wd
    amp = np.hypot(p0, b)
    phi = np.arctan2(b, p0)
    psi = math.atan2(sig, wd)
    j = np.ceil((psi - phi) / (2.0 * math.pi))
    t_star = (2.0 * math.pi * j - psi + phi) / wd
    return np.maximum(p0, amp * np.exp(-sig * t_star) * math.cos(psi))


def _run_kernel(params: Mapping[str, np.ndarray], *, model: str, surface: Surface,
                coupling: str, dt: float, duration: float, g: float, **kw: Any) -> Any:
    return kernel.simulate_batch(params, body=model, surface="rigid" if surface.rigid
                                 else "plate", coupling=coupling, dt=dt, duration=duration,
                                 g=g, **kw)


def predict(space: ParameterSpace, draws: np.ndarray, /, *, model: str, speed_m_s: float,
            surface: Surface, head_mass_kg: float | None = None, height_m: float | None = None,
            coupling: str = "monolithic", dt: float = 1e-5, duration_s: float = 0.01,
            history_step_s: float = 5e-5, g: float = 9.81, histories: bool = True,
            identified_speeds: tuple[float, float] | None = None, source: str = "",
            caveats: Sequence[Mapping[str, Any]] = (), chunk: int = 2048) -> Prediction:
    """Propagate parameter draws through the batched kernel for one fall.

    Parameters
    ----------
    space : ParameterSpace
        Maps the draws' search coordinates to SI (the identification's space: dummy mass,
        and for the bilinear body ``x_max``, ``v_max``).
    draws : ndarray, shape (n, d)
        Parameter draws in ``space``'s coordinates (:func:`parameter_draws`).
    model : {'linear', 'bilinear'}, keyword-only
    speed_m_s : float, keyword-only
        Impact speed, m/s.
    surface : Surface, keyword-only
    head_mass_kg : float, keyword-only
        Effective head mass for accelerations, kg (default: each draw's model mass).
    height_m : float, keyword-only
        The drop height the speed came from (reported only).
    coupling : str, keyword-only
        'monolithic' (default: second order, the exact impulse reconstruction) or
        'staggered'.
    dt, duration_s : float, keyword-only
        Kernel step and first simulated time, s (doubled, up to :data:`MAX_DURATION_S`,
        until every draw's contact has ended).
    history_step_s : float, keyword-only
        Spacing of the history bands and of the HIC search, s (rounded to whole steps).
    g : float, keyword-only
        m/s^2.
    histories : bool, keyword-only
        Also rebuild the histories, HIC and bands (False: the kernel's peaks and
        durations only, for the held-out check).
    identified_speeds : (lo, hi), keyword-only
        Range of impact speeds the model was identified and checked on, m/s; a speed
        outside is flagged as extrapolation.
    source : str, keyword-only
        Where the draws come from (reported).
    caveats : sequence of dict, keyword-only
        Further caveats to carry (e.g. the measurement's CFC class, from the stage).
    chunk : int, keyword-only
        Draws per history pass (memory: chunk x contact steps floats).

    Returns
    -------
    Prediction

    Raises
    ------
    ModelError
        For invalid draws, masses, speeds or steps (and as the kernel).
    """
    draws = np.atleast_2d(np.asarray(draws, dtype=float))
    if draws.shape[0] < 1 or not np.all(np.isfinite(draws)):
        raise ModelError("parameter draws must be a non-empty finite (n, d) array",
                         field="draws")
    if not (math.isfinite(speed_m_s) and speed_m_s > 0):
        raise ModelError(f"the impact speed must be positive, got {speed_m_s!r}",
                         field="speed")
    if head_mass_kg is not None and not (math.isfinite(head_mass_kg) and head_mass_kg > 0):
        raise ModelError(f"the head mass must be a positive number of kg, got "
                         f"{head_mass_kg!r}", field="head_mass")
    if not surface.rigid and not surface.damping_ratio < 1.0:
        raise ModelError(f"the surface mode must be underdamped (damping ratio < 1), got "
                         f"{surface.damping_ratio:.3g}", field="surface_damping")
    h = float(dt)
    stride = max(1, int(round(history_step_s / h)))
    step = stride * h
    n = draws.shape[0]
    params = dict(space.to_kernel(draws))
    params["impact_velocity"] = np.full(n, float(speed_m_s))
    params.update(surface.kernel_params())
    # pass 1: peaks and durations of every draw, long enough for every contact to end;
    # only the draws still in contact are run again with the doubled time (a soft,
    # heavily damped child can rest on the surface for a second: rerunning every draw
    # for it cost 30 s of a 34 s prediction)
    duration = float(duration_s)
    res = _run_kernel(params, model=model, surface=surface, coupling=coupling, dt=h,
                      duration=duration, g=g)
    fields = ("peak_child_force", "peak_plate_force", "t_peak_child", "t_peak_plate",
              "contact_duration")
    merged = {k: np.array(getattr(res, k), dtype=float) for k in fields}
    todo = np.isnan(merged["contact_duration"])
    while todo.any() and duration < MAX_DURATION_S:
        duration = min(2.0 * duration, MAX_DURATION_S)
        sub = {k: (v[todo] if np.ndim(v) else v) for k, v in params.items()}
        again = _run_kernel(sub, model=model, surface=surface, coupling=coupling, dt=h,
                            duration=duration, g=g)
        for k in fields:
            merged[k][todo] = getattr(again, k)
        todo[todo] = np.isnan(again.contact_duration)
    res = dataclasses.replace(res, **merged)
    mass = np.asarray(params["mass"], dtype=float)
    m_head = mass if head_mass_kg is None else np.full(n, float(head_mass_kg))
    values = {"peak_head_force_n": res.peak_child_force,
              "peak_surface_force_n": res.peak_plate_force,
              "contact_duration_s": res.contact_duration,
              "peak_head_accel_g": res.peak_child_force / (m_head * g)}
    t_mid = np.zeros(0)
    bands: dict[str, np.ndarray] = {}
    if histories or not surface.rigid:
        # pass 2: the surface force at every step up to the last contact end (chunks)
        ends = res.contact_duration[np.isfinite(res.contact_duration)]
        t_end = min(duration, (float(ends.max()) if ends.size else duration) + 2 * step)
        n_int = max(2, int(math.ceil(t_end / step)))
        st = np.arange(n_int * stride + 1) * h
        dur_hist = st[-1] + 2 * h  # the samples end there; nothing later is used
        head = np.empty((n, n_int))
        surf = np.empty((n, n_int))
        vel = np.empty((n, n_int + 1))
        later = np.empty(n)
        for lo in range(0, n, int(chunk)):
            hi = min(lo + int(chunk), n)
            sub = {k: (v[lo:hi] if np.ndim(v) else v) for k, v in params.items()}
            b = _run_kernel(sub, model=model, surface=surface, coupling=coupling, dt=h,
                            duration=dur_hist, g=g, sample_times=st, return_samples=True)
            imp, ptrap, x_end, v_end = _impulses(b.samples, surface, h, stride)
            later[lo:hi] = (b.samples[:, -1] if surface.rigid
                            else free_peak(x_end, v_end, surface))
            head[lo:hi] = np.diff(imp, axis=1) / step
            surf[lo:hi] = np.diff(ptrap, axis=1) / step
            vel[lo:hi] = imp / (m_head[lo:hi, None] * g)
        # a floor's force peaks after the head has left: its free vibration from t_end on
        values["peak_surface_force_n"] = np.maximum(res.peak_plate_force, later)
    if histories:
        hics = hic_from_integral(vel, dt=step, windows_s=(HIC15_S, HIC36_S))
        values["hic15"] = np.asarray(hics[HIC15_S].value)
        values["hic36"] = np.asarray(hics[HIC36_S].value)
        t_mid = (np.arange(n_int) + 0.5) * step
        pct = [LOW_PCT, MID_PCT, HIGH_PCT]
        # time-major copies: each instant's draws are contiguous for the partition
        bands = {"head_force_n": np.percentile(np.ascontiguousarray(head.T), pct, axis=1),
                 "surface_force_n": np.percentile(np.ascontiguousarray(surf.T), pct, axis=1),
                 "head_accel_g": np.percentile(np.ascontiguousarray(
                     (head / (m_head[:, None] * g)).T), pct, axis=1)}
    notes = [{"code": "not_biofidelic", "message": NOT_BIOFIDELIC}]
    extrapolation = False
    if identified_speeds is not None:
        lo_v, hi_v = (float(x) for x in identified_speeds)
        tol = 1e-9 * max(1.0, hi_v)
        extrapolation = bool(speed_m_s < lo_v - tol or speed_m_s > hi_v + tol)
        if extrapolation:
            notes.append({"code": "extrapolation", "message": (
                f"extrapolation: the impact speed {speed_m_s:.3g} m/s (drop height "
                f"{speed_m_s ** 2 / (2 * g):.3g} m) is outside the identified range "
                f"{lo_v:.3g}-{hi_v:.3g} m/s (heights {lo_v ** 2 / (2 * g):.3g}-"
                f"{hi_v ** 2 / (2 * g):.3g} m): the model has not been checked there")})
    if not surface.rigid and surface.name != "plate":
        notes.append({"code": "surface", "message": (
            "the contact law was identified on the force plate's top; a floor's covering "
            "changes the local contact stiffness and damping, and the floor is reduced to "
            "one mode (its modal mass, frequency and damping)")})
    if head_mass_kg is None:
        notes.append({"code": "head_mass", "message": (
            f"accelerations and HIC use each draw's identified effective mass (median "
            f"{float(np.median(mass)):.3g} kg) as the head mass: give the effective head "
            "mass for a head's accelerations")})
    if np.any(np.isnan(res.contact_duration)):
        notes.append({"code": "contact_not_ended", "message": (
            f"{int(np.sum(np.isnan(res.contact_duration)))} of {n} draws were still in "
            f"contact after {duration:g} s; their durations are left out")})
    notes += [dict(c) for c in caveats]
    settings = {"dt_s": h, "coupling": coupling, "simulated_s": duration,
                "history_step_s": step, "hic_windows_s": [HIC15_S, HIC36_S],
                "identified_speeds_m_s": list(identified_speeds) if identified_speeds
                else None}
    return Prediction(model, float(speed_m_s),
                      float(height_m if height_m is not None else speed_m_s ** 2 / (2 * g)),
                      surface, None if head_mass_kg is None else float(head_mass_kg), source,
                      values, t_mid, bands, tuple(notes), extrapolation, settings)


# =========================================================================== held-out proof
@dataclass(frozen=True)
class JointCost:
    """Eq. 7 summed over several trials (one :class:`KernelCost` each): the RSS, N^2."""

    costs: tuple[KernelCost, ...]

    def __call__(self, params: Mapping[str, np.ndarray], /) -> np.ndarray:
        total = np.zeros(1)
        for c in self.costs:
            total = total + np.asarray(c(params), dtype=float)
        return total


def _scalar(cost: Callable[[Mapping[str, np.ndarray]], np.ndarray],
            space: ParameterSpace) -> Callable[[np.ndarray], float]:
    return lambda x: float(cost(space.to_kernel(np.asarray(x)[None, :]))[0])


def joint_linear(fit: Sequence[MeasuredTrial], /, *, surface: Mapping[str, float],
                 dummy_mass: float, config: IdentifyConfig) -> dict[str, Any]:
    """The linear model identified jointly on the ``fit`` trials (the first step of
    :func:`identify_joint` for either model; computed once, it serves both).

    Returns
    -------
    dict
        ``space`` (the linear ParameterSpace), ``x`` (optimum, search coordinates),
        ``cost`` (N^2), ``x_max`` (m), ``v_max`` (m/s): the linear model's relative
        maxima at the lowest fit height.

    Raises
    ------
    ModelError
        If there is no fit trial.
    """
    if not fit:
        raise ModelError("the joint identification needs at least one fit trial",
                         field="fit_tests")
    c = config
    costs = tuple(cost_for(t, body="linear", surface=surface, config=c) for t in fit)
    lin_space = space_of(c, "linear", dummy_mass=dummy_mass)
    grid = grid_search(lin_space, linear_axes(c, coarse=True), JointCost(costs),
                       chunk=c.chunk_size)
    lin = refine(lin_space, grid.best_x, _scalar(JointCost(costs), lin_space))
    low = min(fit, key=lambda t: t.drop_height)
    si = {k: float(v[0]) for k, v in lin_space.to_kernel(lin.x[None, :]).items()}
    x_max, v_max, _ = relative_maxima(make_body("linear", si), make_plate(surface),
                                      impact_velocity=math.sqrt(2 * c.g * low.drop_height),
                                      dt=c.dt, coupling=c.coupling, duration=0.03, g=c.g)
    return {"space": lin_space, "x": np.asarray(lin.x, float), "cost": float(lin.cost),
            "x_max": float(x_max), "v_max": float(v_max)}


def identify_joint(fit: Sequence[MeasuredTrial], repetitions: Sequence[MeasuredTrial], /, *,
                   model: str, surface: Mapping[str, float], dummy_mass: float,
                   config: IdentifyConfig, restarts: int,
                   linear: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Identify ``model`` on several drop heights at once, then every repetition alone.

    Composes the identification's own numerics (:mod:`pipeline.model.identification`):
    the joint cost is eq. 7 summed over the ``fit`` trials (one representative per
    height, each at its own impact speed). Linear: the repetitions' coarse grid
    (``[identify] rep_*_step``) and a Nelder-Mead refinement. Bilinear: the break-point
    ranges from the identified linear model at the lowest fit height (as identify does at
    its one height: the break is then reached at every fit height), ``restarts``
    differential-evolution runs (``[identify] bilinear_popsize``, ``bilinear_maxiter``,
    seeds ``seed``, ``seed + 1``, ...; the first seeded with the linear optimum), each
    polished, the best kept. Each repetition is then refined alone from the joint optimum
    (its own eq. 7): their spread is the trial-to-trial scatter. ``linear`` is
    :func:`joint_linear`'s result for the same trials, surface, mass and config when it has
    been computed already (else it is computed here).

    Returns
    -------
    dict
        ``model``, ``names``, ``x`` (joint optimum, search coordinates), ``cost`` (N^2),
        ``x_max`` (m), ``v_max`` (m/s), ``space`` (the ParameterSpace),
        ``repetitions``: ``trials``, ``x`` (r, d), ``cost``.

    Raises
    ------
    ModelError
        For an unknown model, no fit trial or fewer than 2 repetitions.
    """
    if model not in ("linear", "bilinear"):
        raise ModelError(f"unknown model {model!r}: expected 'linear' or 'bilinear'",
                         field="model")
    if not fit:
        raise ModelError("the joint identification needs at least one fit trial",
                         field="fit_tests")
    if len(repetitions) < 2:
        raise ModelError(f"the trial-to-trial scatter needs at least 2 repetitions of the "
                         f"fit heights, got {len(repetitions)}", field="repetitions")
    c = config
    lin = linear if linear is not None else joint_linear(fit, surface=surface,
                                                         dummy_mass=dummy_mass, config=c)
    lin_space, x_max, v_max = lin["space"], lin["x_max"], lin["v_max"]
    if model == "linear":
        space, x, cost = lin_space, lin["x"], lin["cost"]
    else:
        space = space_of(c, "bilinear", dummy_mass=dummy_mass, x_max=x_max, v_max=v_max)
        bcosts = JointCost(tuple(cost_for(t, body="bilinear", surface=surface, config=c)
                                 for t in fit))
        nested = (*map(float, lin["x"]), 0.5, 0.5, 1.0, 1.0)
        best = None
        for i in range(int(restarts)):
            run = population_search(space, bcosts, seeds=[c.seed + i],
                                    popsize=c.bilinear_popsize, maxiter=c.bilinear_maxiter,
                                    tol=DE_TOL, init_points=[nested] if i == 0 else ())[0]
            pol = refine(space, run["x"], _scalar(bcosts, space))
            if best is None or pol.cost < best.cost:
                best = pol
        x, cost = best.x, best.cost
    done = refine_each(space, [x] * len(repetitions),
                       [cost_for(t, body=model, surface=surface, config=c) for t in repetitions])
    reps_x, reps_cost = [r.x for r in done], [r.cost for r in done]
    return {"model": model, "names": list(space.names), "x": np.asarray(x, float),
            "cost": float(cost), "x_max": float(x_max), "v_max": float(v_max),
            "space": space, "repetitions": {"trials": [t.trial_id for t in repetitions],
                                            "x": np.asarray(reps_x, float),
                                            "cost": np.asarray(reps_cost, float)}}


@dataclass(frozen=True)
class Observed:
    """A measured peak to check: trial, test, drop height (m), peak (N), its estimator."""

    trial_id: str
    test: str
    drop_height_m: float
    peak_n: float
    estimator: str


def _verdict(errors: np.ndarray, half: np.ndarray, coverage: float, nominal: float,
             tolerance: float) -> dict[str, Any]:
    """Pass/fail of a coverage and, on failure, which cause the numbers point to."""
    ok = bool(abs(coverage - nominal) <= tolerance + 1e-9)
    bias = float(np.mean(errors)) if errors.size else math.nan  # prediction - measurement
    mean_half = float(np.mean(half)) if half.size else math.nan
    spread = float(np.std(errors, ddof=1)) if errors.size > 1 else math.nan
    out = {"ok": ok, "coverage_pct": coverage, "nominal_pct": nominal,
           "tolerance_pct": tolerance, "bias_n": bias, "mean_half_width_n": mean_half,
           "error_sd_n": spread, "predicted_sd_n": mean_half / 1.6449 if half.size else math.nan}
    if ok:
        out["why"] = "within tolerance"
    elif coverage < nominal and abs(bias) > mean_half:
        out["why"] = (f"model inadequacy: the medians miss the measured peaks by "
                      f"{bias:+.3g} N on average (prediction - measurement), more than the "
                      f"intervals' mean half-width {mean_half:.3g} N: a systematic miss, "
                      f"not scatter")
    elif coverage < nominal:
        out["why"] = (f"underestimated uncertainty: the mean error {bias:+.3g} N is within "
                      f"the mean half-width {mean_half:.3g} N, but the errors scatter "
                      f"(sd {spread:.3g} N) more than the intervals allow "
                      f"(sd {mean_half / 1.6449:.3g} N)")
    else:
        out["why"] = "overestimated uncertainty: the intervals are wider than the scatter"
    return out


def heldout(joint: Mapping[str, Any], observed: Sequence[Observed], /, *,
            surface: Surface, n_draws: int, seed: int, dt: float, coupling: str,
            g: float, fit_heights: Sequence[float], nominal_pct: float = 90.0,
            tolerance_pct: float = 10.0) -> dict[str, Any]:
    """How often measured peaks fall inside the 90 % prediction intervals.

    Parameters
    ----------
    joint : mapping
        :func:`identify_joint`'s result (its ``space``, ``model`` and repetitions).
    observed : sequence of Observed
        Measured peak plate forces of the trials to check.
    surface : Surface, keyword-only
        The session plate (the measured quantity is its force).
    n_draws, seed, dt, coupling, g : keyword-only
        As :func:`parameter_draws` and :func:`predict`.
    fit_heights : sequence of float, keyword-only
        The identification's drop heights, m (their range is the identified range).
    nominal_pct, tolerance_pct : float, keyword-only
        The interval's nominal coverage and the accepted distance from it, %.

    Returns
    -------
    dict
        ``rows`` (per trial: measured, median, p05, p95, inside, error N and %),
        ``tests`` (per test: height, interval, coverage, mean error), ``coverage_pct``,
        ``mean_error_pct`` (signed), ``mean_abs_error_pct``, ``verdict``
        (:func:`_verdict`), ``n``.

    Raises
    ------
    ModelError
        If nothing is observed, and as :func:`parameter_draws` / :func:`predict`.
    """
    if not observed:
        raise ModelError("no measured peak to check the predictions against",
                         field="heldout_tests")
    space = joint["space"]
    draws = parameter_draws(joint["repetitions"]["x"], n=n_draws, seed=seed)
    speeds = sorted(math.sqrt(2 * g * h) for h in fit_heights)
    rows, tests = [], {}
    for h in sorted({o.drop_height_m for o in observed}):
        pr = predict(space, draws, model=joint["model"], speed_m_s=math.sqrt(2 * g * h),
                     surface=surface, coupling=coupling, dt=dt, g=g, histories=False,
                     identified_speeds=(speeds[0], speeds[-1]), height_m=h)
        iv = pr.interval("peak_surface_force_n")
        for o in (o for o in observed if o.drop_height_m == h):
            err = iv.median - o.peak_n
            rows.append({"trial": o.trial_id, "test": o.test, "drop_height_m": h,
                         "measured_n": o.peak_n, "estimator": o.estimator,
                         "median_n": iv.median, "p05_n": iv.low, "p95_n": iv.high,
                         "inside": bool(iv.low <= o.peak_n <= iv.high), "error_n": err,
                         "error_pct": 100.0 * err / o.peak_n,
                         "extrapolation": pr.extrapolation})
            tests.setdefault(o.test, {"test": o.test, "drop_height_m": h,
                                      "median_n": iv.median, "p05_n": iv.low,
                                      "p95_n": iv.high, "extrapolation": pr.extrapolation})
    for t, d in tests.items():
        sel = [r for r in rows if r["test"] == t]
        d["n"] = len(sel)
        d["coverage_pct"] = 100.0 * float(np.mean([r["inside"] for r in sel]))
        d["mean_error_pct"] = float(np.mean([r["error_pct"] for r in sel]))
        d["measured_mean_n"] = float(np.mean([r["measured_n"] for r in sel]))
    inside = np.array([r["inside"] for r in rows])
    cov = 100.0 * float(np.mean(inside))
    errs = np.array([r["error_n"] for r in rows])
    half = np.array([(r["p95_n"] - r["p05_n"]) / 2 for r in rows])
    pct = np.array([r["error_pct"] for r in rows])
    return {"n": len(rows), "rows": rows, "tests": list(tests.values()), "coverage_pct": cov,
            "mean_error_pct": float(np.mean(pct)), "mean_abs_error_pct":
            float(np.mean(np.abs(pct))), "n_draws": int(n_draws),
            "verdict": _verdict(errs, half, cov, nominal_pct, tolerance_pct)}

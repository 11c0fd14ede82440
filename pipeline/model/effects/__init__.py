"""Named candidate effects for the sim-to-real gap diagnosis, and their registry.

An *effect* is an augmentation of the contact model (paper §3) that the baseline leaves
out: a part of the model (an SDOF plate, a bilinear body, a second body DOF, a low-pass in
the sensor chain, a Hunt-Crossley contact) or a parameter the baseline takes as given (the
plate's datasheet values, the impact speed sqrt(2gh)). Each effect has its own extra
parameters with bounds and is expressed purely as flags and parameters of the one batched
kernel (:func:`pipeline.model.kernel.simulate_batch`), so adding an effect never needs a
new kernel.

Writing an effect (one module)
------------------------------
Put a module in this package (or anywhere importable, then list it in the ``[diagnose]
effect_modules`` config key), subclass :class:`Effect` and decorate it with
:func:`register`::

    from pipeline.model.effects import Effect, EffectParam, register

    @register
    class Preload(Effect):
        name = "preload"
        description = "a constant force offset after contact"
        def parameters(self, ctx):
            return (EffectParam("offset_N", -5.0, 5.0, 0.0, "N", "force offset"),)
        def apply(self, params, values, ctx):
            ...  # return a new kernel parameter mapping

The modules of this package are imported on first use of :func:`registry`.

The model being fitted
----------------------
A :class:`ModelSpec` is an ordered tuple of effect names on top of the *base*: a linear
child (mass fraction of the dummy, natural frequency, damping ratio; paper §4 ranges) on
rigid ground, hit at sqrt(2gh), ideal sensor, Kelvin-Voigt contact. The three baselines of
``pipeline diagnose --baseline`` are specs too: ``rigid`` = base, ``linear`` = base +
``plate_dynamics``, ``bilinear`` = base + ``plate_dynamics`` + ``bilinear_body``.
"""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar, Iterable, Mapping

import numpy as np

from ...config import IdentifyConfig
from ...errors import ConfigError, ModelError

# --------------------------------------------------------------------------- context


@dataclass(frozen=True)
class ModelContext:
    """Facts of a session the effects need (SI units).

    Attributes
    ----------
    dummy_mass : float
        Dummy mass in kg (session.toml ``[dummy] mass_kg``).
    plate_mass, plate_freq_hz, plate_zeta : float
        Datasheet top-plate mass (kg), natural frequency (Hz) and damping ratio.
    g : float
        Gravitational acceleration, m/s^2.
    dt : float
        Kernel time step, s.
    x_max, v_max : float
        Peak relative displacement (m) and velocity (m/s) of the current model on the
        identification trial: the scale of the bilinear break points (paper §4 quotes
        x_bl and v_bl as fractions of them). NaN until known.
    """

    dummy_mass: float
    plate_mass: float
    plate_freq_hz: float
    plate_zeta: float
    g: float = 9.81
    x_max: float = float("nan")
    v_max: float = float("nan")
    dt: float = 1e-5
    """The kernel's time step in s (effects whose parameters must respect it, e.g. a
    filter cutoff below the step's Nyquist frequency)."""
    speed_ratio: float = float("nan")
    """Measured impact speed / sqrt(2gh) from the head markers (mean over trials; NaN
    without markers): a direct measurement that constrains ``impact_velocity``."""
    speed_ratio_sem: float = float("nan")
    """Standard error of ``speed_ratio`` (-)."""
    speed_ratio_detected: bool = False
    """True if the markers show a significant deviation of ``speed_ratio`` from 1
    (:func:`pipeline.model.diagnosis.kinematic_evidence`)."""
    z: float = 3.0
    """Significance (in standard errors) of the diagnosis: the half-width of measurement
    constraints is ``z * sem``."""
    search: IdentifyConfig = field(default_factory=IdentifyConfig)
    """The ``[identify]`` section whose search ranges the models use (child mass
    fraction, frequency, damping ratio; bilinear break points and ratios), so that the
    diagnosis searches the same space as identify."""

    def with_scales(self, *, x_max: float, v_max: float) -> "ModelContext":
        return replace(self, x_max=float(x_max), v_max=float(v_max))

    def with_kinematics(self, kin: Mapping[str, Any], /, *, z: float) -> "ModelContext":
        """A new context carrying the marker evidence ``kin`` (the dict of
        :func:`pipeline.model.diagnosis.kinematic_evidence`); no estimate leaves it NaN.

        Raises
        ------
        ModelError
            If ``z`` is not positive or the standard error is negative.
        """
        if not (np.isfinite(z) and z > 0):
            raise ModelError(f"z must be positive, got {z!r}", field="z")
        r, sem = kin.get("speed_ratio"), kin.get("sem")
        ok = r is not None and sem is not None and np.isfinite(r) and np.isfinite(sem)
        if ok and sem < 0:
            raise ModelError(f"speed-ratio standard error must be >= 0, got {sem!r}",
                             field="kinematics.sem")
        return replace(self, speed_ratio=float(r) if ok else float("nan"),
                       speed_ratio_sem=float(sem) if ok else float("nan"),
                       speed_ratio_detected=bool(ok and kin.get("detected")), z=float(z))


@dataclass(frozen=True)
class EffectParam:
    """One extra parameter of an effect.

    Attributes
    ----------
    name : str
        Coordinate name, unique within the model (units in the name where not SI).
    lo, hi : float
        Search bounds.
    neutral : float
        The value at which the effect (nearly) reduces to the model without it: the warm
        start of the refit, so the augmented fit starts where the previous model ended.
    unit : str
    doc : str
    limits : (bool, bool)
        Whether ``lo`` / ``hi`` is a limit of the quantity itself (a damping share of 0 or
        1, a torso no heavier than the dummy, an interval the markers measured), not only
        of the search: a fit at such a bound is a value, at a search bound it may lie
        beyond (:func:`pipeline.model.diagnosis.bound_warnings`).
    """

    name: str
    lo: float
    hi: float
    neutral: float
    unit: str = "-"
    doc: str = ""
    limits: tuple[bool, bool] = (False, False)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.lo) and np.isfinite(self.hi) and self.lo < self.hi):
            raise ModelError(f"bounds must satisfy lo < hi, got ({self.lo}, {self.hi})",
                             field=self.name)
        if not (self.lo <= self.neutral <= self.hi):
            raise ModelError(f"neutral value {self.neutral} outside [{self.lo}, {self.hi}]",
                             field=self.name)


KernelParams = dict[str, np.ndarray]


class Effect:
    """Base class of a named effect (subclass, set ``name``, decorate with :func:`register`).

    Class attributes
    ----------------
    name : str
        Registry key.
    description : str
        One line for reports.
    requires : tuple of str
        Effects that must already be in the model (``plate_parameters`` needs the plate).
    flags : mapping
        Keyword flags of ``simulate_batch`` this effect sets (e.g. ``{"sensor": True}``).
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    requires: ClassVar[tuple[str, ...]] = ()
    flags: ClassVar[Mapping[str, Any]] = {}

    def parameters(self, ctx: ModelContext, /) -> tuple[EffectParam, ...]:
        """The effect's extra parameters and bounds (may depend on the session)."""
        return ()

    def apply(self, params: Mapping[str, np.ndarray], values: Mapping[str, np.ndarray],
              ctx: ModelContext, /) -> KernelParams:
        """Return new kernel parameters with this effect's ``values`` (arrays, one per set).

        ``params`` holds the kernel parameters built so far (base body, impact velocity,
        earlier effects); it must not be modified.
        """
        return dict(params)

    def measured(self, ctx: ModelContext, /) -> dict[str, Any] | None:
        """Direct-measurement basis of the effect, or None (the default).

        An effect that the session's measurements establish on their own (not through
        the force gap, e.g. the impact speed seen by the markers) returns a dict with at
        least ``basis`` (the measurement, e.g. ``"kinematics"``); the forward selection
        then adds it ahead of the gap-based candidates of its round.
        """
        return None

    def derived(self, values: Mapping[str, float], ctx: ModelContext, /) -> dict[str, float]:
        """Physical quantities derived from fitted ``values`` (for reports); default none."""
        return {}

    def lag(self, values: Mapping[str, np.ndarray], ctx: ModelContext, /) -> np.ndarray:
        """Delay (s, one per set) the effect gives the measured force; default 0.

        The fits' nuisance time shift (the detected impact instant's bias) is offset by
        it, so that the shift and the effect's own parameters stay uncoupled: a lag the
        shift had to follow makes a narrow diagonal valley a population search misses.
        """
        return np.zeros(np.shape(next(iter(values.values()), 0.0)))

    def applicable(self, effects: tuple[str, ...], /) -> str | None:
        """None if the effect can be added to a model that has ``effects``, else why not."""
        if self.name in effects:
            return "already in the model"
        missing = [r for r in self.requires if r not in effects]
        if missing:
            return f"needs {', '.join(missing)} first"
        for other in effects:
            clash = _conflict(self.flags, get(other).flags)
            if clash:
                return f"conflicts with {other} ({clash})"
        return None


def _conflict(a: Mapping[str, Any], b: Mapping[str, Any]) -> str | None:
    for k in set(a) & set(b):
        if a[k] != b[k]:
            return f"{k}={a[k]!r} vs {b[k]!r}"
    return None


# --------------------------------------------------------------------------- registry
_REGISTRY: dict[str, Effect] = {}
_DISCOVERED = False


def register(cls: type[Effect]) -> type[Effect]:
    """Class decorator: add an :class:`Effect` subclass to the registry under its ``name``.

    Raises
    ------
    ModelError
        If the name is empty or already taken by a different class.
    """
    if not (isinstance(cls, type) and issubclass(cls, Effect)):
        raise ModelError(f"{cls!r} is not an Effect subclass", field="effect")
    name = cls.name
    if not name or not name.isidentifier():
        raise ModelError(f"effect name must be an identifier, got {name!r}", field="name")
    old = _REGISTRY.get(name)
    if old is not None and type(old).__qualname__ != cls.__qualname__:
        raise ModelError(f"effect {name!r} is already registered by {type(old).__module__}",
                         field="name")
    _REGISTRY[name] = cls()
    return cls


def _discover() -> None:
    global _DISCOVERED
    if _DISCOVERED:
        return
    _DISCOVERED = True
    for mod in pkgutil.iter_modules(__path__):
        if not mod.name.startswith("_"):
            importlib.import_module(f"{__name__}.{mod.name}")


def load_modules(modules: Iterable[str], /) -> None:
    """Import user effect modules (dotted names) so that they register themselves.

    Raises
    ------
    ConfigError
        If a module cannot be imported.
    """
    for m in modules:
        try:
            importlib.import_module(m)
        except ImportError as exc:
            raise ConfigError(f"cannot import effect module {m!r}: {exc}",
                              field="diagnose.effect_modules") from None


def registry() -> dict[str, Effect]:
    """All registered effects by name (built-in ones first, in their canonical order)."""
    _discover()
    order = [n for n in BUILTIN if n in _REGISTRY] + sorted(set(_REGISTRY) - set(BUILTIN))
    return {n: _REGISTRY[n] for n in order}


def names() -> list[str]:
    return list(registry())


def get(name: str, /) -> Effect:
    """The effect called ``name``.

    Raises
    ------
    ConfigError
        If no effect has that name (with a "did you mean").
    """
    reg = registry()
    if name not in reg:
        import difflib

        close = difflib.get_close_matches(name, list(reg), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else f" (known: {', '.join(reg)})"
        raise ConfigError(f"unknown effect {name!r}{hint}", field="effect")
    return reg[name]


BUILTIN = ("plate_dynamics", "bilinear_body", "plate_parameters", "sensor_bandwidth",
           "impact_velocity", "two_body", "tensionless_contact")
"""The named effects of the issue, in their canonical (report) order."""

BASELINES = {"rigid": (), "linear": ("plate_dynamics",),
             "bilinear": ("plate_dynamics", "bilinear_body")}
"""The baselines of ``pipeline diagnose --baseline`` as effect tuples on the base model."""


# --------------------------------------------------------------------------- model spec
@dataclass(frozen=True)
class Coordinate:
    """One search coordinate of a model: its bounds, neutral value and owner."""

    name: str
    lo: float
    hi: float
    neutral: float
    unit: str
    owner: str  # "base" or an effect name


def _coordinate(name: str, bounds: tuple[float, float], neutral: float,
                unit: str) -> Coordinate:
    """A base coordinate in ``bounds``; its neutral value clipped into them."""
    lo, hi = float(bounds[0]), float(bounds[1])
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise ModelError(f"range must satisfy lo < hi, got ({lo}, {hi})", field=name)
    return Coordinate(name, lo, hi, float(np.clip(neutral, lo, hi)), unit, "base")


def search_param(name: str, bounds: tuple[float, float], neutral: float, unit: str,
                 doc: str) -> EffectParam:
    """An :class:`EffectParam` over a configured range, its neutral value clipped into it."""
    lo, hi = float(bounds[0]), float(bounds[1])
    return EffectParam(name, lo, hi, float(np.clip(neutral, lo, hi)) if lo < hi else neutral,
                       unit, doc)


@dataclass(frozen=True)
class ModelSpec:
    """The base model plus an ordered tuple of effects.

    Search coordinates: ``mass_frac`` (fraction of the dummy mass), ``freq_hz``, ``zeta``
    of the child, within the context's ``[identify]`` ranges (``ctx.search``), then each
    effect's parameters in order.
    """

    effects: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        seen: tuple[str, ...] = ()
        for e in self.effects:
            why = get(e).applicable(seen)
            if why:
                raise ModelError(f"cannot add effect {e!r}: {why}", field="effects")
            seen += (e,)

    @classmethod
    def baseline(cls, name: str, /) -> "ModelSpec":
        """The spec of a named baseline (``rigid``, ``linear``, ``bilinear``).

        Raises
        ------
        ConfigError
            On an unknown baseline name.
        """
        if name not in BASELINES:
            raise ConfigError(f"unknown baseline {name!r} (known: {', '.join(BASELINES)})",
                              field="baseline")
        return cls(BASELINES[name])

    def plus(self, effect: str, /) -> "ModelSpec":
        return replace(self, effects=self.effects + (effect,))

    def flags(self) -> dict[str, Any]:
        """Keyword flags of ``simulate_batch`` for this model."""
        out: dict[str, Any] = {"body": "linear", "surface": "rigid",
                               "contact": "kelvin_voigt", "two_body": False, "sensor": False}
        for e in self.effects:
            out.update(get(e).flags)
        return out

    def coordinates(self, ctx: ModelContext, /) -> tuple[Coordinate, ...]:
        sr = ctx.search
        base = (_coordinate("mass_frac", sr.mass_range_frac, 0.6, "-"),
                _coordinate("freq_hz", sr.freq_range_hz, 70.0, "Hz"),
                _coordinate("zeta", sr.zeta_range, 0.25, "-"))
        extra = tuple(Coordinate(p.name, p.lo, p.hi, p.neutral, p.unit, e)
                      for e in self.effects for p in get(e).parameters(ctx))
        names_ = [c.name for c in base + extra]
        if len(set(names_)) != len(names_):
            raise ModelError(f"duplicate coordinate names in {names_}", field="effects")
        return base + extra

    def columns(self, ctx: ModelContext, /) -> tuple[int, tuple[tuple[Effect, tuple[str, ...]], ...]]:
        """The layout of this model's coordinates in ``ctx``, for :meth:`kernel_params`
        and :meth:`lag` (``columns=``).

        A caller that evaluates the same model many times
        (:class:`pipeline.model.diagnosis.Simulator`) builds it once. It belongs to this
        spec and this ``ctx``. The effects' names are checked where it is used; the
        context cannot be.

        Returns
        -------
        n : int
            The number of coordinates (3 base ones, then the effects').
        parts : tuple of (Effect, tuple of str)
            Per effect in order, the effect and the names of its columns.
        """
        coords = self.coordinates(ctx)  # refuses duplicate coordinate names
        return len(coords), tuple((get(e), tuple(c.name for c in coords[3:] if c.owner == e))
                                  for e in self.effects)

    def kernel_params(self, x: np.ndarray, /, *, ctx: ModelContext,
                      impact_velocity: float | np.ndarray,
                      columns: tuple | None = None) -> KernelParams:
        """Map coordinates ``x`` (shape (n, d)) to the kernel's SI parameter arrays.

        ``impact_velocity`` (m/s) is the nominal sqrt(2gh) of the trial; the
        ``impact_velocity`` effect scales it. ``columns``: :meth:`columns` of ``ctx``,
        if already built.

        Raises
        ------
        ModelError
            If ``x`` has the wrong number of columns.
        """
        x, parts = self._split(x, ctx, columns)
        n = x.shape[0]
        mass = x[:, 0] * ctx.dummy_mass
        omega = 2.0 * np.pi * x[:, 1]
        params: KernelParams = {
            "mass": mass, "stiffness": mass * omega ** 2,
            "damping": 2.0 * x[:, 2] * mass * omega,
            "impact_velocity": np.broadcast_to(np.asarray(impact_velocity, float),
                                               (n,)).copy()}
        for eff, vals in parts:
            params = eff.apply(params, vals, ctx)
        return params

    def _split(self, x: np.ndarray, ctx: ModelContext, columns: tuple | None = None, /
               ) -> tuple[np.ndarray, list[tuple[Effect, dict[str, np.ndarray]]]]:
        """``x`` as a 2-D float array and, per effect in order, its columns by name.

        ``columns``: :meth:`columns` of ``ctx`` if already built (else built here).

        Raises
        ------
        ModelError
            If ``x`` has the wrong number of columns, or ``columns`` belongs to another
            model.
        """
        x = np.atleast_2d(np.asarray(x, dtype=float))
        n, layout = self.columns(ctx) if columns is None else columns
        if tuple(eff.name for eff, _ in layout) != self.effects:
            raise ModelError(f"columns are for effects {[e.name for e, _ in layout]}, not "
                             f"{list(self.effects)}", field="columns")
        if x.shape[1] != n:
            raise ModelError(f"expected {n} coordinates per set, got {x.shape[1]}",
                             field="x")
        parts, col = [], 3
        for eff, names in layout:
            parts.append((eff, {name: x[:, col + i] for i, name in enumerate(names)}))
            col += len(names)
        return x, parts

    def lag(self, x: np.ndarray, /, *, ctx: ModelContext,
            columns: tuple | None = None) -> np.ndarray:
        """The model's delay of the measured force (s, one per row of ``x``): the sum of
        its effects' :meth:`Effect.lag`; the offset of a fit's nuisance time shift.
        ``columns``: :meth:`columns` of ``ctx``, if already built.

        Raises
        ------
        ModelError
            If ``x`` has the wrong number of columns.
        """
        x, parts = self._split(x, ctx, columns)
        out = np.zeros(x.shape[0])
        for eff, vals in parts:
            out = out + eff.lag(vals, ctx)
        return out


def plate_si(ctx: ModelContext, *, mass_ratio=1.0, freq_ratio=1.0,
             zeta=None) -> KernelParams:
    """SDOF plate parameters (kg, N/m, N*s/m) from the datasheet, optionally modified."""
    m = ctx.plate_mass * np.asarray(mass_ratio, float)
    w = 2.0 * np.pi * ctx.plate_freq_hz * np.asarray(freq_ratio, float)
    z = ctx.plate_zeta if zeta is None else np.asarray(zeta, float)
    return {"surface_mass": np.asarray(m * np.ones_like(w)),
            "surface_stiffness": m * w ** 2, "surface_damping": 2.0 * z * m * w}


__all__ = ["ModelContext", "EffectParam", "Effect", "register", "registry", "names", "get",
           "load_modules", "BUILTIN", "BASELINES", "Coordinate", "ModelSpec", "plate_si",
           "search_param"]

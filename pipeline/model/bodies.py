"""Child body models of the contact model (paper §3.1, Fig. 4).

A body is the part of the falling child that takes part in the impact, modelled as a mass
on a contact spring-damper (SDOF mass-spring-damper). All values are SI: mass in kg,
stiffness in N/m, damping in N*s/m, break points in m and m/s.

* :class:`LinearBody`: constant stiffness and damping (paper model (i)).
* :class:`BilinearBody`: stiffness k1 -> k2 = alpha_k * k1 when the compression magnitude
  exceeds ``x_bl`` and damping c1 -> c2 = alpha_c * c1 when the compression-rate magnitude
  exceeds ``v_bl`` (paper model (ii), Fig. 4, §3.2 step IV). The values are chosen from the
  *previous* time step's relative displacement and velocity, and the contact force is the
  secant form ``k(prev) * delta + c(prev) * delta_dot`` (paper-literal switching: the force
  jumps when the stiffness switches, as the step-function stiffness of Fig. 4 implies).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from ..errors import ModelError


def _positive(name: str, value: float, *, allow_inf: bool = False) -> float:
    value = float(value)
    if math.isnan(value) or value <= 0.0 or (math.isinf(value) and not allow_inf):
        expected = "a positive number (inf allowed)" if allow_inf else "a positive finite number"
        raise ModelError(f"{name} must be {expected}, got {value!r}", field=name)
    return value


def _non_negative(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value) or value < 0.0:
        raise ModelError(f"{name} must be a finite number >= 0, got {value!r}", field=name)
    return value


def check_zeta(name: str, zeta: float) -> float:
    """Validate a damping ratio: finite, 0 <= zeta < 1 (underdamped modal parameters).

    Raises
    ------
    ModelError
        If ``zeta`` is outside [0, 1).
    """
    zeta = float(zeta)
    if not math.isfinite(zeta) or zeta < 0.0 or zeta >= 1.0:
        raise ModelError(f"{name} must satisfy 0 <= zeta < 1 (a damping ratio), got {zeta!r}",
                         field=name)
    return zeta


def modal_to_kc(mass: float, freq_hz: float, zeta: float, *, what: str = "body"
                ) -> tuple[float, float]:
    """Stiffness and damping of an SDOF of ``mass`` (kg), ``freq_hz`` (Hz) and ``zeta`` (-).

    Returns ``(k, c)`` with ``k = m (2 pi f)^2`` in N/m and ``c = 2 zeta sqrt(k m)`` in N*s/m.

    Raises
    ------
    ModelError
        For a non-positive mass or frequency, or ``zeta`` outside [0, 1).
    """
    m = _positive(f"{what} mass", mass)
    f = _positive(f"{what} natural frequency (Hz)", freq_hz)
    z = check_zeta(f"{what} damping ratio", zeta)
    k = m * (2.0 * math.pi * f) ** 2
    return k, 2.0 * z * math.sqrt(k * m)


@dataclass(frozen=True)
class MassSpringDamper:
    """A mass (kg) on a spring (N/m) and damper (N*s/m): what a linear body and an SDOF
    surface share. Subclasses name themselves in error messages through ``_what``.

    Raises
    ------
    ModelError
        For a non-positive mass or stiffness or a negative damping.
    """

    mass: float
    stiffness: float
    damping: float

    _what: ClassVar[str] = "body"

    def __post_init__(self) -> None:
        w = self._what
        object.__setattr__(self, "mass", _positive(f"{w} mass", self.mass))
        object.__setattr__(self, "stiffness", _positive(f"{w} stiffness", self.stiffness))
        object.__setattr__(self, "damping", _non_negative(f"{w} damping", self.damping))

    @classmethod
    def from_modal(cls, mass: float, freq_hz: float, zeta: float):
        """Build from mass (kg), natural frequency (Hz; a body's is on rigid ground) and
        damping ratio in [0, 1).

        Raises
        ------
        ModelError
            For a non-positive mass/frequency or ``zeta`` outside [0, 1).
        """
        k, c = modal_to_kc(mass, freq_hz, zeta, what=cls._what)
        return cls(mass, k, c)


@dataclass(frozen=True)
class LinearBody(MassSpringDamper):
    """Linear SDOF child model: mass (kg), contact stiffness (N/m), contact damping (N*s/m).

    Raises
    ------
    ModelError
        For a non-positive mass or stiffness or a negative damping.
    """

    # The linear body is the bilinear one with break points at infinity; the engine uses
    # these uniform accessors so that both share one code path.
    @property
    def k1(self) -> float:
        return self.stiffness

    @property
    def c1(self) -> float:
        return self.damping

    x_bl = math.inf
    v_bl = math.inf
    alpha_k = 1.0
    alpha_c = 1.0

    @property
    def max_stiffness(self) -> float:
        """Largest contact stiffness the body can take, N/m (for the time-step check)."""
        return self.stiffness

    def coefficients(self, delta: float, delta_dot: float) -> tuple[float, float]:
        """Contact stiffness and damping to use for the next step (constant here)."""
        return self.stiffness, self.damping


@dataclass(frozen=True)
class BilinearBody:
    """Bilinear SDOF child model (paper Fig. 4).

    Parameters
    ----------
    mass : float
        kg.
    k1, c1 : float
        Initial stiffness (N/m) and damping (N*s/m).
    x_bl : float
        Compression magnitude (m) above which the stiffness is ``k2 = alpha_k * k1``.
        Absolute, in metres: the paper quotes the break point as a fraction of the
        identification test's maximum compression x_max; the identification stage converts
        it once, and it is held in absolute units from then on. ``inf`` disables the switch.
    v_bl : float
        Compression-rate magnitude (m/s) above which the damping is ``c2 = alpha_c * c1``.
        Absolute (the paper quotes it as a fraction of the identification test's maximum
        relative velocity v_max). ``inf`` disables the switch.
    alpha_k, alpha_c : float
        Stiffness and damping ratios of the second branch (-), ``alpha_k > 0``,
        ``alpha_c >= 0``.

    Notes
    -----
    The coefficients used in step ``i`` are chosen from ``|delta(t_{i-1})|`` and
    ``|delta_dot(t_{i-1})|`` (paper §3.2 step IV(a)(i)), and the contact force is
    ``k(prev) * delta + c(prev) * delta_dot`` -- a secant law, so the force jumps where
    the stiffness switches, as in the paper.

    Raises
    ------
    ModelError
        For non-positive mass/stiffness/break points/alpha_k or negative damping/alpha_c.
    """

    mass: float
    k1: float
    c1: float
    x_bl: float
    v_bl: float
    alpha_k: float
    alpha_c: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "mass", _positive("body mass", self.mass))
        object.__setattr__(self, "k1", _positive("body stiffness k1", self.k1))
        object.__setattr__(self, "c1", _non_negative("body damping c1", self.c1))
        object.__setattr__(self, "x_bl", _positive("bilinear x_bl (m)", self.x_bl, allow_inf=True))
        object.__setattr__(self, "v_bl", _positive("bilinear v_bl (m/s)", self.v_bl,
                                                   allow_inf=True))
        object.__setattr__(self, "alpha_k", _positive("bilinear alpha_k", self.alpha_k))
        object.__setattr__(self, "alpha_c", _non_negative("bilinear alpha_c", self.alpha_c))

    @classmethod
    def from_modal(cls, mass: float, freq_hz: float, zeta: float, *, x_bl: float, v_bl: float,
                   alpha_k: float, alpha_c: float) -> "BilinearBody":
        """Build from mass (kg), initial natural frequency (Hz), initial damping ratio and the
        break points (m, m/s, absolute) and branch ratios.

        Raises
        ------
        ModelError
            For invalid values (see the class docstring).
        """
        k, c = modal_to_kc(mass, freq_hz, zeta)
        return cls(mass, k, c, x_bl, v_bl, alpha_k, alpha_c)

    @property
    def stiffness(self) -> float:
        return self.k1

    @property
    def damping(self) -> float:
        return self.c1

    @property
    def k2(self) -> float:
        return self.alpha_k * self.k1

    @property
    def c2(self) -> float:
        return self.alpha_c * self.c1

    @property
    def max_stiffness(self) -> float:
        """Largest contact stiffness the body can take, N/m (for the time-step check)."""
        return max(self.k1, self.k2) if math.isfinite(self.x_bl) else self.k1

    def coefficients(self, delta: float, delta_dot: float) -> tuple[float, float]:
        """Stiffness and damping for the next step from the previous step's ``delta`` (m)
        and ``delta_dot`` (m/s)."""
        k = self.k2 if abs(delta) > self.x_bl else self.k1
        c = self.c2 if abs(delta_dot) > self.v_bl else self.c1
        return k, c


Body = LinearBody | BilinearBody

"""Parameter spaces of the child models (paper §4 ranges): search coordinates to SI.

Coordinates
-----------
* linear: ``mass_frac`` (fraction of the dummy mass), ``freq_hz``, ``zeta``;
* bilinear: the same three for the first branch, then ``x_bl_frac`` and ``v_bl_frac``
  (fractions of the linear model's peak relative displacement ``x_max`` (m) and velocity
  ``v_max`` (m/s) at the identification test), ``alpha_k = k2/k1`` and ``alpha_c = c2/c1``.

The ranges come from :class:`pipeline.config.IdentifyConfig` (:func:`space_of`); the
functions here have no defaults of their own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ...config import IdentifyConfig
from ...errors import ModelError

LINEAR_NAMES = ("mass_frac", "freq_hz", "zeta")
BILINEAR_NAMES = ("mass_frac", "freq_hz", "zeta", "x_bl_frac", "v_bl_frac", "alpha_k",
                  "alpha_c")


def modal_to_physical(mass: np.ndarray, freq_hz: np.ndarray,
                      zeta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Stiffness and damping of an SDOF from its modal values.

    Parameters
    ----------
    mass : array_like
        Mass, kg.
    freq_hz : array_like
        Undamped natural frequency, Hz.
    zeta : array_like
        Damping ratio, dimensionless.

    Returns
    -------
    stiffness, damping : ndarray
        ``m (2 pi f)^2`` in N/m and ``2 zeta m (2 pi f)`` in N*s/m.
    """
    omega = 2.0 * np.pi * np.asarray(freq_hz, dtype=float)
    m = np.asarray(mass, dtype=float)
    return m * omega ** 2, 2.0 * np.asarray(zeta, dtype=float) * m * omega


@dataclass(frozen=True)
class ParameterSpace:
    """Search coordinates of a child model and their map to the kernel's SI parameters.

    Parameters
    ----------
    names : tuple of str
        Coordinate names (:data:`LINEAR_NAMES` or :data:`BILINEAR_NAMES`).
    bounds : tuple of (lo, hi)
        Search bounds per coordinate (``mass_frac`` as a fraction, ``freq_hz`` in Hz, the
        others dimensionless).
    dummy_mass : float
        Mass of the dummy in kg (session.toml ``[dummy] mass_kg``).
    x_max, v_max : float
        Reference relative displacement (m) and velocity (m/s) for the bilinear break
        points; ignored by the linear space.

    Raises
    ------
    ModelError
        If names and bounds differ in length, a bound is not finite or not ``lo < hi``,
        the dummy mass is not positive, or a bilinear space lacks positive x_max, v_max.
    """

    names: tuple[str, ...]
    bounds: tuple[tuple[float, float], ...]
    dummy_mass: float
    x_max: float = float("nan")
    v_max: float = float("nan")

    def __post_init__(self) -> None:
        if len(self.names) != len(self.bounds):
            raise ModelError(f"{len(self.names)} names but {len(self.bounds)} bounds")
        for n, (lo, hi) in zip(self.names, self.bounds):
            if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
                raise ModelError(f"bounds must satisfy lo < hi, got ({lo}, {hi})", field=n)
        if not self.dummy_mass > 0:
            raise ModelError(f"dummy mass must be positive, got {self.dummy_mass}",
                             field="mass_kg")
        if self.bilinear and not (self.x_max > 0 and self.v_max > 0):
            raise ModelError(f"bilinear space needs positive x_max and v_max, got "
                             f"{self.x_max}, {self.v_max}")

    @property
    def bilinear(self) -> bool:
        return len(self.names) == len(BILINEAR_NAMES)

    @property
    def lower(self) -> np.ndarray:
        return np.array([b[0] for b in self.bounds])

    @property
    def upper(self) -> np.ndarray:
        return np.array([b[1] for b in self.bounds])

    def to_kernel(self, x: np.ndarray, /) -> dict[str, np.ndarray]:
        """Map search coordinates ``x`` (shape (n, d)) to the kernel's SI body parameters.

        Raises
        ------
        ModelError
            If ``x`` has the wrong number of coordinates per set.
        """
        x = np.atleast_2d(np.asarray(x, dtype=float))
        if x.shape[1] != len(self.names):
            raise ModelError(f"expected {len(self.names)} coordinates per set, got "
                             f"{x.shape[1]}")
        mass = x[:, 0] * self.dummy_mass
        k, c = modal_to_physical(mass, x[:, 1], x[:, 2])
        out = {"mass": mass, "stiffness": k, "damping": c}
        if self.bilinear:
            out.update(x_bl=x[:, 3] * self.x_max, v_bl=x[:, 4] * self.v_max,
                       alpha_k=x[:, 5].copy(), alpha_c=x[:, 6].copy())
        return out

    def as_dict(self, x: np.ndarray, /) -> dict[str, float]:
        """One parameter vector as named values, plus the SI equivalents (``<name>_si``)."""
        x = np.asarray(x, dtype=float).ravel()
        out = {n: float(v) for n, v in zip(self.names, x)}
        si = self.to_kernel(x[None, :])
        out.update({f"{k}_si": float(v[0]) for k, v in si.items()})
        return out


def linear_space(*, dummy_mass: float, mass_range_frac: tuple[float, float],
                 freq_range_hz: tuple[float, float],
                 zeta_range: tuple[float, float]) -> ParameterSpace:
    """The linear child's search space.

    Parameters
    ----------
    dummy_mass : float
        kg.
    mass_range_frac, freq_range_hz, zeta_range : (lo, hi)
        Fractions of the dummy mass, Hz, dimensionless.

    Raises
    ------
    ModelError
        On invalid bounds (see :class:`ParameterSpace`).
    """
    return ParameterSpace(LINEAR_NAMES, (tuple(mass_range_frac), tuple(freq_range_hz),
                                         tuple(zeta_range)), float(dummy_mass))


def bilinear_space(*, dummy_mass: float, x_max: float, v_max: float,
                   mass_range_frac: tuple[float, float], freq_range_hz: tuple[float, float],
                   zeta_range: tuple[float, float], x_bl_range_frac: tuple[float, float],
                   v_bl_range_frac: tuple[float, float], alpha_k_range: tuple[float, float],
                   alpha_c_range: tuple[float, float]) -> ParameterSpace:
    """The bilinear child's seven-parameter search space.

    Parameters
    ----------
    dummy_mass : float
        kg.
    x_max, v_max : float
        The linear model's peak relative displacement (m) and velocity (m/s).
    mass_range_frac, freq_range_hz, zeta_range, x_bl_range_frac, v_bl_range_frac,
    alpha_k_range, alpha_c_range : (lo, hi)
        Bounds of the coordinates (see the module docstring for their units).

    Raises
    ------
    ModelError
        On invalid bounds or non-positive x_max, v_max.
    """
    return ParameterSpace(BILINEAR_NAMES, (tuple(mass_range_frac), tuple(freq_range_hz),
                                           tuple(zeta_range), tuple(x_bl_range_frac),
                                           tuple(v_bl_range_frac), tuple(alpha_k_range),
                                           tuple(alpha_c_range)),
                          float(dummy_mass), float(x_max), float(v_max))


def space_of(config: IdentifyConfig, model: str, /, *, dummy_mass: float,
             x_max: float = float("nan"), v_max: float = float("nan")) -> ParameterSpace:
    """The search space of ``model`` ('linear' or 'bilinear') with the ranges of ``config``.

    Raises
    ------
    ModelError
        For an unknown model or invalid ranges.
    """
    ranges = dict(mass_range_frac=config.mass_range_frac, freq_range_hz=config.freq_range_hz,
                  zeta_range=config.zeta_range)
    if model == "linear":
        return linear_space(dummy_mass=dummy_mass, **ranges)
    if model == "bilinear":
        return bilinear_space(dummy_mass=dummy_mass, x_max=x_max, v_max=v_max,
                              x_bl_range_frac=config.x_bl_range_frac,
                              v_bl_range_frac=config.v_bl_range_frac,
                              alpha_k_range=config.alpha_k_range,
                              alpha_c_range=config.alpha_c_range, **ranges)
    raise ModelError(f"unknown model {model!r}: expected 'linear' or 'bilinear'",
                     field="model")


def grid_axis(lo: float, hi: float, step: float, /) -> np.ndarray:
    """Grid values from ``lo`` to ``hi`` inclusive at ``step`` (the last one clipped to hi).

    Raises
    ------
    ModelError
        If ``step`` is not positive or ``hi < lo``.
    """
    if not step > 0 or hi < lo:
        raise ModelError(f"need step > 0 and hi >= lo, got lo={lo}, hi={hi}, step={step}")
    n = int(math.floor((hi - lo) / step + 1e-9)) + 1
    ax = lo + step * np.arange(n)
    if hi - ax[-1] > 1e-9 * max(1.0, abs(hi)):
        ax = np.append(ax, hi)
    return np.round(ax, 12)


#: Closeness to a bound, as a fraction of the range, that counts as "pinned at the bound"
#: (identify's coordinates without a grid step, the tables, the diagnosis' named effects).
AT_BOUND_FRAC = 0.005


def at_bounds(space: ParameterSpace, x: np.ndarray, /, *,
              frac: float = AT_BOUND_FRAC) -> list[str]:
    """Names of the coordinates within ``frac`` of their range from a bound.

    Parameters
    ----------
    space : ParameterSpace
    x : ndarray, shape (d,)
        One coordinate vector.
    frac : float, keyword-only
        Closeness as a fraction of each coordinate's range (0.5 % by default: the test of
        "pinned at a bound", not a configurable setting).
    """
    x = np.asarray(x, dtype=float)
    span = space.upper - space.lower
    near = (x - space.lower < frac * span) | (space.upper - x < frac * span)
    return [n for n, b in zip(space.names, near) if b]

"""Time-stepping helpers shared by the single-simulation path and the batched kernel.

Newmark's average-acceleration method (gamma = 1/2, beta = 1/4) for ``M a + C v + K x = f``
with constant M, C, K, f over a step is the trapezoidal rule on the first-order form; one
step from ``(x, v)`` at ``t_{i-1}`` reads::

    a0 = M^-1 (f - C v - K x)                       # acceleration at t_{i-1}
    x~ = x + dt v + (1/2 - beta) dt^2 a0            # predictors
    v~ = v + (1 - gamma) dt a0
    (M + gamma dt C + beta dt^2 K) a1 = f - C v~ - K x~
    x1 = x~ + beta dt^2 a1,   v1 = v~ + gamma dt a1

The engine freezes the contact state and the contact coefficients over each step (taken
from the state at ``t_{i-1}``, paper §3.2 step II/IV) and evaluates ``a0`` from the step's
own equations ("displacement and velocity in the previous time step as the initial
conditions for the current step", paper step V), so a change of contact state acts from
the start of the step.

Also here: the time-step check (``dt <= 1/(20 f_max)``) and the sensor low-pass filter
coefficients, so both engines use the same numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ModelError

GAMMA = 0.5
BETA = 0.25
#: Steps per period of the highest natural frequency the engine insists on.
STEPS_PER_PERIOD = 20


@dataclass(frozen=True)
class NewmarkCoefficients:
    """Step constants of Newmark's method for time step ``dt`` (s).

    ``x~ = x + dt v + bp a0`` with ``bp = (1/2 - beta) dt^2``, ``v~ = v + gp a0`` with
    ``gp = (1 - gamma) dt``; corrector ``x1 = x~ + b a1``, ``v1 = v~ + g a1`` with
    ``b = beta dt^2``, ``g = gamma dt``.
    """

    dt: float
    gamma: float = GAMMA
    beta: float = BETA

    @property
    def bp(self) -> float:
        return (0.5 - self.beta) * self.dt ** 2

    @property
    def gp(self) -> float:
        return (1.0 - self.gamma) * self.dt

    @property
    def b(self) -> float:
        return self.beta * self.dt ** 2

    @property
    def g(self) -> float:
        return self.gamma * self.dt


def coefficients(dt: float) -> NewmarkCoefficients:
    """Average-acceleration Newmark constants for ``dt`` (s).

    Raises
    ------
    ModelError
        If ``dt`` is not a positive finite number.
    """
    dt = float(dt)
    if not math.isfinite(dt) or dt <= 0.0:
        raise ModelError(f"time step dt must be a positive finite number of seconds, got {dt!r}",
                         field="dt")
    return NewmarkCoefficients(dt)


def max_natural_frequency_hz(m_head, k_contact, *, m_surface=None, k_surface=None,
                             m_torso=None, k_neck=None) -> np.ndarray:
    """Highest undamped natural frequency (Hz) of the chain torso-neck-head-contact-surface
    with the contact closed at its largest stiffness.

    Array arguments broadcast; ``None`` (or a zero torso mass) leaves a DOF out, a rigid
    surface is ``m_surface=None``.
    """
    m_h = np.asarray(m_head, float)
    k_c = np.asarray(k_contact, float)
    shape = np.broadcast_shapes(*(np.shape(a) for a in (m_h, k_c, m_surface, k_surface,
                                                        m_torso, k_neck) if a is not None))
    with_surface = m_surface is not None
    with_torso = m_torso is not None and np.any(np.asarray(m_torso) > 0)
    n_dof = 1 + with_surface + with_torso
    M = np.zeros(shape + (n_dof,))
    K = np.zeros(shape + (n_dof, n_dof))
    M[..., 0] = m_h
    K[..., 0, 0] += k_c
    j = 1
    if with_surface:
        M[..., j] = m_surface
        K[..., 0, 0] += 0.0
        K[..., 0, j] -= k_c
        K[..., j, 0] -= k_c
        K[..., j, j] += k_c + np.asarray(k_surface, float)
        j += 1
    if with_torso:
        mt = np.asarray(m_torso, float)
        kn = np.where(mt > 0, np.asarray(k_neck, float), 0.0)
        # A zero torso mass in a mixed batch: give it a tiny mass with no neck stiffness,
        # which adds a zero-frequency mode and leaves the others unchanged.
        M[..., j] = np.where(mt > 0, mt, 1.0)
        K[..., 0, 0] += kn
        K[..., 0, j] -= kn
        K[..., j, 0] -= kn
        K[..., j, j] += kn
    s = 1.0 / np.sqrt(M)
    D = K * s[..., :, None] * s[..., None, :]
    if n_dof == 1:
        lam = D[..., 0, 0]
    elif n_dof == 2:
        a, b, d = D[..., 0, 0], D[..., 0, 1], D[..., 1, 1]
        lam = 0.5 * (a + d) + np.sqrt((0.5 * (a - d)) ** 2 + b * b)
    else:
        lam = np.linalg.eigvalsh(D)[..., -1]
    return np.sqrt(np.maximum(lam, 0.0)) / (2.0 * math.pi)


def check_dt(dt: float, f_max_hz, *, what: str = "the coupled system") -> None:
    """Require ``dt <= 1/(20 f_max)`` (20 steps per period of the highest frequency).

    Raises
    ------
    ModelError
        If the step is too large (naming the frequency and the largest allowed step).
    """
    f = float(np.max(f_max_hz))
    if not math.isfinite(f):
        raise ModelError(f"the natural frequency of {what} is not finite", field="dt")
    limit = 1.0 / (STEPS_PER_PERIOD * f) if f > 0 else math.inf
    if dt > limit:
        raise ModelError(
            f"dt = {dt:g} s is too large for the highest natural frequency {f:.4g} Hz of "
            f"{what}: need dt <= 1/({STEPS_PER_PERIOD} f_max) = {limit:.3g} s", field="dt")


def butter2_coefficients(cutoff_hz, dt: float):
    """Second-order Butterworth low-pass (bilinear transform with pre-warping) at step dt.

    Returns ``(b0, b1, b2, a1, a2)`` arrays (``a0 = 1``), identical to
    ``scipy.signal.butter(2, cutoff_hz, fs=1/dt)``. ``inf`` gives a pass-through
    (``b0 = 1``, the rest 0).

    Raises
    ------
    ModelError
        If a cutoff is not positive or not below the Nyquist frequency ``1/(2 dt)``.
    """
    fc = np.asarray(cutoff_hz, float)
    nyq = 0.5 / dt
    bad = ~((fc > 0) & ((fc < nyq) | np.isinf(fc)))
    if np.any(bad):
        raise ModelError(f"sensor_cutoff_hz must be > 0 and below the Nyquist frequency "
                         f"{nyq:g} Hz of dt = {dt:g} s (or inf), got "
                         f"{np.atleast_1d(fc)[np.atleast_1d(bad)][0]!r}", field="sensor_cutoff_hz")
    finite = np.isfinite(fc)
    K = np.tan(np.pi * np.where(finite, fc, 0.0) * dt)
    r2 = math.sqrt(2.0)
    norm = 1.0 / (1.0 + r2 * K + K * K)
    b0 = np.where(finite, K * K * norm, 1.0)
    b1 = np.where(finite, 2.0 * K * K * norm, 0.0)
    b2 = np.where(finite, K * K * norm, 0.0)
    a1 = np.where(finite, 2.0 * (K * K - 1.0) * norm, 0.0)
    a2 = np.where(finite, (1.0 - r2 * K + K * K) * norm, 0.0)
    return b0, b1, b2, a1, a2

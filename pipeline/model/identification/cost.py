"""Eq. 7 on the batched kernel: the residual sum of squares of one measured trial.

The measured samples arrive already tared (the archive view subtracts the one tare that
screen defined); the cost only simulates and compares.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ...errors import ModelError
from .space import ParameterSpace


@dataclass(frozen=True)
class KernelCost:
    """Eq. 7 on the batched kernel for one measured trial (picklable: runs on workers).

    Parameters
    ----------
    body : str
        'linear' or 'bilinear'.
    surface : dict
        The plate's ``surface_mass`` (kg), ``surface_stiffness`` (N/m), ``surface_damping``
        (N*s/m).
    impact_velocity : float
        sqrt(2 g h) in m/s.
    dt : float
        Kernel time step in s.
    coupling : str
        'staggered' or 'monolithic'.
    sample_times : ndarray
        Measured sample instants relative to first contact, in s.
    measured : ndarray
        Tared measured plate force at those instants, in N.
    offset : float
        Shift of the impact instant in s (model time = sample_times + offset).
    g : float
        Gravitational acceleration in m/s^2.
    exact : bool
        Evaluate the model exactly (:mod:`pipeline.model.exact`: the converged solution of
        the monolithic model, no step error; ``dt`` and ``coupling`` then only describe the
        histories other code simulates) instead of on the time-stepping kernel.
    """

    body: str
    surface: Mapping[str, float]
    impact_velocity: float
    dt: float
    coupling: str
    sample_times: np.ndarray
    measured: np.ndarray
    offset: float
    g: float
    exact: bool = False

    @functools.cached_property
    def _sampler(self) -> Any:
        """The exact sampler prepared for this trial (:class:`~pipeline.model.exact.
        Sampler`: options, instants, samples and plate checked once; the same results).
        Its instants are the unshifted ones: each call passes this cost's ``offset``, so
        the costs :meth:`with_offset` makes share one prepared sampler."""
        from .. import exact

        return exact.Sampler({"impact_velocity": self.impact_velocity, **self.surface},
                             sample_times=np.asarray(self.sample_times, dtype=float),
                             body=self.body, surface="plate", measured=self.measured,
                             g=self.g)

    def with_offset(self, offset: float, /) -> "KernelCost":
        """The same cost with the impact instant shifted by ``offset`` s (sharing this
        cost's prepared sampler: a refinement over the offset changes it every call)."""
        new = dataclasses.replace(self, offset=float(offset))
        if self.exact:
            new.__dict__["_sampler"] = self._sampler  # cached_property's own slot
        return new

    def __call__(self, params: Mapping[str, np.ndarray], /) -> np.ndarray:
        """The RSS (N^2) of each parameter set, shape (n_sets,)."""
        return self.batch(params).rss

    def bounded(self, params: Mapping[str, np.ndarray], stop_above: np.ndarray, /
                ) -> np.ndarray:
        """The RSS (N^2) of each set, or (exact cost) some value above ``stop_above`` for
        a set whose RSS exceeds it (its sampling stops there: the grid's early stop)."""
        from .. import exact

        if self.exact and set(params) <= set(exact.Sampler.VARYING):
            return self._sampler(params, stop_above=stop_above, offset=self.offset).rss
        return self(params)

    def samples(self, params: Mapping[str, np.ndarray], /) -> np.ndarray:
        """The model's plate force at the sample instants, shape (n_sets, n_samples), N."""
        return self.batch(params, return_samples=True).samples

    def batch(self, params: Mapping[str, np.ndarray], /, *, return_samples: bool = False
              ) -> Any:
        """The sampled result for ``params``: ``.rss`` and ``.samples`` (the kernel's
        :class:`~pipeline.model.kernel.BatchResult`, or :class:`~pipeline.model.exact.
        SampledResult` when ``exact``).

        (The kernel holds its own lock: threads of one process never enter it at once.)
        """
        from .. import exact, kernel

        if self.exact and set(params) <= set(exact.Sampler.VARYING):
            return self._sampler(params, return_samples=return_samples, offset=self.offset)
        st = np.asarray(self.sample_times, dtype=float) + self.offset
        n = int(np.broadcast(*[np.asarray(v) for v in params.values()]).shape[0]) \
            if params else 1
        p = {k: np.broadcast_to(np.asarray(v, dtype=float), (n,)) for k, v in params.items()}
        p["impact_velocity"] = np.full(n, self.impact_velocity)
        for k, v in self.surface.items():
            p[k] = np.full(n, float(v))
        if self.exact:
            return exact.sample_batch(p, body=self.body, surface="plate", sample_times=st,
                                      measured=self.measured, return_samples=return_samples,
                                      g=self.g)
        return kernel.simulate_batch(p, body=self.body, surface="plate",
                                     coupling=self.coupling, dt=self.dt,
                                     duration=float(st.max()) + 3 * self.dt,
                                     sample_times=st, measured=self.measured,
                                     return_samples=return_samples, g=self.g)


def scalar_cost(cost: KernelCost, space: ParameterSpace, /, *,
                with_offset: bool) -> Callable[[np.ndarray], float]:
    """``f(x) -> float`` for the local refinement (x = body coordinates [+ offset, s])."""
    nd = len(space.names)

    def f(x: np.ndarray) -> float:
        c = cost.with_offset(float(x[nd])) if with_offset else cost
        return float(c(space.to_kernel(np.asarray(x[:nd])[None, :]))[0])

    return f


def rss_across(costs: Sequence[KernelCost], /) -> Callable[[np.ndarray, Mapping[str, np.ndarray]],
                                                            np.ndarray]:
    """``f(which, params) -> rss``: set ``j`` of ``params`` (body parameters, SI arrays)
    on the trial of ``costs[which[j]]``, every set in one exact kernel call (N^2).

    The costs must share the body, plate and g, be exact and unshifted: the sets are then
    the very simulations each cost's own call runs (the kernel treats every set alone;
    a trial's instants are padded to the longest and sampled only up to its own length),
    so each value equals that cost's. For the refinements run side by side
    (:func:`~.lockstep.refine_together`).

    Raises
    ------
    ModelError
        If the costs differ in any of those, one is not exact or is shifted, or a trial
        has fewer than 2 sample instants.
    """
    from .. import exact

    if not costs:
        raise ModelError("rss_across needs at least one cost", field="costs")
    c0 = costs[0]
    for i, c in enumerate(costs):
        if not c.exact or c.offset != 0.0:
            raise ModelError(f"rss_across needs exact, unshifted costs; cost {i} is "
                             f"exact={c.exact}, offset={c.offset} s", field="costs")
        if (c.body, dict(c.surface), c.g) != (c0.body, dict(c0.surface), c0.g):
            raise ModelError(f"rss_across needs one body, plate and g; cost {i} has "
                             f"{c.body!r}, {dict(c.surface)}, g={c.g} against {c0.body!r}, "
                             f"{dict(c0.surface)}, g={c0.g}", field="costs")
    times = [np.asarray(c.sample_times, dtype=float) for c in costs]
    short = [i for i, t in enumerate(times) if t.size < 2]
    if short:
        raise ModelError(f"rss_across needs at least 2 sample instants a trial; cost "
                         f"{short[0]} has {times[short[0]].size}", field="costs")
    rows, meas, nk = exact.padded_rows(times, [c.measured for c in costs])
    v0 = np.array([c.impact_velocity for c in costs])

    def f(which: np.ndarray, params: Mapping[str, np.ndarray]) -> np.ndarray:
        w = np.asarray(which, np.int64)
        p = {**params, "impact_velocity": v0[w],
             **{k: np.full(w.size, float(v)) for k, v in c0.surface.items()}}
        return exact.sample_batch(p, sample_times=rows[w], measured=meas[w], n_valid=nk[w],
                                  body=c0.body, surface="plate", g=c0.g).rss

    return f

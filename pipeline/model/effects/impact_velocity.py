"""impact_velocity: the impact speed differs from sqrt(2gh) (release, drag, rotation).

One extra parameter: the ratio of the actual impact speed to sqrt(2gh), the same for every
drop of the session (a release that gives an initial push or drag losses change it in the
same proportion at every height to first order).

The impact speed is measured directly by motion capture (head markers before impact,
:func:`pipeline.model.diagnosis.kinematic_evidence`). With that estimate in the
:class:`~pipeline.model.effects.ModelContext` the ratio is not free: its bounds are the
measurement +- ``z`` standard errors, clipped to the nominal range 0.7-1.1 (a constant
factor is not identifiable from the plate force, where the fitted mass absorbs it, so a
free ratio only fits repetition scatter). Without markers it stays free in the nominal
range. A significant marker deviation establishes the effect by measurement
(:meth:`ImpactVelocity.measured`).
"""

from __future__ import annotations

import math

import numpy as np

from . import Effect, EffectParam, ModelContext, register

NOMINAL = (0.7, 1.1)
"""Nominal range of speed / sqrt(2gh) without a measurement."""
MIN_HALF_WIDTH = 1e-4
"""Smallest half-width of the measured interval (a zero scatter must not make lo == hi)."""


def ratio_bounds(ctx: ModelContext, /) -> tuple[float, float, float]:
    """(lo, hi, start) of ``velocity_ratio`` for this session.

    Free (the nominal range, start 1) without a kinematic estimate; else the estimate
    +- ``ctx.z`` standard errors, clipped to the nominal range. If the measured interval
    lies wholly outside the nominal range the measurement wins (the nominal range is only
    a prior): the unclipped interval is used.
    """
    r, sem = ctx.speed_ratio, ctx.speed_ratio_sem
    if not (math.isfinite(r) and math.isfinite(sem)):
        return NOMINAL[0], NOMINAL[1], 1.0
    half = max(ctx.z * sem, MIN_HALF_WIDTH)
    lo, hi = max(r - half, NOMINAL[0]), min(r + half, NOMINAL[1])
    if not lo < hi:
        lo, hi = r - half, r + half
    return lo, hi, float(np.clip(r, lo, hi))


@register
class ImpactVelocity(Effect):
    name = "impact_velocity"
    description = "impact speed differs from sqrt(2gh)"

    def parameters(self, ctx: ModelContext, /):
        lo, hi, start = ratio_bounds(ctx)
        doc = ("impact speed / sqrt(2 g h)" if not math.isfinite(ctx.speed_ratio) else
               "impact speed / sqrt(2 g h), constrained by the head markers' speed")
        measured = math.isfinite(ctx.speed_ratio)
        return (EffectParam("velocity_ratio", lo, hi, start, "-", doc, (measured, measured)),)

    def measured(self, ctx: ModelContext, /):
        if not ctx.speed_ratio_detected:
            return None
        lo, hi, _ = ratio_bounds(ctx)
        return {"basis": "kinematics", "source": "head markers before impact",
                "speed_ratio": ctx.speed_ratio, "sem": ctx.speed_ratio_sem,
                "bounds": [lo, hi]}

    def apply(self, params, values, ctx: ModelContext, /):
        out = dict(params)
        out["impact_velocity"] = (np.asarray(params["impact_velocity"], float)
                                  * np.asarray(values["velocity_ratio"], float))
        return out

"""impact_velocity: the impact speed differs from sqrt(2gh) (release, drag, rotation).

One extra parameter: the ratio of the actual impact speed to sqrt(2gh), the same for every
drop of the session (a release that gives an initial push or drag losses change it in the
same proportion at every height to first order).
"""

from __future__ import annotations

import numpy as np

from . import Effect, EffectParam, ModelContext, register


@register
class ImpactVelocity(Effect):
    name = "impact_velocity"
    description = "impact speed differs from sqrt(2gh)"

    def parameters(self, ctx: ModelContext, /):
        return (EffectParam("velocity_ratio", 0.7, 1.1, 1.0, "-",
                            "impact speed / sqrt(2 g h)"),)

    def apply(self, params, values, ctx: ModelContext, /):
        out = dict(params)
        out["impact_velocity"] = (np.asarray(params["impact_velocity"], float)
                                  * np.asarray(values["velocity_ratio"], float))
        return out

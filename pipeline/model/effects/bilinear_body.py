"""bilinear_body: displacement- and velocity-dependent stiffness and damping (paper Fig. 4).

Stiffness k1 below the break displacement x_bl and alpha_k * k1 above it; damping c1 below
the break velocity v_bl and alpha_c * c1 above (paper §3.2 step IV). The break points are
searched as fractions of the current model's peak relative displacement ``x_max`` and
velocity ``v_max`` on the identification trial (paper §4 ranges 0.25-0.75) and handed to
the kernel in absolute units (m, m/s). alpha_k = alpha_c = 1 is the linear body.
"""

from __future__ import annotations

import numpy as np

from ...errors import ModelError
from . import Effect, EffectParam, ModelContext, register


@register
class BilinearBody(Effect):
    name = "bilinear_body"
    description = "bilinear child: stiffness and damping change beyond x_bl, v_bl (Fig. 4)"
    flags = {"body": "bilinear"}

    def parameters(self, ctx: ModelContext, /):
        return (EffectParam("x_bl_frac", 0.25, 0.75, 0.5, "x_max", "stiffness break point"),
                EffectParam("v_bl_frac", 0.25, 0.75, 0.5, "v_max", "damping break point"),
                EffectParam("alpha_k", 0.25, 5.0, 1.0, "-", "k2 / k1"),
                EffectParam("alpha_c", 0.25, 5.0, 1.0, "-", "c2 / c1"))

    def apply(self, params, values, ctx: ModelContext, /):
        if not (np.isfinite(ctx.x_max) and np.isfinite(ctx.v_max)):
            raise ModelError("bilinear_body needs the reference x_max and v_max",
                             field="x_max")
        out = dict(params)
        out["x_bl"] = np.asarray(values["x_bl_frac"], float) * ctx.x_max
        out["v_bl"] = np.asarray(values["v_bl_frac"], float) * ctx.v_max
        out["alpha_k"] = np.asarray(values["alpha_k"], float)
        out["alpha_c"] = np.asarray(values["alpha_c"], float)
        return out

"""bilinear_body: displacement- and velocity-dependent stiffness and damping (paper Fig. 4).

Stiffness k1 below the break displacement x_bl and alpha_k * k1 above it; damping c1 below
the break velocity v_bl and alpha_c * c1 above (paper §3.2 step IV). The break points are
searched as fractions of the current model's peak relative displacement ``x_max`` and
velocity ``v_max`` on the identification trial, within the ``[identify]`` ranges
``x_bl_range_frac``, ``v_bl_range_frac``, ``alpha_k_range`` and ``alpha_c_range`` (paper §4:
0.25-0.75 and 0.25-5), and handed to the kernel in absolute units (m, m/s).
alpha_k = alpha_c = 1 is the linear body.
"""

from __future__ import annotations

import numpy as np

from ...errors import ModelError
from . import Effect, ModelContext, register, search_param


@register
class BilinearBody(Effect):
    name = "bilinear_body"
    description = "bilinear child: stiffness and damping change beyond x_bl, v_bl (Fig. 4)"
    flags = {"body": "bilinear"}

    def parameters(self, ctx: ModelContext, /):
        sr = ctx.search
        return (search_param("x_bl_frac", sr.x_bl_range_frac, 0.5, "x_max",
                             "stiffness break point"),
                search_param("v_bl_frac", sr.v_bl_range_frac, 0.5, "v_max",
                             "damping break point"),
                search_param("alpha_k", sr.alpha_k_range, 1.0, "-", "k2 / k1"),
                search_param("alpha_c", sr.alpha_c_range, 1.0, "-", "c2 / c1"))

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

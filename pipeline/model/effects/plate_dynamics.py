"""plate_dynamics: the surface is an SDOF force plate instead of rigid ground (paper §3.1).

The top plate (datasheet mass, natural frequency and damping ratio from session.toml) sits
on the force sensors; the plate force the model reports is the sensor force. No extra
parameter: the datasheet values are taken as they are (``plate_parameters`` frees them).
"""

from __future__ import annotations

import numpy as np

from . import Effect, ModelContext, plate_si, register


@register
class PlateDynamics(Effect):
    name = "plate_dynamics"
    description = "SDOF force plate (datasheet values) instead of rigid ground"
    flags = {"surface": "plate"}

    def apply(self, params, values, ctx: ModelContext, /):
        out = dict(params)
        n = len(params["mass"])
        for k, v in plate_si(ctx).items():
            out[k] = np.full(n, float(v))
        return out

"""tensionless_contact: the contact cannot become adhesive (Hunt-Crossley-style damping).

A Kelvin-Voigt contact's damper force ``c delta_dot`` is largest at first contact and turns
tensile while the bodies separate (the kernel's ``clip`` rule then ends the contact
early). In a Hunt-Crossley contact the damping grows with the compression,
``c (delta / delta_ref) delta_dot``, so it vanishes at contact and at separation and the
contact cannot pull. One extra parameter: the reference compression ``delta_ref`` as a
fraction of the current model's peak compression ``x_max`` (the kernel's ``hc_delta_ref``
in m); the child's damping ``c`` is refitted with it.

The kernel's law is the pure Hunt-Crossley one, so this effect does not *nest* the
Kelvin-Voigt model (no parameter value gives back the damper's force jump at first
contact): on data without the effect it fits worse, and a weak, partial effect (damping
only partly proportional to the compression) is not representable. A blended law
``c ((1 - s) + s delta / delta_ref)`` in the kernel would make it nested.
"""

from __future__ import annotations

import numpy as np

from ...errors import ModelError
from . import Effect, EffectParam, ModelContext, register


@register
class TensionlessContact(Effect):
    name = "tensionless_contact"
    description = "contact damping vanishes with the compression (Hunt-Crossley style)"
    flags = {"contact": "hunt_crossley"}

    def parameters(self, ctx: ModelContext, /):
        return (EffectParam("hc_delta_ref_frac", 0.1, 3.0, 0.5, "x_max",
                            "compression at which the damping reaches c"),)

    def apply(self, params, values, ctx: ModelContext, /):
        if not np.isfinite(ctx.x_max):
            raise ModelError("tensionless_contact needs the reference x_max", field="x_max")
        out = dict(params)
        out["hc_delta_ref"] = np.asarray(values["hc_delta_ref_frac"], float) * ctx.x_max
        return out

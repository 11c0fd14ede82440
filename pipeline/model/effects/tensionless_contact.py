"""tensionless_contact: the contact damping vanishes with the compression (Hunt-Crossley).

A Kelvin-Voigt contact's damper force ``c delta_dot`` is largest at first contact and turns
tensile while the bodies separate (the kernel's ``clip`` rule then ends the contact
early). In a Hunt-Crossley contact the damping grows with the compression, so it vanishes
at contact and at separation and the contact cannot pull. The kernel's blended law
(``hc_blend`` = s, ``hc_delta_ref`` = delta_ref)::

    F = k delta + c ((1 - s) + s delta / delta_ref) delta_dot

has two coordinates here: the blend ``hc_blend`` = s in [0, 1] and the reference
compression ``delta_ref`` as a fraction ``hc_delta_ref_frac`` of the current model's peak
compression ``x_max`` (the kernel's ``hc_delta_ref`` in m); the child's damping ``c`` is
refitted with them. s = 0 is exactly the Kelvin-Voigt model (the neutral value: the effect
nests the model without it, whatever ``hc_delta_ref_frac``), s = 1 the pure Hunt-Crossley
law, and in between a damping only partly proportional to the compression -- the same
law as the generator's ``tensionless_contact`` of strength s
(:func:`pipeline.synth.dynamics.contact_law`, its ``x_ref_m`` = ``hc_delta_ref``).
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
        return (EffectParam("hc_blend", 0.0, 1.0, 0.0, "-",
                            "share of the damping proportional to the compression "
                            "(0: Kelvin-Voigt, 1: pure Hunt-Crossley)", (True, True)),
                EffectParam("hc_delta_ref_frac", 0.1, 3.0, 0.5, "x_max",
                            "compression at which the proportional damping reaches c"))

    def apply(self, params, values, ctx: ModelContext, /):
        if not np.isfinite(ctx.x_max):
            raise ModelError("tensionless_contact needs the reference x_max", field="x_max")
        out = dict(params)
        out["hc_blend"] = np.asarray(values["hc_blend"], float)
        out["hc_delta_ref"] = np.asarray(values["hc_delta_ref_frac"], float) * ctx.x_max
        return out

"""two_body: a second body DOF, the torso behind the head, through a neck spring and damper.

The head (the identified child mass) meets the plate; the torso follows through the neck.
Three extra parameters: the torso mass as a fraction of the dummy mass, the neck's natural
frequency (with the torso mass) and its damping ratio; handed to the kernel in SI
(``torso_mass`` kg, ``neck_stiffness`` N/m, ``neck_damping`` N*s/m). A tiny torso is the
one-body model.
"""

from __future__ import annotations

import numpy as np

from . import Effect, EffectParam, ModelContext, register


@register
class TwoBody(Effect):
    name = "two_body"
    description = "second body DOF (torso) behind the head through a neck spring-damper"
    flags = {"two_body": True}

    def parameters(self, ctx: ModelContext, /):
        return (EffectParam("torso_mass_frac", 0.02, 1.0, 0.02, "dummy mass",
                            "torso mass / dummy mass", (False, True)),
                EffectParam("neck_freq_hz", 5.0, 200.0, 40.0, "Hz",
                            "neck natural frequency with the torso mass"),
                EffectParam("neck_zeta", 0.02, 1.0, 0.2, "-", "neck damping ratio"))

    def apply(self, params, values, ctx: ModelContext, /):
        out = dict(params)
        mt = np.asarray(values["torso_mass_frac"], float) * ctx.dummy_mass
        w = 2.0 * np.pi * np.asarray(values["neck_freq_hz"], float)
        out["torso_mass"] = mt
        out["neck_stiffness"] = mt * w ** 2
        out["neck_damping"] = 2.0 * np.asarray(values["neck_zeta"], float) * mt * w
        return out

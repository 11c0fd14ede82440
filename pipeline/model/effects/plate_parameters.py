"""plate_parameters: the in-situ plate differs from its datasheet (frequency, damping, mass).

A plate bolted to a foundation rarely has the datasheet's natural frequency and damping:
the mounting adds compliance and friction, and the moving mass may include part of the
sensors. Three extra parameters: the in-situ/datasheet frequency ratio, the in-situ damping
ratio and the in-situ/datasheet top-mass ratio. Needs ``plate_dynamics``.
"""

from __future__ import annotations

from . import Effect, EffectParam, ModelContext, plate_si, register


@register
class PlateParameters(Effect):
    name = "plate_parameters"
    description = "in-situ plate frequency, damping and top mass differ from the datasheet"
    requires = ("plate_dynamics",)

    def parameters(self, ctx: ModelContext, /):
        z0 = ctx.plate_zeta
        return (EffectParam("plate_freq_ratio", 0.6, 1.3, 1.0, "-",
                            "in-situ / datasheet natural frequency"),
                EffectParam("plate_zeta", min(0.002, z0), max(0.15, z0), z0, "-",
                            "in-situ damping ratio"),
                EffectParam("plate_mass_ratio", 0.5, 2.0, 1.0, "-",
                            "in-situ / datasheet moving top mass"))

    def derived(self, values, ctx: ModelContext, /):
        # the in-situ plate in the units of session.toml [plate], to be typed in there
        return {"plate_natural_frequency_hz":
                float(values["plate_freq_ratio"]) * ctx.plate_freq_hz,
                "plate_top_mass_kg": float(values["plate_mass_ratio"]) * ctx.plate_mass}

    def apply(self, params, values, ctx: ModelContext, /):
        out = dict(params)
        out.update(plate_si(ctx, mass_ratio=values["plate_mass_ratio"],
                            freq_ratio=values["plate_freq_ratio"], zeta=values["plate_zeta"]))
        return out

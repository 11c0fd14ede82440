"""sensor_bandwidth: a low-pass in the measurement chain before the 1 kHz sampling.

Force plate amplifiers and acquisition boards filter the signal (anti-alias filters) before
it is sampled. The kernel's sensor chain is a 2nd-order Butterworth low-pass on the plate
force (``sensor=True``, ``sensor_cutoff_hz``). The search coordinate is the filter's time
scale ``1 / cutoff`` in ms, from 0 (an ideal sensor: cutoff = inf, exactly the model
without the effect) to 12.5 ms (80 Hz): the filter's lag grows linearly with it, so the
search resolves high cutoffs as well as low ones. The filter delays the measured force by
about its group delay sqrt(2) / (2 pi cutoff) (:meth:`SensorBandwidth.lag`), by which the
fits' nuisance time shift is offset.
"""

from __future__ import annotations

import math

import numpy as np

from . import Effect, EffectParam, ModelContext, register


@register
class SensorBandwidth(Effect):
    name = "sensor_bandwidth"
    description = "low-pass in the measurement chain before sampling"
    flags = {"sensor": True}

    def parameters(self, ctx: ModelContext, /):
        return (EffectParam("sensor_period_ms", 0.0, 12.5, 0.0, "ms",
                            "1 / low-pass cutoff (0: ideal sensor)", (True, False)),)

    def apply(self, params, values, ctx: ModelContext, /):
        out = dict(params)
        period = np.asarray(values["sensor_period_ms"], float) * 1e-3
        # Cutoffs at or above 0.4 x the step's Nyquist frequency are an ideal sensor
        # (the kernel's discrete filter needs cutoff < Nyquist; its lag there is < dt).
        fmax = 0.2 / ctx.dt
        with np.errstate(divide="ignore"):
            fc = 1.0 / np.maximum(period, 1e-300)
        out["sensor_cutoff_hz"] = np.where((period > 0) & (fc < fmax), fc, np.inf)
        return out

    def lag(self, values, ctx: ModelContext, /):
        # the filter's low-frequency group delay sqrt(2) / omega_c: the measured onset,
        # and with it every detected impact instant, is late by about this much
        period = np.asarray(values["sensor_period_ms"], float) * 1e-3
        ideal = ~((period > 0) & (period > ctx.dt / 0.2))
        return np.where(ideal, 0.0, math.sqrt(2.0) * period / (2.0 * math.pi))

    def derived(self, values, ctx: ModelContext, /):
        p = float(values["sensor_period_ms"])
        return {"sensor_cutoff_hz": 1e3 / p if p > 0 else float("inf")}

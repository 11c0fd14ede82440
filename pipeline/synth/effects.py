"""The effects the generator can switch on, and how a strength maps to their parameters.

Every effect has a *strength* ``s >= 0``: ``s = 0`` is off (the datasheet/ideal value),
``s = 1`` is the "clear" preset, and each parameter moves linearly with ``s`` between the
two (except where stated). ``"weak"`` is a nominal "near the detection limit" preset
(``s = 0.3``); it has not been calibrated against the diagnosis. A dict instead of a number
sets parameters explicitly (keys as in :data:`EFFECTS` ``params``), optionally with a
``"strength"`` key for the ones not given.

``adhesive_contact`` and ``plate_second_mode`` (:data:`UNREGISTERED`) are generator-only
effects, outside the diagnosis library, for testing how the diagnosis reports a gap it cannot name.

``plate_dynamics`` is the exception: it is ON (s = 1) unless set to 0, because the lab's
plate is never rigid; ``s`` scales the plate's compliance (f_n = f_insitu / sqrt(s)), and
its datasheet with it: a softer or stiffer plate, as documented (``plate_parameters`` is the
in-situ plate departing from its datasheet).
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping

from ..errors import ConfigError

V_REF_M_S = math.sqrt(2 * 9.81 * 0.5)
"""Impact speed of a 0.5 m drop (the paper's identification test T02), m/s."""

PRESETS = {"weak": 0.3, "clear": 1.0, "on": 1.0, "off": 0.0}
"""Named strengths accepted wherever a strength is (CLI ``--effect NAME=weak``)."""

ADHESIVE_PULL_OFF_N = 20.0
"""Pull-off force of ``adhesive_contact`` at clear strength, N."""

UNREGISTERED = ("adhesive_contact", "plate_second_mode")
"""Effects of the generator that are deliberately not in the diagnosis library
(:mod:`pipeline.model.effects`): the diagnosis must report them as an unexplained gap."""


@dataclass(frozen=True)
class Effect:
    """One switchable effect of the generator.

    Attributes
    ----------
    name : the effect's name (as in the diagnosis library).
    description : what it does physically.
    params : function strength -> {parameter name: value}; the units are in the names
        (``_hz``, ``_kg``, ``_m``, ``_m_s``; ratios are dimensionless).
    """

    name: str
    description: str
    params: Callable[[float], dict[str, float]]


def _lin(neutral: float, clear: float, s: float) -> float:
    return neutral + s * (clear - neutral)


EFFECTS: dict[str, Effect] = {e.name: e for e in (
    Effect("plate_dynamics",
           "the surface is the SDOF top plate on its sensors (off: rigid ground); strength "
           "scales the plate's compliance, its datasheet's with it",
           lambda s: {"compliance_factor": s}),
    Effect("plate_parameters",
           "in-situ top-plate frequency, damping and mass differ from the datasheet "
           "(370 Hz, 1 %, 15 kg): clear = 333 Hz, 2.5 %, 17.25 kg",
           lambda s: {"natural_frequency_hz": _lin(370.0, 333.0, s),
                      "damping_ratio": _lin(0.01, 0.025, s),
                      "top_mass_kg": _lin(15.0, 17.25, s)}),
    Effect("bilinear_body",
           "head stiffness k1 -> alpha_k*k1 above compression x_bl and damping c1 -> "
           "alpha_c*c1 above compression rate v_bl (paper Fig. 4), smooth switch; with "
           "breaks_per_drop = 1 the break points scale with each drop's impact speed "
           "(x_bl, v_bl are their values at v_ref_m_s), as the paper's fractions of x_max "
           "and v_max do",
           lambda s: {"alpha_k": _lin(1.0, 1.5, s), "alpha_c": _lin(1.0, 0.5, s),
                      "x_bl_m": 2.5e-3, "v_bl_m_s": 1.5, "switch_width": 0.02,
                      "breaks_per_drop": 0.0, "v_ref_m_s": V_REF_M_S}),
    Effect("two_body",
           "a torso mass behind the head through a neck spring and damper",
           lambda s: {"torso_mass_kg": _lin(0.0, 0.12, s), "neck_frequency_hz": 35.0,
                      "neck_damping_ratio": 0.15}),
    Effect("sensor_bandwidth",
           "2nd-order Butterworth anti-alias low-pass before the 1 kHz sampling; the cutoff "
           "is 300 Hz / strength",
           lambda s: {"cutoff_hz": (300.0 / s) if s > 0 else math.inf}),
    Effect("impact_velocity",
           "impact speed below sqrt(2 g h) (release, drag, rotation): factor 1 - 0.05 s with "
           "a per-trial spread 0.005 s",
           lambda s: {"velocity_factor": _lin(1.0, 0.95, s), "factor_sd": _lin(0.0, 0.005, s)}),
    Effect("tensionless_contact",
           "Hunt-Crossley-style contact: damping scaled by (1 - s) + s * delta / x_ref, so "
           "at s = 1 it vanishes with the compression (s capped at 1)",
           lambda s: {"hc_strength": min(s, 1.0), "x_ref_m": 3e-3}),
    Effect("adhesive_contact",
           "the head contact can pull: while the compression is positive the contact "
           "transmits the law's tension down to -pull_off_force_n (clear: 20 N), and it "
           "separates where the tension would exceed it (not in the diagnosis registry)",
           lambda s: {"pull_off_force_n": _lin(0.0, ADHESIVE_PULL_OFF_N, s)}),
    Effect("plate_second_mode",
           "a second top-plate mode: a share mass_share of the top mass under the head is "
           "joined to the rest by a spring-damper tuned to frequency_ratio x the plate's "
           "frequency (damping_ratio); clear: 10 %, 2.6, 3 % (coupled modes about 1 : 2.7; "
           "not in the diagnosis registry)",
           lambda s: {"mass_share": _lin(0.0, 0.1, s), "frequency_ratio": 2.6,
                      "damping_ratio": 0.03}),
)}

PAPER_BILINEAR_CHILD: dict[str, float] = {
    "alpha_k": 1.1, "alpha_c": 0.5, "x_bl_m": 2.55e-3, "v_bl_m_s": 1.566,
    "breaks_per_drop": 1.0, "v_ref_m_s": V_REF_M_S}
"""The paper's bilinear child (§4: alpha_k 1.1, alpha_c 0.5, x_bl = 0.5 x_max, v_bl =
0.5 v_max on m 60 %, 70 Hz, zeta 25 %). The paper gives the break points as fractions of
each simulated drop's maxima; 2.55 mm and 1.566 m/s are those fractions at the
identification drop (T02, 0.5 m: v = 3.132 m/s), and they scale with the impact speed."""

SAMPLE_PLATE_IN_SITU: dict[str, float] = {
    "natural_frequency_hz": 350.0, "damping_ratio": 0.05, "top_mass_kg": 17.25}
"""The sample session's in-situ plate, chosen by ``make calibrate-sample``
(:mod:`pipeline.synth.calibrate`) against the paper's Table 1 only; the record is
``sample_data/calibration.json``."""

SAMPLE_EFFECTS: dict[str, Any] = {"bilinear_body": PAPER_BILINEAR_CHILD,
                                  "plate_parameters": SAMPLE_PLATE_IN_SITU}
"""Effects on in ``sample_data/session`` (besides plate_dynamics): the paper's bilinear
child on an in-situ plate, a real cause withheld from every stage."""


def _suggest(name: str, options: list[str]) -> str:
    close = difflib.get_close_matches(name, options, n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def strength_value(value: Any, /, *, effect: str) -> float:
    """A strength from a number or a preset name ('weak', 'clear', 'on', 'off').

    Raises
    ------
    ConfigError
        If the value is neither a non-negative finite number nor a preset name.
    """
    if isinstance(value, bool):
        return 1.0 if value else 0.0
    if isinstance(value, str):
        key = value.strip().lower()
        if key in PRESETS:
            return PRESETS[key]
        try:
            value = float(key)
        except ValueError:
            raise ConfigError(f"strength {value!r} is not a number or one of "
                              f"{sorted(PRESETS)}{_suggest(key, list(PRESETS))}",
                              field=f"effect {effect}") from None
    try:
        s = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"strength {value!r} is not a number", field=f"effect {effect}") from None
    if not math.isfinite(s) or s < 0:
        raise ConfigError(f"strength must be a finite number >= 0, got {value!r}",
                          field=f"effect {effect}")
    return s


def resolve(effects: Mapping[str, Any] | None, /) -> dict[str, dict[str, float]]:
    """Turn a user's ``{name: strength | {param: value}}`` into full parameter sets.

    Returns ``{name: {"strength": s, **params}}`` for every effect that is on (s > 0 or
    explicit parameters), always including ``plate_dynamics`` unless it was set to 0.

    Raises
    ------
    ConfigError
        Unknown effect or parameter names (with a "did you mean"), bad strengths.
    """
    effects = dict(effects or {})
    names = list(EFFECTS)
    for name in effects:
        if name not in EFFECTS:
            raise ConfigError(f"unknown effect {name!r}{_suggest(name, names)}; known: "
                              f"{', '.join(names)}", field="effects")
    effects.setdefault("plate_dynamics", 1.0)
    out: dict[str, dict[str, float]] = {}
    for name in names:  # registry order: deterministic truth.json
        if name not in effects:
            continue
        value = effects[name]
        if isinstance(value, Mapping):
            value = dict(value)
            s = strength_value(value.pop("strength", 1.0), effect=name)
            params = EFFECTS[name].params(s if s > 0 else 1.0)
            for key, v in value.items():
                if key not in params:
                    raise ConfigError(f"unknown parameter {key!r}{_suggest(key, list(params))}; "
                                      f"known: {', '.join(params)}", field=f"effect {name}")
                try:
                    params[key] = float(v)
                except (TypeError, ValueError):
                    raise ConfigError(f"parameter {key!r} must be a number, got {v!r}",
                                      field=f"effect {name}") from None
            if s == 0 and not value:
                continue
            out[name] = {"strength": s, **params}
        else:
            s = strength_value(value, effect=name)
            if s == 0:
                continue
            out[name] = {"strength": s, **EFFECTS[name].params(s)}
    return out

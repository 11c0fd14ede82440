"""Typed, documented defaults for every stage, and strict loading of a user's config file.

A user config is a TOML file with one table per stage (``[screen]``, ``[peaks]``, ...).
Unknown tables or keys are rejected with a "did you mean" suggestion; values are checked
against the type of the default. Units are SI unless the key's name says otherwise
(``*_deg``, ``*_hz``, ``*_pct``).

Each stage owns its section: the dataclass named ``<Stage>Config`` below. Add fields only
to your own stage's section.
"""

from __future__ import annotations

import dataclasses
import difflib
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_type_hints

from .errors import ConfigError


@dataclass(frozen=True)
class SimulateConfig:
    """Defaults of the contact-model engine (paper §3)."""

    dt: float = 1e-5
    """Integration time step in s."""
    duration: float = 0.03
    """Simulated time after first contact in s."""
    coupling: str = "monolithic"
    """'monolithic' (coupled 2-DOF Newmark) or 'staggered' (the paper's ABM, §3.2)."""
    g: float = 9.81
    """Gravitational acceleration in m/s^2."""


@dataclass(frozen=True)
class IngestConfig:
    """How raw recordings are read."""

    plate_index: int = 0
    """Which force platform of a multi-plate C3D holds the drop (0-based)."""
    saturation_run: int = 3
    """A plate channel sitting at its extreme value for this many samples is 'clipped'."""
    max_nan_run_s: float = 0.0
    """Longest NaN run allowed in the plate's vertical force, in s (0: none allowed)."""


@dataclass(frozen=True)
class ScreenConfig:
    """Trial screening (paper §2)."""

    max_angle_deg: float = 5.0
    """Largest accepted angle between the head-torso line and vertical, in degrees."""
    limb_window_s: float = 0.030
    """A limb striking the plate within this time after the head impact rejects the trial."""
    limb_height_m: float = 0.02
    """A limb marker below plate surface + this height counts as touching, in m."""
    onset_k_sigma: float = 6.0
    """Onset threshold: this many baseline noise standard deviations above the baseline."""
    baseline_s: float = 0.1
    """Length of the pre-impact baseline window used to measure noise, in s."""


@dataclass(frozen=True)
class PeaksConfig:
    """Impact phases A-D and the peak force estimate (paper §2, Fig. 1, Table 1)."""

    poly_order: int = 6
    """Order of the polynomial fitted to the impulse maxima (paper: 6)."""


@dataclass(frozen=True)
class RepresentConfig:
    """Representative trial per drop height (paper §2, Fig. 2)."""

    window_s: float = 0.030
    """Length of the aligned window after impact used for averaging, in s."""
    pre_s: float = 0.005
    """Time kept before the impact instant, in s."""


@dataclass(frozen=True)
class IdentifyConfig:
    """Identification of the child model (paper §4, eq. 7)."""

    identification_test: str = "T02"
    window_s: float = 0.010
    """Cost window after impact start, in s (paper: the first 10 ms, 10 samples at 1 kHz)."""
    mass_range_frac: tuple[float, float] = (0.25, 1.0)
    freq_range_hz: tuple[float, float] = (5.0, 200.0)
    zeta_range: tuple[float, float] = (0.01, 0.70)
    mass_step_frac: float = 0.01
    freq_step_hz: float = 1.0
    zeta_step: float = 0.01
    dt: float = 1e-5
    coupling: str = "staggered"
    """The paper's agent-based scheme by default; 'monolithic' also available."""
    seed: int = 20170101


@dataclass(frozen=True)
class ValidateConfig:
    """Validation on the other heights (paper §4, Figs. 5-8)."""

    window_s: float = 0.015
    """NRMSE window after impact start, in s."""


@dataclass(frozen=True)
class DiagnoseConfig:
    """Sim-to-real gap diagnosis."""

    baseline: str = "linear"
    max_effects: int = 3
    seed: int = 7


@dataclass(frozen=True)
class FloorsConfig:
    """The paper's parametric study of falls on floors (paper §5, Fig. 9)."""

    height_m: float = 0.5
    dt: float = 2e-5
    coupling: str = "monolithic"


@dataclass(frozen=True)
class Config:
    """All stage sections."""

    simulate: SimulateConfig = field(default_factory=SimulateConfig)
    ingest: IngestConfig = field(default_factory=IngestConfig)
    screen: ScreenConfig = field(default_factory=ScreenConfig)
    peaks: PeaksConfig = field(default_factory=PeaksConfig)
    represent: RepresentConfig = field(default_factory=RepresentConfig)
    identify: IdentifyConfig = field(default_factory=IdentifyConfig)
    validate: ValidateConfig = field(default_factory=ValidateConfig)
    diagnose: DiagnoseConfig = field(default_factory=DiagnoseConfig)
    floors: FloorsConfig = field(default_factory=FloorsConfig)


def _suggest(name: str, options: list[str]) -> str:
    close = difflib.get_close_matches(name, options, n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else f" (known: {', '.join(sorted(options))})"


def _coerce(value: Any, typ: Any, where: str, file: str | None) -> Any:
    origin = getattr(typ, "__origin__", None)
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"expected a number, got {value!r}", file=file, field=where)
        return float(value)
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"expected an integer, got {value!r}", file=file, field=where)
        return value
    if typ is str:
        if not isinstance(value, str):
            raise ConfigError(f"expected a string, got {value!r}", file=file, field=where)
        return value
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"expected true or false, got {value!r}", file=file, field=where)
        return value
    if origin is tuple:
        args = typ.__args__
        if not isinstance(value, (list, tuple)) or len(value) != len(args):
            raise ConfigError(f"expected a list of {len(args)} values, got {value!r}",
                              file=file, field=where)
        return tuple(_coerce(v, a, where, file) for v, a in zip(value, args))
    if origin is list:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"expected a list, got {value!r}", file=file, field=where)
        return [_coerce(v, typ.__args__[0], where, file) for v in value]
    return value


def section_from_dict(cls: type, data: dict[str, Any], *, where: str = "",
                      file: str | None = None) -> Any:
    """Build a config dataclass from ``data``, rejecting unknown keys and wrong types.

    Raises
    ------
    ConfigError
        On an unknown key (with a "did you mean") or a value of the wrong type.
    """
    hints = get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    kwargs = {}
    for key, value in data.items():
        if key not in names:
            raise ConfigError(f"unknown key {key!r}{_suggest(key, names)}", file=file,
                              field=f"{where}{key}")
        kwargs[key] = _coerce(value, hints[key], f"{where}{key}", file)
    return cls(**kwargs)


def load(path: str | Path | None = None) -> Config:
    """Load the defaults, overridden by a user TOML file if given.

    Raises
    ------
    ConfigError
        If the file is missing, not TOML, or has unknown sections/keys or wrong types.
    """
    if path is None:
        return Config()
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError("config file not found", file=str(path)) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"not valid TOML: {exc}", file=str(path)) from None
    return from_dict(data, file=str(path))


def from_dict(data: dict[str, Any], *, file: str | None = None) -> Config:
    """Like :func:`load` for an already parsed mapping."""
    hints = get_type_hints(Config)
    sections = [f.name for f in dataclasses.fields(Config)]
    kwargs = {}
    for name, table in data.items():
        if name not in sections:
            raise ConfigError(f"unknown section [{name}]{_suggest(name, sections)}", file=file,
                              field=name)
        if not isinstance(table, dict):
            raise ConfigError("expected a table", file=file, field=name)
        kwargs[name] = section_from_dict(hints[name], table, where=f"{name}.", file=file)
    return Config(**kwargs)


def as_dict(section: Any) -> dict[str, Any]:
    """Plain dict of a config section (recorded in the archive with each stage)."""
    return dataclasses.asdict(section)

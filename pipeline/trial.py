"""The data object that crosses stage boundaries.

In the spirit of Kinetics Toolkit's ``TimeSeries``: time on axis 0, named channels,
events, and an ``info`` mapping carrying units and what was applied. Objects are
immutable; functions return new objects.

Conventions (SI inside the package)
-----------------------------------
* Plate channels: ``Fx, Fy, Fz`` in N, ``Mx, My, Mz`` in N·m, ``COPx, COPy`` in m, in the
  lab frame with z up. ``Fz`` is the **vertical force, compression positive** (the force
  the body exerts on the plate, pointing down, reported as a positive number).
  ``COPx``/``COPy`` are NaN where the plate is unloaded.
* Markers: one ``(n, 3)`` array per marker in m, lab frame, z up, NaN for gaps. Names
  are stripped of a subject prefix (``Name:LFHD`` -> ``LFHD``).
* Times are in s from the start of the recording (``time[0]`` is the first sample).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np

from .errors import InputError

PLATE_CHANNELS = ("Fx", "Fy", "Fz", "Mx", "My", "Mz", "COPx", "COPy")
PLATE_UNITS = {"Fx": "N", "Fy": "N", "Fz": "N", "Mx": "N*m", "My": "N*m", "Mz": "N*m",
               "COPx": "m", "COPy": "m"}


def frozen(a: np.ndarray, /) -> np.ndarray:
    """A read-only float copy of ``a`` (records that others may cache from)."""
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class TimeSeries:
    """Uniformly sampled channels sharing one time axis.

    Parameters
    ----------
    time : ndarray, shape (n,)
        Sample instants in s.
    data : mapping of str to ndarray
        Each array has ``n`` rows on axis 0 (``(n,)`` or ``(n, 3)``).
    units : mapping of str to str
        Unit of each channel (SI).
    rate : float
        Sampling rate in Hz.

    Raises
    ------
    InputError
        If a channel's length differs from ``time`` or the rate is not positive.
    """

    time: np.ndarray
    data: Mapping[str, np.ndarray]
    units: Mapping[str, str]
    rate: float

    def __post_init__(self) -> None:
        t = frozen(self.time)
        if t.ndim != 1:
            raise InputError("time must be one-dimensional", field="time")
        if not (self.rate > 0 and np.isfinite(self.rate)):
            raise InputError(f"sampling rate must be positive, got {self.rate!r}", field="rate")
        data = {}
        for k, v in self.data.items():
            arr = frozen(v)
            if arr.shape[0] != t.shape[0]:
                raise InputError(f"channel has {arr.shape[0]} samples, time has {t.shape[0]}",
                                 field=k)
            data[k] = arr
        object.__setattr__(self, "time", t)
        object.__setattr__(self, "data", MappingProxyType(data))
        object.__setattr__(self, "units", MappingProxyType(dict(self.units)))

    @property
    def n(self) -> int:
        return int(self.time.shape[0])

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.data[name]
        except KeyError:
            raise KeyError(f"no channel {name!r}; channels are {sorted(self.data)}") from None

    def with_data(self, /, **channels: np.ndarray) -> "TimeSeries":
        """Return a new series with channels added or replaced (units kept or 'unknown')."""
        data = dict(self.data)
        data.update(channels)
        units = dict(self.units)
        for k in channels:
            units.setdefault(k, "unknown")
        return TimeSeries(self.time, data, units, self.rate)


@dataclass(frozen=True)
class Trial:
    """One recorded drop.

    Parameters
    ----------
    trial_id : str
        Unique within the session.
    plate : TimeSeries
        Plate channels (see module docstring), typically 1 kHz.
    markers : TimeSeries or None
        Marker trajectories, typically 100 Hz; None if the trial has no motion capture.
    events : mapping of str to float
        Named instants in s (e.g. ``impact``, ``A``, ``B``, ``C``, ``D``).
    info : mapping
        ``test``, ``drop_height_m``, ``source``, ``sha256``, ``manifest`` (the row),
        ``applied`` (list of processing steps applied), and reader-specific facts.
    """

    trial_id: str
    plate: TimeSeries
    markers: TimeSeries | None = None
    events: Mapping[str, float] = field(default_factory=dict)
    info: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.trial_id:
            raise InputError("trial_id must be a non-empty string", field="trial_id")
        if "Fz" not in self.plate.data:
            raise InputError("plate has no vertical force channel", trial=self.trial_id,
                             field="Fz")
        object.__setattr__(self, "events", MappingProxyType(dict(self.events)))
        object.__setattr__(self, "info", MappingProxyType(dict(self.info)))

    def with_events(self, /, **events: float) -> "Trial":
        ev = dict(self.events)
        ev.update({k: float(v) for k, v in events.items()})
        return replace(self, events=ev)

    def with_info(self, /, **info: Any) -> "Trial":
        inf = dict(self.info)
        inf.update(info)
        return replace(self, info=inf)

    def applied(self, /, step: str) -> "Trial":
        """Return a copy with ``step`` appended to ``info['applied']``."""
        steps = list(self.info.get("applied", []))
        steps.append(step)
        return self.with_info(applied=steps)

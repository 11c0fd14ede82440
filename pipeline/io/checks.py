"""Checks that a read trial is usable: NaN runs, clipped plate signals, declared rates.

Each check raises :class:`~pipeline.errors.InputError` (with a ``code`` for ingest's
counts) naming the trial, the channel and what was expected; none modifies data.
"""

from __future__ import annotations

import numpy as np

from ..trial import TimeSeries
from .recording import input_error, longest_nan_run

FORCE_MOMENT = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")
#: No force plate measures more than this (a tonne-scale plate's range is ~50 kN): a
#: larger value is a wrong scale, not a force, N.
MAX_FORCE_N = 1e6


def check_nan_runs(plate: TimeSeries, /, *, trial: str, file: str | None = None,
                   max_nan_run_s: float = 0.0) -> None:
    """Fail if the vertical force has a NaN run longer than ``max_nan_run_s`` (s).

    Raises
    ------
    InputError
        ``code='nan_run'``, with the run's length, start time and the allowed length.
    """
    n, start = longest_nan_run(plate["Fz"])
    allowed = int(np.floor(max_nan_run_s * plate.rate + 1e-9))
    if n > allowed:
        raise input_error("nan_run", f"plate Fz has a run of {n} missing (NaN) samples "
                          f"({n / plate.rate * 1e3:.1f} ms) starting at t = "
                          f"{plate.time[start]:.4f} s; at most {allowed} allowed "
                          f"(ingest.max_nan_run_s = {max_nan_run_s} s)", file=file,
                          trial=trial, field="Fz")


def check_finite(plate: TimeSeries, /, *, trial: str, file: str | None = None) -> None:
    """Fail if a force, moment or COP channel holds an infinite value, or a force beyond
    :data:`MAX_FORCE_N`.

    NaN marks a gap (judged by :func:`check_nan_runs`); an infinity is no measurement a
    plate can make (an overflowed scale or a damaged sample) and would pass silently into
    every estimate.

    Raises
    ------
    InputError
        ``code='non_finite'``, naming the channel, how many samples and the first time.
    """
    for name in FORCE_MOMENT + ("COPx", "COPy"):
        if name not in plate.data:
            continue
        x = np.asarray(plate[name], dtype=float)
        bad = np.isinf(x)
        if bad.any():
            k = int(np.argmax(bad))
            raise input_error("non_finite", f"plate {name} holds {int(bad.sum())} infinite "
                              f"sample(s), the first at t = {plate.time[k]:.4f} s (expected "
                              "finite values; NaN for a gap)", file=file, trial=trial,
                              field=name)
        if name.startswith("F") and np.nanmax(np.abs(x), initial=0.0) > MAX_FORCE_N:
            k = int(np.nanargmax(np.abs(x)))
            raise input_error("non_physical", f"plate {name} reaches {x[k]:.4g} N at t = "
                              f"{plate.time[k]:.4f} s, beyond any force plate's range "
                              f"({MAX_FORCE_N:g} N): check ANALOG:SCALE / GEN_SCALE or the "
                              "calibration", file=file, trial=trial, field=name)


def check_saturation(plate: TimeSeries, /, *, trial: str, file: str | None = None,
                     run: int = 3, min_ratio: float = 50.0) -> None:
    """Fail if a force/moment channel sits at its extreme value for ``run`` samples or more.

    A clipped amplifier or ADC holds its full-scale value, so the channel's largest
    absolute value repeats on consecutive samples. To spare quiet channels (whose extreme
    is a few quantisation steps and may well repeat), the pinned value must also lie
    ``min_ratio`` robust noise standard deviations (1.4826 * MAD) from the median.

    Raises
    ------
    InputError
        ``code='saturated'``, naming the channel, the value, the run length and its time.
    """
    for name in FORCE_MOMENT:
        if name not in plate.data:
            continue
        x = np.asarray(plate[name], dtype=float)
        fin = np.isfinite(x)
        if fin.sum() < run:
            continue
        ax = np.abs(np.where(fin, x, 0.0))
        peak = ax.max()
        if peak == 0:
            continue
        med = np.median(x[fin])
        noise = 1.4826 * np.median(np.abs(x[fin] - med))
        at = ax == peak
        d = np.diff(np.concatenate([[0], at.astype(np.int8), [0]]))
        starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
        k = int(np.argmax(ends - starts))
        length = int(ends[k] - starts[k])
        value = x[starts[k]]
        if length >= run and abs(value - med) > min_ratio * max(noise, 1e-12 * peak):
            raise input_error("saturated", f"plate {name} is clipped: pinned at {value:.6g} "
                              f"{plate.units.get(name, '')} for {length} samples from t = "
                              f"{plate.time[starts[k]]:.4f} s (at least {run} consecutive "
                              "samples at the channel's extreme; ingest.saturation_run)",
                              file=file, trial=trial, field=name)


def check_rate(actual: float | None, declared: float | None, /, *, stream: str, trial: str,
               source: str, file: str | None = None) -> None:
    """Fail if a stream's rate differs from the declared one (0.1 % tolerance).

    Raises
    ------
    InputError
        ``code='rate_mismatch'``, naming both rates and where the declared one came from.
    """
    if declared is None or actual is None:
        return
    if abs(actual - declared) > 1e-3 * declared:
        what = "analog (plate)" if stream == "plate" else "marker"
        raise input_error("rate_mismatch", f"{what} rate is {actual:g} Hz but {declared:g} Hz "
                          f"is declared ({source})", file=file, trial=trial,
                          field=f"{stream}_rate_hz")


__all__ = ["check_nan_runs", "check_finite", "check_saturation", "check_rate"]

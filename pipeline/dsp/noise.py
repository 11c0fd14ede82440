"""Baseline level and noise of the pre-impact force (no I/O).

* **Robust noise** (:func:`robust_noise`): level and noise of a baseline segment as its
  median and robust standard deviation (1.4826 x MAD), insensitive to isolated spikes;
  used by the onset search (:mod:`pipeline.dsp.onset`).
* **Tare** (:func:`tare`): the pre-impact tare, the package's single definition of it.
  The stretch is ``window_s`` long and ends ``guard_s`` before the impact instant (so that
  neither the onset nor an anti-alias filter's pre-ringing leaks into it); the tare is the
  plain mean of the force over it and its noise the sample standard deviation.

Arrays are in SI units (s, N).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

MAD_TO_SIGMA = 1.482602218505602  # 1/Phi^-1(3/4): MAD of a normal variable -> its sigma


# --------------------------------------------------------------------------- baseline
def robust_noise(x: np.ndarray, /) -> tuple[float, float]:
    """Level and noise of a baseline segment.

    Parameters
    ----------
    x : ndarray
        Baseline samples (N). NaN samples are ignored.

    Returns
    -------
    level, sigma : float
        Median and robust standard deviation (1.4826 x MAD; the plain standard deviation if
        the MAD is zero, e.g. for a coarsely quantised signal, the 75th percentile of the
        absolute deviation / 1.15), in the unit of ``x``.

    Raises
    ------
    InputError
        If fewer than 5 finite samples are given.
    """
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size < 5:
        raise InputError(f"baseline has {x.size} finite samples, at least 5 are needed",
                         field="Fz")
    level = float(np.median(x))
    dev = np.abs(x - level)
    sigma = MAD_TO_SIGMA * float(np.median(dev))
    if sigma == 0.0:
        # more than half the samples sit exactly on the level (coarse quantisation or a
        # zeroed flight phase): the 75th percentile of |x - level| of a normal variable is
        # 1.15 sigma, and stays in the clean part with up to 25 % of outliers
        sigma = float(np.quantile(dev, 0.75)) / 1.1503493803760079
    return level, sigma



@dataclass(frozen=True)
class Tare:
    """The pre-impact tare of a vertical force (see :func:`tare`).

    Attributes
    ----------
    level : float
        Mean force over the stretch, N.
    noise_sd : float
        Sample standard deviation (``ddof=1``) of the force over the stretch, N; NaN if the
        stretch holds fewer than 3 samples.
    n : int
        Number of samples in the stretch.
    start, stop : float
        Start and end of the stretch, s (``impact_time - guard_s - window_s`` and
        ``impact_time - guard_s``; the bounds requested, not the first/last sample times).
    """

    level: float
    noise_sd: float
    n: int
    start: float
    stop: float

    def mask(self, time: np.ndarray, /) -> np.ndarray:
        """Which of ``time`` (s) lie in the stretch (the samples :func:`tare` averaged)."""
        return _in_stretch(np.asarray(time, dtype=float), self.start, self.stop)


def _in_stretch(t: np.ndarray, start: float, stop: float) -> np.ndarray:
    # both bounds included, compared exactly: the one definition of the stretch's samples
    return (t >= start) & (t <= stop)


def tare(time: np.ndarray, force: np.ndarray, /, *, impact_time: float, window_s: float,
         guard_s: float) -> Tare:
    """Pre-impact tare: mean and scatter of the force over a stretch just before the impact.

    The stretch holds the samples with
    ``impact_time - guard_s - window_s <= time <= impact_time - guard_s`` (both bounds
    included, compared exactly: a sample instant that lies on a bound only up to float
    rounding may fall either side of it).

    Parameters
    ----------
    time : ndarray, shape (n,)
        Sample instants, s.
    force : ndarray, shape (n,)
        Vertical force, N.
    impact_time : float
        Impact instant, s (on the same clock as ``time``).
    window_s : float
        Length of the stretch, s; > 0.
    guard_s : float
        Gap between the end of the stretch and the impact instant, s; >= 0.

    Returns
    -------
    Tare
        ``level`` (mean, N), ``noise_sd`` (sample standard deviation with ``ddof=1``, N; NaN
        for fewer than 3 samples), ``n`` (samples in the stretch) and the stretch bounds
        ``start``, ``stop`` (s).

    Raises
    ------
    InputError
        If ``time`` and ``force`` are not 1-D arrays of equal length, if ``window_s <= 0``
        or ``guard_s < 0``, if the stretch holds no sample or begins before the
        recording, or if any sample in it is NaN or inf. It never falls back to a tare of
        0 or to a shorter stretch.
    """
    t = np.asarray(time, dtype=float)
    f = np.asarray(force, dtype=float)
    if t.shape != f.shape or t.ndim != 1:
        raise InputError(f"time and force must be 1-D of equal length, got {t.shape} and "
                         f"{f.shape}", field="Fz")
    if not window_s > 0:
        raise InputError(f"the tare window_s must be > 0 s, got {window_s!r}",
                         field="window_s")
    if not guard_s >= 0:
        raise InputError(f"the tare guard_s must be >= 0 s, got {guard_s!r}",
                         field="guard_s")
    stop = float(impact_time - guard_s)
    start = float(stop - window_s)
    sel = _in_stretch(t, start, stop)
    n = int(np.count_nonzero(sel))
    where = (f"the {window_s} s tare stretch ending {guard_s} s before the impact at "
             f"{impact_time:.6f} s")
    if n == 0:
        raise InputError(f"no pre-impact samples in {where}", field="Fz")
    # a stretch that begins before the recording would silently average fewer samples
    # than the definition asks for (half a sample interval of slack for the grid)
    half = 0.5 * float(np.median(np.diff(t))) if t.size > 1 else 0.0
    if t[0] > start + half:
        raise InputError(f"{where} starts {t[0] - start:.4g} s before the recording "
                         f"(which begins {impact_time - t[0]:.4g} s before the impact)",
                         field="Fz")
    vals = f[sel]
    bad = int(np.count_nonzero(~np.isfinite(vals)))
    if bad:
        raise InputError(f"{where} contains NaN or inf ({bad} of {n} samples)", field="Fz")
    noise_sd = float(np.std(vals, ddof=1)) if n >= 3 else float("nan")
    return Tare(level=float(np.mean(vals)), noise_sd=noise_sd, n=n, start=start, stop=stop)

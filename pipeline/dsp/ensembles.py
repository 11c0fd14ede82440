"""Alignment and averaging of trials (represent stage, paper §2; no I/O).

* **Resampling** (:func:`resample_at`): a uniformly sampled signal at arbitrary instants
  (cubic spline, windowed sinc or linear), to put trials on a common grid relative to
  their impacts.
* **Ensemble** (:func:`ensemble`): mean and min/max envelope of the aligned trials; the
  representative trial is the one with the least squared error to the mean.

Arrays are in SI units (s, N).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError


def resample_at(time: np.ndarray, force: np.ndarray, /, *, at: np.ndarray,
                method: str = "cubic") -> np.ndarray:
    """Values of a uniformly sampled signal at arbitrary instants ``at`` (s).

    Parameters
    ----------
    method : {'cubic', 'sinc', 'linear'}
        'cubic': not-a-knot cubic spline; 'sinc': band-limited (Whittaker-Shannon)
        interpolation with a Hann-windowed sinc kernel of 16 samples each side; 'linear'.
        NaN outside the recording.

    Raises
    ------
    InputError
        On an unknown method.
    """
    t = np.asarray(time, dtype=float)
    y = np.asarray(force, dtype=float)
    at = np.asarray(at, dtype=float)
    outside = (at < t[0]) | (at > t[-1])
    if method == "cubic":
        from scipy.interpolate import CubicSpline  # here: ~0.3 s of every stage's start

        out = CubicSpline(t, y)(at)
    elif method == "linear":
        out = np.interp(at, t, y)
    elif method == "sinc":
        dt = (t[-1] - t[0]) / (t.size - 1)
        half = 16
        u = (at - t[0]) / dt
        base = np.floor(u).astype(int)
        ks = np.arange(-half + 1, half + 1)
        idx = base[:, None] + ks[None, :]
        x = u[:, None] - idx
        kern = np.sinc(x) * np.where(np.abs(x) < half, 0.5 * (1 + np.cos(np.pi * x / half)),
                                     0.0)
        valid = (idx >= 0) & (idx < y.size)
        vals = np.where(valid, y[np.clip(idx, 0, y.size - 1)], 0.0)
        out = np.sum(kern * vals, axis=1) / np.maximum(np.sum(kern * valid, axis=1), 1e-12)
    else:
        raise InputError(f"unknown interpolation method {method!r}; expected 'cubic', "
                         "'sinc' or 'linear'", field="method")
    return np.where(outside, np.nan, out)


@dataclass(frozen=True)
class Ensemble:
    """Aligned trials of one test height: grid (s, relative to impact), mean, lower/upper
    envelope (N), per-trial squared distance to the mean (N^2) and the representative index."""

    t: np.ndarray
    traces: np.ndarray
    mean: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    distances: np.ndarray
    representative: int


def ensemble(traces: np.ndarray, /, *, t: np.ndarray) -> Ensemble:
    """Average aligned traces, form the min/max envelope and pick the representative.

    Parameters
    ----------
    traces : ndarray, shape (n_trials, n_t)
        Forces on the common grid ``t`` (N); NaN-free columns only are used.
    t : ndarray, shape (n_t,)
        Grid relative to impact, s.

    Returns
    -------
    Ensemble
        ``distances[i] = sum_t (traces[i] - mean)^2`` (N^2); the representative is the
        trial with the least distance (paper §2: least squared error to the average).

    Raises
    ------
    InputError
        If there are no traces.
    """
    X = np.asarray(traces, dtype=float)
    if X.ndim != 2 or X.shape[0] == 0:
        raise InputError("no aligned traces to average", field="traces")
    mean = np.mean(X, axis=0)
    d = np.sum((X - mean) ** 2, axis=1)
    return Ensemble(np.asarray(t, float), X, mean, X.min(axis=0), X.max(axis=0), d,
                    int(np.argmin(d)))

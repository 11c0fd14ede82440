"""Points A-D of the impact pulse (paper Fig. 1; no I/O).

* **Phases** (:func:`impact_phases`): A is the onset, B the largest sample of the impulse,
  D the first crossing below the baseline level after B (the plate goes into tension;
  interpolated linearly between the two samples), C the highest other local maximum between
  A and D that stands out of the noise (the force dips between it and B by more than the
  onset's noise band, so the rule is the same at any sample rate).

Arrays are in SI units (s, N).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .onset import Onset


@dataclass(frozen=True)
class Phases:
    """Points A-D of paper Fig. 1 on the sampled force.

    Indices are sample indices (-1 if absent); times in s; forces in N relative to the
    baseline level. ``iA`` is the last in-band sample before the rise, ``tA`` the sub-sample
    onset. ``tD`` is interpolated where the force crosses the level; NaN if it never does.
    """

    iA: int
    iB: int
    iC: int
    iD: int
    tA: float
    tB: float
    tC: float
    tD: float
    FB: float
    FC: float
    notes: tuple[str, ...] = ()


def impact_phases(time: np.ndarray, force: np.ndarray, /, *, onset: Onset) -> Phases:
    """Find A (start), B (main peak), C (secondary peak) and D (into tension) after an onset.

    Parameters
    ----------
    time, force : ndarray
        Samples (s, N, compression positive).
    onset : Onset
        From :func:`find_onset` on the same samples.

    Returns
    -------
    Phases
        D is the first sample after B below the baseline level (``tD`` interpolated between
        it and the previous sample); B the largest sample between the onset and D; C the
        highest local maximum in (A, D) other than B that the force between it and B dips
        below by more than the onset's noise band (-1/NaN if there is none).
    """
    t = np.asarray(time, dtype=float)
    y = np.asarray(force, dtype=float) - onset.level
    i1 = onset.index
    notes: list[str] = []
    neg = np.nonzero(y[i1:] < 0.0)[0]
    iD = int(i1 + neg[0]) if neg.size else -1
    stop = iD if iD > 0 else y.size
    iB = int(i1 + np.argmax(y[i1:stop]))
    if iD > 0:
        tD = float(t[iD - 1] + (t[iD] - t[iD - 1]) * y[iD - 1] / (y[iD - 1] - y[iD]))
    else:
        tD = float("nan")
        notes.append("the force never falls below the baseline level after B (no D)")
    inner = np.arange(max(i1, 1), min(stop, y.size - 1))
    # a secondary peak must stand out of the noise: the force between it and B dips by
    # more than the onset's band (k_sigma noise SDs). Without that, at 20 kHz every noise
    # wiggle on the top of the pulse is a local maximum and C would be B's neighbour; at
    # 1 kHz C is a separate plate-ringing crest and the dip is far deeper than the band.
    band = max(onset.threshold - onset.level, 0.0)
    cands = [int(i) for i in inner if i != iB and y[i] > y[i - 1] and y[i] >= y[i + 1]
             and y[i] - np.min(y[min(i, iB):max(i, iB) + 1]) > band]
    if cands:
        iC = max(cands, key=lambda i: y[i])
        tC, FC = float(t[iC]), float(y[iC])
    else:
        iC, tC, FC = -1, float("nan"), float("nan")
        notes.append("no secondary local maximum between A and D")
    return Phases(iA=max(i1 - 1, 0), iB=iB, iC=iC, iD=iD, tA=float(onset.time),
                  tB=float(t[iB]), tC=tC, tD=tD, FB=float(y[iB]), FC=FC, notes=tuple(notes))

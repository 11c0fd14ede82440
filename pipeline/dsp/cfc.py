"""SAE J211-1 / ISO 6487 channel frequency class (CFC) filters and their corridor.

What the standard specifies (SAE J211-1, *Instrumentation for Impact Test, Part 1:
Electronic Instrumentation*, Rev. MAR95, section 4 and Appendix C; ISO 6487:2002, Annex A):

* **Channel frequency classes** CFC 60, 180, 600 and 1000 (Table 1 / Figures 1-2): a data
  channel of class CFC has a flat response (+-0.5 dB) up to ``F_L = CFC`` Hz, is down by
  at most 4 dB at ``F_H = 5/3 CFC`` (100, 300, 1000, 1650 Hz) and falls off above it
  inside the corridor described under :data:`CORRIDOR`.
* **The filter** (Appendix C): a phaseless four-pole Butterworth low-pass made of the
  two-pole Butterworth recursion (J211 eq. C1)::

      Y[t] = a0 X[t] + a1 X[t-1] + a2 X[t-2] + b1 Y[t-1] + b2 Y[t-2]

  run once forward and once backward over the data (the second pass cancels the first
  one's phase). Its coefficients, for sample period ``T`` (s)::

      wd = 2 pi CFC 2.0775                (SAE J211-1; ISO 6487: wd = 2 pi CFC 1.25 5/3)
      wa = sin(wd T / 2) / cos(wd T / 2)  (the bilinear transform's pre-warping)
      a0 = wa^2 / (1 + sqrt(2) wa + wa^2),  a1 = 2 a0,  a2 = a0
      b1 = -2 (wa^2 - 1) / (1 + sqrt(2) wa + wa^2)
      b2 = (-1 + sqrt(2) wa - wa^2) / (1 + sqrt(2) wa + wa^2)

  Where 2.0775 comes from: each pass has the two-pole magnitude ``|H2|^2 = 1 / (1 +
  (f / f_d)^4)`` (analog), so the forward-backward filter is ``1 / (1 + (f / f_d)^4)``; it
  is 3 dB down where ``(f / f_d)^4 = sqrt(2) - 1``, i.e. at ``f_d (sqrt(2) - 1)^(1/4) =
  0.80225 f_d``. Putting that at ``F_H = 5/3 CFC`` gives ``f_d = 2.0775 CFC`` (ISO 6487
  rounds the same ratio 1.2465 to 1.25). The digital filter matches the analog response
  exactly at ``f_d`` (pre-warping); it is 3 dB down at ``5/3 CFC`` only in the limit of
  a high sampling rate (at F_H: -2.8 dB at 10 F_H, -3.0 dB at 100 F_H; J211 rounds F_H
  of CFC 1000 to 1650 Hz, where the analog response is -2.9 dB): inside the corridor.
  These are exactly :func:`scipy.signal.butter` ``(2, f_d, fs=1/T)``'s coefficients; the
  tests check both.
* **Sampling** (J211-1 section 4 / ISO 6487 section 5): the data channel's sample rate
  should be at least ten times ``F_H`` for installations with simple reconstruction
  (linear interpolation between samples): :data:`MIN_RATE_FACTOR`. At 1 kHz that admits
  CFC 60 (F_H = 100 Hz) and no higher class; CFC 1000 needs 16.5 kHz
  (:func:`supported_class`). Commercial tools quote 6 F_H as a hard floor (FlexPro's CFC
  filter documentation, which also lists the same F_H and a -30 dB / -40 dB stop band);
  we use the standard's 10 F_H.
* **Start-up** (Appendix C): the standard leaves the initial conditions to the user and
  recommends pre- and post-event data. :func:`cfc_filter` starts each pass in the
  steady state of its first input sample (the signal assumed at rest before and after
  the record: :func:`scipy.signal.filtfilt` with ``padtype=None``), which is exact for a
  record that begins and ends at a constant level.

Sources read for this module: SAE J211-1 Appendix C's equations as reproduced in
pyavia's ``J211_2pole`` (Whitney, 2021) and D. Hartlen's ``SaeJ211Filter.m`` (2022);
FlexPro (Weisang) "CFC Filter" documentation (the 3 dB frequencies, stop-band
attenuations and the two standards' ``wd``); the J211-1 text on the sampling rate. The
corridor parameters (F_L, F_H, F_N, a-g) are those of J211-1 Figures 1 and 2 / ISO 6487
Figure A.1.

Data arguments are positional-only, options keyword-only (numpy in, numpy out; no I/O).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError

#: The channel frequency classes J211-1 defines filters for.
CLASSES = (60, 180, 600, 1000)
#: ``f_d / CFC`` of the two-pole design frequency: SAE J211-1 Appendix C, ISO 6487 Annex A.
DESIGN_FACTOR = {"sae": 2.0775, "iso": 1.25 * 5.0 / 3.0}
#: J211-1: the sample rate should be at least this many times F_H (simple reconstruction).
MIN_RATE_FACTOR = 10.0


@dataclass(frozen=True)
class Corridor:
    """The J211-1 frequency-response corridor of one channel frequency class.

    Attributes
    ----------
    cfc : int
    f_l, f_h, f_n : float
        Hz: end of the flat band (``F_L``), the -4 dB point (``F_H``), the knee of the
        upper limit (``F_N``).
    stop_db : float
        ``g``: the upper limit's floor in the stop band, dB (-40 for CFC 1000 and 600, -30
        for CFC 180 and 60).

    The limits (J211-1 Figures 1 and 2, letters as there):

    * upper: ``a`` +0.5 dB from 0.1 Hz to ``F_H``, then ``d`` -9 dB/octave to ``F_N``,
      then ``e`` -24 dB/octave down to the floor ``g``;
    * lower: ``a`` -0.5 dB from 0.1 Hz to ``F_L``, ``b`` -1 dB at ``F_L``, falling
      (straight on log frequency) to ``c`` -4 dB at ``F_H``, then ``f`` (infinite slope):
      no lower limit above ``F_H``.
    """

    cfc: int
    f_l: float
    f_h: float
    f_n: float
    stop_db: float

    def upper_db(self, freqs_hz: np.ndarray, /) -> np.ndarray:
        """The upper limit at ``freqs_hz`` (Hz), dB."""
        f = np.asarray(freqs_hz, dtype=float)
        up = np.full(f.shape, 0.5)
        at_n = 0.5 - 9.0 * math.log2(self.f_n / self.f_h)
        mid = (f > self.f_h) & (f <= self.f_n)
        up[mid] = 0.5 - 9.0 * np.log2(f[mid] / self.f_h)
        hi = f > self.f_n
        up[hi] = np.maximum(at_n - 24.0 * np.log2(f[hi] / self.f_n), self.stop_db)
        return up

    def lower_db(self, freqs_hz: np.ndarray, /) -> np.ndarray:
        """The lower limit at ``freqs_hz`` (Hz), dB (``-inf`` above ``F_H``)."""
        f = np.asarray(freqs_hz, dtype=float)
        lo = np.full(f.shape, -np.inf)
        lo[f < self.f_l] = -0.5
        mid = (f >= self.f_l) & (f <= self.f_h)
        lo[mid] = -1.0 - 3.0 * np.log(f[mid] / self.f_l) / math.log(self.f_h / self.f_l)
        return lo


#: J211-1 Figures 1 and 2 (ISO 6487 Figure A.1): F_L, F_H, F_N in Hz and the floor g.
CORRIDOR: dict[int, Corridor] = {
    1000: Corridor(1000, 1000.0, 1650.0, 4150.0, -40.0),
    600: Corridor(600, 600.0, 1000.0, 2500.0, -40.0),
    180: Corridor(180, 180.0, 300.0, 765.0, -30.0),
    60: Corridor(60, 60.0, 100.0, 255.0, -30.0),
}


def _check_class(cfc: int) -> int:
    if isinstance(cfc, bool) or cfc not in CLASSES:
        raise InputError(f"unknown channel frequency class {cfc!r}: expected one of "
                         f"{', '.join(map(str, CLASSES))}", field="cfc")
    return int(cfc)


def _check_standard(standard: str) -> float:
    if standard not in DESIGN_FACTOR:
        raise InputError(f"standard must be 'sae' (J211-1) or 'iso' (ISO 6487), got "
                         f"{standard!r}", field="standard")
    return DESIGN_FACTOR[standard]


def design_frequency_hz(cfc: int, /, *, standard: str = "sae") -> float:
    """The two-pole design (pre-warping) frequency ``wd / 2 pi`` of a class, Hz.

    Raises
    ------
    InputError
        For an unknown class or standard.
    """
    return _check_standard(standard) * _check_class(cfc)


def coefficients(cfc: int, /, *, rate_hz: float,
                 standard: str = "sae") -> tuple[np.ndarray, np.ndarray]:
    """The two-pole recursion's coefficients as scipy's ``(b, a)``.

    ``b = [a0, a1, a2]`` and ``a = [1, -b1, -b2]`` in J211-1's notation (scipy's
    denominator carries the feedback terms with the opposite sign).

    Parameters
    ----------
    cfc : {60, 180, 600, 1000}
    rate_hz : float, keyword-only
        Sampling rate, Hz.
    standard : {'sae', 'iso'}, keyword-only
        Which standard's design factor (:data:`DESIGN_FACTOR`).

    Raises
    ------
    InputError
        For an unknown class or standard, a non-positive rate, or a rate at which the
        design frequency reaches the Nyquist frequency (the bilinear pre-warping has no
        meaning there).
    """
    fd = design_frequency_hz(cfc, standard=standard)
    if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
        raise InputError(f"the sampling rate must be a positive number of Hz, got "
                         f"{rate_hz!r}", field="rate_hz")
    if fd >= 0.5 * rate_hz:
        raise InputError(f"CFC {cfc} needs a design frequency of {fd:g} Hz, at or above the "
                         f"Nyquist frequency {0.5 * rate_hz:g} Hz of {rate_hz:g} Hz data "
                         f"(J211-1 asks for >= {MIN_RATE_FACTOR:g} x F_H = "
                         f"{MIN_RATE_FACTOR * CORRIDOR[cfc].f_h:g} Hz)", field="rate_hz")
    wd = 2.0 * math.pi * fd
    t = 1.0 / rate_hz
    wa = math.sin(wd * t / 2.0) / math.cos(wd * t / 2.0)
    den = 1.0 + math.sqrt(2.0) * wa + wa * wa
    a0 = wa * wa / den
    b1 = -2.0 * (wa * wa - 1.0) / den
    b2 = (-1.0 + math.sqrt(2.0) * wa - wa * wa) / den
    return np.array([a0, 2.0 * a0, a0]), np.array([1.0, -b1, -b2])


def cfc_filter(x: np.ndarray, /, *, rate_hz: float, cfc: int, axis: int = -1,
               standard: str = "sae") -> np.ndarray:
    """Filter ``x`` with the J211-1 phaseless four-pole Butterworth of class ``cfc``.

    Parameters
    ----------
    x : array_like
        Samples (any unit) along ``axis``, uniformly spaced at ``rate_hz``; at least 10.
    rate_hz : float, keyword-only
        Sampling rate, Hz.
    cfc : {60, 180, 600, 1000}, keyword-only
    axis : int, keyword-only
        The time axis.
    standard : {'sae', 'iso'}, keyword-only

    Returns
    -------
    ndarray
        The filtered samples, same shape and unit. Each pass starts in the steady state
        of its first input (module docstring).

    Raises
    ------
    InputError
        For too few or non-finite samples, and as :func:`coefficients`.
    """
    b, a = coefficients(cfc, rate_hz=rate_hz, standard=standard)
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 0 or arr.shape[axis] < 10:
        raise InputError(f"need at least 10 samples along axis {axis} to filter, got shape "
                         f"{arr.shape}", field="x")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{int(np.sum(~np.isfinite(arr)))} non-finite samples: fill or cut "
                         "them before filtering", field="x")
    from scipy import signal  # here: its import is ~0.8 s of every stage's start

    return signal.filtfilt(b, a, arr, axis=axis, padtype=None)


def response_db(cfc: int, /, *, rate_hz: float, freqs_hz: np.ndarray,
                standard: str = "sae") -> np.ndarray:
    """The forward-backward filter's magnitude response at ``freqs_hz`` (Hz), dB.

    Exact for the digital filter: the two-pole recursion's ``|H(e^jw)|^2`` (the backward
    pass multiplies the magnitudes and cancels the phase).

    Raises
    ------
    InputError
        As :func:`coefficients`.
    """
    from scipy import signal

    b, a = coefficients(cfc, rate_hz=rate_hz, standard=standard)
    _, h = signal.freqz(b, a, worN=np.asarray(freqs_hz, dtype=float), fs=rate_hz)
    with np.errstate(divide="ignore"):
        return 20.0 * np.log10(np.abs(h) ** 2)


def supported_class(rate_hz: float, /, *, factor: float = MIN_RATE_FACTOR) -> int | None:
    """The highest channel frequency class a sampling rate supports, or None.

    A class is supported when ``rate_hz >= factor * F_H`` (J211-1: ten times F_H).

    Raises
    ------
    InputError
        For a non-positive rate.
    """
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise InputError(f"the sampling rate must be a positive number of Hz, got "
                         f"{rate_hz!r}", field="rate_hz")
    ok = [c for c in CLASSES if rate_hz >= factor * CORRIDOR[c].f_h * (1 - 1e-12)]
    return max(ok) if ok else None


def class_support(rate_hz: float, /, *, factor: float = MIN_RATE_FACTOR) -> dict:
    """What a sampling rate supports, per class (for reports and caveats).

    Returns
    -------
    dict
        ``rate_hz``, ``highest`` (:func:`supported_class`), ``rule`` (text) and
        ``classes``: per class ``{"f_h_hz", "min_rate_hz", "supported"}``.
    """
    best = supported_class(rate_hz, factor=factor)
    return {"rate_hz": float(rate_hz), "highest": best,
            "rule": f"SAE J211-1: sample rate >= {factor:g} x F_H",
            "classes": {str(c): {"f_h_hz": CORRIDOR[c].f_h,
                                 "min_rate_hz": factor * CORRIDOR[c].f_h,
                                 "supported": best is not None and c <= best}
                        for c in CLASSES}}


__all__ = ["CLASSES", "DESIGN_FACTOR", "MIN_RATE_FACTOR", "Corridor", "CORRIDOR",
           "design_frequency_hz", "coefficients", "cfc_filter", "response_db",
           "supported_class", "class_support"]

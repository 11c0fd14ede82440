"""Tests of pipeline.dsp.ensembles: resampling on a common grid and the ensemble.

Truth comes from a band-limited analytic signal and small hand-made trace sets.
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pipeline.dsp.ensembles import ensemble, resample_at
from pipeline.errors import InputError


DT = 1e-3


@pytest.mark.parametrize("method,tol", [("cubic", 2e-3), ("sinc", 2e-3), ("linear", 3e-2)])
def test_resample_band_limited_signal(method, tol):
    t = np.arange(400) * DT
    f = lambda x: np.sin(2 * np.pi * 40 * x) + 0.5 * np.cos(2 * np.pi * 90 * x)  # noqa: E731
    at = np.linspace(0.1, 0.3, 777)
    assert_allclose(resample_at(t, f(t), at=at, method=method), f(at), atol=tol * 1.5)
    assert np.isnan(resample_at(t, f(t), at=np.array([-0.1]), method=method)[0])
    with pytest.raises(InputError, match="unknown interpolation method 'fft'"):
        resample_at(t, f(t), at=at, method="fft")


def test_ensemble_mean_envelope_representative():
    t = np.arange(5) * DT
    X = np.array([[0, 1, 2, 1, 0], [0, 2, 4, 2, 0], [0, 1.4, 3.2, 1.6, 0.2]], float)
    e = ensemble(X, t=t)
    assert_allclose(e.mean, X.mean(axis=0), rtol=1e-15)
    assert_allclose(e.lower, X.min(axis=0))
    assert_allclose(e.upper, X.max(axis=0))
    assert_allclose(e.distances, ((X - X.mean(axis=0)) ** 2).sum(axis=1), rtol=1e-15)
    assert e.representative == 2
    with pytest.raises(InputError, match="no aligned traces"):
        ensemble(np.zeros((0, 5)), t=t)

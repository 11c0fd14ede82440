"""Tests of pipeline.dsp.kinematics: the head's speed at impact from its height."""

import numpy as np
import pytest

from pipeline.dsp.kinematics import head_speed
from pipeline.errors import InputError


def test_head_speed_is_exact_on_free_fall_and_nan_without_samples():
    """Noise-free parabolic fall: the fitted speed is exact; too few finite samples in the
    stretch give NaN, never a guess."""
    g, v, t_imp = 9.81, 3.0, 0.3
    t = np.arange(0, 0.6, 0.01)
    tau = t - t_imp
    z = 0.1 - v * tau - 0.5 * g * tau ** 2
    assert head_speed(t, z, impact_time=t_imp, g=g) == pytest.approx(v, rel=1e-9)
    hidden = np.where((tau > -0.1) & (tau < 0.0), np.nan, z)
    assert np.isnan(head_speed(t, hidden, impact_time=t_imp, g=g))


def test_head_speed_errors():
    t = np.arange(10) * 0.01
    with pytest.raises(InputError, match="time and height must be 1-D of equal length"):
        head_speed(t, t[:-1], impact_time=0.05, g=9.81)
    with pytest.raises(InputError, match="the fitted stretch needs start < stop"):
        head_speed(t, t, impact_time=0.05, g=9.81, start=-0.01, stop=-0.02)

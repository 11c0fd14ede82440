"""Surfaces: the paper's force plate defaults, floors, validation."""

import math

import numpy as np
import pytest

from pipeline.errors import ModelError
from pipeline.model.surfaces import Rigid, SDOFSurface, floor, force_plate


def test_force_plate_defaults_are_the_papers_amti_plate():
    p = force_plate()
    w = 2 * math.pi * 370.0
    np.testing.assert_allclose(p.mass, 15.0, rtol=0)
    np.testing.assert_allclose(p.stiffness, 15.0 * w * w, rtol=1e-15)
    np.testing.assert_allclose(p.damping, 2 * 0.01 * 15.0 * w, rtol=1e-14)
    np.testing.assert_allclose(p.natural_frequency_hz, 370.0, rtol=1e-14)


def test_floor_is_an_sdof_of_the_given_modal_parameters():
    f = floor(3500.0, 10.0, 0.01)
    assert isinstance(f, SDOFSurface)
    np.testing.assert_allclose(f.natural_frequency_hz, 10.0, rtol=1e-14)
    np.testing.assert_allclose(f.damping / (2 * math.sqrt(f.stiffness * f.mass)), 0.01, rtol=1e-13)


def test_rigid_has_no_frequency():
    assert Rigid().natural_frequency_hz == 0.0


@pytest.mark.parametrize("args, match", [
    ((-15.0, 370.0, 0.01), "surface mass must be a positive"),
    ((15.0, 0.0, 0.01), r"surface natural frequency \(Hz\) must be a positive"),
    ((15.0, 370.0, 1.5), r"surface damping ratio must satisfy 0 <= zeta < 1"),
])
def test_bad_surface_values(args, match):
    with pytest.raises(ModelError, match=match):
        floor(*args)


def test_direct_constructor_validation():
    with pytest.raises(ModelError, match="surface damping must be a finite number >= 0"):
        SDOFSurface(15.0, 1e6, -1.0)
    with pytest.raises(ModelError, match="surface stiffness must be a positive"):
        SDOFSurface(15.0, float("inf"), 1.0)

"""The lab frame (pipeline.io.labframe): one proper rotation per vertical axis, and the
vertical read from plate normals."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pipeline.errors import InputError
from pipeline.io.labframe import AXES, lab_rotation, vertical_from_normals

UNIT = {"x": (1, 0, 0), "y": (0, 1, 0), "z": (0, 0, 1)}


@pytest.mark.parametrize("axis", AXES)
def test_each_rotation_is_proper_and_turns_its_axis_up(axis):
    rot = lab_rotation(axis)
    assert_allclose(rot @ rot.T, np.eye(3), atol=0)
    assert_allclose(np.linalg.det(rot), 1.0, rtol=1e-15)
    up = np.array(UNIT[axis[-1]], float) * (-1 if axis.startswith("-") else 1)
    assert_allclose(rot @ up, [0, 0, 1], atol=0)


def test_plus_sign_and_case_are_accepted():
    assert_allclose(lab_rotation("+Y"), lab_rotation("y"), atol=0)


def test_vertical_from_normals():
    assert vertical_from_normals([np.array([0.01, -1.0, 0.02])]) == "y"
    assert vertical_from_normals([np.array([0, 0, -2.0]), np.array([0, 0.05, 1.0])]) == "z"
    assert vertical_from_normals([np.zeros(3)]) is None
    assert vertical_from_normals([]) is None


def test_tilted_or_disagreeing_plates_need_a_declared_axis():
    tilted = np.array([0.0, np.sin(np.radians(20)), np.cos(np.radians(20))])
    with pytest.raises(InputError, match=r"plate 1: its FORCE_PLATFORM:CORNERS are tilted "
                       r"20.0 deg from the nearest lab axis \(Z\).*declare \[lab\] "
                       "vertical_axis"):
        vertical_from_normals([tilted])
    with pytest.raises(InputError, match=r"lie in different planes \(normals along z, y\)"):
        vertical_from_normals([np.array([0, 0, 1.0]), np.array([0, 1.0, 0])])

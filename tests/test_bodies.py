"""Child body models: modal conversion, bilinear switching, validation."""

import math

import numpy as np
import pytest

from pipeline.errors import ModelError
from pipeline.model.bodies import BilinearBody, LinearBody, modal_to_kc


def test_from_modal_gives_k_and_c_of_the_sdof():
    b = LinearBody.from_modal(0.21, 70.0, 0.25)
    w = 2 * math.pi * 70.0
    np.testing.assert_allclose(b.stiffness, 0.21 * w * w, rtol=1e-15)
    np.testing.assert_allclose(b.damping, 2 * 0.25 * 0.21 * w, rtol=1e-14)
    # the conversion round-trips: f = sqrt(k/m)/(2 pi), zeta = c / (2 sqrt(k m))
    np.testing.assert_allclose(math.sqrt(b.stiffness / b.mass) / (2 * math.pi), 70.0, rtol=1e-14)
    np.testing.assert_allclose(b.damping / (2 * math.sqrt(b.stiffness * b.mass)), 0.25, rtol=1e-14)


def test_linear_body_coefficients_are_constant():
    b = LinearBody(0.2, 1000.0, 3.0)
    assert b.coefficients(1.0, -5.0) == (1000.0, 3.0)
    assert b.coefficients(0.0, 0.0) == (1000.0, 3.0)


def test_bilinear_switches_on_previous_displacement_and_velocity_magnitudes():
    b = BilinearBody(0.2, 1000.0, 3.0, x_bl=0.01, v_bl=0.5, alpha_k=2.0, alpha_c=0.5)
    assert b.coefficients(0.005, 0.1) == (1000.0, 3.0)
    assert b.coefficients(0.02, 0.1) == (2000.0, 3.0)
    assert b.coefficients(-0.02, -0.6) == (2000.0, 1.5)   # magnitudes, as in the paper
    assert b.coefficients(0.01, 0.5) == (1000.0, 3.0)     # switch strictly beyond the break
    assert b.max_stiffness == 2000.0


def test_bilinear_from_modal_matches_linear_below_the_break_points():
    b = BilinearBody.from_modal(0.21, 70.0, 0.25, x_bl=0.003, v_bl=1.0, alpha_k=1.5,
                                alpha_c=0.7)
    lin = LinearBody.from_modal(0.21, 70.0, 0.25)
    assert (b.k1, b.c1) == (lin.stiffness, lin.damping)
    np.testing.assert_allclose((b.k2, b.c2), (1.5 * lin.stiffness, 0.7 * lin.damping), rtol=1e-15)


@pytest.mark.parametrize("args, match", [
    ((-0.2, 70.0, 0.25), "body mass must be a positive"),
    ((0.0, 70.0, 0.25), "body mass must be a positive"),
    ((0.2, -1.0, 0.25), "natural frequency"),
    ((0.2, 70.0, 1.0), r"0 <= zeta < 1"),
    ((0.2, 70.0, -0.1), r"0 <= zeta < 1"),
    ((0.2, 70.0, float("nan")), r"0 <= zeta < 1"),
])
def test_from_modal_rejects_bad_values(args, match):
    with pytest.raises(ModelError, match=match):
        LinearBody.from_modal(*args)


def test_direct_constructor_validation():
    with pytest.raises(ModelError, match="body stiffness must be a positive"):
        LinearBody(0.2, 0.0, 1.0)
    with pytest.raises(ModelError, match="body damping must be a finite number >= 0"):
        LinearBody(0.2, 10.0, -1.0)
    with pytest.raises(ModelError, match=r"bilinear x_bl \(m\) must be a positive"):
        BilinearBody(0.2, 10.0, 1.0, x_bl=0.0, v_bl=1.0, alpha_k=1.0, alpha_c=1.0)
    with pytest.raises(ModelError, match="bilinear alpha_k must be a positive"):
        BilinearBody(0.2, 10.0, 1.0, x_bl=0.1, v_bl=1.0, alpha_k=0.0, alpha_c=1.0)
    with pytest.raises(ModelError, match="bilinear alpha_c must be a finite number >= 0"):
        BilinearBody(0.2, 10.0, 1.0, x_bl=0.1, v_bl=1.0, alpha_k=1.0, alpha_c=-2.0)


def test_modal_to_kc_names_the_part():
    with pytest.raises(ModelError, match="surface mass"):
        modal_to_kc(-1.0, 10.0, 0.1, what="surface")

"""Unit conversion at the reader edge (pipeline.io.recording)."""

from __future__ import annotations

import pytest
from numpy.testing import assert_allclose

from pipeline.errors import InputError
import numpy as np

from pipeline.io.labframe import lab_rotation
from pipeline.io.recording import check_vertical, force_factor, length_factor, moment_factor


def test_known_units_convert_to_si():
    # exact factors: tolerance only for float representation
    assert_allclose([length_factor("mm"), length_factor("m"), force_factor("N"),
                     moment_factor("N.mm"), moment_factor("Nm")],
                    [1e-3, 1.0, 1.0, 1e-3, 1.0], rtol=1e-15)


# every spelling issue 12 lists, as labs write them, in any case
SPELLINGS = [
    (force_factor, "N", 1.0), (force_factor, "nt", 1.0), (force_factor, "Newtons", 1.0),
    (force_factor, "NEWTONS", 1.0), (force_factor, "kN", 1e3),
    (moment_factor, "N.mm", 1e-3), (moment_factor, "Nmm", 1e-3), (moment_factor, "ntmm", 1e-3),
    (moment_factor, "N*mm", 1e-3), (moment_factor, "NMM", 1e-3), (moment_factor, "N.m", 1.0),
    (moment_factor, "Nmete", 1.0),
    (length_factor, "mm", 1e-3), (length_factor, "m", 1.0), (length_factor, "mete", 1.0),
    (length_factor, "meters", 1.0), (length_factor, "Meters", 1.0), (length_factor, "MM", 1e-3),
]


@pytest.mark.parametrize("fn, unit, factor", SPELLINGS)
def test_lab_spellings_convert(fn, unit, factor):
    assert_allclose(fn(unit), factor, rtol=1e-15)


@pytest.mark.parametrize("fn, unit, match", [
    (length_factor, "inch", r"length unit 'inch' not understood \(expected mm, cm or m"),
    (force_factor, "lbf", r"force unit 'lbf' not understood \(expected N, 'nt', 'Newtons' "
     r"or kN\)"),
    (moment_factor, "ft.lb", r"moment unit 'ft.lb' not understood \(expected N\*mm, N.mm, "
     r"Nmm, 'ntmm' or N\*m\)"),
    (force_factor, "V", r"force unit 'V' not understood"),
])
def test_unknown_units_name_file_field_and_what_was_expected(fn, unit, match):
    with pytest.raises(InputError, match=match) as exc:
        fn(unit, file="a.c3d", field="POINT:UNITS")
    assert "a.c3d" in str(exc.value) and "POINT:UNITS" in str(exc.value)


def test_horizontal_load_fails_naming_the_file_axis():
    f = np.zeros((100, 3))
    f[50] = [10.0, 700.0, 300.0]  # 'Fy' carries the load: a y-up file read as z-up
    with pytest.raises(InputError, match=r"plate 2: the horizontal force Fy \(the file's "
                       r"\+Y axis\) peaks at 700.0 N, above the vertical Fz's 300.0 N.*"
                       r"set \[lab\] vertical_axis = 'y'"):
        check_vertical(f, plate=2, lab=np.eye(3), chosen_from="the default")
    # the same force, read through a y-up rotation, names the file's Z
    with pytest.raises(InputError, match=r"the file's -Z axis"):
        check_vertical(f, plate=1, lab=lab_rotation("y"), chosen_from="x",
                                    min_load_n=20.0)


def test_vertical_load_and_unloaded_plates_pass():
    f = np.zeros((100, 3))
    f[50] = [100.0, 50.0, 800.0]
    check_vertical(f, plate=1, lab=np.eye(3), chosen_from="x", min_load_n=20.0)
    noise = np.full((100, 3), [3.0, 2.0, 1.0])  # unloaded: below min_load_n, not judged
    check_vertical(noise, plate=1, lab=np.eye(3), chosen_from="x",
                                min_load_n=20.0)

"""Unit conversion at the reader edge (pipeline.io.recording)."""

from __future__ import annotations

import pytest
from numpy.testing import assert_allclose

from pipeline.errors import InputError
from pipeline.io.recording import force_factor, length_factor, moment_factor


def test_known_units_convert_to_si():
    # exact factors: tolerance only for float representation
    assert_allclose([length_factor("mm"), length_factor("m"), force_factor("N"),
                     moment_factor("N.mm"), moment_factor("Nm")],
                    [1e-3, 1.0, 1.0, 1e-3, 1.0], rtol=1e-15)


@pytest.mark.parametrize("fn, unit, match", [
    (length_factor, "inch", r"length unit 'inch' not understood \(expected mm, cm or m\)"),
    (force_factor, "lbf", r"force unit 'lbf' not understood \(expected N or kN\)"),
    (moment_factor, "ft.lb", r"moment unit 'ft.lb' not understood \(expected N\*mm or N\*m\)"),
])
def test_unknown_units_name_file_field_and_what_was_expected(fn, unit, match):
    with pytest.raises(InputError, match=match) as exc:
        fn(unit, file="a.c3d", field="POINT:UNITS")
    assert "a.c3d" in str(exc.value) and "POINT:UNITS" in str(exc.value)

"""C3D reader quirks, each against a file of known content written with ezc3d."""

from __future__ import annotations

import ezc3d
import numpy as np
import pytest
from numpy.testing import assert_allclose

from c3d_factory import make_drop_c3d
from pipeline.errors import InputError
from pipeline.io.c3d import read_c3d

TOL_N = 1e-3      # N: float32 storage of a few hundred N
TOL_COP = 1e-6    # m


def _read(tmp_path, **kw):
    p = tmp_path / "t.c3d"
    truth = make_drop_c3d(p, noise_n=0.0, **kw)
    return read_c3d(p), truth, p


def _check_plate(rec, truth, *, cop_tol=TOL_COP):
    ts = rec.plate(0)
    assert_allclose(ts["Fz"], truth["fz"], atol=TOL_N)
    assert_allclose(ts["Fx"], truth["fx"], atol=TOL_N)
    loaded = truth["fz"] > 20
    assert_allclose(ts["COPx"][loaded], truth["cop_lab_m"][0], atol=cop_tol)
    assert_allclose(ts["COPy"][loaded], truth["cop_lab_m"][1], atol=cop_tol)
    assert np.isnan(ts["COPx"][truth["fz"] == 0]).all()
    return ts


def test_vicon_style_file(tmp_path):
    rec, truth, _ = _read(tmp_path)
    ts = _check_plate(rec, truth)
    assert ts.rate == 1000.0 and ts.n == 1000 and rec.markers.rate == 100.0
    assert rec.info["plates"][0]["axes_from"] == "FORCE_PLATFORM:CORNERS"
    assert not any("negated" in a for a in rec.info["plates"][0]["applied"])
    assert_allclose(rec.markers["LFHD"], truth["markers"]["LFHD"], atol=1e-6)


def test_origin_offset_is_used(tmp_path):
    # a large shear makes the 40 mm sensor depth matter: the COP from the moments about
    # the sensor origin without the ORIGIN correction is millimetres off, the reader's isn't
    rec, truth, p = _read(tmp_path, fx_n=60.0)
    _check_plate(rec, truth)
    a = ezc3d.c3d(str(p))["data"]["analogs"][0]
    k = int(np.argmax(truth["fz"]))
    naive_x = truth["centre_m"][0] + (-a[4, k] * 1e-3) / a[2, k]  # -My/Fz, plate x = lab x
    assert abs(naive_x - truth["cop_lab_m"][0]) > 5e-3
    assert abs(rec.plate(0)["COPx"][k] - truth["cop_lab_m"][0]) < TOL_COP


@pytest.mark.parametrize("point_units,moment_units", [("mm", "Nmm"), ("m", "Nm"), ("mm", "N.m"),
                                                      ("m", "N.mm")])
def test_units_converted_to_si(tmp_path, point_units, moment_units):
    rec, truth, _ = _read(tmp_path, point_units=point_units, moment_units=moment_units)
    _check_plate(rec, truth)
    assert_allclose(rec.markers["RTOE"], truth["markers"]["RTOE"], atol=1e-6)


def test_type4_cal_matrix(tmp_path):
    rec, truth, p = _read(tmp_path, plate_type=4)
    _check_plate(rec, truth)
    assert "CAL_MATRIX applied (TYPE 4)" in rec.info["plates"][0]["applied"]
    # the channels really are volts: without the matrix Fz would be off by its gain
    volts = ezc3d.c3d(str(p))["data"]["analogs"][0, 2]
    assert np.max(np.abs(volts)) < 1.0


def test_scale_and_gen_scale_not_applied_twice(tmp_path):
    rec, truth, p = _read(tmp_path, analog_scale=2.0, gen_scale=3.0)
    params = ezc3d.c3d(str(p))["parameters"]["ANALOG"]
    assert params["SCALE"]["value"][0] == 2.0 and params["GEN_SCALE"]["value"][0] == 3.0
    _check_plate(rec, truth)


def test_channel_mapping_prefixes_duplicates_first_frame_and_ratio(tmp_path):
    rec, truth, _ = _read(tmp_path, shuffle_channels=True, analog_rate=1080.0,
                          point_rate=120.0, first_frame=695, subject_prefix="Infant:",
                          analog_prefix="Force.", duplicate_marker=True)
    ts = _check_plate(rec, truth)
    assert rec.info["plates"][0]["channels"] == truth["plate_channels"]
    assert rec.info["first_frame"] == 695
    assert rec.info["start_time_s"] == pytest.approx(694 / 120.0)
    assert ts.time[0] == 0.0 and rec.markers.time[0] == 0.0
    assert ts.n == 9 * rec.markers.n
    assert "LFHD_2" in rec.markers.data and rec.info["renamed_markers"] == {"LFHD_2": "LFHD"}
    assert all(":" not in k for k in rec.markers.data)


@pytest.mark.parametrize("style", ["nan", "zeros"])
def test_marker_gaps_are_nan(tmp_path, style):
    rec, truth, _ = _read(tmp_path, marker_gaps=[("LFIN", 20, 7)], gap_style=style)
    lfin = rec.markers["LFIN"]
    assert np.isnan(lfin[20:27]).all() and np.isfinite(lfin[:20]).all()
    assert np.isfinite(lfin[27:]).all()
    assert rec.info["marker_gap_samples"] == 7


def test_empty_unit_strings_fall_back(tmp_path):
    rec, truth, _ = _read(tmp_path, empty_units=True)
    _check_plate(rec, truth)
    assert rec.info["plates"][0]["moment_units"] == ["Nmm"] * 3


def test_plate_z_up_corners(tmp_path):
    rec, truth, _ = _read(tmp_path, z_down=False)
    _check_plate(rec, truth)
    assert_allclose(np.asarray(rec.info["plates"][0]["rotation"]), np.eye(3), atol=1e-12)


def test_action_convention_is_negated_and_noted(tmp_path):
    rec, truth, _ = _read(tmp_path, action_convention=True)
    _check_plate(rec, truth)
    assert any("negated to the ground reaction" in a for a in rec.info["plates"][0]["applied"])


def test_cop_threshold(tmp_path):
    p = tmp_path / "t.c3d"
    truth = make_drop_c3d(p, noise_n=0.0)
    ts = read_c3d(p, cop_min_fz_n=100.0).plate(0)
    assert np.isnan(ts["COPx"][truth["fz"] < 100.0]).all()
    assert np.isfinite(ts["COPx"][truth["fz"] >= 100.0]).all()


def test_unsupported_type_is_a_plate_error(tmp_path):
    rec, _, _ = _read(tmp_path, plate_type_written=3)
    with pytest.raises(InputError, match=r"plate 1: FORCE_PLATFORM:TYPE 3 is not supported "
                       r"\(supported: 2, 4\)"):
        rec.plate(0)
    assert rec.markers is not None  # the rest of the file still reads


def test_degenerate_corners_need_a_declared_axis(tmp_path):
    rec, truth, p = _read(tmp_path, degenerate_corners=True)
    with pytest.raises(InputError, match=r"plate 1: FORCE_PLATFORM:CORNERS absent or "
                       "degenerate; declare \\[plate\\] vertical_axis"):
        rec.plate(0)
    ts = read_c3d(p, vertical_axis="-z").plate(0)
    assert_allclose(ts["Fz"], truth["fz"], atol=TOL_N)
    with pytest.raises(InputError, match="vertical_axis must be 'z' or '-z', got 'up'"):
        read_c3d(p, vertical_axis="up").plate(0)


def test_second_plate_missing_channels_keeps_first(tmp_path):
    rec, truth, _ = _read(tmp_path, second_plate=True, bad_plate2_channels=True)
    _check_plate(rec, truth)
    with pytest.raises(InputError, match=r"plate 2: FORCE_PLATFORM:CHANNEL names analog "
                       r"channel\(s\) 16, 17, 18, 19, 20, 21, but the file has only 8"):
        rec.plate(1)


def test_type4_identity_cal_passes_values_through(tmp_path):
    rec, truth, _ = _read(tmp_path, plate_type=4, cal_matrix=np.eye(6))
    _check_plate(rec, truth)

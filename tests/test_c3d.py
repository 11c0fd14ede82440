"""C3D reader quirks, each against a file of known content written with ezc3d."""

from __future__ import annotations

import struct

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
    rec, _, _ = _read(tmp_path, plate_type_written=5)
    with pytest.raises(InputError, match=r"plate 1: FORCE_PLATFORM:TYPE 5 is not supported "
                       r"\(supported: 1, 2, 3, 4\)"):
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


# ----------------------------------------------------------------- issue 12: every plate type
def _ezc3d_plate(p):
    return ezc3d.c3d(str(p), extract_forceplat_data=True)["data"]["platform"][0]


@pytest.mark.parametrize("plate_type", [1, 3])
def test_type1_and_type3_match_truth_and_ezc3d(tmp_path, plate_type):
    rec, truth, p = _read(tmp_path, plate_type=plate_type, fx_n=40.0)
    ts = _check_plate(rec, truth, cop_tol=1e-5)
    assert rec.info["plates"][0]["type"] == plate_type
    # ezc3d's own extraction (independent C++): file axes, mm, the recorded sign (the
    # factory writes the Vicon convention, Fz negative under load)
    ref = _ezc3d_plate(p)
    rot = np.asarray(rec.info["plates"][0]["rotation"])
    assert_allclose(np.column_stack([ts["Fx"], ts["Fy"], ts["Fz"]]).T, ref["force"],
                    atol=TOL_N)
    loaded = truth["fz"] > 20
    assert_allclose(ts["COPx"][loaded] * 1e3, ref["center_of_pressure"][0][loaded], atol=1e-2)
    assert_allclose(ts["COPy"][loaded] * 1e3, ref["center_of_pressure"][1][loaded], atol=1e-2)
    assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)


def test_type3_origin_gives_sensor_offsets_and_surface_depth(tmp_path):
    # a and b set the moment arms: other offsets written -> the same truth recovered
    rec, truth, _ = _read(tmp_path, plate_type=3, kistler_ab_mm=(210.0, 350.0),
                          cop_offset_m=(0.15, -0.2), fx_n=60.0)
    _check_plate(rec, truth, cop_tol=1e-5)
    assert_allclose(rec.info["plates"][0]["origin_m"], [0.0, 0.0, -0.04], atol=1e-9)


def test_type3_unitless_channels_are_taken_as_newtons_with_a_warning(tmp_path):
    p = tmp_path / "t.c3d"
    truth = make_drop_c3d(p, plate_type=3, noise_n=0.0)
    c = ezc3d.c3d(str(p))
    units = list(c["parameters"]["ANALOG"]["UNITS"]["value"])
    c["parameters"]["ANALOG"]["UNITS"]["value"] = ["ADC"] * 8 + units[8:]
    c.write(str(p))
    rec = read_c3d(p)
    _check_plate(rec, truth, cop_tol=1e-5)
    assert any("unit 'ADC': its values (after ANALOG:SCALE) are taken as N" in w
               for w in rec.info["plates"][0]["warnings"])


def test_unknown_plate_unit_names_the_channel(tmp_path):
    p = tmp_path / "t.c3d"
    make_drop_c3d(p, noise_n=0.0)
    c = ezc3d.c3d(str(p))
    units = list(c["parameters"]["ANALOG"]["UNITS"]["value"])
    c["parameters"]["ANALOG"]["UNITS"]["value"] = ["lbf"] + units[1:]
    c.write(str(p))
    with pytest.raises(InputError, match=r"field FORCE_PLATFORM plate 1 channel Fx1 "
                       r"\(ANALOG:UNITS\): force unit 'lbf' not understood \(expected N"):
        read_c3d(p).plate(0)


# ----------------------------------------------------------------- issue 12: the lab frame
def test_y_up_lab_is_found_from_the_plate_geometry(tmp_path):
    rec, truth, p = _read(tmp_path, lab_up="y")
    _check_plate(rec, truth)
    assert rec.info["lab_vertical"] == "y"
    assert any("the lab's vertical is the file's +Y axis" in w for w in rec.info["warnings"])
    assert any("lab frame: the file's Y axis is up" in a for a in rec.info["applied"])
    # markers and plate turned together: the head sits over the COP, above the plate
    assert_allclose(rec.markers["LFHD"], truth["markers"]["LFHD"], atol=1e-6)
    declared = read_c3d(p, lab_vertical_axis="y")
    assert_allclose(declared.plate(0)["Fz"], rec.plate(0)["Fz"], atol=1e-12)
    assert not any("+Y axis" in w for w in declared.info["warnings"])


def test_wrong_declared_vertical_fails_naming_the_axis_and_the_fix(tmp_path):
    _, _, p = _read(tmp_path, lab_up="y", peak_n=600.0)
    rec = read_c3d(p, lab_vertical_axis="z")
    with pytest.raises(InputError, match=r"plate 1: the horizontal force Fy \(the file's "
                       r"[+-]Y axis\) peaks at 600.0 N, above the vertical Fz's .* N.*set "
                       r"\[lab\] vertical_axis = 'y'"):
        rec.plate(0)
    assert rec.markers is not None


def test_bad_lab_vertical_axis_is_refused():
    from pipeline.io.labframe import lab_rotation

    with pytest.raises(InputError, match=r"lab vertical_axis must be one of x, -x, y, -y, z, "
                       r"-z; got 'up'"):
        lab_rotation("up")


# ----------------------------------------------------------------- issue 12: C3D edge cases
@pytest.mark.parametrize("rate_zero", [True, False])
def test_plate_only_file(tmp_path, rate_zero):
    from c3d_factory import make_plate_only_c3d

    p = tmp_path / "po.c3d"
    truth = make_plate_only_c3d(p, point_rate_zero=rate_zero, noise_n=0.0)
    rec = read_c3d(p)
    assert rec.markers is None and rec.info["n_markers"] == 0
    _check_plate(rec, truth)
    assert rec.plate(0).rate == 1000.0 and rec.info["start_time_s"] == 0.0


def _patched(src, dst, **byte_edits):
    raw = bytearray(src.read_bytes())
    for off, val in byte_edits.values():
        raw[off:off + len(val)] = val
    dst.write_bytes(raw)
    return dst


def test_header_frame_word_disagreeing_with_point_frames(tmp_path):
    _, truth, p = _read(tmp_path)
    q = _patched(p, tmp_path / "q.c3d", last=(8, (150).to_bytes(2, "little")))
    rec = read_c3d(q)
    assert rec.markers.n == truth["n_frames"] == 100
    assert any("frame words give 150 frames, POINT:FRAMES 100: read 100" in w
               for w in rec.info["warnings"])


def test_cut_file_is_truncated_before_the_parser_sees_it(tmp_path):
    _, _, p = _read(tmp_path)
    q = tmp_path / "cut.c3d"
    q.write_bytes(p.read_bytes()[:-20000])
    with pytest.raises(InputError, match=r"truncated C3D: POINT:FRAMES promises 100 frames, "
                       r"the file holds data for \d+"):
        read_c3d(q)


def test_sgi_processor_is_refused_by_name(tmp_path):
    _, _, p = _read(tmp_path)
    raw = p.read_bytes()
    proc = (raw[0] - 1) * 512 + 3
    q = _patched(p, tmp_path / "sgi.c3d", proc=(proc, bytes([86])))
    with pytest.raises(InputError, match=r"SGI/MIPS \(big-endian\) processor format .*"
                       "cannot read; convert it"):
        read_c3d(q)
    q = _patched(p, tmp_path / "odd.c3d", proc=(proc, bytes([99])))
    with pytest.raises(InputError, match=r"the parameter section is malformed: its processor "
                       r"byte is 99"):
        read_c3d(q)


# ----------------------------------------------------------------- issue 12: corpus findings
def _byte_patch(p, dst, old: bytes, new: bytes):
    raw = p.read_bytes()
    assert raw.count(old) >= 1
    dst.write_bytes(raw.replace(old, new, 1))
    return dst


def test_label_bytes_that_are_not_utf8_are_read_as_latin1(tmp_path):
    _, truth, p = _read(tmp_path)
    q = _byte_patch(p, tmp_path / "l.c3d", b"LFHD", b"L\xe9HD")
    rec = read_c3d(q)
    assert "L\u00e9HD" in rec.markers.data
    assert_allclose(rec.markers["L\u00e9HD"], truth["markers"]["LFHD"], atol=1e-6)


def test_label_with_a_slash_gets_a_storable_name(tmp_path):
    _, truth, p = _read(tmp_path)
    q = _byte_patch(p, tmp_path / "s.c3d", b"RFHD", b"R/HD")
    rec = read_c3d(q)
    assert "R_HD" in rec.markers.data and rec.info["renamed_markers"]["R_HD"] == "R/HD"


def test_zero_analog_scale_is_a_plate_error(tmp_path):
    p = tmp_path / "t.c3d"
    make_drop_c3d(p, noise_n=0.0)
    c = ezc3d.c3d(str(p))
    scale = np.asarray(c["parameters"]["ANALOG"]["SCALE"]["value"], float)
    scale[2] = 0.0
    c["parameters"]["ANALOG"]["SCALE"]["value"] = scale
    c.write(str(p))
    with pytest.raises(InputError, match=r"plate 1: ANALOG:SCALE is 0 for analog channel\(s\) "
                       r"3, so every sample of the plate's channels reads 0"):
        read_c3d(p).plate(0)


@pytest.mark.parametrize("what, edit, match", [
    ("points", lambda raw, lay: (2, (0).to_bytes(2, "little")),
     r"the header gives 0 points per frame, POINT:USED 10"),
    ("storage", lambda raw, lay: (12, struct.pack("<f", 1.0)),
     r"the header's scale \(1\) and POINT:SCALE \(-1\) disagree on the storage"),
    ("analog word", lambda raw, lay: (4, (7).to_bytes(2, "little")),
     r"the header gives 7 analog samples per frame, the parameters 80"),
    ("data start", lambda raw, lay: (16, (lay.data_block + 1).to_bytes(2, "little")),
     r"the header puts the data at block \d+, POINT:DATA_START at block \d+"),
])
def test_header_and_parameters_disagreeing_on_the_layout_is_refused(tmp_path, what, edit,
                                                                     match):
    # ezc3d would read a mix of the two: a 300 N drop came out as 32,746 N
    from pipeline.io.c3d_layout import scan

    _, _, p = _read(tmp_path)
    raw = p.read_bytes()
    off, val = edit(raw, scan(p))
    q = _patched(p, tmp_path / "q.c3d", e=(off, val))
    with pytest.raises(InputError, match=match):
        read_c3d(q)

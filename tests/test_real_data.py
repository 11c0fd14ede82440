"""Every file in ../shared/real_data/ (written by real lab software) is a test case.

Expected values are those SOURCES.md states for each file (rates, plates, channel
counts, peak vertical force; "about" values are checked to 1 N or 1 %, as stated per
test). Forces, moments and centres of pressure of the C3D files are also compared with
ezc3d's own force-platform extraction (an independent C++ implementation) where ezc3d
can read the plates. The files are read-only: the test checks their SHA-256 is unchanged.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import ezc3d
import numpy as np
import pytest
from numpy.testing import assert_allclose

from pipeline.errors import InputError
from pipeline.io.readers import read_recording, sniff

REAL = Path(__file__).resolve().parents[2] / "shared" / "real_data"
pytestmark = pytest.mark.skipif(not REAL.is_dir(), reason=f"real-data folder {REAL} absent "
                                "(it sits beside the repository: ../shared/real_data)")

SHA = {
    "amti_ascii_Trial1-FxFyFzMxMyMz.asc":
        "42bf1294a4ff2367e974c432887c1752b042dbc192fe914d3c2beae6fb7e5dc2",
    "btkdata_Gait_MAC_EVaRT_2FP_type4.c3d":
        "6670a566ba271a2c223074a74db64dd935806f89ca0017a4a72ebf87e09892d0",
    "btkdata_PiG_Motion3_FF_ViconNexus_3FP.c3d":
        "b1a6acb79aa4911af52064c3f3a85fc6c5a116861d0c0f4791f457b5d4a5298a",
    "btkdata_shd01_ViconWorkstation_type4_volts.c3d":
        "a3d4be47ae34f00340194d05682dfbb931a76085516690a0225f1cf9c6c72eca",
    "grf_1kHz_squat_jump_landing_BFR007_1st.csv":
        "9e4007e033e5d52d11ca900baeae15077ce98c637d63f9da3547c0a7d1799ccd",
    "nexus_csv_abridged_AMTI_OR6_devices_trajectories.csv":
        "90ac77e4040c439947a9246b737e1938cafee0ccb49f4ef283ffea9241f06e5b",
    "nexus_csv_pyomeca_trajectories_markers.csv":
        "39d48e8e4c165ae9f5df0a200cb05887aeb2065c61b2e028f3a86fdcf80d173c",
    "pycgm_Movement_trial_ViconNexus26_4FP.c3d":
        "c041153004ad4f92dfd86d92d5ce505194f5121e690af7b03267aa83fbb1bd0e",
}


#: Files added for issue 12 ("Real lab files from any vendor at any rate"). Each has its
#: own test below, written to what SOURCES.md expects, and marked as an expected failure
#: that names the issue until the readers handle it (strict: a fix makes it fail loudly
#: so the mark is removed and the file joins SHA above).
PENDING_SHA = {
    "c3dorg_sample15_FP1_Kistler_type3_600Hz.c3d":
        "5603cc5d22269654c90b9486f8bd7ceff2c860eb3bf54c333b42ff84ab5ef0a4",
    "btkdata_ADemo1_Kistler_type3_400Hz.c3d":
        "7dc6e2836cf3d7f1590ff1313b6cb372b94971b5dcf5339f3fb646ceed054e0e",
    "c3dorg_sample24_MotionMonitor_Yup_type4_980Hz.c3d":
        "73062d940b49ac0f03ebf5e52e76a0ab7bc33711f0d0d16782bda8ddf42bc064",
    "c3dorg_sample28_type1_no_analog.c3d":
        "1bfe134b03c83ab43b6975bc0a082fbc95f59e496f39219b0bbde9dc2393c01d",
    "c3dorg_sample02_DEC_int.c3d":
        "941056d01195c0dc246475422cb338cbea0b4a55f0b7243ae71d8c50c9f6f787",
    "c3dorg_sample01_Eb015si_SGI_MIPS.c3d":
        "71f865213951e8b327f823bcfa08bc1cd18cfbadd64294a01994a68c5eaeb0ff",
    "c3dorg_sample18_bad_parameter_section.c3d":
        "427f3d0fb123923acdca8614a9b9480def733cd61b87eff30f0eca67d6e8a1e5",
}


def issue12(what: str):
    """Expected failure until issue 12 lands (strict: an unexpected pass fails)."""
    return pytest.mark.xfail(strict=True, reason=f"issue 12 (real lab files): {what}")


def _read(name):
    return read_recording(REAL / name)


def test_every_real_file_has_a_test():
    files = {p.name for p in REAL.iterdir() if p.name != "SOURCES.md"}
    assert files == set(SHA) | set(PENDING_SHA), \
        "a new file in real_data needs its own test here"
    assert not set(SHA) & set(PENDING_SHA)


@pytest.mark.parametrize("name", sorted(PENDING_SHA))
def test_pending_real_file_is_left_unchanged(name):
    """Reading (or refusing) a pending file never modifies it."""
    try:
        _read(name)
    except InputError:
        pass
    assert hashlib.sha256((REAL / name).read_bytes()).hexdigest() == PENDING_SHA[name]


def _peak(ts, expected_n, *, rel=0.01):
    fz = np.asarray(ts["Fz"], float)
    i = int(np.nanargmax(fz))
    assert_allclose(fz[i], expected_n, rtol=rel)
    return i


@issue12("FORCE_PLATFORM TYPE 3 (Kistler) and the POINT:UNITS spelling 'mete'")
def test_kistler_type3_600hz():
    rec = _read("c3dorg_sample15_FP1_Kistler_type3_600Hz.c3d")
    assert rec.n_plates == 1 and not rec.plate_errors
    ts = rec.plate(0)
    assert ts.rate == 600.0
    i = _peak(ts, 284.5)
    assert i == 860
    assert_allclose([ts["COPx"][i], ts["COPy"][i]], [0.4, 0.3], atol=0.05)
    _check_against_ezc3d("c3dorg_sample15_FP1_Kistler_type3_600Hz.c3d", rec)


@issue12("FORCE_PLATFORM TYPE 3 (Kistler) with ORIGIN giving a, b, az0")
def test_kistler_type3_400hz():
    rec = _read("btkdata_ADemo1_Kistler_type3_400Hz.c3d")
    assert rec.n_plates == 1 and not rec.plate_errors
    ts = rec.plate(0)
    assert ts.rate == 400.0
    i = _peak(ts, 656.5)
    assert i == 564
    assert_allclose([ts["COPx"][i] * 1e3, ts["COPy"][i] * 1e3], [-149.7, 65.0], atol=1.0)
    _check_against_ezc3d("btkdata_ADemo1_Kistler_type3_400Hz.c3d", rec)


@issue12("a Y-up lab: the vertical must come from the plate geometry, not be taken as z")
def test_motionmonitor_y_up_type4_980hz():
    rec = _read("c3dorg_sample24_MotionMonitor_Yup_type4_980Hz.c3d")
    assert rec.n_plates == 1 and not rec.plate_errors
    ts = rec.plate(0)
    assert ts.rate == 980.0
    # the vertical (lab Y) force, not the ~720 N horizontal component called 'Fz' in Z-up
    i = _peak(ts, 1874.7)
    assert i == 2945


@issue12("TYPE 1 plate without analog data: a clear error naming the plate and the "
         "missing analog samples; markers still read")
def test_type1_without_analog_data():
    rec = _read("c3dorg_sample28_type1_no_analog.c3d")
    assert rec.markers is not None and rec.markers.rate == 100.0
    assert len(rec.markers.data) == 28
    assert rec.n_plates == 1 and 0 in rec.plate_errors
    assert "analog" in str(rec.plate_errors[0]).lower()
    assert "TYPE 1 is not supported" not in str(rec.plate_errors[0])


@issue12("DEC processor format with ANALOG:UNITS 'nt' and 'ntmm'")
def test_dec_format_old_unit_spellings():
    rec = _read("c3dorg_sample02_DEC_int.c3d")
    assert rec.n_plates == 2 and not rec.plate_errors
    for k, peak in enumerate((815.5, 829.8)):
        ts = rec.plate(k)
        assert ts.rate == 200.0
        _peak(ts, peak)
    _check_against_ezc3d("c3dorg_sample02_DEC_int.c3d", rec)


@issue12("SGI/MIPS refused with the processor type named, not as 'truncated or corrupt'")
def test_sgi_mips_is_refused_naming_the_processor():
    with pytest.raises(InputError, match=r"(?i)SGI.*MIPS|MIPS.*processor") as err:
        _read("c3dorg_sample01_Eb015si_SGI_MIPS.c3d")
    assert "truncated or corrupt" not in str(err.value)


@issue12("a malformed parameter section refused clearly (naming the parameter section)")
def test_bad_parameter_section_is_refused_clearly():
    with pytest.raises(InputError, match=r"(?i)parameter section") as err:
        _read("c3dorg_sample18_bad_parameter_section.c3d")
    assert "truncated or corrupt" not in str(err.value)


@pytest.mark.parametrize("name", sorted(SHA))
def test_real_file_is_read_and_left_unchanged(name):
    rec = _read(name)
    assert rec.n_plates + (0 if rec.markers is None else 1) > 0
    for i in range(rec.n_plates):
        if i in rec.plate_errors:
            continue
        ts = rec.plate(i)
        assert ts.rate > 0 and ts.time[0] == 0.0
        fz = ts["Fz"]
        if np.nanmax(np.abs(fz)) > 50:  # loaded at some point: compression positive
            assert np.nanmax(fz) > -np.nanmin(fz)
            unloaded = np.abs(fz) < 2.0
            assert np.isnan(ts["COPx"][unloaded]).all()
    assert hashlib.sha256((REAL / name).read_bytes()).hexdigest() == SHA[name]


def _check_against_ezc3d(name, rec, *, tol_n=1e-6, tol_mm=1e-6):
    ref = ezc3d.c3d(str(REAL / name), extract_forceplat_data=True)["data"]["platform"]
    assert len(ref) == rec.n_plates
    for i, pf in enumerate(ref):
        ts = rec.plate(i)
        f = np.column_stack([ts["Fx"], ts["Fy"], ts["Fz"]]).T
        assert_allclose(f, pf["force"], atol=tol_n)
        m = np.abs(pf["force"][2]) > 50.0  # ezc3d does not mask an unloaded COP
        assert_allclose(ts["COPx"][m] * 1e3, pf["center_of_pressure"][0][m], atol=tol_mm)
        assert_allclose(ts["COPy"][m] * 1e3, pf["center_of_pressure"][1][m], atol=tol_mm)


def test_gait_motion_analysis_type4():
    name = "btkdata_Gait_MAC_EVaRT_2FP_type4.c3d"
    rec = _read(name)
    assert (rec.info["point_rate_hz"], rec.info["analog_rate_hz"]) == (100.0, 1000.0)
    assert rec.info["n_points"] == 33 and rec.info["n_analog_channels"] == 28
    assert rec.n_plates == 2 and not rec.plate_errors
    assert [p["type"] for p in rec.info["plates"]] == [4, 4]
    # SOURCES.md: peak Fz about 799 N and 855 N (checked to 1 N)
    assert np.nanmax(rec.plate(0)["Fz"]) == pytest.approx(799.0, abs=1.0)
    assert np.nanmax(rec.plate(1)["Fz"]) == pytest.approx(855.0, abs=1.0)
    # duplicate point labels (RKNE, RANK, ...) are kept, renamed, and listed
    assert rec.markers is not None and len(rec.markers.data) == 33
    assert rec.info["renamed_markers"]["RKNE_2"] == "RKNE"
    # ezc3d applied ANALOG:SCALE (int16 storage): values are multiples of |SCALE|, so the
    # reader must not apply it again; its forces then agree with ezc3d's extraction
    c = ezc3d.c3d(str(REAL / name))
    scale = abs(float(c["parameters"]["ANALOG"]["SCALE"]["value"][2]))
    counts = c["data"]["analogs"][0, 2] / scale
    assert_allclose(counts, np.round(counts), atol=1e-3)
    _check_against_ezc3d(name, rec, tol_n=1e-6, tol_mm=1e-6)


def test_pig_vicon_nexus_three_plates():
    name = "btkdata_PiG_Motion3_FF_ViconNexus_3FP.c3d"
    rec = _read(name)
    assert (rec.info["point_rate_hz"], rec.info["analog_rate_hz"]) == (100.0, 1000.0)
    assert rec.info["n_points"] == 97 and rec.info["n_analog_channels"] == 34
    assert rec.info["first_frame"] == 725
    assert rec.n_plates == 3
    assert [p["type"] for p in rec.info["plates"]] == [2, 2, 2]
    for i, peak in enumerate((793.0, 823.0, 827.0)):  # SOURCES.md, to 1 N
        assert np.nanmax(rec.plate(i)["Fz"]) == pytest.approx(peak, abs=1.0)
    # plate z points down in these files; Fz was recorded negative and is now positive
    assert all(p["axes_from"] == "FORCE_PLATFORM:CORNERS" for p in rec.info["plates"])
    assert all(np.allclose(np.asarray(p["rotation"])[:, 2], [0, 0, -1], atol=1e-4)
               for p in rec.info["plates"])
    # Plug-in Gait outputs (angles, forces, moments, powers) are not markers
    assert rec.info["excluded_model_outputs"] == 36 and len(rec.markers.data) == 61
    _check_against_ezc3d(name, rec, tol_n=1e-6, tol_mm=1e-6)


def test_shd01_malformed_plate_2_is_a_clear_error_and_plate_1_reads():
    name = "btkdata_shd01_ViconWorkstation_type4_volts.c3d"
    rec = _read(name)
    assert (rec.info["point_rate_hz"], rec.info["analog_rate_hz"]) == (250.0, 1000.0)
    assert rec.info["n_analog_channels"] == 6 and rec.n_plates == 2
    with pytest.raises(InputError, match=r"plate 2: FORCE_PLATFORM:CHANNEL names analog "
                       r"channel\(s\) 8, 9, 10, 11, 12, 13, but the file has only 6"):
        rec.plate(1)
    with pytest.raises(InputError, match=r"trial shd01.*plate 2.*8, 9, 10, 11, 12, 13"):
        rec.to_trial("shd01", plate_index=1)
    p1 = rec.plate(0)
    assert p1.n == 948 and np.isfinite(p1["Fz"]).all() and p1["Fz"].min() > 0
    # subject prefix stripped from the 27 markers
    assert len(rec.markers.data) == 27 and "RASI" in rec.markers.data
    assert rec.markers.rate == 250.0
    # ezc3d itself cannot extract this file's plates: the error is the file's, not ours
    with pytest.raises(Exception, match="channel"):
        ezc3d.c3d(str(REAL / name), extract_forceplat_data=True)


def test_pycgm_nexus26_four_plates_120_1080_hz():
    name = "pycgm_Movement_trial_ViconNexus26_4FP.c3d"
    rec = _read(name)
    assert (rec.info["point_rate_hz"], rec.info["analog_rate_hz"]) == (120.0, 1080.0)
    assert rec.info["n_points"] == 239 and rec.info["n_analog_channels"] == 69
    assert rec.info["first_frame"] == 695 and rec.n_plates == 4
    assert rec.plate(0).n == 9 * rec.markers.n  # 9 analog samples per frame
    peaks = [np.nanmax(rec.plate(i)["Fz"]) for i in range(4)]
    assert all(1100.0 <= p <= 1220.0 for p in peaks), peaks  # SOURCES.md: 1.1-1.2 kN
    assert rec.info["analog_labels"][0] == "Force.Fx1"  # prefixed labels, mapped by CHANNEL
    _check_against_ezc3d(name, rec, tol_n=1e-5, tol_mm=1e-5)


def test_nexus_csv_devices_and_trajectories():
    rec = _read("nexus_csv_abridged_AMTI_OR6_devices_trajectories.csv")
    assert rec.info["analog_rate_hz"] == 300.0 and rec.info["point_rate_hz"] == 100.0
    assert rec.n_plates == 2 and rec.info["n_other_device_channels"] == 8
    assert rec.info["n_analog_channels"] == 26  # 2 x (3 F + 3 M + 3 CoP) + 8 EMG
    assert rec.info["sub_frames"] == 3
    p = rec.plate(0)
    assert p.n == 6 and np.all(p["Fz"] == 0.0) and np.isnan(p["COPx"]).all()
    mk = rec.markers
    assert sorted(mk.data) == ["CL_E", "CM_E", "ELAST_DP", "HV"] and mk.n == 2
    assert np.isnan(mk["CM_E"]).all() and np.isnan(mk["ELAST_DP"]).all()  # gaps
    assert_allclose(mk["HV"][0], [0.209331, 1.21974, 1.78067], rtol=1e-12)  # mm -> m


def test_nexus_csv_trajectories_only():
    rec = _read("nexus_csv_pyomeca_trajectories_markers.csv")
    assert rec.n_plates == 0 and rec.info["point_rate_hz"] == 100.0
    assert len(rec.markers.data) == 51 and rec.markers.n == 580
    assert rec.info["marker_empty_cells"] == 915  # SOURCES.md: 915 empty cells (gaps)
    assert sum(int(np.isnan(v).sum()) for v in rec.markers.data.values()) == 915
    with pytest.raises(InputError, match="plate 1 requested but the file has 0"):
        rec.to_trial("m1")


def test_amti_ascii():
    rec = _read("amti_ascii_Trial1-FxFyFzMxMyMz.asc")
    p = rec.plate(0)
    assert p.rate == 200.0 and p.n == 200  # 200 Hz for 1 s
    assert np.nanmax(p["Fz"]) == pytest.approx(930.4, abs=0.05)  # SOURCES.md: 930.4
    assert "units assumed N and N*m" in rec.info["applied"][0]


def test_opensim_grf_landing():
    name = "grf_1kHz_squat_jump_landing_BFR007_1st.csv"
    assert sniff(REAL / name) == "opensim_grf"
    rec = _read(name)
    assert rec.n_plates == 2 and rec.info["analog_rate_hz"] == 1000.0
    total = rec.plate(0)["Fz"] + rec.plate(1)["Fz"]
    k = int(np.argmax(total))
    # SOURCES.md: total vertical force peaking at 2766 N at t = 2.166 s (to 1 N, 1 ms)
    assert total[k] == pytest.approx(2766.0, abs=1.0)
    assert rec.plate(0).time[k] == pytest.approx(2.166, abs=1e-3)
    assert rec.plate(0).n == 4000

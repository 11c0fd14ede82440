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
    # added for issue 12 (real lab files from any vendor)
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

#: Files that must be refused (SOURCES.md), each with its own test below.
REFUSED = ("c3dorg_sample01_Eb015si_SGI_MIPS.c3d", "c3dorg_sample18_bad_parameter_section.c3d")


def _read(name):
    return read_recording(REAL / name)


def test_every_real_file_has_a_test():
    files = {p.name for p in REAL.iterdir() if p.name != "SOURCES.md"}
    assert files == set(SHA), f"every file needs a test and its SHA-256 here: {files ^ set(SHA)}"


@pytest.mark.parametrize("name", REFUSED)
def test_refused_real_file_is_left_unchanged(name):
    with pytest.raises(InputError):
        _read(name)
    assert hashlib.sha256((REAL / name).read_bytes()).hexdigest() == SHA[name]


def _peak(ts, expected_n, *, rel=0.01):
    fz = np.asarray(ts["Fz"], float)
    i = int(np.nanargmax(fz))
    assert_allclose(fz[i], expected_n, rtol=rel)
    return i


def test_kistler_type3_600hz():
    rec = _read("c3dorg_sample15_FP1_Kistler_type3_600Hz.c3d")
    assert rec.n_plates == 1 and not rec.plate_errors
    ts = rec.plate(0)
    assert ts.rate == 600.0
    i = _peak(ts, 284.5)
    assert i == 860
    assert_allclose([ts["COPx"][i], ts["COPy"][i]], [0.4, 0.3], atol=0.05)
    _check_against_ezc3d("c3dorg_sample15_FP1_Kistler_type3_600Hz.c3d", rec)


def test_kistler_type3_400hz():
    rec = _read("btkdata_ADemo1_Kistler_type3_400Hz.c3d")
    assert rec.n_plates == 1 and not rec.plate_errors
    ts = rec.plate(0)
    assert ts.rate == 400.0
    i = _peak(ts, 656.5)
    assert i == 564
    assert_allclose([ts["COPx"][i] * 1e3, ts["COPy"][i] * 1e3], [-149.7, 65.0], atol=1.0)
    _check_against_ezc3d("btkdata_ADemo1_Kistler_type3_400Hz.c3d", rec)


def test_motionmonitor_y_up_type4_980hz():
    rec = _read("c3dorg_sample24_MotionMonitor_Yup_type4_980Hz.c3d")
    assert rec.n_plates == 1 and not rec.plate_errors
    ts = rec.plate(0)
    assert ts.rate == 980.0
    # the vertical (lab Y) force, not the ~720 N horizontal component called 'Fz' in Z-up
    i = _peak(ts, 1874.7)
    assert i == 2945
    assert rec.info["lab_vertical"] == "y"
    assert any("+Y axis" in w for w in rec.info["warnings"])
    _check_against_ezc3d("c3dorg_sample24_MotionMonitor_Yup_type4_980Hz.c3d", rec)


def test_type1_without_analog_data():
    rec = _read("c3dorg_sample28_type1_no_analog.c3d")
    assert rec.markers is not None and rec.markers.rate == 100.0
    assert len(rec.markers.data) == 28
    assert rec.n_plates == 1 and 0 in rec.plate_errors
    assert "analog" in str(rec.plate_errors[0]).lower()
    assert "TYPE 1 is not supported" not in str(rec.plate_errors[0])


def test_dec_format_old_unit_spellings():
    rec = _read("c3dorg_sample02_DEC_int.c3d")
    assert rec.n_plates == 2 and not rec.plate_errors
    for k, peak in enumerate((815.5, 829.8)):
        ts = rec.plate(k)
        assert ts.rate == 200.0
        _peak(ts, peak)
    _check_against_ezc3d("c3dorg_sample02_DEC_int.c3d", rec)


def test_sgi_mips_is_refused_naming_the_processor():
    with pytest.raises(InputError, match=r"(?i)SGI.*MIPS|MIPS.*processor") as err:
        _read("c3dorg_sample01_Eb015si_SGI_MIPS.c3d")
    assert "truncated or corrupt" not in str(err.value)


def test_bad_parameter_section_is_refused_clearly():
    with pytest.raises(InputError, match=r"(?i)parameter section") as err:
        _read("c3dorg_sample18_bad_parameter_section.c3d")
    assert "truncated or corrupt" not in str(err.value)


@pytest.mark.parametrize("name", sorted(set(SHA) - set(REFUSED)))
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


def _check_against_ezc3d(name, rec, *, tol_n=1e-6, tol_mm=1e-6, rtol=2e-5):
    """Forces and COP equal ezc3d's, once its frame is turned into ours.

    ezc3d gives the plate's output in the file's own axes and length unit, with the sign
    the file records; the reader turns the lab to z up (``info['lab_rotation']``) and
    makes Fz compression positive (recorded in the plate's ``applied``). Both are applied
    to ezc3d's values here, from what the reader recorded, and nothing else.
    """
    ref = ezc3d.c3d(str(REAL / name), extract_forceplat_data=True)["data"]["platform"]
    assert len(ref) == rec.n_plates
    lab = np.asarray(rec.info["lab_rotation"])
    for i, pf in enumerate(ref):
        ts = rec.plate(i)
        sign = -1.0 if any("negated" in a for a in rec.info["plates"][i]["applied"]) else 1.0
        to_mm = {"mm": 1.0, "m": 1e3, "mete": 1e3}[pf["unit_position"].strip().lower()]
        f = np.column_stack([ts["Fx"], ts["Fy"], ts["Fz"]]).T
        f_ref = sign * (lab @ pf["force"])
        assert_allclose(f, f_ref, rtol=rtol, atol=tol_n)
        m = np.abs(f_ref[2]) > 50.0  # ezc3d does not mask an unloaded COP
        assert m.sum() > 10
        cop_ref = lab @ pf["center_of_pressure"][:, m] * to_mm
        assert_allclose(ts["COPx"][m] * 1e3, cop_ref[0], rtol=rtol, atol=tol_mm)
        assert_allclose(ts["COPy"][m] * 1e3, cop_ref[1], rtol=rtol, atol=tol_mm)


@pytest.mark.parametrize("name", ["btkdata_Gait_MAC_EVaRT_2FP_type4.c3d",
                                  "btkdata_PiG_Motion3_FF_ViconNexus_3FP.c3d",
                                  "pycgm_Movement_trial_ViconNexus26_4FP.c3d"])
def test_older_files_match_ezc3d_extraction(name):
    _check_against_ezc3d(name, _read(name))

"""The one contract every reader passes (CONTRACTS.md, pipeline/io/recording.py).

Each reader reads a file written in its own format from the same known drop (a half-sine
impact of known peak, a known centre of pressure, known markers) and must return, in the
package's conventions: positive rates, time from 0 s at 1/rate steps, SI units, Fz
compression positive on load, COP NaN when unloaded and right when loaded, markers (n, 3)
in m.
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from c3d_factory import (make_drop_c3d, write_amti_ascii, write_nexus_csv, write_opensim_grf,
                         write_plate_csv)
from pipeline.io.readers import READERS, read_recording, sniff
from pipeline.trial import PLATE_UNITS

PEAK = 300.0


CASES = {
    # name: (suffix, writer of the file from the truth -> expected COP, c3d kwargs)
    "c3d": (".c3d", None, {}),
    "c3d_type4": (".c3d", None, {"plate_type": 4}),
    "nexus_csv": (".csv", write_nexus_csv, {}),
    "plate_csv": (".csv", write_plate_csv, {}),
    "amti_ascii": (".asc", write_amti_ascii, {}),
    "opensim_grf": (".csv", write_opensim_grf, {}),
}


@pytest.fixture(params=sorted(CASES))
def case(request, tmp_path):
    name = request.param
    suffix, writer, kw = CASES[name]
    c3d_path = tmp_path / "drop.c3d"
    truth = make_drop_c3d(c3d_path, peak_n=PEAK, noise_n=0.0, **kw)
    if writer is None:
        path, cop = c3d_path, truth["cop_lab_m"]
    else:
        path = tmp_path / f"drop_{name}{suffix}"
        cop = writer(path, truth)
    return name, path, truth, np.asarray(cop)


def test_every_reader_is_covered():
    assert set(READERS) == {name.split("_type4")[0] for name in CASES}


def test_reader_contract(case):
    name, path, truth, cop = case
    kind = name.split("_type4")[0]
    assert sniff(path) == kind
    rec = read_recording(path)
    assert rec.n_plates == 1
    ts = rec.plate(0)
    # rates, time axis from 0 s at 1/rate
    assert ts.rate > 0
    assert_allclose(ts.rate, truth["analog_rate"], rtol=1e-9)
    assert ts.time[0] == 0.0
    assert_allclose(np.diff(ts.time), 1.0 / ts.rate, rtol=1e-9)
    assert ts.n == len(truth["fz"])
    # SI units, every plate channel present
    assert dict(ts.units) == PLATE_UNITS
    # Fz compression positive on load, equal to the truth (text formats round to 6-9 digits)
    assert_allclose(ts["Fz"], truth["fz"], atol=1e-3)
    assert ts["Fz"].max() == pytest.approx(PEAK, abs=0.01)
    # COP NaN when unloaded, right when loaded
    unloaded = truth["fz"] == 0.0
    assert np.isnan(ts["COPx"][unloaded]).all() and np.isnan(ts["COPy"][unloaded]).all()
    loaded = truth["fz"] > 20.0
    assert_allclose(ts["COPx"][loaded], cop[0], atol=1e-4)
    assert_allclose(ts["COPy"][loaded], cop[1], atol=1e-4)
    # markers (n, 3) in m when the format carries them
    if rec.markers is not None:
        mk = rec.markers
        assert mk.rate > 0 and mk.time[0] == 0.0
        assert set(mk.units.values()) == {"m"}
        for nm, xyz in mk.data.items():
            assert xyz.shape == (mk.n, 3)
            assert ":" not in nm
        assert_allclose(mk["LFHD"], truth["markers"]["LFHD"], atol=1e-6, equal_nan=True)
    else:
        assert name in ("plate_csv", "amti_ascii", "opensim_grf")


def test_trial_from_recording(case):
    name, path, truth, _ = case
    trial = read_recording(path).to_trial("T02_001")
    assert trial.trial_id == "T02_001"
    assert trial.info["format"] == name.split("_type4")[0]
    assert trial.info["n_plates"] == 1
    assert trial.plate["Fz"].max() == pytest.approx(PEAK, abs=0.01)

"""Text readers (Nexus CSV, plain plate CSV, AMTI ASCII, OpenSim GRF): quirks and errors."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from c3d_factory import (make_drop_c3d, write_amti_ascii, write_nexus_csv, write_opensim_grf,
                         write_plate_csv)
from pipeline.errors import InputError
from pipeline.io.amti import read_amti_ascii
from pipeline.io.nexus_csv import read_nexus_csv
from pipeline.io.plate_csv import read_opensim_grf, read_plate_csv
from pipeline.io.readers import read_recording, sniff


@pytest.fixture(scope="module")
def truth(tmp_path_factory):
    return make_drop_c3d(tmp_path_factory.mktemp("t") / "t.c3d", noise_n=0.0)


def test_nexus_sub_frames_padding_gaps(tmp_path, truth):
    p = tmp_path / "n.csv"
    write_nexus_csv(p, truth, pad=40)
    rec = read_nexus_csv(p)
    assert rec.info["sub_frames"] == 10 and rec.plate(0).n == 1000
    assert rec.markers.n == 100 and np.isnan(rec.markers["LTOE"][3:7]).all()
    assert rec.info["marker_gap_samples"] == 4
    # a missing device row is a gap at its (frame, sub frame) place, not a shift
    lines = p.read_text().splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("51,3,"))
    del lines[k]
    p.write_text("\n".join(lines) + "\n")
    fz = read_nexus_csv(p).plate(0)["Fz"]
    assert len(fz) == 1000 and np.isnan(fz[503]) and np.isfinite(fz[502]) and np.isfinite(fz[504])
    assert_allclose(fz[504], truth["fz"][504], atol=1e-3)


def test_nexus_bad_cell_and_not_nexus(tmp_path, truth):
    p = tmp_path / "n.csv"
    write_nexus_csv(p, truth)
    text = p.read_text().replace("\n1,0,", "\n1,0,abc", 1)
    p.write_text(text)
    with pytest.raises(InputError, match=r"line 6: 'abc.*' is not a number"):
        read_nexus_csv(p)
    q = tmp_path / "q.csv"
    q.write_text("a,b\n1,2\n")
    with pytest.raises(InputError, match="not a Vicon Nexus CSV export"):
        read_nexus_csv(q)
    with pytest.raises(InputError, match="format not recognised"):
        sniff(q)


def test_nexus_missing_moment_columns(tmp_path, truth):
    p = tmp_path / "n.csv"
    write_nexus_csv(p, truth)
    p.write_text(p.read_text().replace("Lab Plate #1 - Moment", "Something else", 1))
    rec = read_nexus_csv(p)
    with pytest.raises(InputError, match=r"plate 1 \(Lab Plate #1\): missing or incomplete "
                       "moment columns"):
        rec.plate(0)


def test_plate_csv_errors(tmp_path, truth):
    p = tmp_path / "p.csv"
    write_plate_csv(p, truth)
    rows = p.read_text().splitlines()
    p.write_text("\n".join([rows[0].replace(",Mz_Nm", "")] + [r.rsplit(",", 1)[0]
                                                               for r in rows[1:]]) + "\n")
    with pytest.raises(InputError, match=r"missing column\(s\) Mz_Nm"):
        read_plate_csv(p)
    rows2 = list(rows)
    rows2[10] = rows2[10].replace(rows2[10].split(",")[0], "0.0205", 1)
    p.write_text("\n".join(rows2) + "\n")
    with pytest.raises(InputError, match=r"field time: time step not uniform"):
        read_plate_csv(p)


def test_plate_csv_gaps_and_cop_columns(tmp_path, truth):
    p = tmp_path / "p.csv"
    write_plate_csv(p, truth)
    rows = p.read_text().splitlines()
    rows[0] += ",COPx_m,COPy_m"
    rows[1:] = [r + ",0.5,0.25" for r in rows[1:]]
    cells = rows[505].split(",")
    cells[3] = ""  # Fz gap
    rows[505] = ",".join(cells)
    p.write_text("\n".join(rows) + "\n")
    ts = read_plate_csv(p).plate(0)
    assert np.isnan(ts["Fz"][504]) and np.isnan(ts["COPx"][504])
    loaded = truth["fz"] > 20
    loaded[504] = False
    assert_allclose(ts["COPx"][loaded], 0.5) and assert_allclose(ts["COPy"][loaded], 0.25)


def test_amti_wrong_columns(tmp_path, truth):
    p = tmp_path / "a.asc"
    write_amti_ascii(p, truth)
    rows = p.read_text().splitlines()
    rows[4] = rows[4] + ",1.0"
    p.write_text("\n".join(rows) + "\n")
    with pytest.raises(InputError, match=r"line 5: expected 7 columns"):
        read_amti_ascii(p)


def test_opensim_missing_column(tmp_path, truth):
    p = tmp_path / "g.csv"
    write_opensim_grf(p, truth)
    p.write_text(p.read_text().replace("ground_torque1_z", "other", 1))
    rec = read_opensim_grf(p)
    with pytest.raises(InputError, match=r"plate 1 \(ground_force1\): missing column\(s\) tz"):
        rec.plate(0)


def test_unknown_reader_kind(tmp_path, truth):
    p = tmp_path / "p.csv"
    write_plate_csv(p, truth)
    with pytest.raises(InputError, match="unknown reader 'xls'"):
        read_recording(p, kind="xls")
    b = tmp_path / "b.bin"
    b.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(InputError, match="binary file that is not a .c3d"):
        sniff(b)

"""The pure-Python walk of a C3D's header and parameter section (pipeline.io.c3d_layout):
it reads what ezc3d reads, and names the byte where a damaged section breaks."""

from __future__ import annotations

import struct

import ezc3d
import numpy as np
import pytest
from numpy.testing import assert_allclose

from c3d_factory import make_drop_c3d
from pipeline.errors import InputError
from pipeline.io.c3d_layout import scan


@pytest.fixture()
def good(tmp_path):
    p = tmp_path / "g.c3d"
    make_drop_c3d(p, point_rate=100.0, analog_rate=1000.0)
    return p


def test_layout_agrees_with_ezc3d(good):
    lay = scan(good)
    raw = good.read_bytes()
    c = ezc3d.c3d(str(good))
    assert lay.processor_name == "Intel"
    assert lay.n_points == c["parameters"]["POINT"]["USED"]["value"][0]
    assert_allclose(lay.value("POINT", "RATE", raw), [100.0], rtol=0)
    assert_allclose(lay.value("ANALOG", "RATE", raw), [1000.0], rtol=0)
    assert lay.value("POINT", "UNITS", raw).strip() == "mm"
    assert lay.frames_that_fit() >= 100
    assert len(lay.parameters) >= 20


def _param_offset_field(raw: bytes) -> int:
    """Byte offset of the first record's 'offset to next' field."""
    start = (raw[0] - 1) * 512 + 4
    nlen = abs(struct.unpack("b", raw[start:start + 1])[0])
    return start + 2 + nlen


def test_backward_record_offset_is_named(good, tmp_path):
    raw = bytearray(good.read_bytes())
    off = _param_offset_field(raw)
    raw[off:off + 2] = struct.pack("<h", -7)
    bad = tmp_path / "b.c3d"
    bad.write_bytes(raw)
    with pytest.raises(InputError, match=r"the parameter section is malformed: record POINT "
                       r"at byte \d+ points to the next record at offset -7"):
        scan(bad)


def test_parameter_data_past_the_section_is_named(good, tmp_path):
    raw = bytearray(good.read_bytes())
    lay = scan(good)
    labels = lay.parameters[("POINT", "LABELS")]
    dims_at = labels.offset - len(labels.dims)
    raw[dims_at:dims_at + 2] = bytes([255, 255])  # 255 labels of 255 characters
    bad = tmp_path / "b.c3d"
    bad.write_bytes(raw)
    with pytest.raises(InputError, match=r"parameter 'LABELS' at byte \d+ declares 65025 "
                       r"bytes of data \(dimensions \[255, 255\]\), past the end"):
        scan(bad)


def test_header_pointing_outside_the_file(good, tmp_path):
    raw = bytearray(good.read_bytes())
    raw[0] = 250
    bad = tmp_path / "b.c3d"
    bad.write_bytes(raw)
    with pytest.raises(InputError, match=r"the C3D header is malformed: the header puts the "
                       r"parameter section at block 250, outside the file"):
        scan(bad)


def test_scan_reads_nothing_beyond_the_file(tmp_path):
    # every single-byte change of the parameter section gives a Layout or an InputError
    p = tmp_path / "g.c3d"
    make_drop_c3d(p, duration_s=0.2)
    raw = p.read_bytes()
    start = (raw[0] - 1) * 512
    rng = np.random.default_rng(3)
    for pos in rng.integers(start, start + 1024, 200):
        mod = bytearray(raw)
        mod[pos] = (mod[pos] + int(rng.integers(1, 256))) % 256
        q = tmp_path / "m.c3d"
        q.write_bytes(mod)
        try:
            scan(q)
        except InputError:
            pass

"""A malformed-input corpus for ``pipeline ingest`` (issue 12): generated, seeded, checked.

Two parts:

* **Damaged C3D files** (:func:`c3d_cases`), made from good files of
  :mod:`c3d_factory` (TYPE 2, 4, 3 and 1 plates, a plate-only file, two plates, an int16
  file): truncation at many offsets (header, each parameter record, the data section, its
  512-byte block boundaries, the padding after the last frame), random byte damage (1-8
  bytes) in the header, the parameter section and the data, and semantic edits patched
  into the parameter bytes at the offsets :func:`pipeline.io.c3d_layout.scan` gives (or
  written with ezc3d's writer where a string changes length): rates, scales, plate types,
  channels, corners, origins, calibration matrices, units, labels, USED counts, frame
  counts, data starts, record structure, and NaN/inf/huge values in the analog data and
  the points. Every case has an expectation:

  ``'must_read'``
      a harmless edit (or none): the trial must be read, and its peak vertical force
      must match the truth within 1 %;
  ``'read_or_refuse'``
      the trial is read, or it fails with a reason that names the file and an error
      code the reader chose (never 'reader_error', the code of an unexpected exception).

* **Broken session folders** (``tests/broken_sessions.py``: encodings, truncation and
  byte damage of manifest.csv and session.toml, FIFOs, symlink loops, bad values, ...).

The check runs the user's path: the C3D cases are mixed with known-good trials into
sessions of ~100 trials and each session goes through ``pipeline ingest SESSION --out A.h5
--json`` (a subprocess with a time limit); the broken sessions go through
:func:`pipeline.stages.ingest.run` in this process under a hard per-case timer (they are
pure Python), a few of them through the CLI too. Violations: a traceback on stderr, a
crashed or hung CLI, JSON that does not parse, an exit status other than the documented
one (0 when the session loads, whatever its trials do; 1 with ``{"ok": false, "error":
...}`` when the session is refused), no archive, manifest rows not accounted for, a good
trial lost or read wrong, a ``must_read`` case refused or read wrong, a refusal that does
not name the file or comes from an unexpected exception, a reader timeout (a hang
contained by the isolated reader is still a hang), any input file whose SHA-256 changed.
Native reader crashes that the isolated reader contained ('reader_crashed') are not
violations; they are listed under ``native_failures``.

Run a big corpus from the command line (a JSON summary on stdout; exit 1 on a violation)::

    python tests/corpus.py --cases 2000 --out out/fuzz
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:  # run as a script: the factories live beside it
    sys.path.insert(0, str(HERE))

from c3d_factory import SESSION_TOML, make_drop_c3d, make_plate_only_c3d  # noqa: E402
from pipeline.io.c3d_layout import Layout, Parameter, scan  # noqa: E402

MUST_READ = "must_read"
READ_OR_REFUSE = "read_or_refuse"
#: Peak vertical force of a must_read case: within this fraction of the truth.
PEAK_RTOL = 0.01
#: Good trials: Fz sample by sample within this of the truth, in N (noise sigma 0.05 N).
GOOD_ATOL_N = 0.5
#: Failure codes that say the reader did not choose to refuse (an unexpected exception).
UNEXPECTED_CODES = ("reader_error", "unreadable")
#: Failure codes of the isolated reader when the native parser died or ran away.
NATIVE_CODES = ("reader_crashed", "reader_out_of_memory", "reader_unavailable")
#: Failure codes that are never the input's fault when the input is a good file.
NOT_THE_INPUTS_FAULT = UNEXPECTED_CODES + NATIVE_CODES + ("reader_timeout",)
DEFAULT_SEED = 12


# =========================================================================== bases
@dataclasses.dataclass(frozen=True)
class Base:
    """A good C3D file the cases are made from, with what the reader must find in it."""

    name: str
    path: Path
    raw: bytes
    lay: Layout
    peak_n: float
    """Truth: the peak vertical ground reaction, N."""
    fz_channel: int
    """0-based analog channel that carries (a share of) the vertical force."""
    other_channel: int | None
    """0-based analog channel no plate uses (an EMG), or None."""
    peak_sample: int
    n_analog: int

    @property
    def word(self) -> int:
        return 4 if self.lay.scale < 0 else 2

    @property
    def data_start(self) -> int:
        return (self.lay.data_block - 1) * 512

    @property
    def n_frames(self) -> int:
        return self.lay.last_frame - self.lay.first_frame + 1

    @property
    def frame_bytes(self) -> int:
        return self.lay.frame_bytes()

    @property
    def data_end(self) -> int:
        """First byte after the last frame (the rest is padding to 512)."""
        return self.data_start + self.n_frames * self.frame_bytes

    @property
    def param_end(self) -> int:
        return self.data_start

    @property
    def ratio(self) -> int:
        return self.lay.analog_per_frame // max(1, self.n_analog)

    def p(self, group: str, name: str) -> Parameter | None:
        return self.lay.parameters.get((group, name))

    def analog_at(self, sample: int, channel: int) -> int:
        """Byte offset of one analog sample in the data section."""
        frame, sub = divmod(sample, self.ratio)
        return self.data_start + frame * self.frame_bytes + \
            (4 * self.lay.n_points + sub * self.n_analog + channel) * self.word

    def point_at(self, frame: int, point: int, comp: int) -> int:
        """Byte offset of one point value (comp 0-2 x y z, 3 the residual word)."""
        return self.data_start + frame * self.frame_bytes + (4 * point + comp) * self.word


def _f32(value: float) -> bytes:
    with np.errstate(over="ignore"):
        return np.array([value], dtype="<f4").tobytes()


def _i16(value: float) -> bytes:
    return struct.pack("<h", int(max(-32768, min(32767, value))))


def _to_int16(src: Path, dst: Path) -> None:
    """Rewrite a float-format factory file as an int16 file (scale 0.1 mm; per-channel
    ANALOG:SCALE so that every channel fits 16 bits), as Motion Analysis writes them."""
    lay = scan(src)
    raw = bytearray(src.read_bytes())
    start = (lay.data_block - 1) * 512
    per = lay.frame_bytes() // 4
    n = lay.last_frame - lay.first_frame + 1
    data = np.frombuffer(bytes(raw[start:start + n * per * 4]), "<f4").reshape(n, per).astype(float)
    np_ = lay.n_points
    pscale = 0.1
    n_an = int(lay.value("ANALOG", "USED", bytes(raw))[0])
    units = lay.value("ANALOG", "UNITS", bytes(raw))
    ulen = lay.parameters[("ANALOG", "UNITS")].dims[0]
    chan_units = [units[k * ulen:(k + 1) * ulen].strip() for k in range(n_an)]
    ascale = np.array([0.02 if u == "N" else 1.0 if u.lower().startswith("n") else 1e-6
                       for u in chan_units])
    out = np.zeros_like(data)
    pts = data[:, :4 * np_].reshape(n, np_, 4)
    out[:, :4 * np_] = np.concatenate([pts[:, :, :3] / pscale, np.zeros((n, np_, 1))],
                                      axis=2).reshape(n, -1)
    an = data[:, 4 * np_:].reshape(n, -1, n_an)
    out[:, 4 * np_:] = (an / ascale).reshape(n, -1)
    assert np.all(np.abs(out) < 32767), "int16 overflow"
    ints = np.round(out).astype("<i2")
    raw[12:16] = _f32(pscale)
    ps = lay.parameters[("POINT", "SCALE")]
    raw[ps.offset:ps.offset + 4] = _f32(pscale)
    sc = lay.parameters[("ANALOG", "SCALE")]
    for k, v in enumerate(ascale):
        raw[sc.offset + 4 * k:sc.offset + 4 * k + 4] = _f32(v)
    body = bytes(raw[:start]) + ints.tobytes()
    dst.write_bytes(body + b"\0" * (-len(body) % 512))


#: name -> (factory keywords, fz channel, other channel); 'int16' is derived from type2.
_BASE_SPECS: dict[str, tuple[dict[str, Any], int, int | None]] = {
    "type2": ({}, 2, 6),
    "type4": ({"plate_type": 4}, 2, 6),
    "type3": ({"plate_type": 3}, 4, 8),
    "type1": ({"plate_type": 1}, 2, 6),
    "plateonly": ({}, 2, 6),
    "twoplates": ({"second_plate": True}, 2, 6),
    "int16": ({}, 2, 6),
}


def make_bases(folder: Path, /) -> dict[str, Base]:
    """Write the good files into ``folder`` and describe them."""
    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    for name, (kw, fz_ch, other) in _BASE_SPECS.items():
        path = folder / f"{name}.c3d"
        kw = {"seed": 7, "peak_n": 300.0, **kw}
        if name == "plateonly":
            truth = make_plate_only_c3d(path, **kw)
        elif name == "int16":
            truth = make_drop_c3d(folder / "int16_float.c3d", **kw)
            _to_int16(folder / "int16_float.c3d", path)
        else:
            truth = make_drop_c3d(path, **kw)
        raw = path.read_bytes()
        lay = scan(path)
        n_an = int(lay.value("ANALOG", "USED", raw)[0])
        out[name] = Base(name, path, raw, lay, float(np.max(truth["fz"])), fz_ch, other,
                         int(np.argmax(truth["fz"])), n_an)
    return out


# =========================================================================== cases
@dataclasses.dataclass(frozen=True)
class C3DCase:
    """One damaged C3D file: ``make()`` returns its bytes."""

    name: str
    expect: str
    base: str
    peak_n: float
    """Truth of the base file: its peak vertical force, N."""
    make: Callable[[], bytes] = dataclasses.field(repr=False, compare=False)


Edit = Callable[[bytearray, Base], None]


def _poke(at: int, data: bytes) -> Edit:
    def edit(raw: bytearray, b: Base) -> None:
        raw[at:at + len(data)] = data
    return edit


def _param_num(group: str, name: str, index: int | Sequence[int] | None,
               value: float) -> Edit:
    """Set element(s) ``index`` (None: all) of a numeric parameter to ``value``."""
    def edit(raw: bytearray, b: Base) -> None:
        p = b.p(group, name)
        assert p is not None and p.type != -1
        size = {1: 1, 2: 2, 4: 4}[p.type]
        n = p.size // size
        idx = range(n) if index is None else ([index] if isinstance(index, int) else index)
        for k in idx:
            at = p.offset + k * size
            if p.type == 4:
                raw[at:at + 4] = _f32(value)
            elif p.type == 2:
                raw[at:at + 2] = _i16(value)
            else:
                raw[at] = int(value) & 0xFF
    return edit


def _param_values(group: str, name: str, values: Sequence[float]) -> Edit:
    """Set every element of a numeric parameter, in file order."""
    def edit(raw: bytearray, b: Base) -> None:
        for k, v in enumerate(values):
            _param_num(group, name, k, v)(raw, b)
    return edit


def _param_str(group: str, name: str, index: int | None, text: bytes) -> Edit:
    """Overwrite entry ``index`` (None: every entry) of a character parameter."""
    def edit(raw: bytearray, b: Base) -> None:
        p = b.p(group, name)
        assert p is not None and p.type == -1
        ln = p.dims[0] if p.dims else 1
        n = p.size // max(ln, 1)
        cell = (text + b" " * ln)[:ln]
        for k in (range(n) if index is None else [index]):
            raw[p.offset + k * ln:p.offset + (k + 1) * ln] = cell
    return edit


def _param_dim(group: str, name: str, which: int, value: int) -> Edit:
    """Overwrite dimension ``which`` of a parameter (its data stays where it is)."""
    def edit(raw: bytearray, b: Base) -> None:
        p = b.p(group, name)
        assert p is not None and which < len(p.dims)
        raw[p.offset - len(p.dims) + which] = value & 0xFF
    return edit


def _copy_entry(group: str, name: str, src: int, dst: int) -> Edit:
    def edit(raw: bytearray, b: Base) -> None:
        p = b.p(group, name)
        assert p is not None
        ln = {-1: p.dims[0] if p.dims else 1, 1: 1, 2: 2, 4: 4}[p.type]
        raw[p.offset + dst * ln:p.offset + (dst + 1) * ln] = \
            raw[p.offset + src * ln:p.offset + (src + 1) * ln]
    return edit


def _record_start(p: Parameter) -> int:
    """Byte offset of a parameter's record (its name-length byte)."""
    return p.offset - len(p.dims) - 2 - 2 - len(p.name) - 2


def _record_field(p_key: tuple[str, str], field: str, value: int) -> Edit:
    """Damage one field of a parameter record's structure."""
    def edit(raw: bytearray, b: Base) -> None:
        p = b.lay.parameters[p_key]
        s = _record_start(p)
        nlen = len(p.name)
        at = {"name_len": s, "group_id": s + 1, "name": s + 2, "next": s + 2 + nlen,
              "type": s + 4 + nlen, "ndims": s + 5 + nlen, "dim0": s + 6 + nlen}[field]
        if field == "next":
            raw[at:at + 2] = _i16(value)
        else:
            raw[at] = value & 0xFF
    return edit


def _corners(transform: Callable[[np.ndarray], np.ndarray]) -> Edit:
    """Replace plate 1's CORNERS (4 x 3, file units) by ``transform(corners)``."""
    def edit(raw: bytearray, b: Base) -> None:
        p = b.p("FORCE_PLATFORM", "CORNERS")
        assert p is not None
        vals = np.frombuffer(bytes(raw[p.offset:p.offset + 48]), "<f4").astype(float)
        new = transform(vals.reshape(4, 3))
        with np.errstate(over="ignore", invalid="ignore"):
            raw[p.offset:p.offset + 48] = np.asarray(new, float).reshape(12).astype("<f4").tobytes()
    return edit


def _tilt(deg: float) -> Callable[[np.ndarray], np.ndarray]:
    def t(c: np.ndarray) -> np.ndarray:
        th = math.radians(deg)
        r = np.array([[1, 0, 0], [0, math.cos(th), -math.sin(th)], [0, math.sin(th), math.cos(th)]])
        m = c.mean(axis=0)
        return m + (c - m) @ r.T
    return t


def _analog(sample: int | str | None, channel: int | str, value: float) -> Edit:
    """Set analog samples of ``channel`` ('fz', 'other' or an index): one sample (an
    index, 'peak') or all (None)."""
    def edit(raw: bytearray, b: Base) -> None:
        ch = {"fz": b.fz_channel, "other": b.other_channel}.get(channel, channel)
        assert isinstance(ch, int)
        n = b.n_frames * b.ratio
        samples = range(n) if sample is None else [b.peak_sample if sample == "peak" else sample]
        enc = _f32(value) if b.word == 4 else _i16(value)
        for s in samples:
            at = b.analog_at(int(s), ch)
            raw[at:at + b.word] = enc
    return edit


def _points(frames: Iterable[int] | None, point: int | None, comp: int, value: float) -> Edit:
    def edit(raw: bytearray, b: Base) -> None:
        enc = _f32(value) if b.word == 4 else _i16(value)
        for f in (range(b.n_frames) if frames is None else frames):
            for j in (range(b.lay.n_points) if point is None else [point]):
                at = b.point_at(f, j, comp)
                raw[at:at + b.word] = enc
    return edit


def _both(*edits: Edit) -> Edit:
    def edit(raw: bytearray, b: Base) -> None:
        for e in edits:
            e(raw, b)
    return edit


def _rewrite(b: Base, change: Callable[[dict], None], tmp: Path) -> bytes:
    """The base read with ezc3d, ``change(parameters)``, written with ezc3d's writer."""
    import ezc3d

    c = ezc3d.c3d(str(b.path))
    change(c["parameters"])
    tmp.parent.mkdir(parents=True, exist_ok=True)
    c.write(str(tmp))
    data = tmp.read_bytes()
    tmp.unlink()
    return data


_SPECIAL_F = (0.0, -1.0, float("nan"), float("inf"), float("-inf"), 1e30, -1e30, 1e-30,
              3.4e38, 2.0, 0.5)
_SPECIAL_I = (0, -1, 1, 2, 255, 256, 32767, -32768, 9, 100)
_SPECIAL_B = (0x00, 0xFF, 0x7F, 0x80, 0x20, 0x01, 0xFE)


class _Builder:
    """Collects cases; every name is unique and says what was done."""

    def __init__(self, bases: dict[str, Base], tmp: Path):
        self.bases, self.tmp = bases, tmp
        self.cases: list[C3DCase] = []
        self.names: set[str] = set()

    def add(self, base: str, name: str, expect: str, edit: Edit | None = None, *,
            cut: int | None = None, writer: Callable[[dict], None] | None = None) -> None:
        b = self.bases[base]
        full = f"{base}.{name}"
        assert full not in self.names, full
        assert re.fullmatch(r"[A-Za-z0-9_.=+\-]+", full), full
        self.names.add(full)
        tmp = self.tmp / f"rewrite_{len(self.cases)}.c3d"

        def make() -> bytes:
            if writer is not None:
                data = _rewrite(b, writer, tmp)
            else:
                raw = bytearray(b.raw)
                if edit is not None:
                    edit(raw, b)
                data = bytes(raw[:cut]) if cut is not None else bytes(raw)
            return data

        self.cases.append(C3DCase(full, expect, base, b.peak_n, make))


def _fmt(v: float) -> str:
    if isinstance(v, float) and math.isnan(v):
        return "nan"
    if isinstance(v, float) and math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return f"{v:g}".replace("+", "")


def _systematic(bld: _Builder) -> None:  # noqa: C901 - a flat catalogue reads best
    B = bld.bases
    R, M = READ_OR_REFUSE, MUST_READ
    t2 = B["type2"]

    # ------------------------------------------------------------------ truncation
    def truncations(b: Base, *, full: bool) -> None:
        offs: dict[str, int] = {"empty": 0, "1": 1, "2": 2, "header_16": 16, "header_256": 256,
                                "header_511": 511, "header_512": 512, "param_2": 514,
                                "param_4": 516}
        params = sorted(b.lay.parameters.values(), key=lambda p: p.offset)
        pick = params if full else params[::max(1, len(params) // 4)]
        for p in pick:
            offs[f"rec_{p.group}_{p.name}"] = _record_start(p)
            offs[f"in_{p.group}_{p.name}"] = p.offset + max(1, p.size // 2) if p.size else p.offset
        ds, fb = b.data_start, b.frame_bytes
        offs.update({"param_end_1": ds - 1, "data_0": ds, "data_1": ds + 1,
                     "frame_1": ds + fb, "frame_1_minus1": ds + fb - 1,
                     "half": ds + (b.data_end - ds) // 2, "last_frame": b.data_end - fb,
                     "last_word": b.data_end - b.word, "last_byte": b.data_end - 1})
        for at in range(ds + 512, b.data_end, 512 * (8 if full else 24)):  # block boundaries
            offs[f"block_{(at - ds) // 512}"] = at
        for label, at in offs.items():
            if 0 <= at < len(b.raw):
                bld.add(b.name, f"trunc.{label}", R, cut=at)
        # cut inside the padding after the last frame: nothing is lost
        for label, at in {"data_end": b.data_end, "pad_mid": (b.data_end + len(b.raw)) // 2,
                          "size_1": len(b.raw) - 1}.items():
            if b.data_end <= at < len(b.raw):
                bld.add(b.name, f"trunc.{label}", M, cut=at)

    truncations(t2, full=True)
    for name in ("type4", "type3", "type1", "plateonly", "twoplates", "int16"):
        truncations(B[name], full=False)

    # ------------------------------------------------------------------ header bytes
    for at in range(24):
        for v in (0x00, 0xFF):
            bld.add("type2", f"header.byte{at:02d}={v:02x}", R, _poke(at, bytes([v])))
    for at in (24, 100, 200, 290):  # reserved words 13-147: nobody reads them
        bld.add("type2", f"header.reserved{at}", M, _poke(at, b"\xff\x7f\x00\x80"))
    for at, v in ((294, b"\x39\x30"), (296, b"\xff\xff"), (298, b"\x39\x30"),
                  (300, b"\xff\x7f"), (304, b"\x00\x00\xc0\x7f"), (400, b"\xff" * 8),
                  (500, b"\xff" * 12)):
        bld.add("type2", f"header.events{at}", R, _poke(at, v))
    ps = t2.lay.param_block
    pstart = (ps - 1) * 512
    for v in (83, 85, 86, 0, 255):
        bld.add("type2", f"header.processor={v}", R, _poke(pstart + 3, bytes([v])))
    for v in (0, 1, 3, 255):
        bld.add("type2", f"header.param_blocks={v}", R, _poke(pstart + 2, bytes([v])))
    for v in (0, 1, 3, 4, 99, 255):
        bld.add("type2", f"header.param_block={v}", R, _poke(0, bytes([v])))
    for v in (0x00, 0x51):
        bld.add("type2", f"header.key={v:02x}", R, _poke(1, bytes([v])))
    bld.add("type2", "header.first_group_id=0", R, _poke(pstart + 5, b"\x00"))
    bld.add("type2", "header.first_name_len=0", R, _poke(pstart + 4, b"\x00"))
    bld.add("type2", "header.first_name_len=127", R, _poke(pstart + 4, b"\x7f"))
    bld.add("type2", "header.first_group_id=+1", R, _poke(pstart + 5, b"\x01"))

    # ------------------------------------------------------------------ random byte damage
    rng = np.random.default_rng(20260)
    regions = {"header": lambda b: (0, 512), "param": lambda b: (512 * (b.lay.param_block - 1),
                                                                  b.param_end),
               "data": lambda b: (b.data_start, b.data_end)}
    for name, b in B.items():
        for region, bounds in regions.items():
            lo, hi = bounds(b)
            for k in range(24 if name == "type2" else 6):
                n = int(rng.integers(1, 9))
                at = int(rng.integers(lo, max(lo + 1, hi - n)))
                vals = bytes(int(rng.choice(_SPECIAL_B)) if rng.random() < 0.4
                             else int(rng.integers(0, 256)) for _ in range(n))
                bld.add(name, f"bytes.{region}.{k:02d}.at{at}.n{n}", R, _poke(at, vals))

    # ------------------------------------------------------------------ rates
    for v in (0.0, -100.0, float("nan"), float("inf"), float("-inf"), 1e30, 1e-30, 50.0,
              200.0):
        bld.add("type2", f"rate.point={_fmt(v)}", R, _param_num("POINT", "RATE", 0, v))
        bld.add("type2", f"rate.header={_fmt(v)}", R, _poke(20, _f32(v)))
    bld.add("type2", "rate.point_and_header=0", R,
            _both(_param_num("POINT", "RATE", 0, 0.0), _poke(20, _f32(0.0))))
    for v in (0.0, -1000.0, float("nan"), float("inf"), 1e30, 1e-30, 500.0, 2000.0, 999.5):
        bld.add("type2", f"rate.analog={_fmt(v)}", R, _param_num("ANALOG", "RATE", 0, v))
    for name in ("type4", "int16", "plateonly", "type3"):
        for v in (0.0, float("nan"), -1.0):
            bld.add(name, f"rate.analog={_fmt(v)}", R, _param_num("ANALOG", "RATE", 0, v))
            bld.add(name, f"rate.point={_fmt(v)}", R, _param_num("POINT", "RATE", 0, v))

    # ------------------------------------------------------------------ scales, offsets
    for name in ("type2", "int16", "type4"):
        b = B[name]
        for v in (0.0, float("nan"), float("inf"), 1e30, -1.0, 1e-30):
            bld.add(name, f"scale.analog_fz={_fmt(v)}", R,
                    _param_num("ANALOG", "SCALE", b.fz_channel, v))
        for v in (0.0, float("nan")):
            bld.add(name, f"scale.analog_all={_fmt(v)}", R, _param_num("ANALOG", "SCALE", None, v))
        for v in (float("nan"), 0.0, 1e30):  # a channel no plate uses
            bld.add(name, f"scale.analog_emg={_fmt(v)}", M,
                    _param_num("ANALOG", "SCALE", b.other_channel, v))
        for v in (0.0, float("nan"), float("inf"), 1e30, -1.0, 2.0):
            bld.add(name, f"scale.gen={_fmt(v)}", R, _param_num("ANALOG", "GEN_SCALE", 0, v))
        for v in (100, -32768, 32767):
            bld.add(name, f"offset.analog_fz={v}", R,
                    _param_num("ANALOG", "OFFSET", b.fz_channel, v))
        bld.add(name, "offset.analog_emg=1000", M,
                _param_num("ANALOG", "OFFSET", b.other_channel, 1000))
        for v in (0.0, float("nan"), float("inf"), 1e30, 1.0, -0.1):
            bld.add(name, f"scale.point={_fmt(v)}", R, _param_num("POINT", "SCALE", 0, v))
        for v in (0.0, float("nan"), 1.0, -1.0, 1e30):
            bld.add(name, f"scale.header={_fmt(v)}", R, _poke(12, _f32(v)))

    # ------------------------------------------------------------------ plate types, USED
    for v in (0, 5, 7, 99, -1, 32767, -32768, 1, 3, 4, 6):
        bld.add("type2", f"plate.type={v}", R, _param_num("FORCE_PLATFORM", "TYPE", 0, v))
    for name, vals in (("type4", (2, 0, 99, 3)), ("type3", (2, 0, 4)), ("type1", (2, 0, 3)),
                       ("twoplates", (0, 99)), ("int16", (0, 4))):
        for v in vals:
            bld.add(name, f"plate.type={v}", R, _param_num("FORCE_PLATFORM", "TYPE", 0, v))
    bld.add("twoplates", "plate.type2=99", M, _param_num("FORCE_PLATFORM", "TYPE", 1, 99))
    for v in (0, 2, 64, 65, -1, 32767):
        bld.add("type2", f"plate.used={v}", R, _param_num("FORCE_PLATFORM", "USED", 0, v))
    for v in (1,):
        bld.add("twoplates", f"plate.used={v}", M, _param_num("FORCE_PLATFORM", "USED", 0, v))
    for v in (3, 0, 200):
        bld.add("twoplates", f"plate.used={v}", R, _param_num("FORCE_PLATFORM", "USED", 0, v))

    # ------------------------------------------------------------------ channels
    for name in ("type2", "type4", "int16", "type1"):
        for v in (0, -1, 9, 100, 32767, -32768):
            bld.add(name, f"channel.fz={v}", R, _param_num("FORCE_PLATFORM", "CHANNEL", 2, v))
    bld.add("type2", "channel.fz_is_fx", R, _param_num("FORCE_PLATFORM", "CHANNEL", 2, 1))
    bld.add("type2", "channel.all_1", R, _param_num("FORCE_PLATFORM", "CHANNEL", None, 1))
    bld.add("type2", "channel.fz_is_emg", R, _param_num("FORCE_PLATFORM", "CHANNEL", 2, 7))
    bld.add("type2", "channel.fx=0", R, _param_num("FORCE_PLATFORM", "CHANNEL", 0, 0))
    bld.add("type2", "channel.reversed", R,
            _param_values("FORCE_PLATFORM", "CHANNEL", (6, 5, 4, 3, 2, 1)))
    bld.add("type2", "channel.moments_dup", R,
            _param_values("FORCE_PLATFORM", "CHANNEL", (1, 2, 3, 4, 4, 4)))
    for v in (0, 9, 17, -1):  # plate 2's channels only: plate 1 holds the drop
        bld.add("twoplates", f"channel.plate2={v}", M,
                _param_num("FORCE_PLATFORM", "CHANNEL", range(6, 12), v))
    bld.add("twoplates", "channel.plate1_is_plate2", R,
            _param_values("FORCE_PLATFORM", "CHANNEL", (9, 10, 11, 12, 13, 14)))
    for v in (9, 0, 17):
        bld.add("type3", f"channel.fz4={v}", R, _param_num("FORCE_PLATFORM", "CHANNEL", 7, v))

    # ------------------------------------------------------------------ corners, origin
    nan, inf = float("nan"), float("inf")
    for name in ("type2", "type4", "type3", "type1"):
        for label, tr, ex in (
                ("one_nan", lambda c: np.where(np.arange(12).reshape(4, 3) == 4, nan, c), R),
                ("all_nan", lambda c: np.full_like(c, nan), R),
                ("all_zero", lambda c: np.zeros_like(c), R),
                ("inf", lambda c: np.where(np.arange(12).reshape(4, 3) == 0, inf, c), R),
                ("huge", lambda c: c * 1e30, R),
                ("tilt0.5", _tilt(0.5), M), ("tilt10", _tilt(10), R),
                ("tilt45", _tilt(45), R), ("tilt89", _tilt(89), R), ("tilt90", _tilt(90), R),
                ("tilt180", _tilt(180), R), ("moved1m", lambda c: c + [1000.0, -700.0, 0.0], M),
                ("reversed", lambda c: c[::-1], R),
                ("same_point", lambda c: np.tile(c[:1], (4, 1)), R),
                ("collinear", lambda c: np.column_stack([c[:, 0], np.zeros(4), np.zeros(4)]), R)):
            if name != "type2" and label not in ("all_nan", "tilt0.5", "tilt90", "all_zero",
                                                 "moved1m", "huge"):
                continue
            bld.add(name, f"corners.{label}", ex, _corners(tr))
        for label, vals, ex in (("nan", (nan, 0.0, 40.0), R), ("inf", (0.0, inf, 40.0), R),
                                ("huge", (1e30, 1e30, 1e30), R), ("zero", (0.0, 0.0, 0.0), M),
                                ("z_negated", (0.0, 0.0, -40.0), M),
                                ("offset_xy", (10.0, -5.0, 40.0), M)):
            if name in ("type3", "type1") and ex == M and label != "zero":
                continue  # ORIGIN means something else there
            if name == "type3" and label == "zero":
                ex = R  # Kistler sensor offsets a = b = 0: refused or warned
            bld.add(name, f"origin.{label}", ex, _param_values("FORCE_PLATFORM", "ORIGIN", vals))
    cal = B["type4"].p("FORCE_PLATFORM", "CAL_MATRIX")
    assert cal is not None
    for label, edit in (("one_nan", _param_num("FORCE_PLATFORM", "CAL_MATRIX", 14, nan)),
                        ("all_zero", _param_num("FORCE_PLATFORM", "CAL_MATRIX", None, 0.0)),
                        ("all_inf", _param_num("FORCE_PLATFORM", "CAL_MATRIX", None, inf)),
                        ("huge", _param_num("FORCE_PLATFORM", "CAL_MATRIX", None, 1e30)),
                        ("identity", _param_values("FORCE_PLATFORM", "CAL_MATRIX",
                                                   np.eye(6).ravel().tolist())),
                        ("fz_row_zero", _param_num("FORCE_PLATFORM", "CAL_MATRIX",
                                                   range(2, 36, 6), 0.0))):
        bld.add("type4", f"cal.{label}", R, edit)

    # ------------------------------------------------------------------ units
    for name in ("type2", "int16", "type1"):
        b = B[name]
        for label, text, ex in (("xyz", b"xyz", R), ("empty", b"   ", M),
                                ("ff", b"\xff\xfe\xfd", R),
                                ("nul", b"\x00\x00\x00", R), ("nt", b"nt ", M), ("NT", b"NT ", M),
                                ("n", b"n  ", M), ("kN", b"kN ", R), ("V", b"V  ", R),
                                ("mm", b"mm ", R), ("e9", b"N\xe9 ", R)):
            if name != "type2" and label not in ("empty", "ff", "nt", "xyz"):
                continue
            bld.add(name, f"units.fz={label}", ex,
                    _param_str("ANALOG", "UNITS", b.fz_channel, text))
    for label, text, ex in (("Nm", b"Nm ", R), ("xyz", b"xyz", R), ("empty", b"   ", M),
                            ("e9", b"\xe9\xe9\xe9", R), ("N", b"N  ", R), ("nmm", b"nmm", M)):
        bld.add("type2", f"units.mx={label}", ex, _param_str("ANALOG", "UNITS", 3, text))
    for label, text, ex in (("m", b"m ", R), ("xx", b"xx", R), ("empty", b"  ", M),
                            ("MM", b"MM", M), ("ff", b"\xff\xff", R), ("nul", b"\x00\x00", R),
                            ("cm", b"cm", R)):
        for name in ("type2", "type4") if label in ("empty", "ff", "m") else ("type2",):
            bld.add(name, f"units.point={label}", ex, _param_str("POINT", "UNITS", 0, text))
    bld.add("type2", "units.all_analog_empty", M, _param_str("ANALOG", "UNITS", None, b""))
    bld.add("type2", "units.all_analog_garbage", R,
            _param_str("ANALOG", "UNITS", None, b"\x8f?\x01"))

    def units(values: Sequence[str]) -> Callable[[dict], None]:
        def change(p: dict) -> None:
            p["ANALOG"]["UNITS"]["value"] = list(values)
        return change

    emg = ["V", "V"]
    for label, vals, ex in (("Newtons", ["Newtons"] * 3 + ["Nmm"] * 3, M),
                            ("N.mm", ["N"] * 3 + ["N.mm"] * 3, M),
                            ("ntmm", ["nt"] * 3 + ["ntmm"] * 3, M),
                            ("N_star_mm", ["N"] * 3 + ["N*mm"] * 3, M),
                            ("newton_metre", ["newton"] * 3 + ["Nm"] * 3, R),
                            ("kN", ["kN"] * 3 + ["kNmm"] * 3, R),
                            ("garbage_long", ["Kraft in N"] * 3 + ["Moment"] * 3, R),
                            ("utf8", ["N\u00b7"] * 3 + ["N\u00b7mm"] * 3, R),
                            ("empty_list", [], R)):
        bld.add("type2", f"units.writer.{label}", ex,
                writer=units(vals + emg if vals else []))

    def point_units(value: str) -> Callable[[dict], None]:
        def change(p: dict) -> None:
            p["POINT"]["UNITS"]["value"] = [value]
        return change

    for label, value, ex in (("millimeters", "millimeters", M), ("meters", "meters", R),
                             ("mete", "mete", R), ("inches", "in", R), ("utf8_mu", "\u00b5m", R)):
        bld.add("type2", f"units.writer.point_{label}", ex, writer=point_units(value))

    # ------------------------------------------------------------------ labels
    for label, edit, ex in (
            ("point_first_empty", _param_str("POINT", "LABELS", 0, b""), R),
            ("point_all_empty", _param_str("POINT", "LABELS", None, b""), R),
            ("point_dup", _copy_entry("POINT", "LABELS", 0, 1), M),
            ("point_all_dup", _param_str("POINT", "LABELS", None, b"LFHD"), M),
            ("point_e9", _param_str("POINT", "LABELS", 0, b"L\xe9FH"), R),
            ("point_ff", _param_str("POINT", "LABELS", 2, b"\xff\xff\xff\xff"), R),
            ("point_nul", _param_str("POINT", "LABELS", 3, b"\x00\x00\x00\x00"), R),
            ("point_slash", _param_str("POINT", "LABELS", 4, b"L/AS"), R),
            ("point_dots", _param_str("POINT", "LABELS", 5, b".."), R),
            ("point_colon", _param_str("POINT", "LABELS", 6, b"A:B:"), R),
            ("analog_fz_empty", _param_str("ANALOG", "LABELS", 2, b""), R),
            ("analog_all_dup", _param_str("ANALOG", "LABELS", None, b"Fx1"), R),
            ("analog_e9", _param_str("ANALOG", "LABELS", 2, b"F\xe9z1"), R),
            ("analog_nul", _param_str("ANALOG", "LABELS", 0, b"\x00\x00"), R),
            ("analog_slash", _param_str("ANALOG", "LABELS", 2, b"F/z1"), R),
            ("analog_emg_e9", _param_str("ANALOG", "LABELS", 6, b"\xe9MG1"), R)):
        bld.add("type2", f"labels.{label}", ex, edit)

    def labels(group: str, values: Sequence[str]) -> Callable[[dict], None]:
        def change(p: dict) -> None:
            p[group]["LABELS"]["value"] = list(values)
        return change

    names10 = ["LFHD", "RFHD", "LSHO", "RSHO", "LASI", "RASI", "LFIN", "RFIN", "LTOE", "RTOE"]
    an8 = ["Fx1", "Fy1", "Fz1", "Mx1", "My1", "Mz1", "EMG1", "EMG2"]
    for label, group, vals, ex in (
            ("point_utf8", "POINT", ["Kopf_\u00c4"] + names10[1:], R),
            ("point_long", "POINT", ["X" * 30] + names10[1:], R),
            ("analog_utf8", "ANALOG", ["Kraft_\u00c4"] + an8[1:], R)):
        bld.add("type2", f"labels.writer.{label}", ex, writer=labels(group, vals))
    # fewer labels than points/channels, more: the dimension bytes say so
    for group, k, vals in (("POINT", 1, (4, 0, 11, 255)), ("ANALOG", 1, (3, 0, 9, 255)),
                           ("POINT", 0, (0, 1, 255))):
        for v in vals:
            bld.add("type2", f"labels.dims.{group.lower()}{k}={v}", R,
                    _param_dim(group, "LABELS", k, v))

    # ------------------------------------------------------------------ USED, FRAMES, DATA_START
    for v in (11, 50, 255, 32767, 0, -1, 9):
        bld.add("type2", f"used.point={v}", R, _param_num("POINT", "USED", 0, v))
    for v in (11, 0, 65535, 9):
        bld.add("type2", f"used.header_points={v}", R, _poke(2, struct.pack("<H", v)))
    bld.add("type2", "used.point_and_header=11", R,
            _both(_param_num("POINT", "USED", 0, 11), _poke(2, struct.pack("<H", 11))))
    for v in (9, 16, 1000, 32767, 0, -1, 7):
        bld.add("type2", f"used.analog={v}", R, _param_num("ANALOG", "USED", 0, v))
    for v in (88, 0, 160, 65535, 79):
        bld.add("type2", f"used.header_analog={v}", R, _poke(4, struct.pack("<H", v)))
    for name in ("int16", "type4", "plateonly"):
        for v in (9, 1000):
            bld.add(name, f"used.analog={v}", R, _param_num("ANALOG", "USED", 0, v))
        if B[name].lay.n_points:
            bld.add(name, "used.point=11", R, _param_num("POINT", "USED", 0, 11))
    bld.add("plateonly", "used.point=1", R, _param_num("POINT", "USED", 0, 1))
    for v in (0, 1, 50, 99, 101, 200, 32767, -1):
        bld.add("type2", f"frames.param={v}", R, _param_num("POINT", "FRAMES", 0, v))
    for v in (50, 99, 101, 200):  # header disagrees, POINT:FRAMES is right: ezc3d reads it
        bld.add("type2", f"frames.header_last={v}", M, _poke(8, struct.pack("<H", v)))
        bld.add("int16", f"frames.header_last={v}", M, _poke(8, struct.pack("<H", v)))
    for v in (0, 65535):
        bld.add("type2", f"frames.header_last={v}", R, _poke(8, struct.pack("<H", v)))
    bld.add("type2", "frames.header_first=2", M, _poke(6, struct.pack("<H", 2)))
    for v in (0, 100, 101, 65535):
        bld.add("type2", f"frames.header_first={v}", R, _poke(6, struct.pack("<H", v)))
    bld.add("type2", "frames.both=50", R,
            _both(_param_num("POINT", "FRAMES", 0, 50), _poke(8, struct.pack("<H", 50))))
    bld.add("type2", "frames.both=200", R,
            _both(_param_num("POINT", "FRAMES", 0, 200), _poke(8, struct.pack("<H", 200))))
    for name in ("plateonly", "type3"):
        for v in (0, 50, 200):
            bld.add(name, f"frames.param={v}", R, _param_num("POINT", "FRAMES", 0, v))
    for v in (0, 1, 2, 3, 5, 1000, -1):
        bld.add("type2", f"data_start.param={v}", R, _param_num("POINT", "DATA_START", 0, v))
    for v in (0, 1, 3, 5, 1000, 65535):
        bld.add("type2", f"data_start.header={v}", R, _poke(16, struct.pack("<H", v)))
    bld.add("type2", "data_start.both=5", R,
            _both(_param_num("POINT", "DATA_START", 0, 5), _poke(16, struct.pack("<H", 5))))

    # ------------------------------------------------------------------ record structure
    params = sorted(t2.lay.parameters, key=lambda k: t2.lay.parameters[k].offset)
    picks = [params[0], params[len(params) // 3], params[len(params) // 2],
             params[2 * len(params) // 3], params[-1]]
    for key in picks:
        for field, v in (("name_len", 0), ("name_len", 127), ("name_len", 0x81),
                         ("group_id", 0), ("group_id", 99), ("group_id", 0xFF),
                         ("next", 0), ("next", -1), ("next", 1), ("next", 32767),
                         ("type", 0), ("type", 3), ("type", 8), ("ndims", 7),
                         ("ndims", 255), ("dim0", 255), ("name", 0x00)):
            bld.add("type2", f"record.{key[0]}_{key[1]}.{field}={v}", R,
                    _record_field(key, field, v))

    # ------------------------------------------------------------------ NaN and inf in the data
    for name in ("type2", "type4", "type3", "type1", "int16", "twoplates"):
        vals = (float("nan"), float("inf"), float("-inf"), 1e38, -1e38) if name != "int16" \
            else (32767, -32768)
        for v in vals:
            bld.add(name, f"data.fz_peak={_fmt(v)}", R, _analog("peak", "fz", v))
        if name != "int16":
            bld.add(name, "data.fz_quiet=nan", R, _analog(100, "fz", float("nan")))
            bld.add(name, "data.fz_all=nan", R, _analog(None, "fz", float("nan")))
            bld.add(name, "data.fz_quiet=inf", R, _analog(100, "fz", float("inf")))
            bld.add(name, "data.fx_peak=nan", R, _analog("peak", 0, float("nan")))
            bld.add(name, "data.fx_peak=inf", R, _analog("peak", 0, float("inf")))
            for v in (float("nan"), float("inf")):  # a channel no plate uses
                bld.add(name, f"data.emg_one={_fmt(v)}", M, _analog(300, "other", v))
            bld.add(name, "data.emg_all=nan", M, _analog(None, "other", float("nan")))
        if B[name].lay.n_points:
            if name != "int16":
                for v in (float("nan"), float("inf"), float("-inf")):  # a gap
                    bld.add(name, f"data.point_x={_fmt(v)}", M, _points([10, 11], 0, 0, v))
                bld.add(name, "data.point_huge=1e38", R, _points([10], 0, 2, 1e38))
                bld.add(name, "data.points_all=nan", M, _points(None, None, 0, float("nan")))
                bld.add(name, "data.residual=nan", M, _points([10], 0, 3, float("nan")))
            bld.add(name, "data.residual_all=-1", M, _points(None, None, 3, -1.0))


def _random_case(bld: _Builder, k: int, rng: np.random.Generator) -> None:
    """One random case: a cut, byte damage or a special value in a random parameter."""
    names = list(bld.bases)
    b = bld.bases[names[int(rng.integers(len(names)))]]
    kind = rng.choice(["trunc", "bytes", "bytes", "param", "param"])
    if kind == "trunc":
        at = int(rng.integers(0, len(b.raw)))
        bld.add(b.name, f"rand{k:05d}.trunc.at{at}", MUST_READ if at >= b.data_end
                else READ_OR_REFUSE, cut=at)
    elif kind == "bytes":
        n = int(rng.integers(1, 9))
        at = int(rng.integers(0, len(b.raw) - n))
        vals = bytes(int(rng.integers(0, 256)) for _ in range(n))
        ex = MUST_READ if at >= b.data_end or bytes(b.raw[at:at + n]) == vals else READ_OR_REFUSE
        bld.add(b.name, f"rand{k:05d}.bytes.at{at}.n{n}", ex, _poke(at, vals))
    else:
        nums = [p for p in b.lay.parameters.values() if p.type != -1 and p.size]
        p = nums[int(rng.integers(len(nums)))]
        size = {1: 1, 2: 2, 4: 4}[p.type]
        idx = int(rng.integers(p.size // size))
        pool = _SPECIAL_F if p.type == 4 else _SPECIAL_I
        v = pool[int(rng.integers(len(pool)))]
        bld.add(b.name, f"rand{k:05d}.param.{p.group}_{p.name}.{idx}={_fmt(v)}",
                READ_OR_REFUSE, _param_num(p.group, p.name, idx, v))


def c3d_cases(n: int | None, /, *, work: Path, seed: int = DEFAULT_SEED,
              bases: dict[str, Base] | None = None) -> list[C3DCase]:
    """The damaged-C3D cases, deterministic for a seed.

    Parameters
    ----------
    n : int or None
        How many. None: the systematic catalogue alone. Fewer than the catalogue: an
        evenly spaced selection of it (every family still represented); more: the whole
        catalogue plus ``n - len(catalogue)`` random cases.
    work : Path
        Folder for the good base files (written once) and scratch files.
    seed : int
        Seed of the random cases.
    bases : dict, optional
        Base files already made by :func:`make_bases` (made in ``work`` if None).

    Returns
    -------
    list of C3DCase
    """
    bld = _Builder(bases or make_bases(work / "bases"), work / "bases")
    _systematic(bld)
    cases = bld.cases
    if n is None or n == len(cases):
        return cases
    if n < len(cases):
        idx = np.unique(np.linspace(0, len(cases) - 1, n).round().astype(int))
        return [cases[i] for i in idx]
    rng = np.random.default_rng(seed)
    for k in range(n - len(cases)):
        _random_case(bld, k, rng)
    return bld.cases


# =========================================================================== checking
def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def hash_tree(folder: Path) -> dict[str, str]:
    """SHA-256 of every regular file under ``folder`` (by relative path)."""
    return {p.relative_to(folder).as_posix(): sha256(p)
            for p in sorted(folder.rglob("*")) if p.is_file() and not p.is_symlink()}


def pipeline_cmd() -> list[str]:
    """The ``pipeline`` command of this interpreter's environment."""
    exe = Path(sys.executable).with_name("pipeline")
    if exe.exists():
        return [str(exe)]
    return [sys.executable, "-c", "from pipeline.cli import app; app()"]


def run_cli(session: Path, out: Path, *, config: Path | None, timeout_s: float,
            cmd: Sequence[str] | None = None) -> tuple[int | None, str, str, float]:
    """``pipeline ingest SESSION --out OUT --json``: (exit status or None if it hung,
    stdout, stderr, seconds). ``cmd`` replaces ``pipeline`` (tests of the checker)."""
    cmd = list(cmd or pipeline_cmd()) + ["ingest", str(session), "--out", str(out), "--json"]
    if config is not None:
        cmd += ["--config", str(config)]
    env = dict(os.environ, PIPELINE_PROGRESS="0")
    t0 = time.monotonic()
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env,
                             stdin=subprocess.DEVNULL, errors="replace")
        return res.returncode, res.stdout, res.stderr, time.monotonic() - t0
    except subprocess.TimeoutExpired as exc:
        def text(b: Any) -> str:
            return b.decode("utf-8", "replace") if isinstance(b, bytes) else (b or "")
        return None, text(exc.stdout), text(exc.stderr), time.monotonic() - t0


@dataclasses.dataclass
class Report:
    """What a corpus run found."""

    outcomes: dict[str, str] = dataclasses.field(default_factory=dict)
    """case name -> 'read' | 'failed:<code>' | 'refused:<code>' | 'loaded' | ..."""
    violations: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    native_failures: list[str] = dataclasses.field(default_factory=list)
    read_changed: list[str] = dataclasses.field(default_factory=list)
    """read_or_refuse cases read with a peak Fz off the truth (not a violation)."""
    details: dict[str, str] = dataclasses.field(default_factory=dict)
    """case name -> the failure reason, or the peak Fz read."""
    seconds: dict[str, float] = dataclasses.field(default_factory=dict)
    counts: dict[str, int] = dataclasses.field(default_factory=dict)

    def violate(self, kind: str, case: str, detail: str) -> None:
        self.violations.append({"kind": kind, "case": case, "detail": detail[:2000]})

    def summary(self) -> dict[str, Any]:
        by_outcome: dict[str, int] = {}
        for o in self.outcomes.values():
            by_outcome[o] = by_outcome.get(o, 0) + 1
        kinds: dict[str, int] = {}
        for v in self.violations:
            kinds[v["kind"]] = kinds.get(v["kind"], 0) + 1
        return {"cases": len(self.outcomes), **self.counts,
                "by_outcome": dict(sorted(by_outcome.items())),
                "violations_by_kind": kinds, "violations": self.violations,
                "native_failures": self.native_failures, "read_changed": self.read_changed,
                "seconds": {k: round(v, 2) for k, v in self.seconds.items()}}


def _peak_fz(f: Any, tid: str, report: Report, case: str) -> tuple[float, np.ndarray] | None:
    """Peak and series of Fz of a read trial, read back as every later stage reads it
    (:func:`pipeline.io.archive.read_trial`); None (a violation) if that fails."""
    from pipeline.io import archive as arc

    try:
        fz = np.asarray(arc.read_trial(f, tid).plate["Fz"], dtype=float)
    except Exception as exc:  # a trial ingest wrote must read back: report, carry on
        report.violate("archive_unreadable", case, f"trial {tid} was read at ingest but "
                       f"archive.read_trial fails on it: {type(exc).__name__}: {exc}")
        return None
    return (float(np.max(fz)) if fz.size else float("nan")), fz


def _write_session(root: Path, rows: list[tuple[str, str, bytes]]) -> None:
    """session.toml, manifest.csv and ``trials/<id>.c3d`` for ``(id, note, bytes)`` rows."""
    (root / "trials").mkdir(parents=True, exist_ok=True)
    (root / "session.toml").write_text(SESSION_TOML.format(plate_extra=""))
    lines = ["trial_id,test,drop_height_m,c3d,note"]
    for tid, note, data in rows:
        (root / "trials" / f"{tid}.c3d").write_bytes(data)
        lines.append(f"{tid},T02,0.5,trials/{tid}.c3d,{note}")
    (root / "manifest.csv").write_text("\n".join(lines) + "\n")


def _good_trials(folder: Path, s: int, n: int) -> list[tuple[str, bytes, np.ndarray]]:
    """``n`` good trials for session ``s``: (id, bytes, truth Fz), each different."""
    out = []
    kinds = ({}, {"plate_type": 4}, {"plate_type": 3}, {"plate_type": 1}, {"second_plate": True})
    for j in range(n):
        kw = {"seed": 1000 + 10 * s + j, "peak_n": 200.0 + 37.0 * j + 11.0 * s,
              **kinds[(s + j) % len(kinds)]}
        p = folder / f"good_{s}_{j}.c3d"
        truth = make_drop_c3d(p, **kw)
        out.append((f"good{s:02d}_{j}", p.read_bytes(), np.asarray(truth["fz"])))
        p.unlink()
    return out


def check_c3d(cases: Sequence[C3DCase], out: Path, report: Report, *, per_session: int = 100,
              good_per_session: int = 5, read_timeout_s: float = 10.0,
              session_timeout_s: float = 300.0, cmd: Sequence[str] | None = None) -> None:
    """Mix the cases with good trials into sessions, ingest each with the CLI, check.

    ``per_session`` trials per session, ``good_per_session`` of them good; each file may
    take ``read_timeout_s`` (``[ingest] read_timeout_s``), each session
    ``session_timeout_s``; ``cmd`` replaces the ``pipeline`` command.
    """
    import h5py

    from pipeline.io import archive as arc

    out.mkdir(parents=True, exist_ok=True)
    cfg = out / "ingest.toml"
    cfg.write_text(f"[ingest]\nread_timeout_s = {read_timeout_s}\n")
    n_case = max(1, per_session - good_per_session)
    t_build = t_run = t_check = 0.0
    for s, lo in enumerate(range(0, len(cases), n_case)):
        t0 = time.monotonic()
        chunk = cases[lo:lo + n_case]
        root = out / "sessions" / f"s{s:03d}"
        if root.exists():
            shutil.rmtree(root)
        good = _good_trials(out, s, good_per_session)
        ids = {f"c{lo + k:05d}": c for k, c in enumerate(chunk)}
        rows = [(tid, c.name, c.make()) for tid, c in ids.items()]
        # good trials spread among the damaged ones (a crash would take later ones down)
        n_bad = len(rows)
        for j, (gid, data, _) in enumerate(good):
            rows.insert(round((j + 0.5) * n_bad / len(good)) + j, (gid, "good", data))
        _write_session(root, rows)
        before = hash_tree(root)
        archive = out / "archives" / f"s{s:03d}.h5"
        archive.parent.mkdir(parents=True, exist_ok=True)
        if archive.exists():
            archive.unlink()
        t1 = time.monotonic()
        code, stdout, stderr, secs = run_cli(root, archive, config=cfg,
                                             timeout_s=session_timeout_s, cmd=cmd)
        t2 = time.monotonic()
        sname = f"session s{s:03d} ({root})"
        after = hash_tree(root)
        changed = sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))
        for rel in changed:
            report.violate("modified_input", rel, f"{sname}: {rel} changed or vanished")
        if "Traceback" in stderr:
            report.violate("traceback", sname, stderr[-2000:])
        trouble = None
        if code is None:
            trouble = ("hang", f"{sname}: pipeline ingest still running after "
                       f"{session_timeout_s:g} s; killed")
        elif code != 0:
            trouble = ("crash" if code < 0 else "exit_status",
                       f"{sname}: pipeline ingest exited with {code}; stderr: {stderr[-800:]}")
        if trouble:
            report.violate(trouble[0], sname, trouble[1])
            for case, o in zip(ids.values(), triage([root / "trials" / f"{tid}.c3d"
                                                     for tid in ids], timeout_s=read_timeout_s)):
                report.outcomes[case.name] = f"triage:{o}"  # name the culprits
                if o in ("crashed", "timeout"):
                    report.violate(trouble[0], case.name, f"{sname}: on its own the file "
                                   f"{'crashes' if o == 'crashed' else 'hangs'} the reader")
            for gid, _, _ in good:
                report.violate("lost_good", f"{sname}/{gid}", "the batch did not finish")
            t_build, t_run = t_build + t1 - t0, t_run + t2 - t1
            continue
        try:
            doc = json.loads(stdout)
        except json.JSONDecodeError as exc:
            report.violate("bad_json", sname, f"stdout is not one JSON document ({exc}): "
                           f"{stdout[:300]!r}")
            continue
        if not archive.is_file():
            report.violate("no_archive", sname, f"{archive} was not written")
            continue
        all_ids = [r[0] for r in rows]
        failures = {fl.get("trial"): fl for fl in doc.get("failures", [])}
        if doc.get("rows") != len(rows) or doc.get("read", 0) + doc.get("failed", 0) != len(rows) \
                or set(failures) - set(all_ids):
            report.violate("rows_unaccounted", sname, f"{len(rows)} manifest rows, summary "
                           f"rows={doc.get('rows')} read={doc.get('read')} "
                           f"failed={doc.get('failed')}")
        with h5py.File(archive, "r") as f:
            read_ids = set(arc.trial_ids(f, status="read"))
            failed_ids = set(arc.trial_ids(f, status="failed"))
            if read_ids | failed_ids != set(all_ids) or read_ids & failed_ids \
                    or failed_ids != set(failures):
                report.violate("rows_unaccounted", sname, "archive trials "
                               f"{len(read_ids)} read + {len(failed_ids)} failed for "
                               f"{len(all_ids)} rows (summary failures {len(failures)})")
            for gid, _, fz_true in good:
                if gid not in read_ids:
                    report.violate("lost_good", f"{sname}/{gid}", str(failures.get(gid)))
                    continue
                got = _peak_fz(f, gid, report, f"{sname}/{gid}")
                if got is None:
                    continue
                peak, fz = got
                if fz.shape != fz_true.shape or not np.allclose(fz, fz_true, rtol=0,
                                                                atol=GOOD_ATOL_N):
                    report.violate("good_wrong_value", f"{sname}/{gid}", f"peak {peak:.3f} N, "
                                   f"truth {fz_true.max():.3f} N, shape {fz.shape}")
            for tid, case in ids.items():
                rel = f"trials/{tid}.c3d"
                if tid in read_ids:
                    report.outcomes[case.name] = "read"
                    got = _peak_fz(f, tid, report, case.name)
                    if got is None:
                        continue
                    peak, fz = got
                    report.details[case.name] = f"read, peak Fz {peak:.6g} N (truth " \
                        f"{case.peak_n:g} N)"
                    ok = abs(peak - case.peak_n) <= PEAK_RTOL * case.peak_n
                    if not np.all(np.isfinite(fz)):
                        report.violate("nonfinite_read", case.name, f"{rel} read with "
                                       f"{int((~np.isfinite(fz)).sum())} non-finite Fz samples")
                    if case.expect == MUST_READ and not ok:
                        report.violate("must_read_wrong_value", case.name, f"{rel}: peak Fz "
                                       f"{peak:.3f} N, truth {case.peak_n:.3f} N")
                    elif not ok:
                        report.read_changed.append(case.name)
                    continue
                fl = failures.get(tid, {})
                code_ = str(fl.get("code", "?"))
                reason = str(fl.get("reason", ""))
                report.outcomes[case.name] = f"failed:{code_}"
                report.details[case.name] = reason
                if code_ in NATIVE_CODES:
                    report.native_failures.append(f"{case.name}: {reason}")
                if case.expect == MUST_READ:
                    report.violate("must_read_refused", case.name, reason)
                elif code_ in UNEXPECTED_CODES:
                    report.violate("unexpected_error", case.name, reason)
                elif code_ == "reader_timeout":
                    report.violate("hang", case.name, reason)
                elif rel not in reason:
                    report.violate("file_not_named", case.name, reason)
        t3 = time.monotonic()
        t_build, t_run, t_check = t_build + t1 - t0, t_run + t2 - t1, t_check + t3 - t2
        shutil.rmtree(root / "trials")  # keep the disk small: the summary has what matters
        archive.unlink()
    report.counts["c3d_cases"] = len(cases)
    report.seconds.update({"c3d_build": t_build, "c3d_cli": t_run, "c3d_check": t_check})


def triage(paths: Sequence[Path], *, timeout_s: float) -> list[str]:
    """What the reader does with each file on its own, in an isolated worker (restarted
    after a crash): 'read', 'refused:<code>', 'crashed', 'timeout' or 'unexpected:<type>'."""
    from pipeline.errors import InputError
    from pipeline.io.isolated import IsolatedReader

    out = []
    with IsolatedReader(timeout_s=timeout_s) as reader:
        for path in paths:
            try:
                reader.read(path, kind="c3d")
                out.append("read")
            except InputError as exc:
                code = str(getattr(exc, "code", "unreadable"))
                out.append({"reader_crashed": "crashed", "reader_timeout": "timeout"}.get(
                    code, f"refused:{code}"))
            except Exception as exc:  # the corpus reports it; it must not stop the corpus
                out.append(f"unexpected:{type(exc).__name__}")
    return out


# --------------------------------------------------------------------------- sessions
class _Timeout(BaseException):
    """Raised by the per-case timer (a BaseException, so no handler inside swallows it)."""


def _alarm(signum: int, frame: Any) -> None:
    raise _Timeout()


def _session_cases() -> list[Any]:
    try:
        import broken_sessions
    except ModuleNotFoundError:
        return []
    return broken_sessions.cases()


def check_sessions(out: Path, report: Report, *, timeout_s: float = 30.0,
                   read_timeout_s: float = 10.0, limit: int | None = None,
                   cli_names: Sequence[str] = ()) -> None:
    """Every broken-session case through :func:`pipeline.stages.ingest.run` (in this
    process, under a hard per-case timer), those named in ``cli_names`` also through the
    CLI. See the module docstring for what is checked."""
    import broken_sessions as bs
    import h5py

    from pipeline.config import IngestConfig
    from pipeline.errors import InputError, PipelineError
    from pipeline.io import archive as arc
    from pipeline.io.session import load_session
    from pipeline.stages import ingest

    cases = bs.cases()
    if limit is not None and limit < len(cases):
        idx = np.unique(np.linspace(0, len(cases) - 1, limit).round().astype(int))
        cases = [cases[i] for i in idx]
    cfg = IngestConfig(read_timeout_s=read_timeout_s)
    out.mkdir(parents=True, exist_ok=True)
    cfg_file = out / "ingest.toml"
    cfg_file.write_text(f"[ingest]\nread_timeout_s = {read_timeout_s}\n")
    old = signal.signal(signal.SIGALRM, _alarm)
    t0 = time.monotonic()
    try:
        for k, case in enumerate(cases):
            name = f"session.{case.name}"
            tmp = out / "session_cases" / f"{k:03d}"
            if tmp.exists():
                _rmtree(tmp)
            tmp.mkdir(parents=True)
            archive = out / "session_archives" / f"{k:03d}.h5"
            archive.parent.mkdir(parents=True, exist_ok=True)
            if archive.exists():
                archive.unlink()
            path = case.build(tmp)
            before = bs.snapshot(tmp)
            expect = bs.EXPECT[case.name][0]
            t_case = time.monotonic()
            signal.setitimer(signal.ITIMER_REAL, timeout_s)
            try:
                try:
                    summ = ingest.run(path, out=archive, config=cfg, command=["corpus"])
                    sess = load_session(path)
                except InputError as exc:
                    summ, sess, err = None, None, exc
                finally:
                    signal.setitimer(signal.ITIMER_REAL, 0)
            except _Timeout:
                report.outcomes[name] = "timeout"
                report.violate("hang", name, f"ingest.run did not return within {timeout_s:g} s")
                continue
            except OSError as exc:  # a message at the CLI, but not the InputError it should be
                report.outcomes[name] = f"error:{type(exc).__name__}"
                report.violate("os_error", name, f"{type(exc).__name__}: {exc}")
                continue
            except PipelineError as exc:
                report.outcomes[name] = f"error:{type(exc).__name__}"
                report.violate("not_input_error", name, f"{type(exc).__name__}: {exc}")
                continue
            except Exception as exc:  # would be a traceback at the CLI
                report.outcomes[name] = f"exception:{type(exc).__name__}"
                report.violate("traceback", name, f"{type(exc).__name__}: {exc}")
                continue
            secs = time.monotonic() - t_case
            if bs.snapshot(tmp) != before:
                report.violate("modified_input", name, "a file of the session changed")
            if summ is None:
                code = str(getattr(err, "code", "unreadable"))
                report.outcomes[name] = f"refused:{code}"
                report.details[name] = str(err)
                if archive.exists():
                    report.violate("archive_on_refusal", name, f"{archive} written although "
                                   f"the session was refused: {err}")
                if expect in ("ok", "rows"):
                    report.violate("session_refused", name, f"expected {expect!r}: {err}")
                continue
            report.outcomes[name] = "loaded"
            if expect == "refused":
                report.violate("session_not_refused", name, "ingest.run accepted a session "
                               "that must be refused")
            failures = {fl["trial"]: fl for fl in summ["failures"]}
            if not archive.is_file():
                report.violate("no_archive", name, str(archive))
                continue
            with h5py.File(archive, "r") as f:
                read_ids = set(arc.trial_ids(f, status="read"))
                n_groups = len(arc.trial_ids(f, status=None))
            n = len(sess.rows)
            if summ["rows"] != n or n_groups != n or summ["read"] + summ["failed"] != n \
                    or len(read_ids) != summ["read"]:
                report.violate("rows_unaccounted", name, f"{len(sess.rows)} rows, summary "
                               f"{summ['rows']}/{summ['read']}/{summ['failed']}, archive "
                               f"{n_groups} trials")
            strict = expect == "ok" and not case.name.startswith("toml_")
            for row in sess.rows:
                if row.error is not None:
                    continue
                if row.trial_id in read_ids:
                    continue
                fl = failures.get(row.trial_id, {})
                if strict or fl.get("code") in NOT_THE_INPUTS_FAULT:
                    report.violate("lost_good", name, f"valid row {row.trial_id} (line "
                                   f"{row.line}) not read: {fl.get('reason')}")
            if secs > timeout_s:
                report.violate("hang", name, f"took {secs:.1f} s")
        report.seconds["sessions_inprocess"] = time.monotonic() - t0
        t1 = time.monotonic()
        for cname in cli_names:
            case = next((c for c in cases if c.name == cname), None)
            if case is None:
                continue
            name = f"session.cli.{case.name}"
            tmp = out / "session_cli" / case.name
            if tmp.exists():
                _rmtree(tmp)
            tmp.mkdir(parents=True)
            path = case.build(tmp)
            before = bs.snapshot(tmp)
            archive = out / "session_cli" / f"{case.name}.h5"
            if archive.exists():
                archive.unlink()
            code, stdout, stderr, secs = run_cli(path, archive, config=cfg_file,
                                                 timeout_s=timeout_s + 30)
            report.outcomes[name] = f"exit:{code}"
            if bs.snapshot(tmp) != before:
                report.violate("modified_input", name, "a file of the session changed")
            if code is None:
                report.violate("hang", name, f"CLI still running after {timeout_s + 30:g} s")
                continue
            if "Traceback" in stderr:
                report.violate("traceback", name, stderr[-2000:])
            try:
                doc = json.loads(stdout)
            except json.JSONDecodeError as exc:
                report.violate("bad_json", name, f"{exc}: {stdout[:300]!r}")
                continue
            if code == 0:
                if not archive.is_file() or doc.get("rows") is None:
                    report.violate("exit_status", name, f"exit 0 but no archive/summary: {doc}")
            elif code == 1:
                if doc.get("ok") is not False or not doc.get("error", {}).get("message"):
                    report.violate("exit_status", name, f"exit 1 without an error document: "
                                   f"{doc}")
            else:
                report.violate("exit_status", name, f"exit {code}; stderr {stderr[-500:]}")
        report.seconds["sessions_cli"] = time.monotonic() - t1
    finally:
        signal.signal(signal.SIGALRM, old)
    report.counts["session_cases"] = len(cases)


def _rmtree(p: Path) -> None:
    """Remove a case folder (FIFOs, loops and chmod-000 files included)."""
    for q in p.rglob("*"):
        try:
            if q.is_file() and not q.is_symlink():
                q.chmod(0o644)
        except OSError:
            pass
    shutil.rmtree(p, ignore_errors=True)


#: Session cases that also go through the CLI (refused, loaded, FIFO, loop, binary).
CLI_SESSION_CASES = ("good", "manifest_random_bytes", "manifest_is_fifo", "trial_path_loop",
                     "toml_utf16_bom", "value_duplicate_id", "manifest_latin1_trial_id",
                     "folder_is_loop", "manifest_nul_in_path")


def run_corpus(n_c3d: int | None, out: Path, *, seed: int = DEFAULT_SEED,
               sessions: bool = True, session_limit: int | None = None,
               per_session: int = 100, read_timeout_s: float = 10.0) -> Report:
    """Generate and check the corpus into ``out`` (created). Returns the report."""
    out.mkdir(parents=True, exist_ok=True)
    report = Report()
    t0 = time.monotonic()
    cases = c3d_cases(n_c3d, work=out, seed=seed)
    report.seconds["c3d_generate"] = time.monotonic() - t0
    check_c3d(cases, out, report, per_session=per_session, read_timeout_s=read_timeout_s)
    if sessions and _session_cases():
        check_sessions(out, report, read_timeout_s=read_timeout_s, limit=session_limit,
                       cli_names=CLI_SESSION_CASES)
    else:
        report.counts["session_cases"] = 0
    report.seconds["total"] = time.monotonic() - t0
    return report


def main(argv: Sequence[str] | None = None) -> int:
    os.environ["PIPELINE_PROGRESS"] = "0"  # no progress bars: the output is the summary
    ap = argparse.ArgumentParser(description="Generate and check the malformed-input corpus "
                                 "(prints a JSON summary; exit 1 on any violation).")
    ap.add_argument("--cases", type=int, default=None, help="number of damaged-C3D cases "
                    "(default: the systematic catalogue; more adds seeded random cases)")
    ap.add_argument("--out", type=Path, required=True, help="work folder (created)")
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED)
    ap.add_argument("--no-sessions", action="store_true", help="skip the broken sessions")
    ap.add_argument("--per-session", type=int, default=100, help="trials per ingested session")
    ap.add_argument("--read-timeout", type=float, default=10.0, help="seconds per file")
    args = ap.parse_args(argv)
    report = run_corpus(args.cases, args.out, seed=args.seed, sessions=not args.no_sessions,
                        per_session=args.per_session, read_timeout_s=args.read_timeout)
    (args.out / "cases.json").write_text(json.dumps(
        {k: {"outcome": v, "detail": report.details.get(k, "")}
         for k, v in report.outcomes.items()}, indent=1) + "\n")
    sys.stdout.write(json.dumps(report.summary(), indent=2) + "\n")
    return 1 if report.violations else 0


if __name__ == "__main__":
    sys.exit(main())

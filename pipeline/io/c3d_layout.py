"""The byte layout of a C3D file, checked in pure Python before the native parser sees it.

ezc3d (C++) is fast and complete, but on a file that breaks the format it may raise a
vague error, crash the process or loop forever. This module reads just the 512-byte
header and walks the parameter section record by record, bounds-checking every length
and offset, so that the common ways a file is broken get a precise message (naming the
byte offset and the record) and the processor formats ezc3d cannot read are refused by
name. Nothing here allocates more than the file's own size, so it cannot run away.

Layout (C3D manual, "The C3D file format"): the header block's word 1 gives the first
block of the parameter section (byte 1) and the key 0x50 (byte 2); the parameter section
opens with four bytes (two reserved, the number of parameter blocks, the processor type
83 + {1: Intel, 2: DEC, 3: SGI/MIPS}), then group and parameter records:

``int8 name_len (negative: locked), int8 id (negative: group, positive: parameter of
group id), name, int16 offset to the next record (counted from this field), then a
group's description (uint8 length + text) or a parameter's int8 type (-1 char, 1 byte,
2 int16, 4 float), uint8 number of dimensions, the dimensions (uint8 each), the data and
the description.`` A zero name length or a zero offset ends the section.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .recording import input_error

#: Processor byte of the parameter section -> name.
PROCESSORS = {84: "Intel", 85: "DEC (VAX)", 86: "SGI/MIPS (big-endian)"}
#: Processor formats ezc3d reads.
READABLE = (84, 85)
_TYPE_SIZE = {-1: 1, 1: 1, 2: 2, 4: 4}
#: The C3D manual's limit on a parameter's dimensions.
MAX_DIMS = 7
#: Parameters the format requires, and those that are single numbers. ezc3d trusts them
#: (a missing ANALOG:SCALE, or a scalar with 130 dimensions, crashes it), so they are
#: checked here first.
_REQUIRED = (("POINT", "USED"), ("POINT", "SCALE"), ("POINT", "RATE"), ("POINT", "FRAMES"),
             ("ANALOG", "USED"))
_REQUIRED_WITH_ANALOG = (("ANALOG", "SCALE"), ("ANALOG", "OFFSET"), ("ANALOG", "GEN_SCALE"))
_SCALARS = _REQUIRED + (("POINT", "DATA_START"), ("ANALOG", "RATE"), ("ANALOG", "GEN_SCALE"),
                        ("FORCE_PLATFORM", "USED"))


@dataclass(frozen=True)
class Parameter:
    """One parameter record: where its data lies and how to decode it."""

    group: str
    name: str
    type: int
    dims: tuple[int, ...]
    offset: int
    """Byte offset of the data in the file."""

    @property
    def size(self) -> int:
        return int(np.prod(self.dims, dtype=np.int64)) * _TYPE_SIZE[self.type] if self.dims \
            else _TYPE_SIZE[self.type]


@dataclass(frozen=True)
class Layout:
    """What the header and the parameter section say about a C3D file."""

    path: str
    size: int
    processor: int
    param_block: int
    n_points: int
    analog_per_frame: int
    first_frame: int
    last_frame: int
    scale: float
    data_block: int
    parameters: dict[tuple[str, str], Parameter] = field(default_factory=dict)

    @property
    def processor_name(self) -> str:
        return PROCESSORS.get(self.processor, f"unknown ({self.processor})")

    def frame_bytes(self, analog_per_frame: int | None = None,
                    n_points: int | None = None) -> int:
        """Bytes of one frame of the data section (points x 4 values + analog samples);
        the header's counts unless others are given."""
        word = 4 if self.scale < 0 else 2
        apf = self.analog_per_frame if analog_per_frame is None else analog_per_frame
        npt = self.n_points if n_points is None else n_points
        return (4 * npt + apf) * word

    def frames_that_fit(self, analog_per_frame: int | None = None,
                        n_points: int | None = None) -> int:
        """Whole frames the data section can hold, given the file's size."""
        start = (max(self.data_block, 1) - 1) * 512
        fb = self.frame_bytes(analog_per_frame, n_points)
        return max(0, (self.size - start) // fb) if fb > 0 else 0

    def value(self, group: str, name: str, raw: bytes) -> Any:
        """Decode parameter ``group:name`` from the file's bytes (None if absent)."""
        p = self.parameters.get((group.upper(), name.upper()))
        if p is None:
            return None
        data = raw[p.offset:p.offset + p.size]
        if p.type == -1:
            return data.decode("latin-1")
        dt = {1: "i1", 2: "<i2", 4: "<f4"}[p.type]
        if self.processor == 85 and p.type == 4:
            return _dec_floats(data)
        return np.frombuffer(data, dtype=dt).astype(float)


def _dec_floats(data: bytes) -> np.ndarray:
    """DEC (VAX F) floats: the IEEE bits with the 16-bit halves swapped, divided by 4."""
    words = np.frombuffer(data, dtype="<u2").reshape(-1, 2)[:, ::-1].copy()
    return np.frombuffer(words.tobytes(), dtype="<f4").astype(float) / 4.0


def _bad(path: str, message: str, *, field: str = "parameter section") -> Exception:
    what = "the parameter section is malformed" if field == "parameter section" else \
        "the C3D header is malformed"
    return input_error("bad_c3d", f"{what}: {message}", file=path, field=field)


def _check_required(params: dict[tuple[str, str], Parameter], raw: bytes, src: str) -> None:
    """The parameters ezc3d relies on exist with the shape the format gives them."""
    for key in _SCALARS:
        p = params.get(key)
        if p is not None and (p.type == -1 or int(np.prod(p.dims, dtype=np.int64)) != 1):
            raise _bad(src, f"parameter {':'.join(key)} should be one number, but has type "
                       f"{p.type} and dimensions {list(p.dims)}")
    missing = [":".join(k) for k in _REQUIRED if k not in params]
    used = params.get(("ANALOG", "USED"))
    n_analog = 0
    if used is not None:
        n_analog = int(np.frombuffer(raw[used.offset:used.offset + used.size],
                                     dtype="<i2" if used.type == 2 else "i1")[0]) & 0xFFFF \
            if used.type in (1, 2) else 0
    if n_analog > 0:
        missing += [":".join(k) for k in _REQUIRED_WITH_ANALOG if k not in params]
        for key in (("ANALOG", "SCALE"), ("ANALOG", "OFFSET")):
            p = params.get(key)
            if p is not None and (p.type == -1 or len(p.dims) > 1 or
                                  (p.dims[0] if p.dims else 1) < n_analog):
                raise _bad(src, f"parameter {':'.join(key)} should list one number for each "
                           f"of the ANALOG:USED = {n_analog} channels, but has type {p.type} "
                           f"and dimensions {list(p.dims)}")
    if missing:
        raise _bad(src, f"required parameter(s) {', '.join(missing)} missing")


def scan(path: str | os.PathLike, /) -> Layout:
    """Read the header and walk the parameter section of a C3D file (no data is decoded).

    Returns
    -------
    Layout

    Raises
    ------
    InputError
        ``code='not_c3d'`` if the file is not a C3D; ``'unsupported_processor'`` for a
        processor format the reader cannot read (SGI/MIPS), naming it; ``'bad_c3d'``
        naming the byte offset and record where the parameter section breaks the format.
    """
    path = Path(path)
    src = str(path)
    with open(path, "rb") as fh:
        raw = fh.read()
    size = len(raw)
    if size < 512:
        raise input_error("not_c3d", f"not a C3D file ({size} bytes; a C3D header alone is "
                          "512 bytes)", file=src)
    if raw[1] != 0x50:
        raise input_error("not_c3d", "not a C3D file (byte 2 is not the C3D key 0x50)",
                          file=src)
    pblock = raw[0]
    pstart = (pblock - 1) * 512
    if pblock < 2 or pstart + 4 > size:
        raise _bad(src, f"the header puts the parameter section at block {pblock}, "
                   f"outside the file ({size} bytes)", field="header word 1")
    processor = raw[pstart + 3]
    if processor not in PROCESSORS:
        raise _bad(src, f"its processor byte is {processor} (expected 84 Intel, 85 DEC or "
                   "86 SGI/MIPS)")
    if processor not in READABLE:
        raise input_error("unsupported_processor", f"the file is in {PROCESSORS[processor]} "
                          f"processor format (parameter section processor type {processor}), "
                          "which the C3D reader (ezc3d) cannot read; convert it to Intel "
                          "format (e.g. with Vicon Nexus, Mokka or BTK) and ingest the copy",
                          file=src, field="PROCESSOR")
    h = np.frombuffer(raw[:512], dtype="<u2")
    if processor == 85:
        scale = float(_dec_floats(raw[12:16])[0])
    else:
        scale = struct.unpack("<f", raw[12:16])[0]
    n_blocks = raw[pstart + 2]
    data_block = int(np.frombuffer(raw[16:18], dtype="<u2")[0])
    # some writers (c3d.org's sample15) let the section overrun its declared block count
    # into the gap before the data; ezc3d reads them, so the data start bounds it too
    end = min(size, max(pstart + max(n_blocks, 1) * 512, (data_block - 1) * 512))
    params: dict[tuple[str, str], Parameter] = {}
    groups: dict[int, str] = {}
    pending: list[tuple[int, str, int, tuple[int, ...], int]] = []
    pos = pstart + 4
    while pos + 2 <= end:
        nlen = abs(struct.unpack("b", raw[pos:pos + 1])[0])
        gid = struct.unpack("b", raw[pos + 1:pos + 2])[0]
        if nlen == 0 or gid == 0:
            break
        name_end = pos + 2 + nlen
        if name_end + 2 > end:
            raise _bad(src, f"record at byte {pos} runs past the end of the parameter section "
                       f"(name of {nlen} bytes)")
        name = raw[pos + 2:name_end].decode("latin-1").strip().upper()
        if not (name and name.isprintable()):
            name = f"(unreadable name 0x{raw[pos + 2:name_end][:8].hex()})"
        nxt = struct.unpack("<h", raw[name_end:name_end + 2])[0]
        body = name_end + 2
        # a record's contents end before the next record (ezc3d reads them in sequence)
        limit = min(end, name_end + nxt) if nxt > 0 else end
        if gid < 0:
            if body + 1 > limit or body + 1 + raw[body] > limit:
                raise _bad(src, f"group {name!r} at byte {pos}: its description runs past the "
                           "start of the next record")
            if -gid in groups:
                raise _bad(src, f"group id {-gid} is defined twice ({groups[-gid]!r} and "
                           f"{name!r}, the second at byte {pos})")
            groups[-gid] = name
        else:
            if body + 2 > end:
                raise _bad(src, f"parameter {name!r} at byte {pos} is cut off")
            ptype = struct.unpack("b", raw[body:body + 1])[0]
            if ptype not in _TYPE_SIZE:
                raise _bad(src, f"parameter {name!r} at byte {pos} has data type {ptype} "
                           "(expected -1, 1, 2 or 4)")
            nd = raw[body + 1]
            if nd > MAX_DIMS:
                raise _bad(src, f"parameter {name!r} at byte {pos} declares {nd} dimensions "
                           f"(the C3D manual allows at most {MAX_DIMS})")
            dims = tuple(raw[body + 2:body + 2 + nd])
            data = body + 2 + nd
            p_size = (int(np.prod(dims, dtype=np.int64)) if dims else 1) * _TYPE_SIZE[ptype]
            if data + p_size > end:
                raise _bad(src, f"parameter {name!r} at byte {pos} declares {p_size} bytes of "
                           f"data (dimensions {list(dims)}), past the end of the parameter "
                           f"section (byte {end})")
            desc = data + p_size
            if desc + 1 > limit or desc + 1 + raw[desc] > limit:
                raise _bad(src, f"parameter {name!r} at byte {pos}: its data and description "
                           f"({p_size} + {raw[desc] if desc < len(raw) else '?'} bytes) run "
                           "past the start of the next record")
            pending.append((gid, name, ptype, dims, data))
        if nxt == 0:
            break
        if nxt < 0 or name_end + nxt <= pos:
            raise _bad(src, f"record {name} at byte {pos} points to the next record at "
                       f"offset {nxt}, which goes backwards")
        if name_end + nxt > end + 2:
            raise _bad(src, f"record {name} at byte {pos} points to the next record at byte "
                       f"{name_end + nxt}, past the end of the parameter section (byte {end})")
        pos = name_end + nxt
    for gid, name, ptype, dims, data in pending:
        if gid not in groups:
            raise _bad(src, f"parameter {name!r} belongs to group id {gid}, which the "
                       "parameter section does not define")
        params[(groups[gid], name)] = Parameter(groups[gid], name, ptype, dims, data)
    if not groups:
        raise _bad(src, "the parameter section holds no group record")
    _check_required(params, raw, src)
    lay = Layout(src, size, processor, pblock, int(h[1]), int(h[2]), int(h[3]), int(h[4]),
                 scale, int(h[8]), params)
    _check_consistent(lay, raw)
    return lay


def _check_consistent(lay: Layout, raw: bytes) -> None:
    """The header and the parameters agree on how the data section is laid out.

    ezc3d takes some of these from the header and some from the parameters, so when they
    disagree it reads a mix of the two: values that are silently wrong (a 300 N drop read
    as 32,746 N). Writers that put only the channel count in the header's analog word
    (The MotionMonitor) are allowed: ezc3d reads those right.
    """
    def one(group: str, name: str) -> float | None:
        v = lay.value(group, name, raw)
        return float(v[0]) if v is not None and len(v) else None

    src = lay.path
    pscale = one("POINT", "SCALE")
    if not (np.isfinite(lay.scale) and lay.scale != 0):
        raise _bad(src, f"the header's scale word is {lay.scale:g}: expected a nonzero number "
                   "(negative for float storage)", field="header word 7")
    if pscale is not None and not (np.isfinite(pscale) and pscale != 0
                                   and np.sign(pscale) == np.sign(lay.scale)):
        raise _bad(src, f"the header's scale ({lay.scale:g}) and POINT:SCALE ({pscale:g}) "
                   "disagree on the storage (negative: float, positive: integer), so the "
                   "data cannot be decoded reliably", field="POINT:SCALE")
    used = one("POINT", "USED")
    if used is not None and (int(used) & 0xFFFF) != lay.n_points:
        raise _bad(src, f"the header gives {lay.n_points} points per frame, POINT:USED "
                   f"{int(used) & 0xFFFF}: the data layout is ambiguous", field="POINT:USED")
    start = one("POINT", "DATA_START")
    if start is not None and (int(start) & 0xFFFF) != lay.data_block:
        raise _bad(src, f"the header puts the data at block {lay.data_block}, POINT:DATA_START "
                   f"at block {int(start) & 0xFFFF}: the data layout is ambiguous",
                   field="POINT:DATA_START")
    a_used, a_rate, p_rate = one("ANALOG", "USED"), one("ANALOG", "RATE"), one("POINT", "RATE")
    if a_used is not None and a_rate and p_rate and np.isfinite(a_rate / p_rate) \
            and a_rate > 0 and p_rate > 0:
        n = int(a_used) & 0xFFFF
        per_frame = n * max(1, int(round(a_rate / p_rate)))
        if lay.analog_per_frame not in (per_frame, n):
            raise _bad(src, f"the header gives {lay.analog_per_frame} analog samples per "
                       f"frame, the parameters {per_frame} (ANALOG:USED {n} x ANALOG:RATE "
                       f"{a_rate:g} / POINT:RATE {p_rate:g}): the data layout is ambiguous",
                       field="ANALOG:USED")


__all__ = ["scan", "Layout", "Parameter", "PROCESSORS", "READABLE"]

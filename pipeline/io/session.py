"""The session folder: ``session.toml`` + ``manifest.csv`` + trial files, validated.

Both files are checked against the JSON Schemas in ``schemas/`` (``session.schema.json``,
``manifest_row.schema.json``). Messages name the file, the row (1-based line number in
``manifest.csv``, the header being line 1) or trial, and the field. Unknown keys in
session.toml are rejected with a "did you mean" suggestion; unknown manifest columns are
kept (carried into the archive), a column whose name is close to a known one is warned
about ("did you mean 'drop_height_m'?"), and a required column that is missing suggests
the closest one present.

Problems of the whole session (no session.toml, a file that is not a readable regular
file or not text, invalid TOML, unknown keys, a manifest without rows or without a
required column) raise ONE :class:`~pipeline.errors.InputError` listing every problem
found in both files. Problems of one row (bad values, duplicate trial id, a path leaving
the session folder, a trial file that is missing, a folder, a FIFO, a device, a symlink
loop or unreadable) are kept on that :class:`ManifestRow` (``error``, listing every
problem of the row) so that ingest records the trial as failed and carries on with the
others. Things a user should know that are not errors (a byte-order mark removed, a
Windows-1252 manifest, blank rows skipped, a column name close to a known one) are
collected in :attr:`Session.warnings`.

Files are never opened before ``stat`` says they are regular files, and then only with
``O_NONBLOCK``, so a FIFO or a device in the session never blocks a read.

Encodings
---------
``session.toml`` must be UTF-8 (the TOML specification says so); a UTF-8 byte-order mark
is removed with a warning, anything else is refused naming the byte offset, line and
column. ``manifest.csv`` is UTF-8 too, but a file that is not UTF-8 (and holds no valid
UTF-8 text either) is read as Windows-1252 (what Excel's "CSV (Comma delimited)" writes on
Windows) with a warning that names the first non-UTF-8 byte and the lines holding
non-ASCII text: the columns whose
meaning matters (ids, groups, numbers) are ASCII by schema and paths must exist, so a
wrong guess can only change free text, never a number, and the warning says where. A
UTF-8 file with a few damaged bytes stays UTF-8; the cells holding them fail their rows.
UTF-16/UTF-32 files and binary files are refused.
"""

from __future__ import annotations

import csv
import difflib
import errno
import io
import json
import math
import os
import re
import stat
import tomllib
import unicodedata
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping, NamedTuple

import jsonschema

from ..errors import InputError
from .recording import input_error

SCHEMA_DIR = Path(__file__).resolve().parents[2] / "schemas"
REQUIRED_COLUMNS = ("trial_id", "test", "drop_height_m")
PATH_COLUMNS = ("c3d", "plate_csv", "mocap_csv")

#: Largest session.toml read, bytes (a real one is well under 4 kB).
MAX_TOML_BYTES = 1 << 20
#: Largest manifest.csv read, bytes (10,000 trials take about 1 MB).
MAX_MANIFEST_BYTES = 16 << 20
#: Longest manifest cell, characters (a path or a note; anything longer is damage).
MAX_CELL_CHARS = 4096
#: Longest manifest column name, characters.
MAX_COLUMN_CHARS = 256
#: At most this many problems are spelled out in one message (the count is always given).
MAX_LISTED = 50
#: TOML 1.0 integers are 64-bit; tomllib does not enforce it, later float() would overflow.
_INT64_MAX = 2**63 - 1
#: A file whose share of control bytes exceeds this is binary, not a damaged text file.
_BINARY_SHARE = 0.01
_OPEN_FLAGS = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
# ASCII only: Python's float() also takes '1_000', 'nan', 'inf' and non-ASCII digits.
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?\Z", re.ASCII)
_LINE_BREAK = re.compile(rb"\r\n|\r|\n")
_BOMS = ((b"\x00\x00\xfe\xff", "UTF-32 (big-endian)"), (b"\xff\xfe\x00\x00", "UTF-32 "
         "(little-endian)"), (b"\xfe\xff", "UTF-16 (big-endian)"),
         (b"\xff\xfe", "UTF-16 (little-endian)"))


class _Problem(NamedTuple):
    file: str
    field: str | None
    message: str
    code: str


@lru_cache(maxsize=None)
def load_schema(name: str, /) -> dict[str, Any]:
    """A JSON Schema from ``schemas/`` (cached).

    Raises
    ------
    InputError
        If the schema file is missing (a broken install).
    """
    path = SCHEMA_DIR / name
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError("schema file missing from the installation", file=str(path)) from None


# --------------------------------------------------------------------------- text helpers
def _short(value: Any, limit: int = 60) -> str:
    """``repr`` of ``value`` cut to about ``limit`` characters (messages stay one line)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 10**limit:
        # str() of an int past 4300 digits raises: estimate from the bit length there
        digits = len(str(abs(value))) if value.bit_length() < 14_000 else \
            int(value.bit_length() * math.log10(2)) + 1
        return f"<integer of {digits} digits>"
    text = repr(value)
    return text if len(text) <= limit else f"{text[: limit - 12]}...{text[-8:]} " \
        f"({len(value) if hasattr(value, '__len__') else len(text)} long)"


def _label(text: str, limit: int = 64) -> str:
    """``text`` as it may appear in a message prefix: printable, at most ``limit`` long."""
    if text.isprintable() and len(text) <= limit:
        return text
    inner = repr(text)[1:-1]
    return inner if len(inner) <= limit else f"{inner[: limit - 16]}...({len(text)} long)"


def _non_ascii_note(text: str) -> str:
    """`` (contains U+0456 CYRILLIC SMALL LETTER ... at position 7)`` for look-alikes."""
    odd = [(i, c) for i, c in enumerate(text) if ord(c) > 127][:3]
    if not odd:
        return ""
    parts = [f"U+{ord(c):04X} {unicodedata.name(c, 'unnamed character')} at position {i + 1}"
             for i, c in odd]
    return f" (contains non-ASCII {', '.join(parts)})"


def _norm_name(name: str) -> str:
    """A column or key name folded for comparison: NFKC, case, spaces and hyphens."""
    text = unicodedata.normalize("NFKC", name).casefold().strip()
    return re.sub(r"[\s\-]+", "_", text)


def _closest(name: str, options: list[str], cutoff: float = 0.6) -> str | None:
    """The option closest to ``name`` (compared case- and space-insensitively)."""
    norm = {_norm_name(o): o for o in options}
    key = _norm_name(name)
    if key in norm:
        return norm[key]
    close = difflib.get_close_matches(key, list(norm), n=1, cutoff=cutoff)
    return norm[close[0]] if close else None


def _suggest(name: str, options: list[str]) -> str:
    close = _closest(name, options)
    return f" (did you mean {close!r}?)" if close else (
        f" (known: {', '.join(sorted(options))})" if options else "")


def _ranges(numbers: list[int], limit: int = 20) -> str:
    """``[2, 3, 4, 9]`` -> ``'2-4, 9'`` (at most ``limit`` pieces)."""
    spans: list[list[int]] = []
    for n in numbers:
        if spans and n == spans[-1][1] + 1:
            spans[-1][1] = n
        else:
            spans.append([n, n])
    text = [f"{a}-{b}" if b > a else str(a) for a, b in spans[:limit]]
    return ", ".join(text) + (f" and {len(spans) - limit} more" if len(spans) > limit else "")


def _where(file: str | None, fld: str | None) -> str:
    return ", ".join(([f"file {file}"] if file else []) + ([f"field {fld}"] if fld else []))


def _listing(items: list[str]) -> str:
    shown = [f"({i}) {m}" for i, m in enumerate(items[:MAX_LISTED], 1)]
    more = f"; ... and {len(items) - MAX_LISTED} more" if len(items) > MAX_LISTED else ""
    return f"{len(items)} problems: " + "; ".join(shown) + more


def _combined(problems: list[_Problem], folder: Path | None = None) -> InputError:
    """ONE InputError listing every problem (the first one's code)."""
    if len(problems) == 1:
        p = problems[0]
        return input_error(p.code, p.message, file=p.file, field=p.field)
    files = list(dict.fromkeys(p.file for p in problems))
    if len(files) == 1:
        items = [(f"field {p.field}: " if p.field else "") + p.message for p in problems]
        return input_error(problems[0].code, _listing(items), file=files[0])
    items = [f"{_where(p.file, p.field)}: {p.message}" for p in problems]
    return input_error(problems[0].code, _listing(items),
                       file=str(folder) if folder else None)


# --------------------------------------------------------------------------- schemas
def _sub_schema(schema: dict[str, Any], path: list[Any]) -> dict[str, Any]:
    s = schema
    for p in path:
        s = s.get("properties", {}).get(p, {})
    return s


def _message(err: jsonschema.ValidationError) -> str:
    """jsonschema's message, with a long value cut short and tables/arrays named."""
    inst = err.instance
    if err.validator == "type" and isinstance(inst, (dict, list)):
        kind = "a table" if isinstance(inst, dict) else "an array"
        return f"{kind} {_short(inst, 40)} is not of type {err.validator_value!r}"
    msg = err.message
    if isinstance(inst, (str, int, float, list, dict)) and not isinstance(inst, bool):
        full = repr(inst) if not isinstance(inst, int) or abs(inst) < 10**60 else None
        if full is not None and len(full) > 60:
            msg = msg.replace(full, _short(inst))
    if err.validator == "pattern" and isinstance(inst, str):
        msg += _non_ascii_note(inst)
    return msg


def schema_errors(instance: Any, schema: dict[str, Any], /) -> list[tuple[str, str]]:
    """``(field, message)`` for every violation, unknown keys with a "did you mean"."""
    validator = jsonschema.validators.validator_for(schema)(schema)
    out = []
    for err in sorted(validator.iter_errors(instance), key=lambda e: list(map(str, e.path))):
        path = [str(p) for p in err.absolute_path]
        where = ".".join(path)
        if err.validator == "additionalProperties":
            known = list(_sub_schema(schema, list(err.absolute_path)).get("properties", {}))
            for key in sorted(set(err.instance) - set(known)):
                label = _label(f"{where}.{key}" if where else key)
                kind = "table" if isinstance(err.instance[key], dict) else "key"
                out.append((label, f"unknown {kind} {_short(key)}{_suggest(key, known)}"
                            f"{_non_ascii_note(key)}"))
        elif err.validator == "required":
            missing = [k for k in err.validator_value if k not in err.instance]
            present = list(err.instance) if isinstance(err.instance, dict) else []
            for key in missing:
                label = f"{where}.{key}" if where else key
                close = _closest(key, present)
                hint = f" (did you mean {close!r}?)" if close else ""
                out.append((label, f"required {key!r} is missing{hint}"))
        elif err.validator == "oneOf" and not path:
            out.append(("c3d", "give either c3d, or plate_csv (+ optional mocap_csv), not "
                        "both and not neither"))
        else:
            out.append((where or "(root)", _message(err)))
    return list(dict.fromkeys(out))  # jsonschema repeats 'required' once per missing key


# --------------------------------------------------------------------------- safe reading
def _os_code(exc: OSError) -> str:
    """The short code of an OS error on a path (never the generic 'unreadable', which
    ingest's corpus keeps for failures that are not the input's fault)."""
    return {errno.ELOOP: "symlink_loop", errno.EACCES: "permission_denied",
            errno.EPERM: "permission_denied", errno.ENAMETOOLONG: "bad_path",
            errno.ENOTDIR: "bad_path", errno.EISDIR: "not_a_file"}.get(exc.errno, "cannot_read")


def _os_reason(exc: OSError) -> str:
    reasons = {errno.ELOOP: "is a symbolic link loop (too many levels of symbolic links)",
               errno.EACCES: "cannot be read: permission denied",
               errno.EPERM: "cannot be read: operation not permitted",
               errno.ENAMETOOLONG: "has a path too long for the file system",
               errno.ENOTDIR: "has a part of its path that is a file, not a folder",
               errno.EISDIR: "is a folder, not a file"}
    return reasons.get(exc.errno, f"cannot be read: {exc.strerror or exc}")


def _file_kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a named pipe (FIFO)"),
                       (stat.S_ISSOCK, "a socket"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device")):
        if test(mode):
            return name
    return "not a regular file"


def _file_problem(path: str | os.PathLike, /) -> tuple[str, str] | None:
    """``(code, reason)`` if ``path`` is not a readable regular file, else None.

    The file is opened (non-blocking, then closed at once) only once ``stat`` has shown
    it to be a regular file, so a FIFO or a device is never opened.
    """
    try:
        st = os.stat(path)
    except FileNotFoundError:
        if os.path.islink(path):
            try:
                dest = os.readlink(path)
            except OSError:
                dest = "?"
            return "missing_file", f"is a symbolic link to {dest!r}, which does not exist"
        return "missing_file", "not found"
    except OSError as exc:
        return _os_code(exc), _os_reason(exc)
    except ValueError:  # an embedded NUL character
        return "bad_path", "path contains a NUL character"
    if not stat.S_ISREG(st.st_mode):
        return "not_a_file", f"is {_file_kind(st.st_mode)}, not a file"
    try:
        fd = os.open(path, _OPEN_FLAGS)
    except OSError as exc:
        return _os_code(exc), _os_reason(exc)
    os.close(fd)
    if st.st_size == 0:
        return "empty_file", "is empty (0 bytes)"
    return None


def _read_bytes(path: Path, what: str, limit: int) -> tuple[bytes | None, list[_Problem]]:
    """The bytes of a whole-session file, or the problem (never blocks, never huge)."""
    bad = _file_problem(path)
    if bad is not None and bad[0] != "empty_file":
        code, reason = bad
        if code == "missing_file" and reason == "not found":
            reason = (f"{what} not found (a session folder needs session.toml and "
                      "manifest.csv)") if what == "session.toml" else f"{what} not found"
        else:
            reason = f"{what} {reason}"
        return None, [_Problem(str(path), None, reason, code)]
    try:
        fd = os.open(path, _OPEN_FLAGS)
    except OSError as exc:
        return None, [_Problem(str(path), None, f"{what} {_os_reason(exc)}",
                               _os_code(exc))]
    try:
        st = os.fstat(fd)  # the file opened, not the name stat'ed (it may have changed)
        if not stat.S_ISREG(st.st_mode):
            return None, [_Problem(str(path), None, f"{what} is {_file_kind(st.st_mode)}, "
                                   "not a file", "not_a_file")]
        if st.st_size > limit:
            return None, [_Problem(str(path), None, f"{what} is {st.st_size:,} bytes; a "
                                   f"{what} is at most {limit:,} bytes (is it the right "
                                   "file?)", "too_large")]
        with os.fdopen(os.dup(fd), "rb") as fh:
            data = fh.read(limit + 1)
    except OSError as exc:
        return None, [_Problem(str(path), None, f"{what} {_os_reason(exc)}",
                               _os_code(exc))]
    finally:
        os.close(fd)
    if len(data) > limit:
        return None, [_Problem(str(path), None, f"{what} is larger than {limit:,} bytes",
                               "too_large")]
    return data, []


def _position(data: bytes, offset: int) -> str:
    """``'byte offset 57 (line 3, column 12)'`` of ``offset`` in ``data``."""
    head = data[:offset]
    breaks = list(_LINE_BREAK.finditer(head))
    line = len(breaks) + 1
    col = offset - (breaks[-1].end() if breaks else 0) + 1
    return f"byte offset {offset} (line {line}, column {col})"


def _control_bytes(data: bytes) -> int:
    return sum(data.count(bytes([b])) for b in (*range(0, 9), 11, 12, *range(14, 32), 127))


def _decode(data: bytes, path: Path, what: str, *, fallback: bool
            ) -> tuple[str | None, list[_Problem], list[str]]:
    """Text of a whole-session file, refused or decoded as the module docstring says."""
    file, warnings = str(path), []
    for bom, name in _BOMS:
        if data.startswith(bom):
            fix = "save it as 'CSV UTF-8 (Comma delimited)'" if what == "manifest.csv" \
                else "save it as UTF-8"
            return None, [_Problem(file, None, f"{what} is {name} text (byte-order mark "
                                   f"{bom.hex(' ').upper()}); expected UTF-8: {fix}",
                                   "bad_encoding")], []
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
        warnings.append(f"{_where(file, None)}: UTF-8 byte-order mark (EF BB BF) at the "
                        "start removed")
    sample = data[: 1 << 16]
    odd, even = sample[1::2], sample[0::2]
    if len(sample) >= 4 and any(a.count(0) > 0.9 * len(a) and b.count(0) < 0.05 * len(b)
                                for a, b in ((odd, even), (even, odd))):
        return None, [_Problem(file, None, f"{what} looks like UTF-16 text without a "
                               "byte-order mark (every second byte is NUL); expected UTF-8",
                               "bad_encoding")], []
    if sample and _control_bytes(sample) > _BINARY_SHARE * len(sample):
        first = next(i for i, b in enumerate(sample) if b < 32 and b not in (9, 10, 13)
                     or b == 127)
        return None, [_Problem(file, None, f"{what} is not a text file (control byte "
                               f"0x{sample[first]:02X} at {_position(data, first)}, and "
                               f"{_control_bytes(sample)} such bytes in the first "
                               f"{len(sample):,}); expected UTF-8 text", "not_text")], []
    if not fallback and 0 in data:
        i = data.index(0)
        return None, [_Problem(file, None, f"{what} holds a NUL byte at "
                               f"{_position(data, i)}; expected UTF-8 text", "not_text")], []
    try:
        return data.decode("utf-8"), [], warnings
    except UnicodeDecodeError as exc:
        bad_at = exc.start
    where = f"byte 0x{data[bad_at]:02X} at {_position(data, bad_at)} is not valid UTF-8"
    if not fallback:
        return None, [_Problem(file, None, f"{what} is not UTF-8 text: {where}; TOML files "
                               "must be UTF-8: save it as UTF-8", "bad_encoding")], warnings
    lenient = data.decode("utf-8", errors="replace")
    if any(ord(c) > 127 and c != "\ufffd" for c in lenient):
        # UTF-8 text with a damaged byte: reading it all as cp1252 would garble the good
        # text; the damaged cells (U+FFFD) fail their rows instead
        warnings.append(f"{_where(file, None)}: {where}, although the rest is UTF-8: read "
                        "as UTF-8, with each undecodable byte as U+FFFD (its row fails)")
        return lenient, [], warnings
    text = data.decode("cp1252", errors="replace")
    lines = [i for i, ln in enumerate(re.split(r"\r\n|\r|\n", text), 1)
             if any(ord(c) > 127 for c in ln)]
    example = next(iter(re.findall(r'[^\s,;"]*[^\x00-\x7f][^\s,;"]*', text)), "")
    warnings.append(f"{_where(file, None)}: not UTF-8 ({where}): read as Windows-1252 "
                    "(cp1252, what Excel's 'CSV (Comma delimited)' writes); check the "
                    f"non-ASCII text on line(s) {_ranges(lines, 10)} (e.g. "
                    f"{_short(example, 40)}), or save the file as 'CSV UTF-8' to be sure")
    return text, [], warnings


# --------------------------------------------------------------------------- session.toml
def _value_problems(value: Any, where: str) -> list[tuple[str, str]]:
    """Numbers TOML allows but a session cannot use: nan, inf, integers past 64 bits."""
    if isinstance(value, dict):
        return [p for k, v in value.items()
                for p in _value_problems(v, f"{where}.{k}" if where else str(k))]
    if isinstance(value, list):
        return [p for i, v in enumerate(value) for p in _value_problems(v, f"{where}[{i}]")]
    if isinstance(value, float) and not math.isfinite(value):
        return [(where, f"{value} is not a finite number")]
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > _INT64_MAX:
        return [(where, f"integer {_short(value, 30)} is out of range (TOML integers are "
                 "64-bit)")]
    return []


def _read_toml(path: Path, /) -> tuple[dict[str, Any] | None, list[_Problem], list[str]]:
    data, problems = _read_bytes(path, "session.toml", MAX_TOML_BYTES)
    if data is None:
        return None, problems, []
    text, problems, warnings = _decode(data, path, "session.toml", fallback=False)
    if text is None:
        return None, problems, warnings
    file = str(path)
    try:
        doc = tomllib.loads(text)
    except ValueError as exc:  # TOMLDecodeError, or an integer of > 4300 digits
        return None, [_Problem(file, None, f"not valid TOML: {exc}", "bad_session")], warnings
    except RecursionError:
        return None, [_Problem(file, None, "not valid TOML: arrays or tables nested too "
                               "deeply", "bad_session")], warnings
    errors = _value_problems(doc, "")
    flagged = {f for f, _ in errors}
    errors += [(f, m) for f, m in schema_errors(doc, load_schema("session.schema.json"))
               if f not in flagged]
    errors.sort(key=lambda e: e[0])
    return doc, [_Problem(file, f, m, "bad_session") for f, m in errors], warnings


def load_session_toml(path: str | os.PathLike, /) -> dict[str, Any]:
    """Read and validate ``session.toml``.

    Warnings (a byte-order mark removed) are not returned here; :func:`load_session`
    collects them in :attr:`Session.warnings`.

    Raises
    ------
    InputError
        If the file is missing, not a readable regular file, not UTF-8, larger than
        :data:`MAX_TOML_BYTES`, not TOML, or does not satisfy ``session.schema.json``
        (NaN, infinities and integers past 64 bits included). One error lists every
        problem, each naming its field (e.g. ``plate.natural_frequency_hz``).
    """
    doc, problems, _ = _read_toml(Path(path))
    if problems:
        raise _combined(problems)
    assert doc is not None
    return doc


# --------------------------------------------------------------------------- manifest.csv
@dataclass(frozen=True)
class ManifestRow:
    """One manifest row.

    Attributes
    ----------
    line : int
        Line number in manifest.csv where the row starts (header is line 1).
    trial_id : str
        As written (may be empty if the row is broken).
    raw : dict
        Every column as text, extra columns included (what the archive keeps).
    values : dict
        Validated values (numbers converted, empty optional cells dropped); empty when
        the row has an error.
    paths : dict
        ``{column: absolute Path}`` for c3d / plate_csv / mocap_csv, only for paths that
        are readable regular files inside the session folder (also on a row with an
        error, so that the failed trial can name and hash its source).
    error : InputError or None
        Why this row cannot be ingested (every problem of the row).
    """

    line: int
    trial_id: str
    raw: Mapping[str, str]
    values: Mapping[str, Any] = field(default_factory=dict)
    paths: Mapping[str, Path] = field(default_factory=dict)
    error: InputError | None = None


@dataclass(frozen=True)
class Session:
    """A loaded session folder.

    Attributes
    ----------
    warnings : tuple of str
        Things the user should know that are not errors, each naming the file (and
        column or lines): a byte-order mark removed, a manifest read as Windows-1252,
        blank rows skipped, a column name close to a known one ("did you mean").
    """

    root: Path
    meta: Mapping[str, Any]
    rows: tuple[ManifestRow, ...]
    manifest_path: Path
    warnings: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        return str(self.meta.get("session", {}).get("name", self.root.name))

    def declared_rate(self, stream: str, row: ManifestRow, /) -> tuple[float | None, str]:
        """Declared rate of 'plate' or 'mocap' for ``row`` and where it was declared."""
        col = f"{stream}_rate_hz"
        if col in row.values:
            return float(row.values[col]), f"manifest.csv column {col}"
        val = self.meta.get(stream, {}).get("rate_hz")
        return (float(val), f"session.toml [{stream}] rate_hz") if val is not None else (None, "")


class _Record(NamedTuple):
    first: int  # line the record starts on
    last: int   # line it ends on (a quoted cell may hold line breaks)
    cells: list[str]


class _Table(NamedTuple):
    header: list[str]          # stripped names; '' for an unnamed column
    records: list[_Record]     # data records, blank ones removed


def _parse_csv(text: str, file: str) -> tuple[list[_Record] | None, list[_Problem]]:
    reader = csv.reader(io.StringIO(text, newline=""), strict=True)
    out: list[_Record] = []
    while True:
        before = reader.line_num
        try:
            cells = next(reader)
        except StopIteration:
            return out, []
        except csv.Error as exc:
            msg = str(exc)
            if "field limit" in msg:
                msg = (f"a cell is longer than {csv.field_size_limit():,} characters (is a "
                       "quote never closed, or is this not a manifest?)")
            elif "end of data" in msg:
                return None, [_Problem(file, f"line {before + 1}", "a quote (\") opened in "
                                       "this row is never closed, so every line after it "
                                       "would be one cell", "bad_manifest")]
            elif "expected after" in msg:
                msg = (f"{msg}: a quoted cell must end with its closing quote followed by "
                       "a comma or the end of the line (write a quote inside it as \"\")")
            return None, [_Problem(file, f"line {reader.line_num}", msg, "bad_manifest")]
        out.append(_Record(before + 1, reader.line_num, cells))


def _blank(cells: list[str]) -> bool:
    return not any(c.strip() for c in cells)


def _read_manifest(path: Path, /) -> tuple[_Table | None, list[_Problem], list[str]]:
    """Read and check manifest.csv as a whole (rows are checked by :func:`_row`)."""
    file = str(path)
    data, problems = _read_bytes(path, "manifest.csv", MAX_MANIFEST_BYTES)
    if data is None:
        return None, problems, []
    text, problems, warnings = _decode(data, path, "manifest.csv", fallback=True)
    if text is None:
        return None, problems, warnings
    records, problems = _parse_csv(text, file)
    if records is None:
        return None, problems, warnings
    lead = 0
    while lead < len(records) and _blank(records[lead].cells):
        lead += 1
    if lead == len(records):
        return None, [_Problem(file, None, "manifest.csv is empty (expected a header with "
                               f"{', '.join(REQUIRED_COLUMNS)} and one row per trial)",
                               "empty_manifest")], warnings
    if lead:
        skipped = _ranges(list(range(1, records[lead].first)))
        warnings.append(f"{_where(file, None)}: blank line(s) {skipped} before the header "
                        "skipped")
    head, body = records[lead], records[lead + 1:]
    hint = re.fullmatch(r"sep=(.?)", ",".join(head.cells).strip())
    if hint and hint.group(1) in ("", ","):
        warnings.append(f"{_where(file, None)}: line {head.first}: Excel's separator hint "
                        f"{hint.group()!r} skipped")
        nonblank = [r for r in body if not _blank(r.cells)]
        if not nonblank:
            return None, [_Problem(file, None, "manifest.csv is empty (expected a header "
                                   f"with {', '.join(REQUIRED_COLUMNS)} and one row per "
                                   "trial)", "empty_manifest")], warnings
        k = body.index(nonblank[0])
        head, body = body[k], body[k + 1:]
    elif hint:
        return None, [_Problem(file, f"line {head.first}", f"the first line {hint.group()!r} "
                               f"says the cells are separated by {hint.group(1)!r}; a manifest "
                               "uses commas (and '.' as the decimal point)", "bad_manifest")], \
            warnings
    header = [h.strip() for h in head.cells]
    problems = _header_problems(header, head, file)
    if problems:
        return None, problems, warnings
    warnings += _header_warnings(head.cells, header, file)
    blank = [r.first for r in body if _blank(r.cells)]
    if blank:
        warnings.append(f"{_where(file, None)}: {len(blank)} blank row(s) skipped (line(s) "
                        f"{_ranges(blank)})")
    body = [r for r in body if not _blank(r.cells)]
    if not body:
        return None, [_Problem(file, None, "manifest.csv has a header but no trial rows",
                               "empty_manifest")], warnings
    return _Table(header, body), [], warnings


def _header_problems(header: list[str], head: _Record, file: str) -> list[_Problem]:
    """Every whole-manifest problem of the header (all of them, not the first)."""
    if len(header) == 1 and (";" in header[0] or "\t" in header[0]):
        sep, why = ("';'", " (Excel writes ';' where the decimal point is a comma)") \
            if ";" in header[0] else ("tabs", "")
        return [_Problem(file, f"line {head.first}", f"the header {_short(header[0])} is one "
                         f"column: this file is separated by {sep}, not commas{why}; save it "
                         "with ',' between cells and '.' as the decimal point", "bad_manifest")]
    out: list[_Problem] = []
    for i, h in enumerate(header, 1):
        if len(h) > MAX_COLUMN_CHARS:
            out.append(_Problem(file, f"column {i}", f"the name of column {i} is {len(h):,} "
                                f"characters long (at most {MAX_COLUMN_CHARS})",
                                "bad_manifest"))
    named = [h for h in header if h]
    for col in REQUIRED_COLUMNS:
        if col not in header:
            out.append(_Problem(file, col, f"required column {col!r} is missing"
                                f"{_suggest(col, named)}", "bad_manifest"))
    if not any(c in header for c in ("c3d", "plate_csv")):
        close = _closest("c3d", named, 0.75) or _closest("plate_csv", named)
        hint = f" (did you mean {close!r}?)" if close else ""
        out.append(_Problem(file, "c3d", "needs a 'c3d' column or 'plate_csv' (+ 'mocap_csv') "
                            f"columns{hint}", "bad_manifest"))
    dups = sorted({h for h in named if header.count(h) > 1})
    if dups:
        cols = ", ".join(f"{d!r} (columns "
                         f"{', '.join(str(i) for i, h in enumerate(header, 1) if h == d)})"
                         for d in dups)
        out.append(_Problem(file, dups[0], f"column(s) {cols} appear twice", "bad_manifest"))
    if out and any(";" in h or "\t" in h for h in header):
        out.append(_Problem(file, f"line {head.first}", "the header holds ';' or tabs: is the "
                            "file separated by something other than commas?", "bad_manifest"))
    return out


def _header_warnings(cells: list[str], header: list[str], file: str) -> list[str]:
    """Column names a user probably mistyped, and header cells that were cleaned."""
    known = list(load_schema("manifest_row.schema.json").get("properties", {}))
    present = set(header)
    out = []
    for raw, col in zip(cells, header):
        if col and raw != col:
            out.append(f"{_where(file, None)}, column {col!r}: spaces around the name "
                       f"({raw!r}) removed")
        if not col or col in known:
            continue
        cand = _closest(col, known, cutoff=0.75)
        if cand is not None:
            same = _norm_name(col) == cand
            why = "names are case-, space- and hyphen-sensitive; " if same else ""
            also = f"; {cand!r} is also present" if cand in present else ""
            out.append(f"{_where(file, None)}, column {_short(col)}: not a known column, kept "
                       f"as an extra column ({why}did you mean {cand!r}?{also})"
                       f"{_non_ascii_note(col)}")
    unnamed = [i for i, h in enumerate(header, 1) if not h]
    if unnamed:
        out.append(f"{_where(file, None)}: column(s) {_ranges(unnamed)} have no name in the "
                   "header and are ignored (a row with a value there fails)")
    return out


# --------------------------------------------------------------------------- one row
def _number_hint(text: str) -> str:
    t = text.strip().lower()
    if re.fullmatch(r"[+-]?(nan|inf|infinity)", t) or _NUMBER.match(t):
        return " (a number must be finite)"
    if re.fullmatch(r"[+-]?\d+,\d*", t):
        return f" (use '.' as the decimal point: {t.replace(',', '.')!r})"
    return _non_ascii_note(text)


def _coerce_row(raw: dict[str, str], schema: dict[str, Any]) -> dict[str, Any]:
    """Cells as validated values: ASCII finite numbers converted, empty cells dropped."""
    props = schema.get("properties", {})
    out: dict[str, Any] = {}
    for k, v in raw.items():
        v = (v or "").strip()
        if k in props:
            if v == "":
                continue  # an empty optional cell is absent; a required one is reported
            if props[k].get("type") == "number" and _NUMBER.match(v):
                num = float(v)
                if math.isfinite(num):  # '1e999' stays text and is refused
                    out[k] = num
                    continue
        out[k] = v
    return out


def _inside(root: Path, rel: str) -> Path | None:
    """``root/rel`` with symlinks resolved, or None if it leaves ``root``.

    ``os.path.realpath`` leaves a symlink loop unresolved instead of raising (as
    ``Path.resolve`` does); the loop is then reported by :func:`_file_problem`.
    """
    target = Path(os.path.realpath(root / rel))
    try:
        target.relative_to(root)
    except ValueError:
        return None
    return target


def _near_path(root: Path, rel: str) -> str | None:
    """An existing path that differs from ``rel`` only by case or backslashes."""
    parts = [p for p in re.split(r"[\\/]", rel) if p not in ("", ".")]
    here = root
    for part in parts:
        try:
            names = os.listdir(here) if here.is_dir() else []
        except OSError:
            return None
        if len(names) > 100_000:
            return None
        match = part if part in names else next(
            (n for n in names if n.casefold() == part.casefold()), None)
        if match is None:
            return None
        here = here / match
    found = here.relative_to(root).as_posix() if parts else None
    return found if found and found != rel else None


def _path_problem(root: Path, rel: str, /) -> tuple[Path | None, str | None, str]:
    """``(target, None, '')`` for a usable trial file, else ``(None, message, code)``."""
    try:
        target = _inside(root, rel)
    except (OSError, ValueError) as exc:
        return None, f"path {_short(rel)} cannot be resolved: {exc}", "bad_path"
    if target is None:
        return None, (f"path {_short(rel)} escapes the session folder (paths must stay "
                      "inside it)"), "path_escapes_session"
    # stat the name as written (following links): a dangling link is then named as such
    # (as a string: pathlib would drop a trailing '/', which stat rightly refuses on a file)
    bad = _file_problem(os.path.join(root, rel))
    if bad is None:
        return target, None, ""
    code, reason = bad
    if code == "missing_file" and reason == "not found":
        near = _near_path(root, rel)
        hint = (f" (did you mean {near!r}? names are case-sensitive and '/' separates "
                "folders)") if near else ("" if "\\" not in rel else
                                          " (write '/' between folders, not '\\')")
        return None, (f"file {_short(rel)} not found in the session folder{hint}"
                      f"{_non_ascii_note(rel)}"), code
    return None, f"file {_short(rel)} {reason}", code


def _cell_problems(raw: dict[str, str], rec: _Record, /) -> list[tuple[str, str, str]]:
    """Damage visible in the cells themselves: line breaks, control bytes, huge cells."""
    out = []
    for col, v in raw.items():
        if "\n" in v or "\r" in v:
            out.append((col, f"the cell in column {col!r} holds a line break (the row spans "
                        f"lines {rec.first}-{rec.last}: is a quote misplaced?)", "bad_manifest"))
        bad = next((c for c in v if c not in "\r\n\t" and (unicodedata.category(c) == "Cc"
                                                          or c == "\ufffd")), None)
        if bad is not None:
            what = "a byte that could not be decoded (U+FFFD)" if bad == "\ufffd" else \
                f"control character U+{ord(bad):04X}"
            out.append((col, f"the cell in column {col!r} holds {what} at position "
                        f"{v.index(bad) + 1} (a damaged file?)", "bad_manifest"))
        if len(v) > MAX_CELL_CHARS:
            out.append((col, f"the cell in column {col!r} is {len(v):,} characters long (at "
                        f"most {MAX_CELL_CHARS:,})", "bad_manifest"))
    return out


def _row(root: Path, file: str, header: list[str], rec: _Record, schema: dict[str, Any],
         first_line: dict[str, int]) -> ManifestRow:
    """One manifest row with EVERY problem it has (no early exit)."""
    line = rec.first
    cells = rec.cells
    raw = {h: (cells[i] if i < len(cells) else "").strip()
           for i, h in enumerate(header) if h}
    tid = raw.get("trial_id", "")
    probs: list[tuple[str, str, str]] = []  # (field, message, code)
    extra = cells[len(header):]
    if any(x.strip() for x in extra):
        probs.append((f"column {len(header) + 1}", f"row has {len(extra)} cell(s) more "
                      f"than the header ({len(header)} columns)", "bad_manifest"))
    for i, h in enumerate(header):
        if not h and i < len(cells) and cells[i].strip():
            probs.append((f"column {i + 1}", f"value {_short(cells[i].strip())} in column "
                          f"{i + 1}, which has no name in the header", "bad_manifest"))
    cell_probs = _cell_problems(raw, rec)
    probs += cell_probs
    damaged = {c for c, _, _ in cell_probs}
    values = _coerce_row(raw, schema)
    numeric = {k for k, p in schema.get("properties", {}).items() if p.get("type") == "number"}
    for fld, msg in schema_errors(values, schema):
        if fld in numeric and isinstance(values.get(fld), str):
            msg += _number_hint(values[fld])
        probs.append((fld, msg, "bad_manifest"))
    if tid and tid in first_line:
        probs.append(("trial_id", f"duplicate trial_id {_short(tid)} (first used on row "
                      f"{first_line[tid]})", "duplicate_trial_id"))
    paths: dict[str, Path] = {}
    for col in PATH_COLUMNS:
        rel = values.get(col)
        if not isinstance(rel, str) or not rel or col in damaged:
            continue
        target, msg, code = _path_problem(root, rel)
        if target is not None:
            paths[col] = target
        else:
            probs.append((col, msg or "", code))
    if tid and tid not in first_line:
        first_line[tid] = line
    label = _label(tid) if tid else f"(row {line})"
    error = None
    if len(probs) == 1:
        fld, msg, code = probs[0]
        error = input_error(code, f"row {line}: {msg}", file=file, trial=label, field=fld)
    elif probs:
        items = [f"field {f}: {m}" for f, m, _ in probs]
        error = input_error(probs[0][2], f"row {line}: {_listing(items)}", file=file,
                            trial=label)
    return ManifestRow(line, tid, raw, values if error is None else {}, paths, error)


def load_session(folder: str | os.PathLike, /) -> Session:
    """Load and validate a session folder.

    Returns
    -------
    Session
        With one :class:`ManifestRow` per data row, in file order; rows that cannot be
        ingested carry their ``error``; :attr:`Session.warnings` lists what the user
        should know that is not an error.

    Raises
    ------
    InputError
        If the folder, session.toml or manifest.csv is missing or invalid as a whole (not
        a readable regular file, not text, too large, not TOML, unknown keys, no rows, a
        required column missing, broken quoting). ONE error lists every such problem of
        both files.
    """
    root = Path(folder)
    try:
        st = os.stat(root)
    except FileNotFoundError:
        raise input_error("missing_file", "session folder not found", file=str(root)) from None
    except (OSError, ValueError) as exc:
        reason = _os_reason(exc) if isinstance(exc, OSError) else "has a NUL in its path"
        raise input_error("missing_file", f"session folder {reason}", file=str(root)) from None
    if not stat.S_ISDIR(st.st_mode):
        kind = "a file" if stat.S_ISREG(st.st_mode) else _file_kind(st.st_mode)
        raise input_error("missing_file", f"not a session folder: it is {kind} (give the "
                          "folder that holds session.toml and manifest.csv)", file=str(root))
    root = root.resolve()
    meta, problems, warnings = _read_toml(root / "session.toml")
    mpath = root / "manifest.csv"
    table, mprobs, mwarn = _read_manifest(mpath)
    if problems or mprobs:
        raise _combined(problems + mprobs, root)
    assert meta is not None and table is not None
    schema = load_schema("manifest_row.schema.json")
    first_line: dict[str, int] = {}
    rows = tuple(_row(root, str(mpath), table.header, rec, schema, first_line)
                 for rec in table.records)
    return Session(root, meta, rows, mpath, tuple(warnings + mwarn))


__all__ = ["Session", "ManifestRow", "load_session", "load_session_toml", "load_schema",
           "schema_errors", "SCHEMA_DIR", "MAX_TOML_BYTES", "MAX_MANIFEST_BYTES",
           "MAX_CELL_CHARS"]

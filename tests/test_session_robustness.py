"""Every manifest and session.toml problem gets a message, never a traceback or a hang
(issue 12): encodings, special files, huge fields, near-miss column names, every problem
listed, and the generated corpus of broken sessions (tests/broken_sessions.py)."""

from __future__ import annotations

import errno
import os
import re
import signal
from contextlib import contextmanager
from pathlib import Path

import pytest

import broken_sessions as bs
from pipeline.errors import InputError
from pipeline.io import session as sessmod
from pipeline.io.recording import error_code
from pipeline.io.session import load_schema, load_session, load_session_toml, schema_errors
from pipeline.stages import ingest

#: A case that takes longer than this has hung (each takes milliseconds).
CASE_LIMIT_S = 10.0


class Hung(Exception):
    """Raised by the alarm: the call under test did not return in time."""


@contextmanager
def deadline(seconds: float):
    """Fail (raise :class:`Hung`) instead of blocking: a blocking open() of a FIFO is
    interrupted by SIGALRM, whose handler raises."""
    def on_alarm(signum, frame):
        raise Hung(f"did not return within {seconds} s")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _good(tmp_path: Path, manifest: str | bytes | None = None, toml: str | bytes | None = None
          ) -> Path:
    root = bs.good_session(tmp_path)
    for name, data in (("manifest.csv", manifest), ("session.toml", toml)):
        if data is not None:
            (root / name).write_bytes(data.encode() if isinstance(data, str) else data)
    return root


def _load(root: Path):
    with deadline(CASE_LIMIT_S):
        return load_session(root)


def test_deadline_guard_can_fail(tmp_path):
    """The guard itself: a blocking read of a FIFO with no writer is interrupted."""
    fifo = tmp_path / "f"
    os.mkfifo(fifo)
    with pytest.raises(Hung, match="did not return within 0.2 s"):
        with deadline(0.2):
            open(fifo, "rb").close()


# ------------------------------------------------------------------ the generated corpus
CASES = bs.cases()


def test_corpus_is_large_and_named_uniquely():
    names = [c.name for c in CASES]
    assert len(names) >= 120 and len(set(names)) == len(names)
    assert set(bs.EXPECT) == set(names)
    kinds = {bs.EXPECT[n][0] for n in names}
    assert kinds == {"ok", "rows", "refused", "any"}


def _summary(folder: Path) -> tuple:
    """What load_session made of ``folder``, as plain data (it crosses a process boundary):
    ``("session", rows, warnings)`` or ``("input_error", message)``."""
    try:
        sess = load_session(folder)
    except InputError as exc:
        return ("input_error", str(exc))
    rows = [(r.line, r.trial_id, None if r.error is None else str(r.error),
             isinstance(r.error, (InputError, type(None))), bool(r.values),
             [str(p) for p in r.paths.values()]) for r in sess.rows]
    return ("session", rows, list(sess.warnings))


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_corpus_case(case, tmp_path):
    """Each broken session gives a Session (every row valid or carrying its error) or ONE
    InputError: never another exception, never a hang, never a modified input. The load runs
    in a forked child with a hard time and memory limit (bs.run_isolated)."""
    folder = case.build(tmp_path)
    before = bs.snapshot(tmp_path)
    expect, rx = bs.EXPECT[case.name]
    res = bs.run_isolated(lambda: _summary(folder), timeout_s=CASE_LIMIT_S)
    assert res[0] == "ok", f"load_session raised, hung or died: {res}"
    out = res[1]
    if out[0] == "input_error":
        msg = out[1]
        assert expect in ("refused", "any"), f"refused but expected {expect}: {msg}"
        assert rx is None or re.search(rx, msg, re.S), msg
        assert "Traceback" not in msg and len(msg) < 20_000
    else:
        _, rows, warnings = out
        errors = " | ".join(r[2] for r in rows if r[2] is not None)
        lines = [r[0] for r in rows]
        assert lines == sorted(set(lines)) and rows, "rows out of order or repeated"
        for line, tid, err, is_input_error, has_values, paths in rows:
            assert is_input_error
            if err is None:  # each row accounted for: valid with its files, or an error
                assert has_values and paths and all(Path(p).is_file() for p in paths)
            else:
                assert f"row {line}" in err, err
        if expect == "ok":
            assert not errors, errors
            assert rx is None or re.search(rx, " | ".join(warnings), re.S), warnings
        elif expect == "rows":
            assert errors, "expected a row error"
            assert rx is None or re.search(rx, errors, re.S), errors
        else:
            assert expect == "any", f"loaded but expected {expect}"
    assert bs.snapshot(tmp_path) == before, "the session folder was modified"
    for p in tmp_path.rglob("*"):  # pytest keeps tmp folders: do not keep 100 MB ones
        if p.is_file() and not p.is_symlink() and p.stat().st_size > 10_000_000:
            p.unlink()


def test_isolation_guard_can_fail(tmp_path):
    """The guard itself: a hang and a runaway allocation each fail, neither blocks."""
    fifo = tmp_path / "f"
    os.mkfifo(fifo)
    assert bs.run_isolated(lambda: open(fifo, "rb").read(), timeout_s=0.5) == ("timeout",)
    res = bs.run_isolated(lambda: len(bytearray(4 << 30)), timeout_s=5, memory_bytes=1 << 28)
    assert res[0] == "raised" and res[1] == "builtins.MemoryError", res
    assert bs.run_isolated(lambda: 1 + 1) == ("ok", 2)


# ------------------------------------------------------------------ encodings
def test_utf8_bom_accepted_in_both_files_with_warnings(tmp_path):
    root = _good(tmp_path, b"\xef\xbb\xbf" + bs.MANIFEST.encode(),
                 b"\xef\xbb\xbf" + bs.TOML.encode())
    sess = _load(root)
    assert [r.trial_id for r in sess.rows] == ["T02_000", "T02_001", "T02_002"]
    assert all(r.error is None for r in sess.rows) and sess.name == "factory session"
    assert len(sess.warnings) == 2
    assert re.search(r"session.toml: UTF-8 byte-order mark \(EF BB BF\) at the start removed",
                     sess.warnings[0])
    assert re.search(r"manifest.csv: UTF-8 byte-order mark", sess.warnings[1])


def test_cp1252_manifest_is_read_with_a_warning_naming_byte_and_line(tmp_path):
    text = bs.MANIFEST.replace("T02_001.c3d,1000,ok", "T02_001.c3d,1000,Müller 5°")
    data = text.encode("cp1252")
    offset = data.index("ü".encode("cp1252"))
    sess = _load(_good(tmp_path, data))
    assert sess.rows[1].error is None and sess.rows[1].raw["note"] == "Müller 5°"
    (warning,) = sess.warnings
    assert re.search(rf"manifest.csv: not UTF-8 \(byte 0xFC at byte offset {offset} \(line 3, "
                     r"column \d+\) is not valid UTF-8\): read as Windows-1252 .*line\(s\) 3 "
                     r"\(e.g. 'Müller'\)", warning), warning


def test_utf8_manifest_with_a_damaged_byte_stays_utf8(tmp_path):
    """Reading it all as cp1252 would garble the good UTF-8 text: only the damaged row fails."""
    data = bs.MANIFEST.replace("T02_000.c3d,1000,ok", "T02_000.c3d,1000,Müller").encode()
    data = data.replace(b"T02_001.c3d,1000,ok", b"T02_001.c3d,1000,o\xffk")
    sess = _load(_good(tmp_path, data))
    assert sess.rows[0].error is None and sess.rows[0].raw["note"] == "Müller"
    assert sess.rows[2].error is None
    with pytest.raises(InputError, match=r"trial T02_001, field note: row 3: the cell in column "
                       r"'note' holds a byte that could not be decoded \(U\+FFFD\)"):
        raise sess.rows[1].error
    assert re.search(r"byte 0xFF at byte offset \d+ \(line 3, column \d+\) is not valid UTF-8, "
                     r"although the rest is UTF-8: read as UTF-8", sess.warnings[0])


def test_latin1_session_toml_refused_naming_offset_line_and_encoding(tmp_path):
    toml = bs.TOML.replace('name = "factory session"', 'name = "séance"').encode("latin-1")
    offset = toml.index(b"\xe9")
    root = _good(tmp_path, toml=toml)
    with pytest.raises(InputError, match=rf"session.toml: session.toml is not UTF-8 text: byte "
                       rf"0xE9 at byte offset {offset} \(line 2, column 10\) is not valid "
                       r"UTF-8; TOML files must be UTF-8"):
        _load(root)


@pytest.mark.parametrize("data,pattern", [
    (bs.MANIFEST.encode("utf-16"), r"manifest.csv is UTF-16 \(little-endian\) text \(byte-order "
     r"mark FF FE\); expected UTF-8: save it as 'CSV UTF-8"),
    (bs.MANIFEST.encode("utf-16-le"), r"looks like UTF-16 text without a byte-order mark"),
    (bytes(range(256)) * 8, r"manifest.csv is not a text file \(control byte 0x00 at byte "
     r"offset 0 \(line 1, column 1\), and \d+ such bytes"),
])
def test_utf16_and_binary_manifests_refused(tmp_path, data, pattern):
    with pytest.raises(InputError, match=pattern):
        _load(_good(tmp_path, data))


def test_a_damaged_byte_fails_only_its_row(tmp_path):
    data = bs.MANIFEST.encode().replace(b"T02_001.c3d,1000,ok", b"T02_001.c3d,1000,o\x00k")
    rows = _load(_good(tmp_path, data)).rows
    assert [r.error is None for r in rows] == [True, False, True]
    with pytest.raises(InputError, match=r"trial T02_001, field note: row 3: the cell in column "
                       r"'note' holds control character U\+0000 at position 2"):
        raise rows[1].error


# ------------------------------------------------------------------ special files
@pytest.mark.parametrize("name", ["manifest.csv", "session.toml"])
@pytest.mark.parametrize("kind,pattern", [
    ("fifo", r"is a named pipe \(FIFO\), not a file"),
    ("dir", r"is a folder, not a file"),
    ("loop", r"is a symbolic link loop \(too many levels of symbolic links\)"),
    ("devzero", r"is a character device, not a file"),
])
def test_session_files_that_are_not_files_are_refused_without_blocking(tmp_path, name, kind,
                                                                        pattern):
    root = bs.good_session(tmp_path)
    bs._replace(name, kind=kind)(root)
    with pytest.raises(InputError, match=rf"file {re.escape(str(root / name))}: "
                       rf"{re.escape(name)} {pattern}"):
        _load(root)


@pytest.mark.parametrize("kind,code,pattern", [
    ("fifo", "not_a_file", r"file 'trials/T02_001.c3d' is a named pipe \(FIFO\), not a file"),
    ("dir", "not_a_file", r"file 'trials/T02_001.c3d' is a folder, not a file"),
    ("loop", "symlink_loop", r"file 'trials/T02_001.c3d' is a symbolic link loop"),
    ("dangling", "missing_file", r"file 'trials/T02_001.c3d' is a symbolic link to "
     "'does-not-exist', which does not exist"),
    ("file", "empty_file", r"file 'trials/T02_001.c3d' is empty \(0 bytes\)"),
])
def test_trial_paths_that_are_not_files_fail_their_row_only(tmp_path, kind, code, pattern):
    root = bs.good_session(tmp_path)
    bs._replace("trials/T02_001.c3d", kind=kind)(root)
    rows = _load(root).rows
    assert [r.error is None for r in rows] == [True, False, True]
    assert rows[1].paths == {}  # never handed on: ingest must not open or hash it
    assert error_code(rows[1].error) == code  # ingest's failed_by_reason key
    with pytest.raises(InputError, match=rf"trial T02_001, field c3d: row 3: {pattern}"):
        raise rows[1].error


def test_ingest_inputs_never_open_a_fifo_trial(tmp_path):
    """ingest hashes the files of every row (``_hashes``): a FIFO must not reach it."""
    root = bs.good_session(tmp_path)
    bs._replace("trials/T02_001.c3d", kind="fifo")(root)
    with deadline(CASE_LIMIT_S):
        hashes = ingest.inputs(root)
    assert set(hashes) == {"session.toml", "manifest.csv", "trials/T02_000.c3d",
                           "trials/T02_002.c3d"}


def test_unreadable_files(tmp_path, monkeypatch):
    """Permission denied, for a trial file (row error) and for the manifest (refused).
    Root reads anything, so the denial is also simulated at os.open."""
    root = bs.good_session(tmp_path)
    locked = {str(root / "trials" / "T02_002.c3d")}
    real_open = os.open

    def fake_open(path, flags, *a, **kw):
        if os.fspath(path) in locked:
            raise PermissionError(errno.EACCES, "Permission denied", os.fspath(path))
        return real_open(path, flags, *a, **kw)

    monkeypatch.setattr(sessmod.os, "open", fake_open)
    for p in locked:
        os.chmod(p, 0)
    row = _load(root).rows[2]
    assert error_code(row.error) == "permission_denied"
    with pytest.raises(InputError, match=r"trial T02_002, field c3d: row 4: file "
                       r"'trials/T02_002.c3d' cannot be read: permission denied"):
        raise row.error
    locked.add(str(root / "manifest.csv"))
    with pytest.raises(InputError, match=r"manifest.csv: manifest.csv cannot be read: "
                       "permission denied"):
        _load(root)


# ------------------------------------------------------------------ huge files and fields
def test_huge_manifest_is_refused_by_size_before_reading(tmp_path, monkeypatch):
    monkeypatch.setattr(sessmod, "MAX_MANIFEST_BYTES", 4096)
    root = _good(tmp_path, bs.MANIFEST + "x" * 5000 + "\n")
    with pytest.raises(InputError, match=r"manifest.csv is 5,\d+ bytes; a manifest.csv is at "
                       r"most 4,096 bytes"):
        _load(root)


def test_huge_session_toml_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(sessmod, "MAX_TOML_BYTES", 1000)
    root = _good(tmp_path, toml=bs.TOML + "# " + "x" * 2000 + "\n")
    with pytest.raises(InputError, match=r"session.toml is \d,\d+ bytes; a session.toml is at "
                       r"most 1,000 bytes"):
        load_session_toml(root / "session.toml")


def test_cell_over_the_csv_field_limit_is_refused_with_its_line(tmp_path):
    root = _good(tmp_path, bs._rows(*bs.ROWS[:2], bs._row(trial_id="Z", note="y" * 200_000)))
    with pytest.raises(InputError, match=r"manifest.csv, field line 4: a cell is longer than "
                       r"131,072 characters"):
        _load(root)


def test_long_cell_fails_its_row(tmp_path):
    root = _good(tmp_path, bs._rows(bs._row(note="n" * 5000), *bs.ROWS[1:]))
    with pytest.raises(InputError, match=r"trial T02_000, field note: row 2: the cell in column "
                       r"'note' is 5,000 characters long \(at most 4,096\)"):
        raise _load(root).rows[0].error


# ------------------------------------------------------------------ near-miss columns
@pytest.mark.parametrize("column,known", [
    ("drop_heigth_m", "drop_height_m"), ("plate_rate", "plate_rate_hz"), ("C3D", "c3d"),
    ("trial id", "trial_id"), ("Mocap_CSV", "mocap_csv"), ("Test", "test"),
    ("mocap-rate-hz", "mocap_rate_hz"),
])
def test_near_miss_column_is_warned_about(tmp_path, column, known):
    text = "\n".join(f"{ln},{'x' if i else column}" for i, ln in
                     enumerate(bs.MANIFEST.splitlines())) + "\n"
    sess = _load(_good(tmp_path, text))
    assert all(r.error is None for r in sess.rows) and sess.rows[0].raw[column] == "x"
    (warning,) = sess.warnings
    assert re.search(rf"file .*manifest.csv, column {re.escape(repr(column))}: not a known "
                     rf"column, kept as an extra column \(.*did you mean {known!r}\?", warning)


def test_unrelated_extra_columns_are_not_warned_about(tmp_path):
    header = bs.HEADER + ",operator,repetition,subject,notes,date"
    text = bs._rows(*(r + ",EA,1,s1,n,2017" for r in bs.ROWS), header=header)
    assert _load(_good(tmp_path, text)).warnings == ()


def test_column_name_with_spaces_is_used_and_warned_about(tmp_path):
    root = _good(tmp_path, bs.PAIR_MANIFEST.replace("mocap_csv", " mocap_csv "))
    sess = _load(root)
    assert "mocap_csv" in sess.rows[0].paths
    assert re.search(r"column 'mocap_csv': spaces around the name \(' mocap_csv '\) removed",
                     sess.warnings[0])


def test_blank_rows_are_skipped_with_a_warning(tmp_path):
    sess = _load(_good(tmp_path, bs._rows(bs.ROWS[0], "", ",,,", *bs.ROWS[1:])))
    assert [r.line for r in sess.rows] == [2, 5, 6]
    assert re.search(r"manifest.csv: 2 blank row\(s\) skipped \(line\(s\) 3-4\)",
                     sess.warnings[0])


# ------------------------------------------------------------------ every problem listed
def test_session_toml_lists_all_bad_keys(tmp_path):
    toml = bs.TOML.replace("top_mass_kg = 15.0", "top_mass_kg = 15.0\nnatural_frequncy_hz = 1\n"
                           "modle = 'x'\n[dumy]\nmass_kg = 1")
    with pytest.raises(InputError, match=r"session.toml: 3 problems: \(1\) field dumy: unknown "
                       r"table 'dumy' \(did you mean 'dummy'\?\); \(2\) field plate.modle: "
                       r"unknown key 'modle' \(did you mean 'model'\?\); \(3\) field "
                       r"plate.natural_frequncy_hz: unknown key"):
        load_session_toml(_good(tmp_path, toml=toml) / "session.toml")


def test_manifest_missing_two_columns_lists_both(tmp_path):
    text = "trial_id,c3d\nA,trials/T02_000.c3d\n"
    with pytest.raises(InputError, match=r"manifest.csv: 2 problems: \(1\) field test: "
                       r"required column 'test' is missing.*; \(2\) field drop_height_m: "
                       r"required column 'drop_height_m' is missing"):
        _load(_good(tmp_path, text))


def test_problems_of_both_files_in_one_error(tmp_path):
    root = _good(tmp_path, "trial_id,test\n", bs.TOML.replace("mass_kg = 0.35", "mass_kg = 0"))
    with pytest.raises(InputError, match=rf"file {re.escape(str(root))}: 3 problems: \(1\) file "
                       r".*session.toml, field dummy.mass_kg: 0 is less than or equal to the "
                       r"minimum of 0; \(2\) file .*manifest.csv, field drop_height_m: required "
                       r"column .*; \(3\) file .*manifest.csv, field c3d: needs a 'c3d' column"):
        _load(root)


def test_a_row_lists_all_its_bad_cells(tmp_path):
    row = bs._row(test="T 02", drop_height_m='"0,5"', c3d="trials/nope.c3d", plate_rate_hz="inf")
    err = _load(_good(tmp_path, bs._rows(row, *bs.ROWS[1:]))).rows[0].error
    msg = str(err)
    assert msg.startswith(f"file {tmp_path / 's' / 'manifest.csv'}, trial T02_000: row 2: "
                          "4 problems: ")
    for part in (r"field test: 'T 02' does not match",
                 r"field drop_height_m: '0,5' is not of type 'number' \(use '.' as the decimal "
                 r"point: '0.5'\)",
                 r"field plate_rate_hz: 'inf' is not of type 'number' \(a number must be finite\)",
                 r"field c3d: file 'trials/nope.c3d' not found in the session folder"):
        assert re.search(part, msg), (part, msg)


# ------------------------------------------------------------------ session.toml values
@pytest.mark.parametrize("old,new,pattern", [
    ("mass_kg = 0.35", "mass_kg = nan", r"field dummy.mass_kg: nan is not a finite number"),
    ("damping_ratio = 0.01", "damping_ratio = +inf",
     r"field plate.damping_ratio: inf is not a finite number"),
    ("top_mass_kg = 15.0", "top_mass_kg = 15.0\nindex = 123456789012345678901234567890",
     r"field plate.index: integer 123456789012345678901234567890 is out of range \(TOML "
     "integers are 64-bit\\)"),
    ("mass_kg = 0.35", "mass_kg = " + "9" * 5000, r"not valid TOML: Exceeds the limit \(4300 "
     r"digits\)"),
    ("mass_kg = 0.35", 'mass_kg = "0.35"', r"field dummy.mass_kg: '0.35' is not of type "
     "'number'"),
    ('model = "AMTI BP400600"\n', '[plate.model]\nname = "AMTI"\n[plate]\n',
     r"not valid TOML|field plate.model: a table .* is not of type 'string'"),
    ("mass_kg = 0.35", "mass_kg = {value = 0.35}",
     r"field dummy.mass_kg: a table \{'value': 0.35\} is not of type 'number'"),
    ("mass_kg = 0.35", "mass_kg = [[0.35]]",
     r"field dummy.mass_kg: an array \[\[0.35\]\] is not of type 'number'"),
    ('name = "factory session"', 'name = "' + "n" * 10 + '"\nseed = 1.5',
     r"field session.seed: 1.5 is not of type 'integer'"),
])
def test_session_toml_values_get_messages(tmp_path, old, new, pattern):
    assert old in bs.TOML
    root = _good(tmp_path, toml=bs.TOML.replace(old, new, 1))
    with pytest.raises(InputError, match=r"session.toml.*" + pattern):
        load_session_toml(root / "session.toml")


def test_table_where_a_scalar_is_expected(tmp_path):
    toml = bs.TOML.replace('model = "AMTI BP400600"\n', "") + '\n[plate.model]\nname = "x"\n'
    with pytest.raises(InputError, match=r"field plate.model: a table \{'name': 'x'\} is not of "
                       "type 'string'"):
        load_session_toml(_good(tmp_path, toml=toml) / "session.toml")


def test_deeply_nested_toml_gets_a_message(tmp_path):
    toml = bs.TOML + "\n[mocap]\nsystem = " + "[" * 20_000 + "]" * 20_000 + "\n"
    with pytest.raises(InputError, match=r"not valid TOML: arrays or tables nested too deeply"):
        load_session_toml(_good(tmp_path, toml=toml) / "session.toml")


# ------------------------------------------------------------------ the [lab] table
@pytest.mark.parametrize("axis", ["x", "-x", "y", "-y", "z", "-z"])
def test_lab_vertical_axis_accepted(tmp_path, axis):
    toml = bs.TOML + f'\n[lab]\nname = "Sheffield"\nvertical_axis = "{axis}"\n'
    meta = load_session_toml(_good(tmp_path, toml=toml) / "session.toml")
    assert meta["lab"] == {"name": "Sheffield", "vertical_axis": axis}


@pytest.mark.parametrize("lab,pattern", [
    ('vertical_axis = "up"', r"field lab.vertical_axis: 'up' is not one of \['x', '-x', 'y', "
     r"'-y', 'z', '-z'\]"),
    ('vertical_axis = "Y"', r"field lab.vertical_axis: 'Y' is not one of"),
    ('vertical_axes = "y"', r"field lab.vertical_axes: unknown key 'vertical_axes' \(did you "
     r"mean 'vertical_axis'\?\)"),
    ("name = 3", r"field lab.name: 3 is not of type 'string'"),
])
def test_lab_table_is_strict(tmp_path, lab, pattern):
    root = _good(tmp_path, toml=bs.TOML + f"\n[lab]\n{lab}\n")
    with pytest.raises(InputError, match=pattern):
        load_session_toml(root / "session.toml")


def test_lab_and_plate_vertical_axes_are_documented_in_the_schema():
    props = load_schema("session.schema.json")["properties"]
    lab = props["lab"]
    assert lab["additionalProperties"] is False
    assert lab["properties"]["vertical_axis"]["enum"] == ["x", "-x", "y", "-y", "z", "-z"]
    assert "plate normal" in lab["properties"]["vertical_axis"]["description"]
    assert props["plate"]["properties"]["vertical_axis"]["enum"] == ["z", "-z"]
    assert schema_errors({"dummy": {"mass_kg": 1.0}, "plate": {
        "model": "m", "natural_frequency_hz": 1.0, "damping_ratio": 0.1, "top_mass_kg": 1.0},
        "lab": {"vertical_axis": "y"}}, load_schema("session.schema.json")) == []


# ------------------------------------------------------------------ separators and quotes
@pytest.mark.parametrize("text,pattern", [
    (bs.MANIFEST.replace(",", ";"), r"field line 1: the header .* is one column: this file is "
     r"separated by ';', not commas \(Excel writes ';'"),
    ("sep=;\n" + bs.MANIFEST.replace(",", ";"), r"the first line 'sep=;' says the cells are "
     r"separated by ';'"),
    (bs._rows(bs._row(note='"open'), *bs.ROWS[1:]), r"field line 2: a quote \(\"\) opened in "
     r"this row is never closed"),
])
def test_separators_and_quotes(tmp_path, text, pattern):
    with pytest.raises(InputError, match=pattern):
        _load(_good(tmp_path, text))


def test_windows_style_paths_get_a_hint(tmp_path):
    rows = _load(_good(tmp_path, bs._rows(bs._row(c3d="Trials\\t02_000.C3D"), *bs.ROWS[1:])))
    with pytest.raises(InputError, match=r"file 'Trials\\\\t02_000.C3D' not found in the session "
                       r"folder \(did you mean 'trials/T02_000.c3d'\? names are case-sensitive"):
        raise rows.rows[0].error

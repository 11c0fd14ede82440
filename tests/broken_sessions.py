"""Broken session folders, for robustness tests of ``load_session`` and ``pipeline ingest``.

Every case is a :class:`Case` ``(name, build)``: ``build(tmp_dir) -> Path`` writes one session
folder under ``tmp_dir`` (a fresh, empty, writable folder) and returns the path to hand to
``load_session`` / ``ingest.run`` (usually ``tmp_dir / "s"``; for a few cases a path that is
not a folder). The folder starts as a copy of one good session (:func:`good_session`: three
C3D trials written with ezc3d, a plate-CSV + marker-CSV pair in ``trials/``) and is then
broken in one way: encodings, byte damage and truncation of manifest.csv and session.toml at
many offsets, deleted/duplicated/renamed columns, bad values in every column, symlink loops,
FIFOs, folders and devices where files should be, huge fields, Unicode look-alikes, CR/CRLF
line endings, NUL bytes, empty files, ...

``EXPECT[name]`` says what a correct loader does with the case, as ``(outcome, regex)``:

* ``"refused"``: ``load_session`` raises ``InputError`` whose message matches ``regex``;
* ``"rows"``: it returns a Session in which at least one row has an error, and the joined
  row errors match ``regex``;
* ``"ok"``: it returns a Session whose rows are all valid; ``regex`` (if not None) matches
  the joined ``Session.warnings``;
* ``"any"``: either a Session or an ``InputError`` (byte damage at an arbitrary offset).

Some cases cannot be made everywhere: a device node needs ``mknod`` rights (the builder
falls back to a FIFO), and a file made unreadable with ``chmod 000`` is still readable by
root (those cases are ``"any"``). :func:`snapshot` records a folder's files without ever
opening a FIFO or device, for an "inputs are not modified" check, and :func:`run_isolated`
runs one call in a forked child with a hard time and memory limit (a hang or a runaway read
fails that case only).

Use::

    from broken_sessions import EXPECT, cases, snapshot
    for name, build in cases(): ...
"""

from __future__ import annotations

import atexit
import gzip
import hashlib
import os
import re
import shutil
import stat
import tempfile
from pathlib import Path
from typing import Any, Callable, NamedTuple

from c3d_factory import SESSION_TOML, make_drop_c3d, make_session, write_nexus_csv, \
    write_plate_csv

HEADER = "trial_id,test,drop_height_m,c3d,plate_rate_hz,note"
ROWS = ("T02_000,T02,0.5,trials/T02_000.c3d,1000,ok",
        "T02_001,T02,0.5,trials/T02_001.c3d,1000,ok",
        "T02_002,T02,0.5,trials/T02_002.c3d,,ok")
MANIFEST = "\n".join((HEADER, *ROWS)) + "\n"
PAIR_MANIFEST = ("trial_id,test,drop_height_m,plate_csv,mocap_csv\n"
                 "P1,T01,0.3,trials/p1.csv,trials/m1.csv\n")
TOML = SESSION_TOML.format(plate_extra="")


class Case(NamedTuple):
    """One broken session: its name and the function that writes it."""

    name: str
    build: Callable[[Path], Path]


#: name -> (outcome, regex): see the module docstring.
EXPECT: dict[str, tuple[str, str | None]] = {}
_CASES: list[Case] = []
_TEMPLATE: list[Path] = []


def _template() -> Path:
    """The good session, written once per process and copied for every case."""
    if not _TEMPLATE:
        tmp = Path(tempfile.mkdtemp(prefix="broken_sessions_"))
        atexit.register(shutil.rmtree, tmp, True)
        root = make_session(tmp / "s")
        truth = make_drop_c3d(tmp / "src.c3d", noise_n=0.0)
        write_plate_csv(root / "trials" / "p1.csv", truth)
        write_nexus_csv(root / "trials" / "m1.csv", truth)
        (root / "manifest.csv").write_text(MANIFEST)
        (root / "session.toml").write_text(TOML)
        _TEMPLATE.append(root)
    return _TEMPLATE[0]


def good_session(tmp_dir: Path) -> Path:
    """A copy of the good session at ``tmp_dir / 's'`` (three C3D rows, all valid)."""
    dst = Path(tmp_dir) / "s"
    shutil.copytree(_template(), dst, symlinks=True)
    return dst


def snapshot(folder: Path) -> dict[str, tuple[str, str]]:
    """``{relative path: (kind, sha256 or link target)}``, never opening a non-regular file."""
    out: dict[str, tuple[str, str]] = {}
    folder = Path(folder)
    if not folder.is_dir() or folder.is_symlink():
        return out
    for dirpath, dirnames, filenames in os.walk(folder, followlinks=False):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            rel = p.relative_to(folder).as_posix()
            st = os.lstat(p)
            if stat.S_ISLNK(st.st_mode):
                out[rel] = ("link", os.readlink(p))
            elif stat.S_ISREG(st.st_mode):
                if st.st_mode & 0o444 == 0:
                    out[rel] = ("unreadable", f"{st.st_size}:{st.st_mtime_ns}")
                else:
                    out[rel] = ("file", hashlib.sha256(p.read_bytes()).hexdigest())
            else:
                out[rel] = (stat.filemode(st.st_mode)[0], "")
    return out


def run_isolated(call: Callable[[], Any], /, *, timeout_s: float = 10.0,
                 memory_bytes: int = 1 << 30) -> tuple[Any, ...]:
    """Run ``call()`` in a forked child with a hard time and memory limit.

    A hang (a blocking open of a FIFO) or a runaway read (``/dev/zero``) then fails one
    case instead of blocking the test run or exhausting the machine's memory.

    Returns
    -------
    tuple
        ``("ok", value)`` (``value`` must be picklable), ``("raised", type name,
        message, traceback text)``, ``("timeout",)`` or ``("died", wait status)``.
    """
    import pickle
    import resource
    import select
    import signal
    import time
    import traceback

    rfd, wfd = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: never returns into the test run
        code = 0
        try:
            os.close(rfd)
            with open("/proc/self/status") as fh:
                vm = next(int(ln.split()[1]) * 1024 for ln in fh if ln.startswith("VmSize:"))
            resource.setrlimit(resource.RLIMIT_AS, (vm + memory_bytes, vm + memory_bytes))
            signal.alarm(int(timeout_s) + 1)
            try:
                out: tuple[Any, ...] = ("ok", call())
            except BaseException as exc:  # the parent judges what was raised
                out = ("raised", f"{type(exc).__module__}.{type(exc).__qualname__}", str(exc),
                       traceback.format_exc())
            data = pickle.dumps(out)
            with os.fdopen(wfd, "wb") as fh:
                fh.write(data)
        except BaseException:  # noqa: B036 - nothing may escape a forked child
            code = 1
        finally:
            os._exit(code)
    os.close(wfd)
    chunks, deadline = [], time.monotonic() + timeout_s
    with os.fdopen(rfd, "rb") as fh:
        while True:
            left = deadline - time.monotonic()
            ready = select.select([fh], [], [], max(left, 0))[0] if left > 0 else []
            if not ready:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                return ("timeout",)
            chunk = os.read(fh.fileno(), 1 << 16)
            if not chunk:
                break
            chunks.append(chunk)
    _, status = os.waitpid(pid, 0)
    if not chunks:
        return ("died", status)
    return pickle.loads(b"".join(chunks))


def cases() -> list[Case]:
    """Every broken-session case (at least 120), in a fixed order."""
    if not _CASES:
        _register()
    return list(_CASES)


# --------------------------------------------------------------------------- builders
def _add(name: str, build: Callable[[Path], Path], expect: str = "any",
         match: str | None = None) -> None:
    assert name not in EXPECT, name
    _CASES.append(Case(name, build))
    EXPECT[name] = (expect, match)


def _manifest(data: bytes | str | Callable[[bytes], bytes]) -> Callable[[Path], Path]:
    """Builder writing manifest.csv as ``data`` (bytes, text, or a function of the good one)."""
    def build(tmp: Path) -> Path:
        root = good_session(tmp)
        m = root / "manifest.csv"
        new = data(m.read_bytes()) if callable(data) else data
        m.write_bytes(new.encode("utf-8") if isinstance(new, str) else new)
        return root
    return build


def _toml(data: bytes | str | Callable[[bytes], bytes]) -> Callable[[Path], Path]:
    def build(tmp: Path) -> Path:
        root = good_session(tmp)
        t = root / "session.toml"
        new = data(t.read_bytes()) if callable(data) else data
        t.write_bytes(new.encode("utf-8") if isinstance(new, str) else new)
        return root
    return build


def _fs(change: Callable[[Path], None]) -> Callable[[Path], Path]:
    """Builder applying ``change(root)`` to the good session's folder."""
    def build(tmp: Path) -> Path:
        root = good_session(tmp)
        change(root)
        return root
    return build


def _rows(*rows: str, header: str = HEADER) -> str:
    return "\n".join((header, *rows)) + "\n"


def _row(**cells: str) -> str:
    """The first good row with some cells replaced."""
    base = dict(zip(HEADER.split(","), ROWS[0].split(",")))
    base.update(cells)
    return ",".join(base.values())


def _replace(path: str, data: bytes | None = None, *,
             kind: str = "file") -> Callable[[Path], None]:
    """Replace ``path`` (relative to the session) by a folder, FIFO, loop, ... ."""
    def change(root: Path) -> None:
        p = root / path
        if kind == "unreadable":  # root can still read it: such cases expect "any"
            p.chmod(0)
            return
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        elif p.exists() or p.is_symlink():
            p.unlink()
        if kind == "dir":
            p.mkdir()
        elif kind == "fifo":
            os.mkfifo(p)
        elif kind == "loop":
            p.symlink_to(p.name)
        elif kind == "loop2":
            (p.parent / (p.name + ".other")).symlink_to(p.name)
            p.symlink_to(p.name + ".other")
        elif kind == "dangling":
            p.symlink_to("does-not-exist")
        elif kind == "devzero":
            p.symlink_to("/dev/zero")
        elif kind == "device":
            try:
                os.mknod(p, stat.S_IFCHR | 0o644, os.makedev(1, 5))  # /dev/zero's numbers
            except (PermissionError, OSError):
                os.mkfifo(p)  # no mknod rights here: a FIFO blocks just as badly
        else:
            p.write_bytes(data or b"")
    return change


def _mutate_bytes(at: float, value: int) -> Callable[[bytes], bytes]:
    def f(b: bytes) -> bytes:
        i = min(int(at * len(b)), len(b) - 1)
        return b[:i] + bytes([value]) + b[i + 1:]
    return f


def _truncate(at: float) -> Callable[[bytes], bytes]:
    return lambda b: b[: int(at * len(b))]


def _big_manifest(tmp: Path) -> Path:
    root = good_session(tmp)
    with open(root / "manifest.csv", "wb") as fh:
        fh.write(HEADER.encode() + b"\n" + ROWS[0].encode() + b",")
        chunk = b"A" * (1 << 20)
        for _ in range(100):  # one 100 MB line
            fh.write(chunk)
        fh.write(b"\n")
    return root


def _pair_with_fifo(tmp: Path) -> Path:
    root = _manifest(PAIR_MANIFEST)(tmp)
    _replace("trials/m1.csv", kind="fifo")(root)
    return root


def _folder_is_a_file(tmp: Path) -> Path:
    (tmp / "s.csv").write_text(MANIFEST)
    return tmp / "s.csv"


def _folder_special(kind: str) -> Callable[[Path], Path]:
    def build(tmp: Path) -> Path:
        if kind == "loop":
            (tmp / "s").symlink_to("s")
        else:
            os.mkfifo(tmp / "s")
        return tmp / "s"
    return build


def _register() -> None:  # noqa: C901 - a flat list of cases reads best
    add = _add
    good = ROWS[0]

    # ---------------------------------------------------------------- controls
    add("good", good_session, "ok", None)
    add("good_pair", _manifest(PAIR_MANIFEST), "ok", None)

    # ---------------------------------------------------------------- encodings: manifest
    add("manifest_utf8_bom", _manifest(b"\xef\xbb\xbf" + MANIFEST.encode()), "ok",
        r"byte-order mark .* removed")
    add("manifest_utf16le_bom", _manifest(MANIFEST.encode("utf-16")), "refused",
        r"UTF-16 \(little-endian\) text .*expected UTF-8")
    add("manifest_utf16be_bom", _manifest(b"\xfe\xff" + MANIFEST.encode("utf-16-be")),
        "refused", r"UTF-16 \(big-endian\)")
    add("manifest_utf16le_no_bom", _manifest(MANIFEST.encode("utf-16-le")), "refused",
        r"UTF-16 text without a byte-order mark")
    add("manifest_utf32_bom", _manifest(MANIFEST.encode("utf-32")), "refused", r"UTF-32")
    add("manifest_cp1252_note", _manifest(MANIFEST.replace(",ok\n", ",Müller 5°\n", 1)
                                          .encode("cp1252")), "ok",
        r"not UTF-8 \(byte 0xFC at byte offset \d+ \(line 2, column \d+\).*Windows-1252")
    add("manifest_latin1_trial_id", _manifest(_rows(good.replace("T02_000", "T02_é00", 1),
                                                    *ROWS[1:]).encode("latin-1")),
        "rows", r"'T02_é00' does not match.*U\+00E9")
    add("manifest_cp1252_undefined_byte", _manifest(
        MANIFEST.encode().replace(b",ok\n", b",o\x81k\n", 1)), "rows",
        r"a byte that could not be decoded \(U\+FFFD\)")
    add("manifest_utf8_with_a_bad_byte", _manifest(
        MANIFEST.replace(",ok\n", ",Müller\n", 1).encode()
        .replace(b"T02_001.c3d,1000,ok", b"T02_001.c3d,1000,o\xffk")), "rows",
        r"trial T02_001, field note: row 3: .*could not be decoded")
    add("manifest_shift_jis_note", _manifest(MANIFEST.replace(",ok\n", ",日本\n", 1)
                                             .encode("shift_jis")), "any", None)
    add("manifest_mac_roman_note", _manifest(MANIFEST.replace(",ok\n", ",Zürich\n", 1)
                                             .encode("mac_roman")), "ok", r"Windows-1252")
    add("manifest_bom_twice", _manifest(b"\xef\xbb\xbf\xef\xbb\xbf" + MANIFEST.encode()),
        "refused", r"required column 'trial_id' is missing")
    add("manifest_utf8_note_ok", _manifest(MANIFEST.replace(",ok\n", ",Müller ✓\n", 1)),
        "ok", None)

    # ---------------------------------------------------------------- encodings: session.toml
    add("toml_utf8_bom", _toml(b"\xef\xbb\xbf" + TOML.encode()), "ok",
        r"session.toml: UTF-8 byte-order mark")
    add("toml_utf16_bom", _toml(TOML.encode("utf-16")), "refused", r"session.toml is UTF-16")
    add("toml_latin1_notes", _toml((TOML + '\n').replace('name = "factory session"',
                                                        'name = "séance"').encode("latin-1")),
        "refused", r"not UTF-8 text: byte 0xE9 at byte offset \d+ \(line 2, column \d+\)")
    add("toml_nul", _toml(TOML.encode().replace(b"[dummy]", b"[dum\x00my]")), "refused",
        r"NUL byte at byte offset \d+ \(line 4")

    # ---------------------------------------------------------------- binary files
    add("manifest_random_bytes", _manifest(bytes((i * 7919 + 13) % 256 for i in range(4096))),
        "refused", r"manifest.csv is not a text file")
    add("manifest_is_c3d", lambda t: _manifest((_template() / "trials" / "T02_000.c3d")
                                               .read_bytes())(t), "refused", r"not a text file")
    add("manifest_gzip", _manifest(gzip.compress(MANIFEST.encode() * 50, mtime=0)), "refused",
        r"not a text file|required column")
    add("manifest_png", _manifest(b"\x89PNG\r\n\x1a\n" + bytes(2000)), "refused",
        r"not a text file")
    add("toml_random_bytes", _toml(bytes((i * 104729 + 7) % 256 for i in range(2048))),
        "refused", r"session.toml")
    add("toml_is_c3d", lambda t: _toml((_template() / "trials" / "T02_000.c3d")
                                       .read_bytes())(t), "refused", r"session.toml")

    # ---------------------------------------------------------------- empty / blank
    add("manifest_empty", _manifest(b""), "refused", r"manifest.csv is empty")
    add("manifest_newline_only", _manifest(b"\n"), "refused", r"manifest.csv is empty")
    add("manifest_blank_lines_only", _manifest(b"\n \n,,,\n\r\n"), "refused",
        r"manifest.csv is empty")
    add("manifest_header_only", _manifest(HEADER + "\n"), "refused",
        r"has a header but no trial rows")
    add("manifest_header_and_blank_rows", _manifest(HEADER + "\n,,,,,\n\n"), "refused",
        r"has a header but no trial rows")
    add("manifest_blank_rows_between", _manifest(_rows(ROWS[0], "", ",,,,,", ROWS[1], " ",
                                                       ROWS[2])), "ok",
        r"3 blank row\(s\) skipped \(line\(s\) 3-4, 6\)")
    add("manifest_blank_lines_before_header", _manifest("\n\n" + MANIFEST), "ok",
        r"blank line\(s\) 1-2 before the header skipped")
    add("toml_empty", _toml(b""), "refused", r"required 'dummy' is missing.*required 'plate'")
    add("toml_whitespace", _toml(b"  \n\n\t\n"), "refused", r"required 'dummy' is missing")

    # ---------------------------------------------------------------- line endings
    add("manifest_crlf", _manifest(MANIFEST.replace("\n", "\r\n")), "ok", None)
    add("manifest_cr_only", _manifest(MANIFEST.replace("\n", "\r")), "ok", None)
    add("manifest_mixed_endings", _manifest(HEADER + "\r\n" + ROWS[0] + "\n" + ROWS[1] + "\r"
                                            + ROWS[2]), "ok", None)
    add("manifest_no_final_newline", _manifest(MANIFEST.rstrip("\n")), "ok", None)
    add("toml_crlf", _toml(TOML.replace("\n", "\r\n")), "ok", None)
    add("toml_cr_only", _toml(TOML.replace("\n", "\r")), "refused", r"not valid TOML")

    # ---------------------------------------------------------------- NUL and control bytes
    add("manifest_nul_in_note", _manifest(MANIFEST.replace(",ok\n", ",o\x00k\n", 1)), "rows",
        r"control character U\+0000")
    add("manifest_nul_in_path", _manifest(MANIFEST.replace("T02_000.c3d", "T02\x00000.c3d")),
        "rows", r"field c3d.*control character U\+0000")
    add("manifest_nul_in_header", _manifest(MANIFEST.replace("test", "te\x00st", 1)),
        "refused", r"required column 'test' is missing")
    add("manifest_many_nuls", _manifest(MANIFEST.encode() + bytes(500)), "refused",
        r"not a text file")
    add("manifest_ctrl_z_at_end", _manifest(MANIFEST + "\x1a"), "rows",
        r"control character U\+001A")
    add("manifest_escape_in_id", _manifest(_rows("T02\x1b000" + good[7:], *ROWS[1:])),
        "rows", r"control character U\+001B")

    # ---------------------------------------------------------------- truncation, byte damage
    for k in range(24):
        at = k / 24
        add(f"manifest_truncated_{k:02d}", _manifest(_truncate(at)),
            "refused" if at < 0.2 else "any", None)
    for k in range(16):
        add(f"toml_truncated_{k:02d}", _toml(_truncate(k / 16)), "refused" if k < 10 else "any",
            None)
    damage = (0x00, 0xFF, 0x22, 0x2C, 0x0A, 0xE9, 0x0D, 0x80, 0x3B, 0x20)
    for k in range(30):
        add(f"manifest_byte_{k:02d}", _manifest(_mutate_bytes((k + 0.5) / 30,
                                                              damage[k % len(damage)])))
    for k in range(16):
        add(f"toml_byte_{k:02d}", _toml(_mutate_bytes((k + 0.5) / 16, damage[k % len(damage)])))

    # ---------------------------------------------------------------- columns
    cols = HEADER.split(",")

    def without(*names: str) -> str:
        keep = [i for i, c in enumerate(cols) if c not in names]
        lines = [HEADER, *ROWS]
        return "\n".join(",".join(ln.split(",")[i] for i in keep) for ln in lines) + "\n"

    def renamed(old: str, new: str) -> str:
        return MANIFEST.replace(old, new, 1)

    for c in ("trial_id", "test", "drop_height_m"):
        add(f"column_missing_{c}", _manifest(without(c)), "refused",
            rf"required column '{c}' is missing")
    add("column_missing_c3d", _manifest(without("c3d")), "refused",
        r"needs a 'c3d' column or 'plate_csv'")
    add("column_missing_two", _manifest(without("test", "drop_height_m")), "refused",
        r"2 problems: .*'test' is missing.*'drop_height_m' is missing")
    add("column_missing_all_but_note", _manifest(without("trial_id", "test", "drop_height_m",
                                                         "c3d")), "refused", r"4 problems")
    for c in ("test", "c3d", "note"):
        add(f"column_duplicated_{c}", _manifest(MANIFEST.replace(c, f"{c},{c}", 1)
                                                .replace(",T02,", ",T02,T02,") if c == "test"
                                                else renamed(HEADER, HEADER + f",{c}")),
            "refused", rf"'{c}' \(columns \d+, \d+\) appear twice")
    add("column_typo_drop_heigth_m", _manifest(renamed("drop_height_m", "drop_heigth_m")),
        "refused", r"'drop_height_m' is missing \(did you mean 'drop_heigth_m'\?\)")
    add("column_C3D_uppercase", _manifest(renamed(",c3d,", ",C3D,")), "refused",
        r"needs a 'c3d' column.*did you mean 'C3D'")
    add("column_Trial_ID", _manifest(renamed("trial_id", "Trial_ID")), "refused",
        r"'trial_id' is missing \(did you mean 'Trial_ID'\?\)")
    add("column_trial_space_id", _manifest(renamed("trial_id", "trial id")), "refused",
        r"did you mean 'trial id'")
    add("column_plate_rate_typo", _manifest(renamed("plate_rate_hz", "plate_rate")), "ok",
        r"column 'plate_rate': not a known column.*did you mean 'plate_rate_hz'")
    add("column_mocap_csv_spaces", _manifest(PAIR_MANIFEST.replace("mocap_csv", " mocap_csv ")),
        "ok", r"spaces around the name")
    add("column_mocap_typo", _manifest(PAIR_MANIFEST.replace("mocap_csv", "mocap_cvs")), "ok",
        r"did you mean 'mocap_csv'")
    add("column_cyrillic_i_in_trial_id", _manifest(renamed("trial_id", "trial_\u0456d")),
        "refused", r"did you mean 'trial_\u0456d'")
    add("column_zero_width_space", _manifest(renamed(",c3d,", ",c3d\u200b,")), "refused",
        r"needs a 'c3d' column")
    add("column_fullwidth_c3d", _manifest(renamed(",c3d,", ",\uff43\uff13\uff44,")), "refused",
        r"needs a 'c3d' column")
    add("column_trailing_empty_columns", _manifest("\n".join(ln + ",," for ln in
                                                             MANIFEST.splitlines()) + "\n"),
        "ok", r"column\(s\) 7-8 have no name")
    add("column_value_under_unnamed", _manifest(_rows(good + ",,surprise", *ROWS[1:],
                                                      header=HEADER + ",,")),
        "rows", r"'surprise' in column 8, which has no name")
    add("column_semicolons", _manifest(MANIFEST.replace(",", ";").replace("0.5", "0,5")),
        "refused", r"separated by ';'")
    add("column_tabs", _manifest(MANIFEST.replace(",", "\t")), "refused", r"separated by tabs")
    add("column_sep_hint_semicolon", _manifest("sep=;\n" + MANIFEST.replace(",", ";")),
        "refused", r"says the cells are separated by ';'")
    add("column_sep_hint_comma", _manifest("sep=,\n" + MANIFEST), "ok",
        r"separator hint 'sep=,' skipped")
    add("column_huge_name", _manifest(renamed("note", "n" * 1000)), "refused",
        r"is 1,000 characters long")

    # ---------------------------------------------------------------- bad values, every column
    bad_values = {
        "trial_id": ["", "a/b", "../up", "x" * 200, "T\u041e2_000", "T02 000", "-lead"],
        "test": ["", "T 02", "T02/..", "T\u200b02"],
        "drop_height_m": ["", "high", "-0.5", "0", "11", "nan", "inf", "-inf", "1e999",
                          '"0,5"', "\uff10.5", "1_0", "0x1", "0.5m"],
        "c3d": ["", "../outside.c3d", "/etc/passwd", "trials/missing.c3d", "trials",
                "trials\\T02_000.c3d", "TRIALS/t02_000.C3D", "trials/T02_000.c3d/",
                "trials/T02_000.c3d/x", "trials/T02\u200b_000.c3d", "x" * 5000],
        "plate_rate_hz": ["fast", "-1", "0", "inf", "1e400"],
    }
    for col, values in bad_values.items():
        for k, v in enumerate(values):
            add(f"value_{col}_{k:02d}", _manifest(_rows(_row(**{col: v}), *ROWS[1:])), "rows",
                None)
    add("value_note_huge", _manifest(_rows(_row(note="n" * 10_000), *ROWS[1:])), "rows",
        r"is 10,000 characters long")
    add("value_duplicate_id", _manifest(_rows(ROWS[0], ROWS[0], *ROWS[1:])), "rows",
        r"duplicate trial_id 'T02_000' \(first used on row 2\)")
    add("value_many_bad_cells", _manifest(_rows(_row(trial_id="a/b", test="", drop_height_m="x",
                                                     c3d="missing.c3d"), *ROWS[1:])),
        "rows", r"4 problems: (?=.*field trial_id: 'a/b' does not match)(?=.*field test: required)"
        r"(?=.*field drop_height_m: 'x' is not of type)(?=.*field c3d: file 'missing.c3d')")
    add("value_extra_cells", _manifest(_rows(good + ",surplus,more", *ROWS[1:])), "rows",
        r"row has 2 cell\(s\) more than the header")
    add("value_short_row", _manifest(_rows("T02_000,T02", *ROWS[1:])), "rows",
        r"required 'drop_height_m' is missing")
    add("value_both_file_kinds", _manifest(_rows(
        "B1,T02,0.5,trials/T02_000.c3d,trials/p1.csv",
        header="trial_id,test,drop_height_m,c3d,plate_csv")), "rows", r"give either c3d")
    add("value_spaces_around", _manifest(_rows(" T02_000 , T02 , 0.5 , trials/T02_000.c3d ,"
                                               " 1000 , ok ", *ROWS[1:])), "ok", None)
    add("value_nbsp_around", _manifest(_rows(_row(trial_id="\u00a0T02_000\u00a0"), *ROWS[1:])),
        "ok", None)
    add("value_rtl_override_in_note", _manifest(_rows(_row(note="ok\u202e"), *ROWS[1:])),
        "ok", None)

    # ---------------------------------------------------------------- quoting
    add("quote_unclosed", _manifest(_rows(_row(note='"never closed'), *ROWS[1:])), "refused",
        r"line 2: a quote .* is never closed")
    add("quote_text_after_closing", _manifest(_rows(_row(note='"a"b'), *ROWS[1:])), "refused",
        r"line 2: ',' expected after")
    add("quote_multiline_note", _manifest(_rows(_row(note='"two\nlines"'), *ROWS[1:])), "rows",
        r"holds a line break \(the row spans lines 2-3")
    add("quote_cell_with_comma", _manifest(_rows(_row(note='"a, b"'), *ROWS[1:])), "ok", None)
    add("quote_inch_mark", _manifest(_rows(_row(note='5" drop'), *ROWS[1:])), "ok", None)
    add("quote_field_over_csv_limit", _manifest(_rows(_row(note='"' + "x" * 200_000 + '"'),
                                                      *ROWS[1:])), "refused",
        r"a cell is longer than 131,072 characters")

    # ---------------------------------------------------------------- paths: trial files
    for kind, rx in (("dir", r"is a folder, not a file"),
                     ("fifo", r"is a named pipe \(FIFO\), not a file"),
                     ("loop", r"is a symbolic link loop"), ("loop2", r"symbolic link loop"),
                     ("dangling", r"symbolic link to 'does-not-exist', which does not exist"),
                     ("devzero", r"escapes the session folder"),
                     ("device", r"is a character device|is a named pipe"),
                     ("empty", r"is empty \(0 bytes\)")):
        add(f"trial_path_{kind}", _fs(_replace("trials/T02_000.c3d",
                                               kind=kind if kind != "empty" else "file")),
            "rows", rx)
    add("trial_path_unreadable", _fs(_replace("trials/T02_001.c3d", kind="unreadable")),
        "any", None)
    add("trial_path_fifo_in_pair", _pair_with_fifo, "rows", r"field mocap_csv.*named pipe")
    add("trial_path_symlink_outside", _fs(lambda r: (r / "trials" / "T02_000.c3d").unlink()
                                          or (r / "trials" / "T02_000.c3d").symlink_to(
                                              _template() / "trials" / "T02_001.c3d")),
        "rows", r"escapes the session folder")
    add("trial_path_symlink_inside", _fs(lambda r: (r / "trials" / "T02_000.c3d").unlink()
                                         or (r / "trials" / "T02_000.c3d").symlink_to(
                                             "T02_001.c3d")), "ok", None)
    add("trial_folder_is_loop", _fs(lambda r: shutil.rmtree(r / "trials")
                                    or (r / "trials").symlink_to("trials")), "rows",
        r"symbolic link loop")

    # ---------------------------------------------------------------- paths: session files
    for fname in ("manifest.csv", "session.toml"):
        stem = fname.split(".")[0]
        for kind, rx in (("dir", r"is a folder, not a file"),
                         ("fifo", r"is a named pipe \(FIFO\), not a file"),
                         ("loop", r"is a symbolic link loop"),
                         ("dangling", r"is a symbolic link to 'does-not-exist'"),
                         ("devzero", r"is a character device"),
                         ("device", r"is a character device|is a named pipe")):
            add(f"{stem}_is_{kind}", _fs(_replace(fname, kind=kind)), "refused",
                re_escape(fname) + r" " + rx)
        add(f"{stem}_missing", _fs(lambda r, f=fname: (r / f).unlink()), "refused",
            re_escape(fname) + r" not found")
        add(f"{stem}_unreadable", _fs(_replace(fname, kind="unreadable")), "any", None)
    add("both_files_broken", _fs(lambda r: (_replace("manifest.csv", kind="fifo")(r),
                                            _replace("session.toml", kind="dir")(r))),
        "refused", r"2 problems: .*session.toml is a folder.*manifest.csv is a named pipe")
    add("folder_is_a_file", _folder_is_a_file, "refused", r"not a session folder: it is a file")
    add("folder_missing", lambda t: t / "nowhere", "refused", r"session folder not found")
    add("folder_is_loop", _folder_special("loop"), "refused",
        r"session folder is a symbolic link loop")
    add("folder_is_fifo", _folder_special("fifo"), "refused",
        r"not a session folder: it is a named pipe")

    # ---------------------------------------------------------------- huge
    add("manifest_100mb_line", _big_manifest, "refused",
        r"manifest.csv is 104,857,\d+ bytes; a manifest.csv is at most")
    add("manifest_many_blank_rows", _manifest(MANIFEST + ",,,,,\n" * 5000), "ok",
        r"5000 blank row\(s\) skipped")
    add("toml_2mb", _toml(TOML + "\n# " + "x" * (2 << 20) + "\n"), "refused",
        r"session.toml is 2,09\d,\d+ bytes")
    add("toml_long_string", _toml(TOML.replace('name = "factory session"',
                                               'name = "' + "n" * 100_000 + '"')), "ok", None)
    add("toml_deep_nesting", _toml(TOML + "\n[mocap]\nsystem = " + "[" * 50_000 + "]" * 50_000
                                   + "\n"), "refused", r"nested too deeply|not of type")
    add("toml_5000_digit_integer", _toml(TOML.replace("mass_kg = 0.35",
                                                      "mass_kg = " + "9" * 5000)),
        "refused", r"not valid TOML: Exceeds the limit")

    # ---------------------------------------------------------------- session.toml values
    def tv(old: str, new: str) -> Callable[[Path], Path]:
        assert old in TOML, old
        return _toml(TOML.replace(old, new, 1))

    add("toml_invalid_syntax", _toml(TOML + "\n[plate\n"), "refused", r"not valid TOML")
    add("toml_duplicate_key", tv("mass_kg = 0.35", "mass_kg = 0.35\nmass_kg = 0.4"),
        "refused", r"not valid TOML")
    add("toml_three_bad_keys", tv("top_mass_kg = 15.0", "top_mass_kg = 15.0\nnatural_frequncy_hz"
                                  " = 1\nmodle = 'x'\n[dumy]\nmass_kg = 1"), "refused",
        r"3 problems: \(1\) field dumy: unknown table.*\(2\) field plate.modle: unknown key "
        r"'modle' \(did you mean 'model'\?\); \(3\) field plate.natural_frequncy_hz")
    add("toml_nan_mass", tv("mass_kg = 0.35", "mass_kg = nan"), "refused",
        r"field dummy.mass_kg: nan is not a finite number")
    add("toml_inf_frequency", tv("natural_frequency_hz = 370.0", "natural_frequency_hz = inf"),
        "refused", r"plate.natural_frequency_hz: inf is not a finite number")
    add("toml_neg_inf_surface", tv("top_mass_kg = 15.0", "top_mass_kg = 15.0\nsurface_z_m = -inf"),
        "refused", r"-inf is not a finite number")
    add("toml_nan_damping", tv("damping_ratio = 0.01", "damping_ratio = -nan"), "refused",
        r"plate.damping_ratio: nan is not a finite number")
    add("toml_huge_int_index", tv("top_mass_kg = 15.0", "top_mass_kg = 15.0\nindex = "
                                  "99999999999999999999999999"), "refused",
        r"plate.index: integer .* is out of range")
    add("toml_huge_int_mass", tv("mass_kg = 0.35", "mass_kg = " + "1" * 400), "refused",
        r"dummy.mass_kg: integer <integer of 400 digits> is out of range")
    add("toml_string_for_number", tv("mass_kg = 0.35", 'mass_kg = "light"'), "refused",
        r"'light' is not of type 'number'")
    add("toml_bool_for_number", tv("mass_kg = 0.35", "mass_kg = true"), "refused",
        r"True is not of type 'number'")
    add("toml_table_for_scalar", _toml(TOML.replace('model = "AMTI BP400600"\n', "")
                                       + '\n[plate.model]\nname = "x"\n'), "refused",
        r"plate.model: a table .* is not of type 'string'")
    add("toml_array_for_scalar", tv("mass_kg = 0.35", "mass_kg = [0.35]"), "refused",
        r"an array \[0.35\] is not of type 'number'")
    add("toml_date_for_string", _toml(TOML.replace('name = "factory session"',
                                                   'name = "x"\ndate = 2017-03-01')),
        "refused", r"session.date: datetime.date\(2017, 3, 1\) is not of type 'string'")
    add("toml_vertical_axis_bad", tv("top_mass_kg = 15.0", 'top_mass_kg = 15.0\n'
                                     'vertical_axis = "up"'), "refused",
        r"plate.vertical_axis: 'up' is not one of")
    add("toml_lab_vertical_axis_bad", _toml(TOML + '\n[lab]\nvertical_axis = "Y"\n'),
        "refused", r"lab.vertical_axis: 'Y' is not one of")
    add("toml_lab_vertical_axis_ok", _toml(TOML + '\n[lab]\nvertical_axis = "y"\nname = "L"\n'),
        "ok", None)
    add("toml_lab_unknown_key", _toml(TOML + '\n[lab]\nvertical = "y"\n'), "refused",
        r"lab.vertical: unknown key 'vertical' \(did you mean 'vertical_axis'\?\)")
    add("toml_missing_plate", _toml(TOML.split("[plate]")[0]), "refused",
        r"required 'plate' is missing")
    add("toml_missing_required_keys", tv("natural_frequency_hz = 370.0\ndamping_ratio = 0.01\n",
                                         ""), "refused",
        r"2 problems: .*damping_ratio.*natural_frequency_hz")
    add("toml_damping_too_big", tv("damping_ratio = 0.01", "damping_ratio = 1.5"), "refused",
        r"1.5 is greater than or equal to the maximum of 1")
    add("toml_negative_mass", tv("mass_kg = 0.35", "mass_kg = -1"), "refused",
        r"-1 is less than or equal to the minimum of 0")
    add("toml_unicode_key", tv("mass_kg = 0.35", "\"mass_kg\u200b\" = 0.35"), "refused",
        r"unknown key .*U\+200B")


def re_escape(text: str) -> str:
    """``re.escape`` (kept here so the case table reads as one list)."""
    return re.escape(text)


__all__ = ["Case", "EXPECT", "cases", "good_session", "snapshot", "run_isolated", "MANIFEST",
           "TOML", "HEADER", "ROWS", "PAIR_MANIFEST"]

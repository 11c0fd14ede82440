"""A native parser crash must not take a batch down (issue 12): pipeline.io.isolated.

Real crashes are provoked in the worker process: a SIGSEGV sent to itself, ``os.abort()``,
a NULL read through ctypes, and ezc3d's own segmentation fault on a factory C3D with one
damaged byte (default mode). Every one must come back as an ``InputError``
'reader_crashed' naming the file, and the next call must work. ezc3d's runaway
allocation on the real file with a bad parameter section (``ignore_bad_formatting=True``)
must come back as 'reader_out_of_memory'. An ingest of three trials whose middle file
crashes ezc3d archives the other two.

The fake readers below are module-level so that the worker can unpickle them by name
(the tests folder is on ``sys.path``, which the fork server inherits). ``_fake`` picks
its behaviour from the file name, so one worker serves many behaviours in turn.
"""

from __future__ import annotations

import ctypes
import faulthandler
import json
import os
import resource
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from numpy.testing import assert_array_equal

from c3d_factory import make_drop_c3d, make_session
from pipeline import config as cfgmod
from pipeline.config import IngestConfig
from pipeline.errors import ConfigError, InputError, PipelineError
from pipeline.io import archive as arc
from pipeline.io.isolated import IsolatedReader, read_isolated
from pipeline.io.readers import read_recording
from pipeline.io.recording import error_code, input_error
from pipeline.stages import ingest

REAL = Path(__file__).resolve().parents[2] / "shared" / "real_data"
BAD_PARAMETER_SECTION = REAL / "c3dorg_sample18_bad_parameter_section.c3d"
MIB = 1 << 20
BIG_N = 8 * MIB  # float64: 64 MiB, a thousand times a pipe buffer


# --------------------------------------------------------------------------- readers
def _fake(path, **kw):
    """A reader whose behaviour is the file name's stem (the file need not exist)."""
    what = Path(path).stem
    if what == "segv":
        os.kill(os.getpid(), signal.SIGSEGV)
    elif what == "abort":
        os.abort()
    elif what == "nullread":
        ctypes.string_at(0)
    elif what == "exit3":
        os._exit(3)
    elif what == "sleep":
        time.sleep(600)
    elif what == "hog50g":
        return len(bytearray(50 << 30))  # 50 GiB: a runaway allocation
    elif what == "lazy2g":
        return np.empty(2 << 30, dtype=np.uint8).nbytes  # 2 GiB of address space, untouched
    elif what == "inputerror":
        raise input_error("bad_units", "force unit 'lbf' not understood (expected N)",
                          file=path, trial="t7", field="ANALOG:UNITS")
    elif what == "valueerror":
        raise ValueError("a bug in the reader")
    elif what == "big":
        return np.arange(BIG_N, dtype=float)
    elif what == "unpicklable":
        return lambda: None
    elif what == "rlimit":
        return resource.getrlimit(resource.RLIMIT_AS)
    return {"path": path, "kw": kw, "pid": os.getpid()}


def _ezc3d_ignoring_bad_formatting(path, **kw):
    import ezc3d

    ezc3d.c3d(str(path), ignore_bad_formatting=True)
    return "read"


def _ezc3d_default(path, **kw):
    import ezc3d

    ezc3d.c3d(str(path))
    return "read"


@pytest.fixture(scope="module")
def reader():
    """One worker for the fake readers of this module (restarted by the tests that kill it)."""
    with IsolatedReader(target=_fake, timeout_s=20.0) as r:
        yield r


def _gone(pid: int) -> bool:
    """The process no longer runs (absent, or a zombie waiting to be reaped)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return True
    return "\nState:\tZ" in status


# --------------------------------------------------------------------------- crashes
@pytest.mark.parametrize("stem, how", [("segv", r"signal 11, SIGSEGV"),
                                        ("abort", r"signal 6, SIGABRT"),
                                        ("nullread", r"signal 11, SIGSEGV"),
                                        ("exit3", r"exit status 3")])
def test_a_crash_fails_the_call_and_the_next_call_works(reader, stem, how):
    pid = reader.read("ok.c3d")["pid"]
    with pytest.raises(InputError, match=rf"file {stem}\.c3d: reader crashed \({how}\) while "
                       r"parsing this file; the file is probably damaged") as ei:
        reader.read(f"{stem}.c3d", kind="c3d")
    assert error_code(ei.value) == "reader_crashed" and ei.value.file == f"{stem}.c3d"
    assert _gone(pid)
    after = reader.read("ok.c3d", kind="c3d")  # a fresh worker
    assert after["pid"] != pid and after["kw"] == {"kind": "c3d"}


def test_the_worker_is_reused_across_calls(reader):
    starts = reader.starts
    pids = {reader.read(f"trial{k}.c3d")["pid"] for k in range(20)}
    assert len(pids) == 1 and reader.starts == starts


@pytest.mark.skipif(not BAD_PARAMETER_SECTION.is_file(),
                    reason=f"real data not present: {BAD_PARAMETER_SECTION}")
def test_ezc3d_runaway_on_a_real_file_is_contained():
    """SOURCES.md: ezc3d takes the process down on this file when told to ignore bad
    formatting. Measured here it is a runaway allocation (uncapped: 7.4 GB resident after
    20 s and growing); under the worker's cap ezc3d's std::bad_alloc comes back at once
    as one failed call, and the worker serves the next file."""
    with IsolatedReader(target=_ezc3d_ignoring_bad_formatting) as r:
        t0 = time.monotonic()
        with pytest.raises(InputError, match=r"bad_parameter_section\.c3d: reader ran out of "
                           r"memory \(cap 4096 MiB\) while parsing this file; the file is "
                           r"probably damaged") as ei:
            r.read(BAD_PARAMETER_SECTION)
        assert time.monotonic() - t0 < 10.0
        assert error_code(ei.value) == "reader_out_of_memory"
        good = REAL / "c3dorg_sample28_type1_no_analog.c3d"
        assert r.read(good) == "read" and r.starts == 2


def _damaged(src: Path, dst: Path, pattern: bytes, k: int, value: int) -> Path:
    raw = bytearray(src.read_bytes())
    raw[raw.index(pattern) + k] = value
    dst.write_bytes(bytes(raw))
    return dst


def test_ezc3d_segfault_on_one_damaged_byte_is_contained(tmp_path):
    """Default mode: a factory C3D whose ANALOG:OFFSET is renamed 'GFFSET' (one byte)
    makes ezc3d itself dereference a missing parameter."""
    good = tmp_path / "good.c3d"
    make_drop_c3d(good)
    bad = _damaged(good, tmp_path / "gffset.c3d", b"\x06\x02OFFSET", 2, ord("G"))
    with IsolatedReader(target=_ezc3d_default) as r:
        assert r.read(good) == "read"
        with pytest.raises(InputError, match=r"gffset\.c3d: reader crashed \(signal 11, "
                           r"SIGSEGV\)"):
            r.read(bad)
        assert r.read(good) == "read"


# --------------------------------------------------------------------------- limits
def test_a_call_past_the_timeout_is_stopped_and_the_worker_restarted():
    with IsolatedReader(target=_fake, timeout_s=0.5) as r:
        pid = r.pid
        t0 = time.monotonic()
        with pytest.raises(InputError, match=r"file sleep\.c3d: reader did not finish within "
                           r"0\.5 s and was stopped; the file is probably damaged \(raise "
                           r"\[ingest\] read_timeout_s") as ei:
            r.read("sleep.c3d")
        elapsed = time.monotonic() - t0
        assert error_code(ei.value) == "reader_timeout"
        assert 0.5 <= elapsed < 5.0, elapsed
        assert _gone(pid)
        assert r.read("ok.c3d")["pid"] != pid


def test_the_memory_cap_turns_a_runaway_allocation_into_an_error(reader):
    with pytest.raises(InputError, match=r"file hog50g\.c3d: reader ran out of memory \(cap "
                       r"4096 MiB\) while parsing this file") as ei:
        reader.read("hog50g.c3d")
    assert error_code(ei.value) == "reader_out_of_memory"
    assert reader.read("rlimit.c3d")[0] == IngestConfig().read_memory_mb * MIB


def test_the_memory_cap_is_what_refuses_the_allocation():
    """2 GiB of untouched address space: refused under a 1 GiB cap, granted without one
    (so the refusal comes from the cap, not from the machine)."""
    with IsolatedReader(target=_fake, memory_mb=1024) as r:
        with pytest.raises(InputError, match=r"reader ran out of memory \(cap 1024 MiB\)"):
            r.read("lazy2g.c3d")
        assert isinstance(r.read("ok.c3d")["pid"], int) and r.starts == 2
    with IsolatedReader(target=_fake, memory_mb=None) as r:
        assert r.read("lazy2g.c3d") == 2 << 30
        assert r.read("rlimit.c3d")[0] == resource.RLIM_INFINITY


# --------------------------------------------------------------------------- results
def test_an_input_error_comes_back_unchanged(reader):
    with pytest.raises(InputError, match=r"^file inputerror\.c3d, trial t7, field "
                       r"ANALOG:UNITS: force unit 'lbf' not understood \(expected N\)$") as ei:
        reader.read("inputerror.c3d")
    e = ei.value
    assert type(e) is InputError and error_code(e) == "bad_units"
    assert (e.file, e.trial, e.field, e.detail) == ("inputerror.c3d", "t7", "ANALOG:UNITS",
                                                    "force unit 'lbf' not understood "
                                                    "(expected N)")


def test_another_exception_comes_back_with_the_workers_traceback(reader):
    pid = reader.pid
    with pytest.raises(ValueError, match=r"^a bug in the reader\nin the reader worker "
                       r"process:\nTraceback") as ei:
        reader.read("valueerror.c3d")
    assert str(ei.value) == "a bug in the reader"
    assert any("in the reader worker process" in n and "_fake" in n
               for n in ei.value.__notes__)
    assert reader.pid == pid  # an exception is an answer, not a crash


def test_a_result_larger_than_a_pipe_buffer_comes_back_whole(reader):
    got = reader.read("big.c3d")
    assert_array_equal(got, np.arange(BIG_N, dtype=float))  # exact: a byte copy


def test_a_result_that_cannot_be_pickled_is_reported(reader):
    with pytest.raises(RuntimeError, match=r"the reader's result could not be sent back "
                       r"from the worker process: .*lambda"):
        reader.read("unpicklable.c3d")


def test_a_recording_comes_back_as_read_in_process(tmp_path):
    """Plates, markers, info and per-plate errors survive the trip; the frozen arrays
    stay read-only and the mappings stay read-only views."""
    path = tmp_path / "two_plates.c3d"
    make_drop_c3d(path, second_plate=True, bad_plate2_channels=True)
    local = read_recording(path, kind="c3d")
    with IsolatedReader() as r:
        got = r.read(path, kind="c3d")
    assert type(got) is type(local) and got.format == local.format
    assert got.source == local.source and got.n_plates == local.n_plates == 2
    for ch in local.plates[0].data:
        assert_array_equal(got.plates[0][ch], local.plates[0][ch])  # exact: a byte copy
        assert not got.plates[0][ch].flags.writeable
    assert_array_equal(got.plates[0].time, local.plates[0].time)
    assert dict(got.plates[0].units) == dict(local.plates[0].units)
    for name in local.markers.data:
        assert_array_equal(got.markers[name], local.markers[name])
    assert json.dumps(dict(got.info), default=str, sort_keys=True) == \
        json.dumps(dict(local.info), default=str, sort_keys=True)
    with pytest.raises(TypeError):
        got.info["x"] = 1  # still a read-only mapping
    assert set(got.plate_errors) == set(local.plate_errors) == {1}
    e, e0 = got.plate_errors[1], local.plate_errors[1]
    assert (str(e), error_code(e)) == (str(e0), error_code(e0))
    with pytest.raises(InputError, match=r"plate 2"):
        got.plate(1)


def test_read_isolated_one_off(tmp_path):
    path = tmp_path / "t.c3d"
    truth = make_drop_c3d(path, noise_n=0.0)
    rec = read_isolated(path, kind="c3d")
    assert rec.plate(0)["Fz"].max() == pytest.approx(truth["fz"].max(), abs=1e-3)
    with pytest.raises(InputError, match=r"file .*absent\.c3d: file not found"):
        read_isolated(tmp_path / "absent.c3d")


# --------------------------------------------------------------------------- start, stop
def test_a_worker_that_cannot_start_is_a_clear_error(tmp_path, monkeypatch):
    with pytest.raises(PipelineError, match=r"could not start the reader worker process "
                       r"\(forkserver\): .*lambda"):
        IsolatedReader(target=lambda path, **kw: path).start()  # not picklable by name
    with pytest.raises(PipelineError, match=r"could not start the reader worker process: the "
                       r"memory cap of 1 MiB \(\[ingest\] read_memory_mb\) is below what the "
                       r"worker process itself takes \(\d+ MiB\) plus 64 MiB"):
        IsolatedReader(target=_fake, memory_mb=1).start()
    # a target the parent has imported but no worker can: its module file is gone
    (tmp_path / "only_here.py").write_text("def read(path, **kw):\n    return path\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    from only_here import read

    (tmp_path / "only_here.py").unlink()

    r = IsolatedReader(target=read)
    with pytest.raises(InputError, match=r"file x\.c3d: could not start the reader worker "
                       r"process: it died during start-up \(exit status 1\); its traceback "
                       r"is on stderr") as ei:
        r.read("x.c3d")
    assert error_code(ei.value) == "reader_unavailable"
    sys.modules.pop("only_here", None)


def test_bad_limits_are_config_errors():
    with pytest.raises(ConfigError, match=r"field ingest\.read_timeout_s: read_timeout_s must "
                       r"be a positive number of seconds, got 0"):
        IngestConfig(read_timeout_s=0)
    with pytest.raises(ConfigError, match=r"field ingest\.read_timeout_s: .*got inf"):
        IngestConfig(read_timeout_s=float("inf"))
    with pytest.raises(ConfigError, match=r"field ingest\.read_memory_mb: read_memory_mb must "
                       r"be a positive whole number of MiB, got -5"):
        cfgmod.from_dict({"ingest": {"read_memory_mb": -5}})
    with pytest.raises(ConfigError, match=r"field ingest\.read_memory_mb: expected an "
                       r"integer, got 1.5"):
        cfgmod.from_dict({"ingest": {"read_memory_mb": 1.5}})
    with pytest.raises(ConfigError, match=r"timeout must be a positive number of seconds, "
                       r"got -1"):
        IsolatedReader(timeout_s=-1)
    assert cfgmod.from_dict({"ingest": {"read_timeout_s": 5, "read_memory_mb": 2048}}).ingest \
        == IngestConfig(read_timeout_s=5.0, read_memory_mb=2048)


@pytest.fixture
def ctrl_c():
    """Python's Ctrl-C handler for the test: a shell starts a background job (``make test
    &``) with SIGINT ignored, and Python then keeps ignoring it."""
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, old)


def test_an_interrupted_call_kills_the_worker(ctrl_c):
    with IsolatedReader(target=_fake) as r:
        pid = r.pid
        main = threading.main_thread().ident
        threading.Timer(0.3, signal.pthread_kill, (main, signal.SIGINT)).start()
        t0 = time.monotonic()
        with pytest.raises(KeyboardInterrupt):
            r.read("sleep.c3d")
        assert time.monotonic() - t0 < 5.0
        assert r.pid is None and _gone(pid)
        assert r.read("ok.c3d")["pid"] != pid  # the reader is usable again


def test_a_worker_killed_while_idle_is_replaced_without_blaming_the_file(reader):
    pid = reader.read("ok.c3d")["pid"]
    os.kill(pid, signal.SIGKILL)
    for _ in range(100):
        if _gone(pid):
            break
        time.sleep(0.02)
    assert reader.read("next.c3d")["pid"] != pid


def _read_in_a_daemon(queue):
    r = IsolatedReader(target=_fake)
    got = r.read("ok.c3d")
    queue.put((r.in_process, got["pid"] == os.getpid(), r.starts))


def test_a_daemonic_process_reads_in_process():
    """multiprocessing forbids children of a daemonic process (a dask worker): the reader
    then reads in that process instead of failing."""
    import multiprocessing as mp

    ctx = mp.get_context("forkserver")
    queue = ctx.Queue()
    p = ctx.Process(target=_read_in_a_daemon, args=(queue,), daemon=True)
    p.start()
    try:
        assert queue.get(timeout=30) == (True, True, 0)
    finally:
        p.join(10)
    assert p.exitcode == 0


def test_no_worker_outlives_a_killed_parent(tmp_path):
    script = textwrap.dedent("""
        import sys, time
        from pipeline.io.isolated import IsolatedReader
        if __name__ == "__main__":
            r = IsolatedReader()
            r.start()
            print(r.pid, flush=True)
            time.sleep(600)
    """)
    (tmp_path / "parent.py").write_text(script)
    parent = subprocess.Popen([sys.executable, str(tmp_path / "parent.py")],
                              stdout=subprocess.PIPE, text=True)
    try:
        pid = int(parent.stdout.readline())
        assert not _gone(pid)
    finally:
        parent.kill()
        parent.wait(10)
    deadline = time.monotonic() + 10
    while not _gone(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _gone(pid), f"worker {pid} outlived its parent"


# --------------------------------------------------------------------------- ingest
# Byte damages of a factory C3D on which ezc3d (default mode) crashes, hangs or runs away
# with memory, in order of preference. The C3D reader's own pre-checks
# (pipeline.io.c3d_layout) learnt to refuse the crashes found so far (a renamed
# ANALOG:OFFSET or SCALE, a scalar with 249 dimensions): what still gets through to ezc3d
# is an absurd ROTATION:RATIO (ezc3d's own extension group), on which it allocates without
# bound (40 s and then std::bad_alloc in-process, here). The test uses the first damage
# that still takes the reader down.
DAMAGES = [
    (b"\x06\x02OFFSET", 2, ord("G")),   # ANALOG:OFFSET renamed GFFSET: SIGSEGV
    (b"\x05\x02SCALE", 3, ord("X")),    # ANALOG:SCALE renamed SXALE: SIGSEGV
    (b"\x04\x03TYPE", 9, 249),          # FORCE_PLATFORM:TYPE with 249 dimensions: SIGSEGV
    (b"\x05\x04RATIO", 12, 167),        # ROTATION:RATIO 42752: a runaway allocation
]
HANG_S = 8
CAP = 4096 * 2 ** 20  # the worker's default memory cap, bytes


def _fate_in_process(path: Path) -> str | None:
    """Oracle independent of pipeline.io.isolated: read in a fresh interpreter under the
    same memory cap (a fork of this test process would inherit its address space, which
    may already exceed the cap) and see whether it dies ('crash'), never ends ('hang'),
    runs out of memory ('oom') or returns (None)."""
    code = textwrap.dedent(f"""\
        import faulthandler, os, resource
        faulthandler.disable()  # the expected crash needs no stack dump
        resource.setrlimit(resource.RLIMIT_AS, ({CAP}, {CAP}))
        from pipeline.io.readers import read_recording
        try:
            read_recording({str(path)!r}, kind="c3d")
        except MemoryError:
            os._exit(3)
        except BaseException:
            pass
        os._exit(0)
    """)
    try:
        res = subprocess.run([sys.executable, "-c", code], capture_output=True,
                             timeout=HANG_S + 20)
    except subprocess.TimeoutExpired:
        return "hang"
    if res.returncode < 0:
        return "crash"
    return "oom" if res.returncode == 3 else None


@pytest.fixture(scope="module")
def crash_session(tmp_path_factory):
    """Three trials; the middle one's C3D makes ezc3d crash or hang in the C3D reader.
    Returns (session folder, expected failure code, expected reason tail)."""
    root = make_session(tmp_path_factory.mktemp("crash") / "session")
    middle = root / "trials" / "T02_001.c3d"
    src = middle.with_suffix(".orig")
    middle.rename(src)
    for pattern, k, value in [d[:3] for d in DAMAGES]:
        _damaged(src, middle, pattern, k, value)
        fate = _fate_in_process(middle)
        if fate is not None:
            src.unlink()
            return root, *{"crash": ("reader_crashed", "reader crashed (signal 11, SIGSEGV)"),
                           "hang": ("reader_timeout", "reader did not finish within 30 s"),
                           "oom": ("reader_out_of_memory", "reader ran out of memory (cap "
                                   "4096 MiB)")}[fate]
    pytest.fail(f"none of the damages {DAMAGES} crashes or hangs the C3D reader any more: "
                "add one that does (the worker tests above still cover the containment)")


# longer than HANG_S, so a runaway the oracle saw end in MemoryError ends so here too,
# even on a loaded machine
CFG_E2E = IngestConfig(read_timeout_s=30.0)


def test_ingest_archives_the_good_trials_around_a_reader_crash(crash_session, tmp_path):
    out = tmp_path / "a.h5"
    root, code, why = crash_session
    s = ingest.run(root, out=out, config=CFG_E2E)
    assert (s["rows"], s["read"], s["failed"]) == (3, 2, 1), s
    assert s["failed_by_reason"] == {code: 1}
    (fail,) = s["failures"]
    assert fail["trial"] == "T02_001" and fail["code"] == code
    assert fail["reason"].startswith(f"file trials/T02_001.c3d, trial T02_001: {why}")
    with h5py.File(out, "r") as f:
        assert arc.trial_ids(f, status="read") == ["T02_000", "T02_002"]
        assert f["trials/T02_001"].attrs["status"] == "failed"
        assert f["trials/T02_001"].attrs["reason"] == fail["reason"]
        assert arc.read_trial(f, "T02_002").plate["Fz"].max() == pytest.approx(270.0, abs=1.0)
    assert f"1 x {code}" in ingest.text(s)


def test_cli_ingest_exits_0_with_the_crash_recorded(crash_session, tmp_path):
    """The real command in its own process: before isolation this ended with exit -11."""
    root, code, _ = crash_session
    exe = Path(sys.executable).with_name("pipeline")
    cfg = tmp_path / "cfg.toml"
    cfg.write_text("[ingest]\nread_timeout_s = 30.0\n")
    res = subprocess.run([str(exe), "ingest", str(root), "--out", str(tmp_path / "a.h5"),
                          "--config", str(cfg), "--json"], capture_output=True, text=True,
                         timeout=120, env={**os.environ, "PIPELINE_PROGRESS": "0"})
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert (doc["read"], doc["failed"], doc["failed_by_reason"]) == (2, 1, {code: 1})
    assert "Traceback" not in res.stderr


def test_ingest_passes_its_limits_to_the_worker(crash_session, tmp_path):
    """The [ingest] limits reach the worker: a cap too small to start one stops the
    batch before any archive is written, with the message naming the option."""
    out = tmp_path / "a.h5"
    with pytest.raises(PipelineError, match=r"could not start the reader worker process: the "
                       r"memory cap of 1 MiB \(\[ingest\] read_memory_mb\) is below"):
        ingest.run(crash_session[0], out=out, config=IngestConfig(read_memory_mb=1))
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_a_script_without_a_main_guard_can_ingest(tmp_path):
    """The worker does not re-run the caller's script: a plain top-level script works."""
    root = make_session(tmp_path / "session")
    script = tmp_path / "plain.py"
    script.write_text(textwrap.dedent(f"""\
        from pipeline.stages import ingest
        s = ingest.run({str(root)!r}, out={str(tmp_path / 'a.h5')!r})
        print("READ", s["read"])
    """))
    res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                         timeout=120, env={**os.environ, "PIPELINE_PROGRESS": "0"})
    assert res.returncode == 0, res.stderr
    assert res.stdout.count("READ 3") == 1  # printed once: the script ran once

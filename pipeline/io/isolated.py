"""Run a reader in a separate worker process, so that a native crash fails one file only.

ezc3d (C++) can crash the process (segmentation fault, abort), loop or allocate without
bound on a damaged C3D file. :class:`IsolatedReader` runs
:func:`pipeline.io.readers.read_recording` in a long-lived worker process and returns the
:class:`~pipeline.io.recording.Recording` it made (pickled back through a pipe). When the
worker dies, runs out of its time or memory, the call raises an
:class:`~pipeline.errors.InputError` naming the file, with a ``code`` ingest counts:

``reader_crashed``
    The worker was killed by a signal (SIGSEGV, SIGABRT, ...) or exited while parsing.
``reader_timeout``
    The call did not return within ``timeout_s``; the worker is killed.
``reader_out_of_memory``
    The reader raised ``MemoryError`` (or a C++ ``std::bad_alloc``, which ezc3d's bindings
    raise as RuntimeError) under the worker's address-space cap (``memory_mb``,
    ``RLIMIT_AS``), so a runaway allocation never reaches the machine.
``reader_unavailable``
    No worker could be (re)started for this file.

After any of these the next call starts a fresh worker; otherwise one worker serves every
call (the process is started once, not once per file). An ``InputError`` the reader
raises comes back unchanged (its ``code``, ``file``, ``trial``, ``field``); any other
exception comes back as the same type, with the worker's traceback as a note.

Workers are started with the ``forkserver`` method: the fork server imports the readers
once, and each worker (also a restart after a crash) is a fork of that clean process
(measured: ~5-20 ms per start against ~100-200 ms for ``spawn``, which is also
accepted). Plain ``fork`` is not used: it would copy the parent's threads, locks and
numba state. A worker ignores SIGINT (the parent decides), is killed when a call is
interrupted, when the reader is closed, and, on Linux, by the kernel when its parent dies
(``PR_SET_PDEATHSIG``; with the fork server as parent, which exits with the client), so
none is left behind.

A daemonic process (a dask worker) may not have children: there the reader runs the
target in its own process (``in_process`` is True), without these protections.
"""

from __future__ import annotations

import copyreg
import ctypes
import io
import math
import multiprocessing as mp
import os
import pickle
import resource
import signal
import sys
import time
import traceback
from contextlib import contextmanager
from multiprocessing.connection import Connection, wait
from types import MappingProxyType, TracebackType
from typing import Any, Callable, Iterator

import numpy as np

from ..config import IngestConfig
from ..errors import ConfigError, InputError, PipelineError
from .readers import read_recording
from .recording import Recording, input_error

DEFAULT_TIMEOUT_S = IngestConfig().read_timeout_s
DEFAULT_MEMORY_MB = IngestConfig().read_memory_mb
#: Longest wait for a new worker to report ready, in s (a fork takes ~10 ms, a spawn ~0.2 s).
START_TIMEOUT_S = 60.0
_MB = 1 << 20
#: The memory cap must leave at least this much above the worker's own footprint, in MiB.
_HEADROOM_MB = 64
_PR_SET_PDEATHSIG = 1  # linux/prctl.h


# --------------------------------------------------------------------------- pickling
def _readonly_array(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def _reduce_array(a: np.ndarray) -> Any:
    # a frozen TimeSeries holds read-only arrays; plain pickling would thaw them
    if a.flags.writeable:
        return a.__reduce_ex__(pickle.HIGHEST_PROTOCOL)
    return _readonly_array, (np.array(a),)


def _mappingproxy(d: dict) -> MappingProxyType:
    return MappingProxyType(d)


def _reduce_mappingproxy(m: MappingProxyType) -> Any:
    return _mappingproxy, (dict(m),)  # the type itself is not picklable by name


_DISPATCH = copyreg.dispatch_table.copy()
_DISPATCH[MappingProxyType] = _reduce_mappingproxy
_DISPATCH[np.ndarray] = _reduce_array


def _dumps(obj: Any) -> memoryview:
    """Pickle ``obj`` keeping what the frozen record types hold: mapping proxies (which
    plain pickle refuses) and read-only arrays (which it would make writeable)."""
    buf = io.BytesIO()
    p = pickle.Pickler(buf, protocol=pickle.HIGHEST_PROTOCOL)
    p.dispatch_table = _DISPATCH
    p.dump(obj)
    return buf.getbuffer()  # no copy of a large result


# --------------------------------------------------------------------------- the worker
def _die_with_parent() -> None:
    """Ask the kernel to SIGKILL this process when its parent dies (Linux only)."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)


def _address_space() -> int | None:
    """This process's virtual memory size in bytes (None where /proc is absent)."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return None


def _cap_memory(limit_bytes: int) -> str | None:
    """Cap the address space (RLIMIT_AS); the reason it cannot be done, else None."""
    used = _address_space()
    if used is not None and limit_bytes < used + _HEADROOM_MB * _MB:
        return (f"the memory cap of {limit_bytes // _MB} MiB ([ingest] read_memory_mb) is "
                f"below what the worker process itself takes ({used // _MB} MiB) plus "
                f"{_HEADROOM_MB} MiB to read with")
    _soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    if hard != resource.RLIM_INFINITY:
        limit_bytes = min(limit_bytes, hard)
    resource.setrlimit(resource.RLIMIT_AS, (limit_bytes, hard))
    return None


def _portable(exc: BaseException) -> BaseException:
    """``exc`` if it survives a pickle round trip, else a RuntimeError carrying its text."""
    try:
        pickle.loads(_dumps(exc))
        return exc
    except Exception:  # any failure to pickle: send the text instead (worker must answer)
        return RuntimeError(f"{type(exc).__name__}: {exc}")


def _is_bad_alloc(exc: BaseException) -> bool:
    """A C++ ``std::bad_alloc`` as SWIG bindings (ezc3d) raise it: a RuntimeError."""
    return type(exc) is RuntimeError and "std::bad_alloc" in str(exc)


def _serve(conn: Connection, target: Callable[..., Any], memory_bytes: int | None) -> None:
    """Worker main loop: answer each ``(seq, path, kwargs)`` with ``target(path, **kwargs)``.

    Replies are ``('ok', seq, result)``, ``('error', seq, exception, traceback text)`` or
    ``('oom', seq, None)``. Every exception of the reader is sent back rather than ending
    the worker; only a native crash (or ``os._exit``) ends it. EOF on the pipe stops it.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the group: parent decides
    _die_with_parent()
    # a deliberate crash of the parser must not leave core files in the working directory
    resource.setrlimit(resource.RLIMIT_CORE, (0, resource.getrlimit(resource.RLIMIT_CORE)[1]))
    refused = _cap_memory(memory_bytes) if memory_bytes else None
    if refused:
        conn.send_bytes(_dumps(("refused", os.getpid(), refused)))
        return
    conn.send_bytes(_dumps(("ready", os.getpid(), None)))
    while True:
        try:
            seq, path, kwargs = pickle.loads(conn.recv_bytes())
        except EOFError:  # the parent closed the pipe (or died)
            return
        reply: tuple[Any, ...]
        try:
            reply = ("ok", seq, target(path, **kwargs))
        except MemoryError:
            reply = ("oom", seq, None)
        except Exception as exc:  # every reader error goes back to the parent, raised there
            reply = ("oom", seq, None) if _is_bad_alloc(exc) else \
                ("error", seq, _portable(exc), traceback.format_exc())
        try:
            data = _dumps(reply)
        except MemoryError:
            data = _dumps(("oom", seq, None))
        except Exception as exc:  # a result that cannot be pickled is a bug: say so
            data = _dumps(("error", seq, RuntimeError(
                f"the reader's result could not be sent back from the worker process: "
                f"{type(exc).__name__}: {exc}"), ""))
        del reply
        conn.send_bytes(data)


# --------------------------------------------------------------------------- the parent
def _signal_text(exitcode: int | None) -> str:
    if exitcode is None:
        return "no exit status"
    if exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = "unknown signal"
        return f"signal {-exitcode}, {name}"
    return f"exit status {exitcode}"


@contextmanager
def _main_module_hidden() -> Iterator[None]:
    """Start a process without making it re-run the caller's script.

    A "forkserver" or "spawn" child imports the parent's ``__main__`` from its path, so a
    plain script that calls ``ingest.run`` at top level (no ``if __name__ ==
    "__main__"`` guard) would run again in the worker and fail. The worker needs nothing
    from ``__main__`` (its target is importable by module name), so the path is hidden
    while the process starts.
    """
    main = sys.modules.get("__main__")
    saved = {k: getattr(main, k) for k in ("__file__", "__spec__") if hasattr(main, k)}
    try:
        for k in saved:
            if k == "__file__":
                delattr(main, k)
            else:
                setattr(main, k, None)
        yield
    finally:
        for k, v in saved.items():
            setattr(main, k, v)


class IsolatedReader:
    """Read files in a worker process that is restarted when it dies.

    Use as a context manager (the worker is started on entry and stopped on exit)::

        with IsolatedReader(timeout_s=60, memory_mb=4096) as reader:
            rec = reader.read("trial.c3d", kind="c3d")

    Parameters
    ----------
    timeout_s : float
        Longest time one call may take, in s; past it the worker is killed and the call
        raises ``reader_timeout``.
    memory_mb : int or None
        Address-space cap of the worker (``RLIMIT_AS``), in MiB (2**20 bytes); None: no
        cap. It counts virtual memory (the interpreter, numpy and the libraries take a
        few hundred MiB of it), so keep it well above the largest file's decoded size.
    target : callable
        What the worker calls as ``target(path, **kwargs)``; it must be picklable by
        reference (a module-level function importable in the worker). Default
        :func:`pipeline.io.readers.read_recording`. Tests pass readers that crash.
    start_method : {'forkserver', 'spawn'}
        How workers are started (see the module docstring).

    Attributes
    ----------
    starts : int
        Worker processes started so far (1 + restarts).
    in_process : bool
        True when this process is daemonic and cannot have a worker: reads then run
        here, unprotected.

    Raises
    ------
    ConfigError
        If ``timeout_s`` or ``memory_mb`` is not positive, or ``start_method`` unknown.
    """

    def __init__(self, *, timeout_s: float = DEFAULT_TIMEOUT_S,
                 memory_mb: int | None = DEFAULT_MEMORY_MB,
                 target: Callable[..., Any] = read_recording,
                 start_method: str = "forkserver"):
        if not (isinstance(timeout_s, (int, float)) and math.isfinite(timeout_s)
                and timeout_s > 0):
            raise ConfigError(f"timeout must be a positive number of seconds, got "
                              f"{timeout_s!r}", field="ingest.read_timeout_s")
        if memory_mb is not None and not (isinstance(memory_mb, int) and memory_mb > 0):
            raise ConfigError(f"memory cap must be a positive number of MiB, got "
                              f"{memory_mb!r}", field="ingest.read_memory_mb")
        if start_method not in ("forkserver", "spawn"):
            raise ConfigError(f"start_method must be 'forkserver' or 'spawn', got "
                              f"{start_method!r}", field="start_method")
        self.timeout_s = float(timeout_s)
        self.memory_mb = memory_mb
        self.target = target
        self.start_method = start_method
        self._ctx = mp.get_context(start_method)
        if start_method == "forkserver":
            # imported once in the fork server, not in every worker. (multiprocessing
            # still re-imports a script's main module in each worker, as for spawn: ~20 ms
            # for the `pipeline` command.)
            self._ctx.set_forkserver_preload([__name__, "ezc3d"])
        self._proc: Any = None
        self._conn: Connection | None = None
        self._seq = 0
        self.starts = 0
        self.in_process = False

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> "IsolatedReader":
        self.start()
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    @property
    def pid(self) -> int | None:
        """Process id of the running worker (None if none is running)."""
        return None if self._proc is None else self._proc.pid

    def start(self) -> None:
        """Start the worker if none is running, and wait until it is ready.

        Raises
        ------
        PipelineError
            If the worker cannot be started or dies before it is ready (the message
            says why, and points at ``read_memory_mb`` for a cap too small to start).
        """
        if self._proc is not None or self.in_process:
            return
        if mp.current_process().daemon:
            # multiprocessing forbids children of a daemonic process (a dask worker's)
            self.in_process = True
            return
        mem = None if self.memory_mb is None else self.memory_mb * _MB
        parent, child = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(target=_serve, args=(child, self.target, mem), daemon=True,
                                 name="pipeline-reader")
        try:
            with _main_module_hidden():
                proc.start()
        except (OSError, EOFError, RuntimeError, pickle.PicklingError, TypeError,
                AttributeError) as exc:
            parent.close()
            child.close()
            raise PipelineError(f"could not start the reader worker process "
                                f"({self.start_method}): {type(exc).__name__}: "
                                f"{exc}") from None
        child.close()
        self._proc, self._conn = proc, parent
        self.starts += 1
        msg = None
        try:
            ready = wait([parent, proc.sentinel], timeout=START_TIMEOUT_S)
            if parent in ready:
                msg = pickle.loads(parent.recv_bytes())
        except (EOFError, OSError):  # it died before a word (EOF may beat its exit status)
            ready = [parent]
        except BaseException:
            self._kill()
            raise
        if msg is not None and msg[0] == "ready":
            return
        code = self._kill(grace_s=2.0 if ready else 0.0)
        if msg is not None and msg[0] == "refused":
            raise PipelineError(f"could not start the reader worker process: {msg[2]}")
        if not ready:
            raise PipelineError(f"could not start the reader worker process: it did not "
                                f"report ready within {START_TIMEOUT_S:g} s")
        if code is not None and code > 0:  # a Python error: multiprocessing printed it
            hint = "; its traceback is on stderr"
        elif self.memory_mb is not None:
            hint = (f"; is the memory cap ([ingest] read_memory_mb = {self.memory_mb}) too "
                    "small for the worker itself?")
        else:
            hint = ""
        raise PipelineError(f"could not start the reader worker process: it died during "
                            f"start-up ({_signal_text(code)}){hint}")

    def close(self) -> None:
        """Stop the worker (EOF on its pipe; killed if it does not exit within 2 s)."""
        if self._proc is None:
            return
        proc, conn = self._proc, self._conn
        self._proc, self._conn = None, None
        if conn is not None:
            conn.close()
        proc.join(2.0)
        if proc.exitcode is None:
            proc.kill()
            proc.join(5.0)
        if proc.exitcode is not None:
            proc.close()

    def _kill(self, grace_s: float = 0.0) -> int | None:
        """Kill the worker (after ``grace_s`` s to exit by itself); its exit code (None if
        it could not be reaped)."""
        proc, conn = self._proc, self._conn
        self._proc, self._conn = None, None
        if conn is not None:
            conn.close()
        if proc is None:
            return None
        if grace_s > 0:
            proc.join(grace_s)  # a dying worker's pipe closes before its exit status shows
        if proc.exitcode is None:
            proc.kill()
        proc.join(5.0)
        code = proc.exitcode
        if code is not None:
            proc.close()
        return code

    # ------------------------------------------------------------------ reading
    def read(self, path: str | os.PathLike, /, *, kind: str | None = None,
             **kwargs: Any) -> Recording:
        """``read_recording(path, kind=kind, **kwargs)`` (or ``target``) in the worker.

        Parameters
        ----------
        path : path-like
            The file (never written).
        kind : str, optional
            Reader name passed on (see :func:`pipeline.io.readers.read_recording`).
        **kwargs
            Passed on to the reader (must be picklable).

        Returns
        -------
        Recording
            What the reader returned, rebuilt in this process.

        Raises
        ------
        InputError
            What the reader raised, unchanged; or, naming the file, ``reader_crashed``
            (the worker died: signal or exit status named), ``reader_timeout`` (longer
            than ``timeout_s``), ``reader_out_of_memory`` (MemoryError under the cap),
            ``reader_unavailable`` (no worker could be started).
        Exception
            Any other exception the reader raised (same type, message and a note with
            the worker's traceback).
        """
        file = str(path)
        for attempt in range(2):
            try:
                self.start()
            except PipelineError as exc:
                raise input_error("reader_unavailable", exc.detail, file=file) from None
            if self.in_process:
                return self.target(file, kind=kind, **kwargs)
            assert self._proc is not None and self._conn is not None
            self._seq += 1
            seq, conn, proc = self._seq, self._conn, self._proc
            try:
                if proc.exitcode is not None:  # died while idle
                    raise BrokenPipeError
                conn.send_bytes(_dumps((seq, file, {"kind": kind, **kwargs})))
                break
            except OSError:
                # the worker died while idle (killed from outside): not this file's
                # fault, so start another and send once more
                self._kill()
                if attempt:
                    raise input_error("reader_unavailable", "the reader worker process "
                                      "died before it could be sent this file",
                                      file=file) from None
        try:
            reply = self._wait(seq, conn, proc)
        except BaseException:
            # interrupted (Ctrl-C, SystemExit): the worker's state is unknown, so it must
            # not answer a later call
            self._kill()
            raise
        if reply is None:  # the worker is gone
            code = self._kill(grace_s=2.0)
            raise input_error("reader_crashed", self._crash_text(code), file=file)
        if reply == "timeout":
            self._kill()
            raise input_error("reader_timeout", f"reader did not finish within "
                              f"{self.timeout_s:g} s and was stopped; the file is probably "
                              "damaged (raise [ingest] read_timeout_s if it is only very "
                              "large)", file=file)
        status, _, value, *rest = reply
        if status == "ok":
            return value
        if status == "oom":
            self._kill()  # its heap may be left fragmented: start afresh
            raise input_error("reader_out_of_memory", f"reader ran out of memory (cap "
                              f"{self.memory_mb} MiB) while parsing this file; the file is "
                              "probably damaged (raise [ingest] read_memory_mb if it is "
                              "only very large)", file=file)
        if not isinstance(value, InputError) and rest and rest[0]:
            value.add_note("in the reader worker process:\n" + rest[0].rstrip())
        raise value

    def _wait(self, seq: int, conn: Connection, proc: Any) -> Any:
        """The worker's reply to call ``seq``; None if it died, 'timeout' past the limit."""
        deadline = time.monotonic() + self.timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return "timeout"
            ready = wait([conn, proc.sentinel], timeout=left)
            if not ready:
                return "timeout"
            if conn in ready:
                try:
                    reply = pickle.loads(conn.recv_bytes())
                except (EOFError, OSError):  # closed: the worker died (maybe mid-send)
                    return None
                if reply[1] == seq:
                    return reply
                continue  # a stale reply cannot occur (interrupted calls kill), but skip it
            return None  # the sentinel fired with nothing to read: the worker died

    def _crash_text(self, exitcode: int | None) -> str:
        how = _signal_text(exitcode)
        msg = f"reader crashed ({how}) while parsing this file; the file is probably damaged"
        if exitcode == -signal.SIGABRT and self.memory_mb is not None:
            msg += (f" (an abort can also be a native allocation refused under the worker's "
                    f"memory cap of {self.memory_mb} MiB)")
        elif exitcode == -signal.SIGKILL:
            msg += (" (or it was killed from outside, e.g. by the system's out-of-memory "
                    "killer)")
        return msg


def read_isolated(path: str | os.PathLike, /, *, timeout_s: float = DEFAULT_TIMEOUT_S,
                  memory_mb: int | None = DEFAULT_MEMORY_MB, **kwargs: Any) -> Recording:
    """One read in a worker started for it (see :meth:`IsolatedReader.read`).

    For many files open one :class:`IsolatedReader` instead: starting a worker costs
    far more than a call through a running one.

    Raises
    ------
    InputError
        As :meth:`IsolatedReader.read`.
    """
    reader = IsolatedReader(timeout_s=timeout_s, memory_mb=memory_mb)
    try:
        return reader.read(path, **kwargs)
    finally:
        reader.close()


__all__ = ["IsolatedReader", "read_isolated", "DEFAULT_TIMEOUT_S", "DEFAULT_MEMORY_MB"]

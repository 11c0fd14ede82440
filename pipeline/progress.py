"""Progress on stderr, so that ``--json`` output on stdout stays one clean document.

Two ways in, one display:

* ``progress(items, label=..., length=...)`` wraps an iterable (ingest, screen, peaks...);
* ``task(label, total)`` opens a :class:`Task` for work that is not a loop over items.
  Its :meth:`Task.update` has the signature ``(done, total)``, so a stage hands it to a
  numerical function (``model/`` and ``dsp/`` take a plain ``on_progress(done, total)``
  callable and never import this module)::

      with progress.task("identify linear", 16, unit="chunks") as t:
          identify_problem(..., on_progress=t.update)

What is shown (on stderr):

* a terminal: one line redrawn in place, ``label [#####.....] 8/16 chunks 50 %  12 s
  elapsed, ETA 12 s``, at most :data:`REDRAW_S` apart;
* anything else (a log file, ``make run > log 2>&1``): one plain line each time another
  tenth of the work is done, and a last line when it ends::

      identify linear: 8/16 chunks (50 %), 12 s elapsed, ETA 12 s
      identify linear: 16/16 chunks (100 %), done in 24 s

Nothing is shown with ``PIPELINE_PROGRESS=0``, in a worker process (a process pool or a
dask worker: only the process that started the work reports it), or for a task opened
while another is showing (e.g. the stages inside one diagnose-check session): the outer
task's count is what a person follows.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import sys
import time
from typing import Callable, Iterable, Iterator, TextIO, TypeVar

T = TypeVar("T")

#: Set to "0" to silence every progress display.
ENV = "PIPELINE_PROGRESS"
#: Fewest seconds between two redraws of a terminal line.
REDRAW_S = 0.1
#: A plain (non-terminal) line is printed each time this fraction more is done.
STEP = 0.1
#: Without a known total, a plain line at most this often, s.
PLAIN_EVERY_S = 10.0
BAR_WIDTH = 24

#: What a numerical function is handed: ``on_progress(done, total)`` (counts of its own
#: units of work; ``total`` may grow when the function finds more work).
ProgressCallback = Callable[[int, int], None]

_showing: list["Task"] = []  # tasks that display, outermost first


def enabled() -> bool:
    """True unless ``PIPELINE_PROGRESS=0`` or this is a worker process."""
    if os.environ.get(ENV, "1") == "0":
        return False
    return multiprocessing.parent_process() is None


def duration(seconds: float, /) -> str:
    """A duration for people: ``'4.2 s'``, ``'37 s'``, ``'2 min 05 s'``, ``'1 h 02 min'``."""
    if not math.isfinite(seconds):
        return "?"
    s = max(0.0, float(seconds))
    if s < 10:
        return f"{s:.1f} s"
    if s < 60:
        return f"{s:.0f} s"
    if s < 3600:
        m, r = divmod(int(round(s)), 60)
        return f"{m} min {r:02d} s"
    h, r = divmod(int(round(s)) // 60, 60)
    return f"{h} h {r:02d} min"


class Task:
    """One unit of progress: a label, a count of units done out of a total, an ETA.

    Parameters
    ----------
    label : str
        What is running (``"identify linear: grid"``).
    total : int, optional
        Units in all (None: unknown; shown as a count without ETA).
    unit : str, keyword-only
        Name of the units (``"chunks"``, ``"trials"``), shown after the count.
    stream : text file, keyword-only
        Where to write (default ``sys.stderr`` at the time of each write).
    tty : bool, keyword-only
        Force the terminal (True) or the plain-line (False) display; default: whether
        the stream is a terminal.
    clock : callable, keyword-only
        Seconds (monotonic); replaceable in tests.
    show : bool, keyword-only
        Force showing (True) or hiding (False); default :func:`enabled` and no other
        task showing.

    Notes
    -----
    A task counts whether or not it is shown, so it can always be handed on as a callback.
    Use it as a context manager (``with task(...) as t:``) or call :meth:`close`.
    """

    def __init__(self, label: str, total: int | None = None, /, *, unit: str = "",
                 stream: TextIO | None = None, tty: bool | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 show: bool | None = None) -> None:
        self.label = label
        self.total = None if total is None else max(int(total), 0)
        self.unit = unit
        self.done = 0
        self._stream = stream
        self._clock = clock
        self._t0 = clock()
        self._closed = False
        self._last_draw = -math.inf
        self._last_step = 0          # tenths already reported (plain lines)
        self._last_plain = self._t0  # time of the last plain line (unknown total)
        self._width = 0              # length of the terminal line drawn last
        self.show = (enabled() and not _showing) if show is None else bool(show)
        if self.show:
            _showing.append(self)
            out = self.stream
            self.tty = bool(getattr(out, "isatty", lambda: False)()) if tty is None else tty
            if self.tty:
                self._draw(force=True)
        else:
            self.tty = bool(tty)

    # ------------------------------------------------------------------ counting
    @property
    def stream(self) -> TextIO:
        return self._stream if self._stream is not None else sys.stderr

    @property
    def elapsed(self) -> float:
        """Seconds since the task started."""
        return self._clock() - self._t0

    def eta(self) -> float | None:
        """Seconds still to go at the rate so far (None before the first unit or
        without a total)."""
        if not self.total or self.done <= 0:
            return None
        return self.elapsed * max(self.total - self.done, 0) / self.done

    def update(self, done: int, total: int | None = None) -> None:
        """Set the count to ``done`` units (of ``total``, if it changed).

        This is the ``on_progress(done, total)`` callback handed to numerical code.
        """
        if total is not None:
            self.total = max(int(total), 0)
        self.done = max(int(done), 0)
        if self.show and not self._closed:
            if self.tty:
                self._draw()
            else:
                self._plain()

    __call__ = update

    def advance(self, n: int = 1, /) -> None:
        """Count ``n`` more units done."""
        self.update(self.done + n)

    # ------------------------------------------------------------------ display
    def _count(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        if self.total:
            pct = 100.0 * min(self.done / self.total, 1.0)
            return f"{self.done}/{self.total}{unit} ({pct:.0f} %)"
        return f"{self.done}{unit}"

    def line(self, *, final: bool = False) -> str:
        """The plain line for the current count (``final``: the closing one)."""
        if final:
            ended = ("done in" if self.total is None or self.done >= self.total
                     else "stopped after")
            return f"{self.label}: {self._count()}, {ended} {duration(self.elapsed)}"
        text = f"{self.label}: {self._count()}, {duration(self.elapsed)} elapsed"
        eta = self.eta()
        return text + (f", ETA {duration(eta)}" if eta is not None else "")

    def _write(self, text: str) -> None:
        out = self.stream
        out.write(text)
        out.flush()

    def _plain(self) -> None:
        if self.total:
            step = int(math.floor(min(self.done / self.total, 1.0) / STEP + 1e-9))
            # the 100 % line is the closing one (with the time it took)
            if step > self._last_step and self.done < self.total:
                self._last_step = step
                self._write(self.line() + "\n")
        elif self.total is None:
            now = self._clock()
            if now - self._last_plain >= PLAIN_EVERY_S:
                self._last_plain = now
                self._write(self.line() + "\n")

    def _draw(self, *, force: bool = False, final: bool = False) -> None:
        now = self._clock()
        if not force and now - self._last_draw < REDRAW_S:
            return
        self._last_draw = now
        if self.total:
            frac = min(self.done / self.total, 1.0)
            fill = int(round(frac * BAR_WIDTH))
            bar = f" [{'#' * fill}{'.' * (BAR_WIDTH - fill)}]"
        else:
            bar = ""
        unit = f" {self.unit}" if self.unit else ""
        count = (f"{self.done}/{self.total}{unit}" if self.total
                 else f"{self.done}{unit}")
        if final:
            tail = f"done in {duration(self.elapsed)}"
        else:
            eta = self.eta()
            tail = f"{duration(self.elapsed)}" + (f", ETA {duration(eta)}" if eta is not None
                                                  else "")
        text = f"{self.label}{bar} {count}  {tail}"
        pad = " " * max(self._width - len(text), 0)
        self._width = len(text)
        self._write("\r" + text + pad + ("\n" if final else ""))

    def close(self) -> None:
        """End the task: the closing line (once), and let other tasks show again."""
        if self._closed:
            return
        self._closed = True
        if not self.show:
            return
        if self in _showing:
            _showing.remove(self)
        if self.tty:
            self._draw(force=True, final=True)
        elif self.total != 0:
            self._write(self.line(final=True) + "\n")

    def __enter__(self) -> "Task":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def task(label: str, total: int | None = None, /, *, unit: str = "") -> Task:
    """Open a :class:`Task` on stderr (see the module docstring for what is shown)."""
    return Task(label, total, unit=unit)


def progress(items: Iterable[T], *, label: str, length: int | None = None,
             unit: str = "") -> Iterator[T]:
    """Iterate over ``items``, counting each one as done when the loop body returns.

    Parameters
    ----------
    items : iterable
    label : str, keyword-only
        Shown before the count.
    length : int, optional, keyword-only
        The number of items when ``items`` has no ``len`` (a generator).
    unit : str, keyword-only
        Name of the items (``"trials"``).
    """
    if length is None:
        try:
            length = len(items)  # type: ignore[arg-type]
        except TypeError:
            length = None
    with Task(label, length, unit=unit) as t:
        for item in items:
            yield item
            t.advance()


__all__ = ["ENV", "ProgressCallback", "Task", "task", "progress", "enabled", "duration"]

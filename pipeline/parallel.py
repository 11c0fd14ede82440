"""One way to run independent units of work: in this process, a process pool, or dask.

Every parallel consumer (identify's grid chunks and restarts, the floors sweeps, the
diagnosis' candidate fits, diagnose-check's sessions) asks for a :class:`Mapper` with
:func:`mapper` and calls ``m.map(fn, items)``. Results come back in the order of
``items`` whatever runs them, and every unit of work is deterministic, so a result never
depends on the scheduler. ``fn`` and the items must be picklable for anything but
``"inprocess"``.

Schedulers (the one meaning of ``--scheduler``):

``None`` / ``"inprocess"``
    This process, in order (the reference).
``"processes"``
    A pool of ``jobs`` spawned worker processes (spawned, not forked: numba's threading
    layer must not be forked once started).
``"local"``
    A dask ``LocalCluster`` started for the block: ``jobs`` single-threaded worker
    processes (default: one per core), no dashboard.
``"tcp://HOST:PORT"``
    A running dask scheduler (``dask scheduler`` / ``dask worker``), not stopped after.
a ``distributed.Client``
    Used as is and not closed.

A worker that dies (a crash, or a script run without an ``if __name__ == "__main__"``
guard under the spawn start method) is an error, never a silent fallback to another
scheduler.
"""

from __future__ import annotations

import contextlib
import os
import socket
from typing import Any, Callable, Iterator, Sequence

from .errors import ConfigError, PipelineError
from .progress import progress

#: The scheduler names :func:`mapper` accepts besides ``tcp://`` addresses and clients.
SCHEDULERS = ("inprocess", "processes", "local")


class WorkerError(PipelineError):
    """A worker process died before returning its result."""


class Mapper:
    """Maps a function over items on one scheduler (see :func:`mapper`).

    Attributes
    ----------
    kind : {"inprocess", "processes", "dask"}
    name : str
        The scheduler as recorded in results (``"inprocess"``, ``"processes"``,
        ``"local"`` or the scheduler's address).
    workers : int
        Units of work that can run at once.
    """

    def __init__(self, kind: str, name: str, workers: int, *, pool: Any = None,
                 client: Any = None) -> None:
        self.kind, self.name, self.workers = kind, name, int(workers)
        self._pool, self._client = pool, client

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any], /, *,
            label: str | None = None) -> list:
        """``[fn(item) for item in items]``, run on this mapper's scheduler.

        Parameters
        ----------
        fn : callable
            One unit of work (module-level, picklable, unless in-process).
        items : sequence
            Its arguments, one per unit.
        label : str, optional
            Shown as a progress bar on stderr when given and there is more than one item.

        Raises
        ------
        WorkerError
            If a worker process died.
        """
        items = list(items)
        show = label is not None and len(items) > 1
        if self.kind == "inprocess":
            seq = progress(items, label=label, length=len(items)) if show else items
            return [fn(it) for it in seq]
        if self.kind == "processes":
            from concurrent.futures.process import BrokenProcessPool

            try:
                it = self._pool.map(fn, items)
                if show:
                    it = progress(it, label=label, length=len(items))
                return list(it)
            except BrokenProcessPool as exc:
                raise WorkerError(f"a worker process died while running {label or 'work'} "
                                  f"({exc}); if this is a script, guard its entry point with "
                                  "`if __name__ == \"__main__\":`",
                                  field="scheduler") from None
        futures = self._client.map(fn, items, pure=False)
        if show:
            from distributed import as_completed

            for _ in progress(as_completed(futures), label=label, length=len(futures)):
                pass
        return self._client.gather(futures)

    __call__ = map


#: The in-process mapper: the default of every model function that takes a ``mapper``.
INPROCESS = Mapper("inprocess", "inprocess", 1)


def _workers(jobs: int | None) -> int:
    n = (os.cpu_count() or 1) if jobs is None else int(jobs)
    if n < 1:
        raise ConfigError(f"jobs must be >= 1, got {jobs}", field="jobs")
    return n


@contextlib.contextmanager
def mapper(scheduler: Any = None, /, *, jobs: int | None = None,
           initializer: Callable[..., None] | None = None,
           initargs: tuple = ()) -> Iterator[Mapper]:
    """A :class:`Mapper` for ``scheduler``, open for the block.

    Parameters
    ----------
    scheduler : None, str or distributed.Client
        See the module docstring.
    jobs : int, optional, keyword-only
        Worker processes for ``"processes"`` and ``"local"`` (default: the core count).
    initializer, initargs : keyword-only
        Run once in every worker process of ``"processes"`` (e.g. to import plugins).

    Raises
    ------
    ConfigError
        For an unknown scheduler name, ``jobs < 1``, or a scheduler that cannot be
        reached (the address is named).
    """
    if scheduler is None or scheduler == "inprocess":
        yield INPROCESS
        return
    if not isinstance(scheduler, str):  # a distributed.Client
        yield Mapper("dask", str(scheduler.scheduler.address), _client_workers(scheduler),
                     client=scheduler)
        return
    if scheduler == "processes":
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        n = _workers(jobs)
        with ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context("spawn"),
                                 initializer=initializer, initargs=initargs) as pool:
            yield Mapper("processes", "processes", n, pool=pool)
        return
    if scheduler != "local" and "://" not in scheduler:
        raise ConfigError(f"unknown scheduler {scheduler!r}: expected one of "
                          f"{', '.join(SCHEDULERS)} or a dask scheduler address like "
                          "tcp://HOST:PORT", field="scheduler")
    from distributed import Client, LocalCluster

    cluster = None
    try:
        if scheduler == "local":
            cluster = LocalCluster(n_workers=_workers(jobs), threads_per_worker=1,
                                   processes=True, dashboard_address=None)
            client = Client(cluster)
        else:
            _probe(scheduler)
            client = Client(scheduler, timeout="20s")
    except (OSError, TimeoutError, ValueError) as exc:  # ValueError: unknown address scheme
        if cluster is not None:
            cluster.close()
        raise ConfigError(f"cannot reach the dask scheduler at {scheduler}: {exc}",
                          field="scheduler") from None
    try:
        yield Mapper("dask", scheduler, _client_workers(client), client=client)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _probe(address: str, /) -> None:
    """Fail at once when nothing listens at a tcp:// address (dask's client would retry
    for its whole timeout before saying so)."""
    if not address.startswith("tcp://"):
        return
    host, _, port = address[len("tcp://"):].rpartition(":")
    if not port.isdigit():
        return
    with socket.socket(socket.AF_INET6 if ":" in host.strip("[]") else socket.AF_INET) as s:
        s.settimeout(5.0)
        s.connect((host.strip("[]") or "127.0.0.1", int(port)))  # OSError if refused


def _client_workers(client: Any) -> int:
    return max(sum(client.nthreads().values()), 1)

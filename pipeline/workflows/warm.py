"""Compile (or load from numba's cache) the kernel families a run uses, ahead of the stages.

``python -m pipeline.workflows.warm FAMILY ...`` calls each named family once on a tiny
problem through its public function, so numba compiles it into ``NUMBA_CACHE_DIR`` (or
loads it from there: about 0.5 s when the cache is valid). ``make run`` runs one process
per family beside the first stages (ingest, screen, peaks and represent need no kernel):
on a fresh clone the two kernel paths take about 40 s and 30 s to compile on this 2-core
machine, which the stages after represent would otherwise pay one after the other.

Families (:data:`FAMILIES`):

* ``fast`` -- :func:`pipeline.model.kernel.simulate_batch` on its fast path (one-body
  child, Kelvin-Voigt contact, no sensor): identify, validate, predict, sensitivity, floors;
* ``generic`` -- the same function on its general path (two-body child, sensor,
  Hunt-Crossley contact): the diagnosis' candidate effects;
* ``injury`` -- :func:`pipeline.model.injury.hic` (the predictions' HIC window search);
* ``exact`` -- :func:`pipeline.model.exact.sample_batch`, serial and parallel entries (the
  cost identify and diagnose compare with the data, issue 16).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

__all__ = ["FAMILIES", "warm", "main"]

_PLATE = {"mass": 0.2, "stiffness": 4e4, "damping": 40.0, "impact_velocity": 3.0,
          "surface_mass": 15.0, "surface_stiffness": 8e7, "surface_damping": 700.0}


def _fast() -> None:
    import numpy as np

    from ..model import kernel

    kernel.simulate_batch(_PLATE, body="linear", duration=0.005,
                          sample_times=np.arange(3) * 1e-3, return_samples=True)


def _generic() -> None:
    from ..model import kernel

    kernel.simulate_batch({**_PLATE, "torso_mass": 0.1, "neck_stiffness": 1e4,
                           "neck_damping": 5.0}, body="linear", two_body=True, duration=0.005)


def _injury() -> None:
    import numpy as np

    from ..model import injury

    injury.hic(np.full(400, 50.0), dt=1e-4)


def _exact() -> None:
    import numpy as np

    from ..model import exact

    t = np.arange(3) * 1e-3
    for n in (1, exact.SERIAL_BELOW):  # the serial and the parallel entry
        exact.sample_batch({k: np.full(n, v) for k, v in _PLATE.items()}, sample_times=t,
                           measured=np.zeros(3), return_samples=True)


#: Family name -> the call that compiles it (module docstring).
FAMILIES: dict[str, Callable[[], None]] = {"fast": _fast, "generic": _generic,
                                           "injury": _injury, "exact": _exact}


def warm(name: str, /) -> float:
    """Compile or load the family ``name``; returns the seconds it took.

    Raises
    ------
    KeyError
        If ``name`` is not one of :data:`FAMILIES`.
    """
    if name not in FAMILIES:
        raise KeyError(f"unknown kernel family {name!r}: expected one of {sorted(FAMILIES)}")
    t0 = time.perf_counter()
    FAMILIES[name]()
    return time.perf_counter() - t0


def main(argv: list[str], /) -> int:
    """Warm every family named in ``argv`` (all when empty); one line each on stderr."""
    names = argv or list(FAMILIES)
    unknown = sorted(set(names) - set(FAMILIES))
    if unknown:
        print(f"unknown kernel family {unknown}: expected {sorted(FAMILIES)}", file=sys.stderr)
        return 2
    for name in names:
        print(f"kernel {name}: ready in {warm(name):.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

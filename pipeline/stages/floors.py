"""Falls on floors: the impact peak error of taking a floor as rigid (paper §5, Fig. 9).

For every case the same linear human SDOF (mass ``m_h``, natural frequency ``f_h``, damping
ratio ``zeta_h``) falls from ``height_m`` (impact velocity ``sqrt(2 g h)``) once onto an SDOF
floor (``m_s``, ``f_s``, ``zeta_s``; the *interactive* 2-DOF model) and once onto rigid
ground (the *non-interactive* model). The peak of the child force -- the force between the
human and the floor DOFs, compression positive, N -- of each gives the impact peak error
(paper eq. 10)::

    IPE = (F_max,non-int - F_max,int) / F_max,non-int * 100      [%]

Positive IPE means the rigid-floor model overestimates the peak.

The six sweeps of the paper (:func:`sweeps`), each over the human grid (mass x frequency):

=====  ===============  ================================================================
panel  name             swept
=====  ===============  ================================================================
(a)    building_zeta    human damping ratio, building floor (3500 kg, 10 Hz, 1 %)
(b)    raised_zeta      human damping ratio, raised floor (500 kg, 20 Hz, 1 %)
(c)    building_mass    building floor mass 1000-8000 kg (zeta_h 10 %)
(d)    raised_mass      raised floor mass 100-1000 kg (zeta_h 10 %)
(e)    building_freq    building floor frequency 5-40 Hz (zeta_h 10 %)
(f)    raised_freq      raised floor frequency 5-40 Hz (zeta_h 10 %)
=====  ===============  ================================================================

The simulated window is chosen per case from the human's frequency
(``window_periods / f_h``, clipped to ``[min_window_s, max_window_s]``) and doubled, case by
case, until the contact has ended inside it (the first contact's peak is then certainly
inside); a case whose contact still has not ended at ``max_window_s`` is kept and flagged
``peak_reached = False`` (counted in the summary, never dropped).

The simulations run on the engine's batched numba kernel
(:func:`pipeline.model.kernel.simulate_batch`), in chunks of ``chunk_size`` parameter sets;
with a dask.distributed client the chunks are submitted as tasks. Each parameter set is
simulated independently, so the result does not depend on the chunking or the scheduler.

Archive layout (its own HDF5 file, or the ``/floors`` group of any archive)::

    /floors                 attrs summary__json, config__json, provenance__json
    /floors/<sweep>         attrs panel, floor, varied, varied_unit, floor_params__json,
                                  human_zeta_fixed
                            datasets human_mass_kg (nm,), human_freq_hz (nf,), values (nv,)
                                     and, shaped (nv, nm, nf): ipe_pct, ipe_net_pct,
                                     peak_interactive_N, peak_noninteractive_N,
                                     t_peak_interactive_s, t_peak_noninteractive_s,
                                     window_s, window_noninteractive_s,
                                     contact_duration_s, peak_reached,
                                     peak_reached_noninteractive
    /floors/evidence/<variant>/<sweep>   ipe_pct, peak_reached (same shape), attrs
                                         coupling, dt  (reruns with other schemes/steps)
    /stages/floors          the stage record (config, input hash)
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from .. import config as cfgmod
from ..config import FloorsConfig
from ..errors import ArchiveError, ConfigError
from ..io import archive as arc
from ..model import newmark
from ..progress import progress
from . import _common

STAGE = "floors"
SWEEP_NAMES = ("building_zeta", "raised_zeta", "building_mass", "raised_mass",
               "building_freq", "raised_freq")
PANELS = dict(zip(SWEEP_NAMES, "abcdef"))
VARIED_UNITS = {"human_zeta": "1", "floor_mass": "kg", "floor_freq": "Hz"}
COUPLINGS = ("monolithic", "staggered")
#: Steps per period of the highest coupled natural frequency (the engine's own rule).
MIN_STEPS_PER_PERIOD = float(newmark.STEPS_PER_PERIOD)
_KERNEL_LOCK = threading.Lock()
#: Human-frequency band the paper calls the most sensitive (Hz).
SENSITIVE_BAND_HZ = (5.0, 20.0)


# =========================================================================== validation
def _check_values(values: Any, *, name: str, file: str | None, lo: float | None = None,
                  lo_open: bool = True, hi: float | None = None, hi_open: bool = True,
                  increasing: bool = True, what: str = "values") -> np.ndarray:
    """A 1-D finite grid inside (lo, hi), strictly increasing; ConfigError otherwise."""
    arr = np.atleast_1d(np.asarray(values, dtype=float))
    field = f"floors.{name}"
    if arr.ndim != 1 or arr.size == 0:
        raise ConfigError(f"expected a non-empty list of {what}, got {values!r}",
                          file=file, field=field)
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"expected finite {what}, got {values!r}", file=file, field=field)
    if lo is not None and (np.any(arr <= lo) if lo_open else np.any(arr < lo)):
        bad = arr[arr <= lo] if lo_open else arr[arr < lo]
        raise ConfigError(f"expected {what} {'>' if lo_open else '>='} {lo:g}, got {bad[0]:g}",
                          file=file, field=field)
    if hi is not None and (np.any(arr >= hi) if hi_open else np.any(arr > hi)):
        bad = arr[arr >= hi] if hi_open else arr[arr > hi]
        raise ConfigError(f"expected {what} {'<' if hi_open else '<='} {hi:g}, got {bad[0]:g}",
                          file=file, field=field)
    if increasing and arr.size > 1 and np.any(np.diff(arr) <= 0):
        raise ConfigError(f"expected strictly increasing {what} (no repeats), got {values!r}",
                          file=file, field=field)
    return arr


def _check_floor(values: Sequence[float], *, name: str, file: str | None) -> None:
    m, f, z = values
    _check_values([m], name=f"{name}[0]", file=file, lo=0.0, what="floor masses in kg")
    _check_values([f], name=f"{name}[1]", file=file, lo=0.0, what="frequencies in Hz")
    _check_values([z], name=f"{name}[2]", file=file, lo=0.0, lo_open=False, hi=1.0,
                  what="damping ratios")


def _check_dt(dt: float, *, f_max: float, name: str, file: str | None) -> None:
    if not (math.isfinite(dt) and dt > 0):
        raise ConfigError(f"expected a time step > 0 s, got {dt!r}", file=file,
                          field=f"floors.{name}")
    if dt * f_max > 1.0 / MIN_STEPS_PER_PERIOD:
        raise ConfigError(
            f"time step {dt:g} s too coarse for the highest coupled natural frequency of the "
            f"grid ({f_max:.4g} Hz): expected dt <= {1.0 / (MIN_STEPS_PER_PERIOD * f_max):.3g} s "
            f"(>= {MIN_STEPS_PER_PERIOD:g} steps per period)", file=file,
            field=f"floors.{name}")


def _grid_f_max(config: FloorsConfig) -> float:
    """Highest undamped natural frequency (Hz) of any 2-DOF human-floor case of the grid."""
    f_max = 0.0
    for s in sweeps(config):
        c = sweep_cases(s, human_mass_kg=config.human_mass_kg,
                        human_freq_hz=config.human_freq_hz)
        kh, _ = _modal(c["human_mass"], c["human_freq"], c["human_zeta"])
        ks, _ = _modal(c["floor_mass"], c["floor_freq"], c["floor_zeta"])
        f = newmark.max_natural_frequency_hz(c["human_mass"], kh, m_surface=c["floor_mass"],
                                             k_surface=ks)
        f_max = max(f_max, float(np.max(f)))
    return f_max


def validate(config: FloorsConfig, /, *, file: str | None = None) -> FloorsConfig:
    """Check a floors config section; return it unchanged if valid.

    Parameters
    ----------
    config
        The section (SI units; masses kg, frequencies Hz, damping ratios as fractions).
    file
        The config file it came from, named in the error.

    Raises
    ------
    ConfigError
        Naming the field and what was expected: empty, non-finite, non-increasing or
        out-of-range grids, an unknown coupling, a time step too coarse for the fastest
        human or floor frequency, inconsistent window limits.
    """
    if not isinstance(config, FloorsConfig):
        raise ConfigError(f"expected a FloorsConfig, got {type(config).__name__}", file=file,
                          field="floors")
    _check_values([config.height_m], name="height_m", file=file, lo=0.0,
                  what="fall heights in m")
    _check_values([config.g], name="g", file=file, lo=0.0, what="accelerations in m/s^2")
    _check_values(config.human_mass_kg, name="human_mass_kg", file=file, lo=0.0,
                  what="human masses in kg")
    _check_values(config.human_freq_hz, name="human_freq_hz", file=file, lo=0.0,
                       what="frequencies in Hz")
    _check_values(config.human_zeta, name="human_zeta", file=file, lo=0.0, lo_open=False,
                  hi=1.0, what="damping ratios")
    _check_values([config.human_zeta_fixed], name="human_zeta_fixed", file=file, lo=0.0,
                  lo_open=False, hi=1.0, what="damping ratios")
    _check_floor(config.building_floor, name="building_floor", file=file)
    _check_floor(config.raised_floor, name="raised_floor", file=file)
    _check_values(config.building_mass_sweep_kg, name="building_mass_sweep_kg", file=file,
                  lo=0.0, what="floor masses in kg")
    _check_values(config.raised_mass_sweep_kg, name="raised_mass_sweep_kg", file=file,
                  lo=0.0, what="floor masses in kg")
    _check_values(config.building_freq_sweep_hz, name="building_freq_sweep_hz",
                       file=file, lo=0.0, what="frequencies in Hz")
    _check_values(config.raised_freq_sweep_hz, name="raised_freq_sweep_hz", file=file,
                       lo=0.0, what="frequencies in Hz")
    for name, coupling in [("coupling", config.coupling)] + [
            (f"evidence_couplings[{i}]", c) for i, c in enumerate(config.evidence_couplings)]:
        if coupling not in COUPLINGS:
            raise ConfigError(f"expected one of {', '.join(COUPLINGS)}, got {coupling!r}",
                              file=file, field=f"floors.{name}")
    f_max = _grid_f_max(config)
    _check_dt(config.dt, f_max=f_max, name="dt", file=file)
    if config.evidence:
        for i, dt in enumerate(config.evidence_dt):
            _check_dt(dt, f_max=f_max, name=f"evidence_dt[{i}]", file=file)
    _check_values([config.window_periods], name="window_periods", file=file, lo=0.0,
                  what="numbers of periods")
    _check_values([config.min_window_s], name="min_window_s", file=file, lo=0.0,
                  what="durations in s")
    _check_values([config.max_window_s], name="max_window_s", file=file,
                  lo=config.min_window_s, lo_open=False,
                  what="durations in s (>= min_window_s)")
    if config.max_window_s < 10 * config.dt:
        raise ConfigError(f"expected max_window_s >= 10 time steps ({10 * config.dt:g} s), got "
                          f"{config.max_window_s:g}", file=file, field="floors.max_window_s")
    if config.chunk_size < 1:
        raise ConfigError(f"expected a chunk size >= 1, got {config.chunk_size}", file=file,
                          field="floors.chunk_size")
    return config


def load_config(path: str | os.PathLike | None = None) -> FloorsConfig:
    """The ``[floors]`` section of a TOML file (defaults if ``None``), validated.

    Raises
    ------
    ConfigError
        As :func:`pipeline.config.load` and :func:`validate`, naming the file.
    """
    cfg = cfgmod.load(path).floors
    return validate(cfg, file=None if path is None else str(path))


# =========================================================================== sweeps
@dataclass(frozen=True)
class Sweep:
    """One panel of Fig. 9: the human grid times one swept parameter.

    Attributes
    ----------
    name, panel
        ``SWEEP_NAMES`` entry and its Fig. 9 letter.
    floor
        'building' or 'raised'.
    varied
        'human_zeta', 'floor_mass' (kg) or 'floor_freq' (Hz).
    values
        The swept values (nv,).
    floor_params
        (mass kg, frequency Hz, damping ratio) of the floor where not swept.
    human_zeta_fixed
        Human damping ratio where not swept.
    """

    name: str
    panel: str
    floor: str
    varied: str
    values: np.ndarray
    floor_params: tuple[float, float, float]
    human_zeta_fixed: float


def sweeps(config: FloorsConfig, /) -> list[Sweep]:
    """The six sweeps of paper Fig. 9 (a-f) from a (validated) config section."""
    floors = {"building": tuple(map(float, config.building_floor)),
              "raised": tuple(map(float, config.raised_floor))}
    varied = {"zeta": ("human_zeta", config.human_zeta, config.human_zeta),
              "mass": ("floor_mass", config.building_mass_sweep_kg, config.raised_mass_sweep_kg),
              "freq": ("floor_freq", config.building_freq_sweep_hz, config.raised_freq_sweep_hz)}
    out = []
    for name in SWEEP_NAMES:
        floor, kind = name.split("_")
        var, building_vals, raised_vals = varied[kind]
        vals = building_vals if floor == "building" else raised_vals
        out.append(Sweep(name, PANELS[name], floor, var, np.asarray(vals, dtype=float),
                         floors[floor], float(config.human_zeta_fixed)))
    return out


def sweep_cases(sweep: Sweep, /, *, human_mass_kg: Sequence[float],
                human_freq_hz: Sequence[float]) -> dict[str, np.ndarray]:
    """Flattened case table of one sweep, in C order of the (nv, nm, nf) grid.

    Returns
    -------
    dict
        ``human_mass``, ``human_freq``, ``human_zeta``, ``floor_mass``, ``floor_freq``,
        ``floor_zeta`` arrays (kg, Hz, 1), each (nv * nm * nf,).
    """
    v, m, f = np.meshgrid(sweep.values, np.asarray(human_mass_kg, float),
                          np.asarray(human_freq_hz, float), indexing="ij")
    ms, fs, zs = sweep.floor_params
    n = v.size
    cases = {"human_mass": m.ravel(), "human_freq": f.ravel(),
             "human_zeta": np.full(n, sweep.human_zeta_fixed),
             "floor_mass": np.full(n, ms), "floor_freq": np.full(n, fs),
             "floor_zeta": np.full(n, zs)}
    cases[sweep.varied] = v.ravel().copy()
    return cases


# =========================================================================== kernel adapter
def _modal(mass: np.ndarray, freq_hz: np.ndarray, zeta: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray]:
    """Stiffness (N/m) and damping (N s/m) of an SDOF from its modal description."""
    w = 2.0 * np.pi * np.asarray(freq_hz, float)
    m = np.asarray(mass, float)
    return m * w * w, 2.0 * np.asarray(zeta, float) * m * w


def kernel_params(cases: Mapping[str, np.ndarray], /, *, rigid: bool, height_m: float,
                  g: float) -> dict[str, np.ndarray]:
    """The kernel's parameter mapping of a case table (SI: kg, N/m, N s/m, m/s).

    The rigid-ground (non-interactive) sets carry no surface parameters.
    """
    k, c = _modal(cases["human_mass"], cases["human_freq"], cases["human_zeta"])
    n = k.size
    params = {"mass": np.asarray(cases["human_mass"], float).copy(), "stiffness": k,
              "damping": c, "impact_velocity": np.full(n, math.sqrt(2.0 * g * height_m))}
    if not rigid:
        ks, cs = _modal(cases["floor_mass"], cases["floor_freq"], cases["floor_zeta"])
        params.update(surface_mass=np.asarray(cases["floor_mass"], float).copy(),
                      surface_stiffness=ks, surface_damping=cs)
    return params


def run_chunk(params: Mapping[str, np.ndarray], /, *, rigid: bool, coupling: str, dt: float,
              duration: float, g: float) -> dict[str, np.ndarray]:
    """Simulate one chunk of parameter sets on the engine's kernel (a dask task).

    Returns
    -------
    dict
        ``peak`` (N), ``t_peak`` (s), ``contact_duration`` (s), ``contact_ended`` (bool)
        per set.
    """
    from ..model import kernel

    kw = _kernel_kwargs(rigid=rigid, coupling=coupling, dt=dt, duration=duration, g=g)
    # One kernel call at a time per process: the kernel is itself parallel (numba prange),
    # and numba's fallback threading layer (workqueue) must not be entered concurrently
    # from several threads (dask workers with processes=False share one process).
    with _KERNEL_LOCK:
        res = kernel.simulate_batch(dict(params), **kw)
    cd = np.asarray(res.contact_duration, float)
    return {"peak": np.asarray(res.peak_child_force, float),
            "t_peak": np.asarray(res.t_peak_child, float),
            "contact_duration": cd,
            "contact_ended": _contact_ended(res, duration=duration, dt=dt)}


def _kernel_kwargs(*, rigid: bool, coupling: str, dt: float, duration: float,
                   g: float) -> dict[str, Any]:
    """Keyword arguments of ``kernel.simulate_batch`` for a linear human on a floor/rigid."""
    # The kernel's "plate" surface is any SDOF surface given by the surface_* parameters.
    return {"body": "linear", "surface": "rigid" if rigid else "plate", "coupling": coupling,
            "dt": dt, "duration": duration, "g": g}


def _contact_ended(res: Any, *, duration: float, dt: float) -> np.ndarray:
    """True where the first contact ended inside the simulated window."""
    cd = np.asarray(res.contact_duration, float)
    return np.isfinite(cd) & (cd < duration - 0.5 * dt)


# =========================================================================== scheduling
@contextlib.contextmanager
def scheduler_client(scheduler: Any = None, /) -> Iterator[Any]:
    """A dask.distributed Client for ``scheduler`` (None: no client, run in-process).

    ``'local'`` starts a LocalCluster (one single-threaded worker process per core, no
    dashboard) for the duration of the block; ``'tcp://HOST:PORT'`` (or any address dask
    accepts) connects to a running scheduler; an existing ``distributed.Client`` is used
    as is (not closed).

    Raises
    ------
    ConfigError
        For an address that is neither 'local' nor a scheduler address, or a scheduler that
        cannot be reached.
    """
    if scheduler is None:
        yield None
        return
    if not isinstance(scheduler, str):
        yield scheduler
        return
    from distributed import Client, LocalCluster

    if scheduler == "local":
        cluster = LocalCluster(n_workers=os.cpu_count() or 1, threads_per_worker=1,
                               processes=True, dashboard_address=None)
        client = Client(cluster)
        try:
            yield client
        finally:
            client.close()
            cluster.close()
        return
    if "://" not in scheduler:
        raise ConfigError(f"expected 'local' or a scheduler address like tcp://HOST:PORT, got "
                          f"{scheduler!r}", field="--scheduler")
    try:
        client = Client(scheduler, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise ConfigError(f"cannot reach the dask scheduler at {scheduler}: {exc}",
                          field="--scheduler") from None
    try:
        yield client
    finally:
        client.close()


def _map_tasks(tasks: list[tuple[dict[str, np.ndarray], dict[str, Any]]], *, client: Any,
               label: str) -> list[dict[str, np.ndarray]]:
    """Run ``run_chunk(params, **kw)`` for every task, in order, in-process or on dask."""
    if client is None:
        items = progress(tasks, label=label, length=len(tasks)) if len(tasks) > 1 else tasks
        return [run_chunk(p, **kw) for p, kw in items]
    futures = [client.submit(run_chunk, p, pure=False, **kw) for p, kw in tasks]
    return client.gather(futures)


# =========================================================================== peaks and IPE
def initial_windows(human_freq_hz: np.ndarray, /, *, window_periods: float,
                    min_window_s: float, max_window_s: float) -> np.ndarray:
    """First window per case (s): ``window_periods`` human periods, clipped."""
    return np.clip(window_periods / np.asarray(human_freq_hz, float), min_window_s,
                   max_window_s)


def peaks(cases: Mapping[str, np.ndarray], /, *, rigid: bool, height_m: float, g: float,
          dt: float, coupling: str, window_periods: float, min_window_s: float,
          max_window_s: float, chunk_size: int, client: Any = None,
          label: str = "floors") -> dict[str, np.ndarray]:
    """Peak child force of every case, each simulated until its contact has ended.

    Each case starts with :func:`initial_windows`; the cases whose first contact has not
    ended inside the window are rerun with the window doubled (up to ``max_window_s``).
    ``peak_reached`` is true where the first contact ended inside the window and the peak
    lies in it (not in a later landing after a rebound).

    Returns
    -------
    dict
        ``peak`` (N), ``t_peak`` (s after first contact), ``contact_duration`` (s),
        ``window_s`` (the final window, s) and ``peak_reached`` (bool: the contact ended
        inside the window) per case.
    """
    params = kernel_params(cases, rigid=rigid, height_m=height_m, g=g)
    n = params["mass"].size
    window = initial_windows(cases["human_freq"], window_periods=window_periods,
                             min_window_s=min_window_s, max_window_s=max_window_s)
    out = {"peak": np.full(n, np.nan), "t_peak": np.full(n, np.nan),
           "contact_duration": np.full(n, np.nan), "window_s": window.copy(),
           "peak_reached": np.zeros(n, bool)}
    todo = np.arange(n)
    while todo.size:
        tasks, index = [], []
        for dur in np.unique(window[todo]):
            sel = todo[window[todo] == dur]
            for lo in range(0, sel.size, chunk_size):
                idx = sel[lo:lo + chunk_size]
                tasks.append(({k: v[idx] for k, v in params.items()},
                              {"rigid": rigid, "coupling": coupling, "dt": dt,
                               "duration": float(dur), "g": g}))
                index.append(idx)
        ended = np.zeros(n, bool)
        for idx, res in zip(index, _map_tasks(tasks, client=client, label=label)):
            out["peak"][idx] = res["peak"]
            out["t_peak"][idx] = res["t_peak"]
            out["contact_duration"][idx] = res["contact_duration"]
            ended[idx] = res["contact_ended"]
            # The peak must also lie in the first contact (not in a later landing after a
            # rebound, which a longer window cannot fix).
            out["peak_reached"][idx] = res["contact_ended"] & (
                res["t_peak"] <= res["contact_duration"] + dt)
            out["window_s"][idx] = window[idx]
        again = todo[~ended[todo] & (window[todo] < max_window_s)]
        window[again] = np.minimum(2.0 * window[again], max_window_s)
        todo = again
    return out


def ipe_cases(cases: Mapping[str, np.ndarray], /, *, config: FloorsConfig,
              client: Any = None, coupling: str | None = None, dt: float | None = None,
              label: str = "floors") -> dict[str, np.ndarray]:
    """Interactive and non-interactive peaks and the IPE of every case.

    Parameters
    ----------
    cases
        Case table as from :func:`sweep_cases` (kg, Hz, damping ratios).
    config
        The floors section (height, g, windows, chunking; coupling and dt unless given).
    client
        A dask.distributed client, or None to run in-process.
    coupling, dt
        Override the config's coupling scheme / time step (s).

    Returns
    -------
    dict
        Per case: ``peak_interactive_N``, ``peak_noninteractive_N``, ``ipe_pct`` (eq. 10),
        ``ipe_net_pct`` (eq. 10 with the peak of the net deceleration force
        ``m_h |a_h| = F - m_h g``, the paper's ``m_c a_c`` definition of §3.2),
        ``t_peak_interactive_s``, ``t_peak_noninteractive_s``, ``contact_duration_s``,
        ``window_s``, ``window_noninteractive_s``, ``peak_reached``,
        ``peak_reached_noninteractive``.
    """
    coupling = config.coupling if coupling is None else coupling
    dt = config.dt if dt is None else dt
    common = dict(height_m=config.height_m, g=config.g, dt=dt, coupling=coupling,
                  window_periods=config.window_periods, min_window_s=config.min_window_s,
                  max_window_s=config.max_window_s, chunk_size=config.chunk_size,
                  client=client)
    inter = peaks(cases, rigid=False, label=f"{label} interactive", **common)
    # The rigid-ground model depends on the human only: simulate each human once.
    human = np.stack([np.asarray(cases[k], float) for k in
                      ("human_mass", "human_freq", "human_zeta")], axis=1)
    uniq, inverse = np.unique(human, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    ucases = {"human_mass": uniq[:, 0], "human_freq": uniq[:, 1], "human_zeta": uniq[:, 2]}
    non = peaks(ucases, rigid=True, label=f"{label} rigid", **common)
    fi, fn = inter["peak"], non["peak"][inverse]
    weight = np.asarray(cases["human_mass"], float) * config.g
    with np.errstate(divide="ignore", invalid="ignore"):
        ipe = 100.0 * (fn - fi) / fn
        ipe_net = 100.0 * (fn - fi) / (fn - weight)
    return {"peak_interactive_N": fi, "peak_noninteractive_N": fn, "ipe_pct": ipe,
            "ipe_net_pct": ipe_net, "t_peak_interactive_s": inter["t_peak"],
            "t_peak_noninteractive_s": non["t_peak"][inverse],
            "contact_duration_s": inter["contact_duration"], "window_s": inter["window_s"],
            "window_noninteractive_s": non["window_s"][inverse],
            "peak_reached": inter["peak_reached"],
            "peak_reached_noninteractive": non["peak_reached"][inverse]}


def compute_sweeps(config: FloorsConfig, /, *, client: Any = None, coupling: str | None = None,
                   dt: float | None = None, names: Sequence[str] = SWEEP_NAMES
                   ) -> dict[str, dict[str, Any]]:
    """Run the named sweeps (all six by default) in one batch; results shaped (nv, nm, nf).

    Returns
    -------
    dict
        ``{sweep name: {"sweep": Sweep, "human_mass_kg", "human_freq_hz", "values",
        <every ipe_cases key>: array (nv, nm, nf)}}``.

    Raises
    ------
    ConfigError
        If the config is invalid or a name is not a sweep.
    """
    validate(config)
    for name in names:
        if name not in SWEEP_NAMES:
            raise ConfigError(f"unknown sweep {name!r}; expected one of "
                              f"{', '.join(SWEEP_NAMES)}", field="sweep")
    chosen = [s for s in sweeps(config) if s.name in names]
    tables = [sweep_cases(s, human_mass_kg=config.human_mass_kg,
                          human_freq_hz=config.human_freq_hz) for s in chosen]
    allcases = {k: np.concatenate([t[k] for t in tables]) for k in tables[0]}
    res = ipe_cases(allcases, config=config, client=client, coupling=coupling, dt=dt)
    out, lo = {}, 0
    shape_hm = (len(config.human_mass_kg), len(config.human_freq_hz))
    for s, t in zip(chosen, tables):
        n = t["human_mass"].size
        entry: dict[str, Any] = {"sweep": s,
                                 "human_mass_kg": np.asarray(config.human_mass_kg, float),
                                 "human_freq_hz": np.asarray(config.human_freq_hz, float),
                                 "values": s.values}
        for k, v in res.items():
            entry[k] = v[lo:lo + n].reshape((s.values.size,) + shape_hm)
        out[s.name] = entry
        lo += n
    return out


def case(*, human_mass_kg: float, human_freq_hz: float, human_zeta: float,
         floor_mass_kg: float, floor_freq_hz: float, floor_zeta: float,
         config: FloorsConfig | None = None, **overrides: Any) -> dict[str, Any]:
    """One what-if case: both peaks (N) and the IPE (%).

    Parameters
    ----------
    human_mass_kg, human_freq_hz, human_zeta
        Human SDOF (kg, Hz, damping ratio).
    floor_mass_kg, floor_freq_hz, floor_zeta
        Floor SDOF (kg, Hz, damping ratio).
    config
        Floors section for height, time step, coupling, windows (defaults if None).
    **overrides
        Fields of the config to replace (e.g. ``height_m=0.9``, ``dt=1e-5``).

    Raises
    ------
    ConfigError
        On a non-positive mass or frequency, a damping ratio outside [0, 1), an unknown
        override, or a time step too coarse for the case.
    """
    config = FloorsConfig() if config is None else config
    names = {f.name for f in dataclasses.fields(FloorsConfig)}
    for key in overrides:
        if key not in names:
            raise TypeError(f"case() got an unexpected keyword argument {key!r}")
    # Validate the case as a one-point grid so that the same rules and messages apply.
    config = dataclasses.replace(
        config, **overrides, human_mass_kg=[float(human_mass_kg)],
        human_freq_hz=[float(human_freq_hz)], human_zeta=[float(human_zeta)],
        building_floor=(float(floor_mass_kg), float(floor_freq_hz), float(floor_zeta)),
        raised_floor=(float(floor_mass_kg), float(floor_freq_hz), float(floor_zeta)),
        building_mass_sweep_kg=[float(floor_mass_kg)], raised_mass_sweep_kg=[float(floor_mass_kg)],
        building_freq_sweep_hz=[float(floor_freq_hz)],
        raised_freq_sweep_hz=[float(floor_freq_hz)], human_zeta_fixed=float(human_zeta),
        evidence=False)
    validate(config)
    cases = {"human_mass": np.array([human_mass_kg], float),
             "human_freq": np.array([human_freq_hz], float),
             "human_zeta": np.array([human_zeta], float),
             "floor_mass": np.array([floor_mass_kg], float),
             "floor_freq": np.array([floor_freq_hz], float),
             "floor_zeta": np.array([floor_zeta], float)}
    res = ipe_cases(cases, config=config, label="case")
    r = {k: v[0].item() for k, v in res.items()}
    return {
        "human": {"mass_kg": float(human_mass_kg), "freq_hz": float(human_freq_hz),
                  "zeta": float(human_zeta)},
        "floor": {"mass_kg": float(floor_mass_kg), "freq_hz": float(floor_freq_hz),
                  "zeta": float(floor_zeta)},
        "height_m": config.height_m,
        "impact_velocity_m_s": math.sqrt(2.0 * config.g * config.height_m),
        "coupling": config.coupling, "dt_s": config.dt,
        "peak_interactive_N": r["peak_interactive_N"],
        "peak_noninteractive_N": r["peak_noninteractive_N"],
        "ipe_pct": r["ipe_pct"], "ipe_net_pct": r["ipe_net_pct"],
        "t_peak_interactive_s": r["t_peak_interactive_s"],
        "t_peak_noninteractive_s": r["t_peak_noninteractive_s"],
        "contact_duration_s": r["contact_duration_s"],
        "window_s": r["window_s"], "window_noninteractive_s": r["window_noninteractive_s"],
        "peak_reached": bool(r["peak_reached"] and r["peak_reached_noninteractive"]),
    }


# =========================================================================== summaries
def _band_mask(freq: np.ndarray, band: tuple[float, float]) -> np.ndarray:
    return (freq >= band[0]) & (freq <= band[1])


def sweep_summary(entry: Mapping[str, Any], /) -> dict[str, Any]:
    """Headline numbers of one sweep (max IPE and where, the sensitive band, flags)."""
    s: Sweep = entry["sweep"]
    ipe = np.asarray(entry["ipe_pct"], float)
    mh, fh, vals = entry["human_mass_kg"], entry["human_freq_hz"], entry["values"]

    def where(a: np.ndarray) -> dict[str, float]:
        if not np.isfinite(a).any():
            return {}
        i = np.unravel_index(np.nanargmax(a), a.shape)
        return {s.varied: float(vals[i[0]]), "human_mass_kg": float(mh[i[1]]),
                "human_freq_hz": float(fh[i[2]])}

    band = _band_mask(fh, SENSITIVE_BAND_HZ)
    inband = np.where(band[None, None, :], ipe, np.nan)
    out = {
        "panel": s.panel, "floor": s.floor, "varied": s.varied,
        "values": [float(v) for v in vals],
        "n_cases": int(ipe.size),
        "ipe_max_pct": float(np.nanmax(ipe)) if np.isfinite(ipe).any() else None,
        "ipe_min_pct": float(np.nanmin(ipe)) if np.isfinite(ipe).any() else None,
        "ipe_max_at": where(ipe),
        "ipe_max_band_pct": float(np.nanmax(inband)) if np.isfinite(inband).any() else None,
        "ipe_max_band_at": where(inband),
        "ipe_net_max_pct": float(np.nanmax(entry["ipe_net_pct"]))
        if np.isfinite(entry["ipe_net_pct"]).any() else None,
        "n_peak_not_reached": int(np.sum(~np.asarray(entry["peak_reached"], bool))
                                  + np.sum(~np.asarray(entry["peak_reached_noninteractive"],
                                                       bool))),
        "n_nonfinite": int(np.sum(~np.isfinite(ipe))),
        "longest_window_s": float(np.nanmax(entry["window_s"])),
    }
    out.update(sensitivity(entry))
    return out


def sensitivity(entry: Mapping[str, Any], /) -> dict[str, Any]:
    """How much the IPE changes inside vs outside the 5-20 Hz human-frequency band.

    ``spread_*``: mean over (m_h, f_h) of the range of IPE across the swept values
    (percentage points); ``slope_*``: mean |dIPE/df_h| along the human-frequency axis
    (percentage points per Hz), each inside the band and above it.
    """
    ipe = np.asarray(entry["ipe_pct"], float)
    fh = np.asarray(entry["human_freq_hz"], float)
    band = _band_mask(fh, SENSITIVE_BAND_HZ)
    spread = np.nanmax(ipe, axis=0) - np.nanmin(ipe, axis=0)  # (nm, nf)
    out: dict[str, Any] = {}
    for tag, mask in (("band", band), ("above", fh > SENSITIVE_BAND_HZ[1])):
        out[f"spread_{tag}_pp"] = float(np.nanmean(spread[:, mask])) if mask.any() else None
    if fh.size > 1:
        slope = np.abs(np.diff(ipe, axis=2)) / np.diff(fh)[None, None, :]
        mid = 0.5 * (fh[1:] + fh[:-1])
        for tag, mask in (("band", _band_mask(mid, SENSITIVE_BAND_HZ)),
                          ("above", mid > SENSITIVE_BAND_HZ[1])):
            out[f"slope_{tag}_pp_per_hz"] = (float(np.nanmean(slope[..., mask]))
                                             if mask.any() else None)
    # Fraction of (swept value, f_h) lines on which IPE does not decrease with m_h, and of
    # (m_h, f_h) points at which it does not decrease / increase along the swept values.
    # A tolerance of 1e-6 percentage points absorbs round-off.
    if ipe.shape[1] > 1:
        d = np.diff(ipe, axis=1)
        out["frac_nondecreasing_in_mass"] = float(np.mean(np.all(d >= -1e-6, axis=1)))
    if ipe.shape[0] > 1:
        d = np.diff(ipe, axis=0)
        out["frac_nondecreasing_in_swept"] = float(np.mean(np.all(d >= -1e-6, axis=0)))
        out["frac_nonincreasing_in_swept"] = float(np.mean(np.all(d <= 1e-6, axis=0)))
    return out


# =========================================================================== archive
_ENTRY_ARRAYS = ("ipe_pct", "ipe_net_pct", "peak_interactive_N", "peak_noninteractive_N",
                 "t_peak_interactive_s", "t_peak_noninteractive_s", "window_s",
                 "window_noninteractive_s", "contact_duration_s", "peak_reached",
                 "peak_reached_noninteractive")


def inputs(f: Any = None, /) -> list[str]:
    """Archive paths the stage reads: none (the study depends on its config only)."""
    return []


def _write_entry(g: Any, entry: Mapping[str, Any], *, full: bool = True) -> None:
    s: Sweep = entry["sweep"]
    g.attrs.update(panel=s.panel, floor=s.floor, varied=s.varied,
                   varied_unit=VARIED_UNITS[s.varied], human_zeta_fixed=s.human_zeta_fixed,
                   floor_params__json=arc.dumps(list(s.floor_params)))
    keys = _ENTRY_ARRAYS if full else ("ipe_pct", "ipe_net_pct", "peak_reached")
    data = {"human_mass_kg": entry["human_mass_kg"], "human_freq_hz": entry["human_freq_hz"],
            "values": entry["values"]}
    data.update({k: np.asarray(entry[k]) for k in keys})
    arc.write_dict(g, data)


def read_results(path: str | os.PathLike, /) -> dict[str, Any]:
    """The stored study: ``{"summary", "config", "sweeps": {name: entry}, "evidence": {...}}``.

    Raises
    ------
    ArchiveError
        If the archive has no ``/floors`` group (run ``pipeline floors`` first).
    """
    with arc.open_read(path) as f:
        if STAGE not in f:
            raise ArchiveError("archive has no /floors group (run `pipeline floors` first)",
                               file=str(path))
        g = f[STAGE]
        out: dict[str, Any] = {"summary": arc.read_dict(g).get("summary"),
                               "config": arc.read_dict(g).get("config"),
                               "sweeps": {}, "evidence": {}}
        for name in SWEEP_NAMES:
            if name in g:
                out["sweeps"][name] = _read_entry(g[name])
        if "evidence" in g:
            for variant, vg in g["evidence"].items():
                out["evidence"][variant] = {
                    "coupling": str(vg.attrs["coupling"]), "dt": float(vg.attrs["dt"]),
                    "sweeps": {n: _read_entry(vg[n]) for n in SWEEP_NAMES if n in vg}}
    return out


def _read_entry(g: Any) -> dict[str, Any]:
    d = arc.read_dict(g)
    d["sweep"] = Sweep(g.name.rsplit("/", 1)[-1], d["panel"], d["floor"], d["varied"],
                       np.asarray(d["values"], float), tuple(d["floor_params"]),
                       float(d["human_zeta_fixed"]))
    return d


def summary(archive_path: str | os.PathLike, /) -> dict[str, Any]:
    """The stored summary of the study (what ``pipeline floors --json`` prints).

    Raises
    ------
    ArchiveError
        If the archive or its ``/floors`` group is missing.
    """
    return read_results(archive_path)["summary"]


def _variant_name(coupling: str, dt: float) -> str:
    return f"{coupling}_dt{dt:g}"


def run(archive_path: str | os.PathLike, /, *, config: FloorsConfig, force: bool = False,
        scheduler: Any = None, figures_dir: str | os.PathLike | None = None,
        report: str | os.PathLike | None = None) -> dict[str, Any]:
    """Run the six sweeps (and the evidence reruns) and store them in ``/floors``.

    Parameters
    ----------
    archive_path
        HDF5 file to write; created (standalone) if absent, else its ``/floors`` group is
        replaced (atomically).
    config
        The floors section (validated here).
    force
        Recompute even if the stored study has the same config.
    scheduler
        None (in-process), 'local' (a dask LocalCluster), a scheduler address
        ('tcp://HOST:PORT') or a ``distributed.Client``.
    figures_dir
        Where to write the Fig. 9 PNGs (default: ``<archive folder>/floors_figures``).
    report
        If given, also write the reproduction notes (Markdown) there.

    Returns
    -------
    dict
        The summary (also stored as ``/floors`` attr ``summary__json``) plus ``status``
        ('ran' or 'current'), ``archive`` and the figure paths.

    Raises
    ------
    ConfigError
        Invalid config or scheduler.
    ArchiveError
        If ``archive_path`` exists but is not an HDF5 file.
    """
    validate(config)
    archive_path = Path(archive_path)
    figures_dir = (archive_path.parent / "floors_figures" if figures_dir is None
                   else Path(figures_dir))
    cfg = cfgmod.as_dict(config)
    input_hash = arc.content_hash([])
    if archive_path.exists() and not force:
        with arc.open_read(archive_path) as f:
            current = _common.skip_if_current(f, STAGE, config=cfg, input_hash=input_hash,
                                              force=force) and STAGE in f
        if current:
            out = dict(summary(archive_path), status="current", archive=str(archive_path))
            names = figure_names(config)
            if all((figures_dir / n).exists() for n in names):
                out["figures"] = [str(figures_dir / n) for n in names]
            else:
                out["figures"] = write_figures(read_results(archive_path), figures_dir)
            if report is not None:
                write_report(archive_path, report)
                out["report"] = str(report)
            return out
    t0 = time.perf_counter()
    with scheduler_client(scheduler) as client:
        main = compute_sweeps(config, client=client)
        seconds = time.perf_counter() - t0
        evidence = {}
        if config.evidence:
            for coupling in config.evidence_couplings:
                for dt in config.evidence_dt:
                    if coupling == config.coupling and dt == config.dt:
                        continue
                    evidence[_variant_name(coupling, dt)] = {
                        "coupling": coupling, "dt": float(dt),
                        "sweeps": compute_sweeps(config, client=client, coupling=coupling,
                                                 dt=dt)}
    released = released_floor_check(main, config=config) if config.evidence else {}
    summ = _study_summary(main, evidence, config=config, seconds=seconds,
                          total_seconds=time.perf_counter() - t0)
    summ["released_floor"] = released
    ctx = arc.create(archive_path) if not archive_path.exists() else arc.update(archive_path)
    with ctx as f:
        g = arc.replace_group(f, STAGE)
        g.attrs["summary__json"] = arc.dumps(summ)
        g.attrs["config__json"] = arc.dumps(cfg)
        g.attrs["provenance__json"] = arc.dumps(arc.provenance())
        for name, entry in main.items():
            _write_entry(g.create_group(name), entry)
        if evidence:
            eg = g.create_group("evidence")
            for variant, ev in evidence.items():
                vg = eg.create_group(variant)
                vg.attrs.update(coupling=ev["coupling"], dt=ev["dt"])
                for name, entry in ev["sweeps"].items():
                    _write_entry(vg.create_group(name), entry, full=False)
        arc.write_stage_record(f, STAGE, config=cfg, input_hash=input_hash)
    out = dict(summ, status="ran", archive=str(archive_path))
    out["figures"] = write_figures(read_results(archive_path), figures_dir)
    if report is not None:
        write_report(archive_path, report)
        out["report"] = str(report)
    return out


def _study_summary(main: Mapping[str, Any], evidence: Mapping[str, Any], *,
                   config: FloorsConfig, seconds: float, total_seconds: float
                   ) -> dict[str, Any]:
    per = {name: sweep_summary(e) for name, e in main.items()}
    ev = {}
    for variant, e in evidence.items():
        ev[variant] = {"coupling": e["coupling"], "dt": e["dt"],
                       "ipe_max_pct": {n: sweep_summary(x)["ipe_max_pct"]
                                       for n, x in e["sweeps"].items()},
                       "ipe_max_band_pct": {n: sweep_summary(x)["ipe_max_band_pct"]
                                            for n, x in e["sweeps"].items()}}
    maxes = [v["ipe_max_pct"] for v in per.values() if v["ipe_max_pct"] is not None]
    return {
        "stage": STAGE, "coupling": config.coupling, "dt_s": config.dt,
        "height_m": config.height_m,
        "n_cases": int(sum(v["n_cases"] for v in per.values())),
        "n_peak_not_reached": int(sum(v["n_peak_not_reached"] for v in per.values())),
        "ipe_max_pct": max(maxes) if maxes else None,
        "sweeps": per, "evidence": ev,
        "seconds_sweeps": round(seconds, 3), "seconds_total": round(total_seconds, 3),
    }


# =========================================================================== hypothesis
def released_floor_peak(human: tuple[float, float, float],
                        floor: tuple[float, float, float] | None, /, *, height_m: float,
                        g: float, released: bool = True, rtol: float = 1e-9) -> float:
    """Peak contact force (N) of the first contact by scipy DOP853 (independent of the engine).

    Used only as evidence for the reproduction notes: it tests one reading of the paper's
    floor equation (eq. 6, ``m_f a_f + c_f v_f + k_f x_f = F + m_f g``), in which ``x_f``
    is measured from the unloaded spring and the floor starts there at rest
    (``released=True``): the floor's own weight then acts from t = 0 and the floor falls
    away from the human while it is hit. ``released=False`` starts the floor at its static
    equilibrium (this project's convention; must agree with the kernel).

    Parameters
    ----------
    human
        (mass kg, natural frequency Hz, damping ratio).
    floor
        (mass kg, natural frequency Hz, damping ratio), or None for rigid ground.
    height_m, g
        Fall height (m), gravitational acceleration (m/s^2).
    released
        Start the floor at its unloaded position (True) or at static equilibrium.
    rtol
        Relative tolerance of DOP853.
    """
    from scipy.integrate import solve_ivp
    from scipy.optimize import minimize_scalar

    mh, fh, zh = human
    (kh,), (ch,) = _modal(np.array([mh]), np.array([fh]), np.array([zh]))
    rigid = floor is None
    if rigid:
        ms, ks, cs, x0 = 1.0, 0.0, 0.0, 0.0
    else:
        ms = floor[0]
        (ks,), (cs,) = _modal(np.array([floor[0]]), np.array([floor[1]]), np.array([floor[2]]))
        x0 = -ms * g / ks if released else 0.0  # equilibrium coordinates: above it by m g/k

    def rhs(t: float, y: np.ndarray) -> list[float]:
        xh, vh, xs, vs = y
        f = max(0.0, kh * (xh - xs) + ch * (vh - vs))
        return [vh, g - f / mh, vs, 0.0 if rigid else (f - ks * xs - cs * vs) / ms]

    def contact_force(t: float, y: np.ndarray) -> float:
        return kh * (y[0] - y[2]) + ch * (y[1] - y[3])

    contact_force.terminal = True
    contact_force.direction = -1
    v0 = math.sqrt(2.0 * g * height_m)
    sol = solve_ivp(rhs, (0.0, 10.0 / fh), [x0, v0, x0, 0.0], method="DOP853", rtol=rtol,
                    atol=1e-12, events=contact_force, dense_output=True,
                    max_step=1.0 / (100.0 * fh))

    def force(t: Any) -> Any:
        y = sol.sol(t)
        return kh * (y[0] - y[2]) + ch * (y[1] - y[3])

    t = np.linspace(0.0, sol.t[-1], 4001)
    f = force(t)
    i = int(np.argmax(f))
    if i == 0:
        return float(f[0])
    r = minimize_scalar(lambda x: -float(force(x)),
                        bounds=(t[i - 1], t[min(i + 1, t.size - 1)]), method="bounded",
                        options={"xatol": 1e-10})
    return float(max(-r.fun, f[i]))


def released_floor_check(main: Mapping[str, Any], /, *, config: FloorsConfig
                         ) -> dict[str, Any]:
    """IPE with the floor released from its unloaded position vs at static equilibrium.

    Evaluated for the largest human mass, the human frequencies of the grid inside the
    5-20 Hz band and every swept value of each sweep (the cases where the paper places its
    largest errors), both readings solved by :func:`released_floor_peak`; the equilibrium
    reading is also compared with the kernel's stored result (consistency).
    """
    out: dict[str, Any] = {}
    rigid_peaks: dict[tuple[float, float, float], float] = {}
    for name, e in main.items():
        s: Sweep = e["sweep"]
        mh_all, fh_all = e["human_mass_kg"], e["human_freq_hz"]
        jm = int(np.argmax(mh_all))
        ks = [k for k, f in enumerate(fh_all) if SENSITIVE_BAND_HZ[0] <= f <= SENSITIVE_BAND_HZ[1]]
        best_rel, best_eq, at_rel, dev = -np.inf, -np.inf, {}, 0.0
        for k in ks:
            for iv, v in enumerate(s.values):
                zh = v if s.varied == "human_zeta" else s.human_zeta_fixed
                ms, fs, zs = s.floor_params
                ms = v if s.varied == "floor_mass" else ms
                fs = v if s.varied == "floor_freq" else fs
                human = (float(mh_all[jm]), float(fh_all[k]), float(zh))
                if human not in rigid_peaks:
                    rigid_peaks[human] = released_floor_peak(human, None, height_m=config.height_m,
                                                             g=config.g)
                fn = rigid_peaks[human]
                fr = released_floor_peak(human, (ms, fs, zs), height_m=config.height_m,
                                         g=config.g, released=True)
                fe = released_floor_peak(human, (ms, fs, zs), height_m=config.height_m,
                                         g=config.g, released=False)
                ipe_r, ipe_e = 100 * (fn - fr) / fn, 100 * (fn - fe) / fn
                dev = max(dev, abs(ipe_e - float(e["ipe_pct"][iv, jm, k])))
                best_eq = max(best_eq, ipe_e)
                if ipe_r > best_rel:
                    best_rel = ipe_r
                    at_rel = {s.varied: float(v), "human_mass_kg": human[0],
                              "human_freq_hz": human[1]}
        out[name] = {"ipe_max_released_pct": float(best_rel) if ks else None,
                     "ipe_max_equilibrium_pct": float(best_eq) if ks else None,
                     "released_at": at_rel,
                     "max_abs_diff_vs_kernel_pp": float(dev),
                     "human_mass_kg": float(mh_all[jm]), "n_cases": len(ks) * s.values.size}
    return out


def free_mass_estimate_pct(human_mass_kg: float, floor_mass_kg: float, /) -> float:
    """IPE (%) of an undamped human hitting a free floor mass (no floor spring).

    Peak force ``v0 sqrt(k mu)`` with the reduced mass ``mu = m_h m_s / (m_h + m_s)``
    against ``v0 sqrt(k m_h)`` on rigid ground: ``1 - sqrt(m_s / (m_h + m_s))``. The
    momentum-exchange mechanism of paper §4 (1) in closed form; an estimate of the
    scale of the IPE (a floor spring and the human's damping move it a little).
    """
    return 100.0 * (1.0 - math.sqrt(floor_mass_kg / (human_mass_kg + floor_mass_kg)))


# =========================================================================== figures
_VARIED_LABEL = {"human_zeta": r"$\zeta_h$", "floor_mass": "$m_s$ (kg)",
                 "floor_freq": "$f_s$ (Hz)"}
_FLOOR_LABEL = {"building": "building floor", "raised": "raised floor"}


def _fmt(varied: str, v: float) -> str:
    return f"{100 * v:g} %" if varied == "human_zeta" else f"{v:g}"


def _savefig(fig: Any, path: Path) -> None:
    with arc.atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=110)


def figure_names(config: FloorsConfig, /) -> list[str]:
    """File names :func:`write_figures` writes for the six sweeps."""
    return ["fig9.png"] + [f"fig9{PANELS[n]}_{n}.png" for n in SWEEP_NAMES]


def write_figures(results: Mapping[str, Any], out_dir: str | os.PathLike, /) -> list[str]:
    """PNG figures like paper Fig. 9 (a-f), written atomically; returns their paths.

    ``fig9.png``: six panels (rows: human damping, floor mass, floor frequency; columns:
    building, raised floor), IPE against human frequency for the largest and a middle human
    mass, one colour per swept value. ``fig9<panel>_<sweep>.png``: the IPE over the whole
    human grid (mass x frequency), one map per swept value.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    paths = []
    entries = results["sweeps"]
    fig, axes = plt.subplots(3, 2, figsize=(11, 11), sharex=True, squeeze=False)
    for name, ax in zip(SWEEP_NAMES, axes.ravel()):  # rows (a b), (c d), (e f)
        if name not in entries:
            ax.set_visible(False)
            continue
        e = entries[name]
        s, mh, fh = e["sweep"], e["human_mass_kg"], e["human_freq_hz"]
        ipe = np.asarray(e["ipe_pct"], float)
        cmap = plt.get_cmap("viridis")
        jm = [mh.size - 1] + ([mh.size // 2] if mh.size > 2 else [])
        for iv, v in enumerate(s.values):
            col = cmap(iv / max(1, s.values.size - 1))
            for k, im in enumerate(jm):
                ax.plot(fh, ipe[iv, im], "-" if k == 0 else "--", color=col, lw=1.4,
                        label=f"{_VARIED_LABEL[s.varied].split(' ')[0]} = {_fmt(s.varied, v)}"
                        if k == 0 else None)
        ax.axvspan(*SENSITIVE_BAND_HZ, color="0.9", zorder=0)
        ax.set_title(f"({s.panel}) {_FLOOR_LABEL[s.floor]}: {s.varied.replace('_', ' ')} "
                     f"(solid m_h={mh[jm[0]]:g} kg"
                     + (f", dashed {mh[jm[1]]:g} kg)" if len(jm) > 1 else ")"), fontsize=9)
        ax.set_ylabel("IPE (%)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, ncol=2)
    for ax in axes[-1]:
        ax.set_xlabel("human natural frequency $f_h$ (Hz)")
    fig.suptitle("Impact peak error of a rigid-floor model (eq. 10), fall height "
                 f"{results['summary']['height_m']:g} m", fontsize=11)
    fig.tight_layout()
    p = out_dir / "fig9.png"
    _savefig(fig, p)
    plt.close(fig)
    paths.append(str(p))
    for name in SWEEP_NAMES:
        if name not in entries:
            continue
        e = entries[name]
        s, mh, fh = e["sweep"], e["human_mass_kg"], e["human_freq_hz"]
        ipe = np.asarray(e["ipe_pct"], float)
        nv = s.values.size
        ncol = min(nv, 5)
        nrow = int(math.ceil(nv / ncol))
        fig, axs = plt.subplots(nrow, ncol, figsize=(3.0 * ncol + 1, 2.6 * nrow + 0.6),
                                squeeze=False, sharex=True, sharey=True)
        vmax = float(np.nanmax(ipe)) if np.isfinite(ipe).any() else 1.0
        vmin = min(0.0, float(np.nanmin(ipe))) if np.isfinite(ipe).any() else 0.0
        im = None
        for iv, ax in enumerate(axs.ravel()):
            if iv >= nv:
                ax.set_visible(False)
                continue
            im = ax.pcolormesh(fh, mh, ipe[iv], shading="nearest", vmin=vmin, vmax=vmax,
                               cmap="magma")
            bad = ~np.asarray(e["peak_reached"], bool)[iv]
            if bad.any():
                jj, kk = np.nonzero(bad)
                ax.plot(fh[kk], mh[jj], "x", color="c", ms=4)
            ax.set_title(f"{_VARIED_LABEL[s.varied].split(' ')[0]} = {_fmt(s.varied, s.values[iv])}",
                         fontsize=8)
        for ax in axs[-1]:
            ax.set_xlabel("$f_h$ (Hz)")
        for ax in axs[:, 0]:
            ax.set_ylabel("$m_h$ (kg)")
        if im is not None:
            fig.colorbar(im, ax=axs, label="IPE (%)", shrink=0.9)
        fig.suptitle(f"Fig. 9({s.panel}) {_FLOOR_LABEL[s.floor]}, swept "
                     f"{s.varied.replace('_', ' ')}", fontsize=10)
        p = out_dir / f"fig9{s.panel}_{name}.png"
        _savefig(fig, p)
        plt.close(fig)
        paths.append(str(p))
    return paths


# =========================================================================== reproduction
#: The paper's claims (§5 and conclusion iv), each with the sweeps and band it refers to.
PAPER_CLAIMS = (
    ("building_zeta", "band", 8.0, "§5: up to 8 % for 5 < f_h < 20 Hz, building floor, "
                                   "zeta_h 5-30 %"),
    ("raised_zeta", "band", 18.0, "§5: up to 18 % for 5 < f_h < 20 Hz, raised floor, "
                                  "zeta_h 5-30 %"),
    ("building_mass", "all", 12.0, "§5: up to 12 %, building floor mass 1000-8000 kg"),
    ("raised_mass", "all", 37.0, "§5: up to 37 %, raised floor mass 100-1000 kg"),
)


def _num(x: Any, fmt: str = ".1f") -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) \
        else format(x, fmt)


def report_text(results: Mapping[str, Any], /) -> str:
    """The reproduction notes (Markdown) generated from a stored study.

    Every number comes from ``results`` (:func:`read_results`); nothing is typed in. The
    prose states only what the numbers next to it show.
    """
    summ = results["summary"]
    sw = summ["sweeps"]
    ev = summ.get("evidence", {})
    main_tag = f"{summ['coupling']}, dt = {summ['dt_s']:g} s"
    L: list[str] = []
    L.append("# Reproduction: falls on floors (paper §5, Fig. 9)\n")
    L.append("Generated by `pipeline floors --report FILE.md` "
             "(`pipeline.stages.floors.write_report`) from the stored study; every number "
             "below is read from the archive or computed from it.\n")
    L.append(f"Setup: linear human SDOF falling {summ['height_m']:g} m (impact velocity "
             f"sqrt(2 g h)) onto an SDOF floor (interactive, 2-DOF) and onto rigid ground "
             f"(non-interactive), same human parameters; main run {main_tag}; "
             f"{summ['n_cases']} interactive cases. Human masses "
             f"{_grid(results, 'human_mass_kg')} kg (the paper's 3-100 kg at 10 kg intervals, "
             "with both ends included), frequencies "
             f"{_grid(results, 'human_freq_hz')} Hz. Each case's window starts at one human "
             "period and doubles until the contact has ended; "
             f"{summ['n_peak_not_reached']} case(s) still in contact at the longest window "
             "(flagged `peak_reached = False`). Wall time of the six sweeps in this run: "
             f"{summ['seconds_sweeps']:.1f} s (including any numba compilation; "
             "`benchmarks/bench_floors.py` measures them warm).\n")
    L.append("IPE = (F_max,non-int - F_max,int) / F_max,non-int x 100 (eq. 10) with F the "
             "force between the human and floor DOFs (spring + damper, compression "
             "positive; the interactive peak of the paper's §4). `IPE_net` uses the paper's "
             "m_c a_c instead, i.e. that force minus the human's weight (F - m_h g) in both "
             "peaks.\n")
    L.append("## The paper's claims next to this project's numbers\n")
    L.append("| claim (paper) | paper | this project | where (swept value, m_h, f_h) | "
             "IPE_net |")
    L.append("|---|---|---|---|---|")
    for name, scope, paper, text_ in PAPER_CLAIMS:
        s = sw.get(name)
        if s is None:
            continue
        key = "ipe_max_band_pct" if scope == "band" else "ipe_max_pct"
        at = s["ipe_max_band_at"] if scope == "band" else s["ipe_max_at"]
        L.append(f"| {text_} | {paper:g} % | {_num(s[key])} % | {_at(at)} | "
                 f"{_num(s['ipe_net_max_pct'])} % |")
    L.append(f"| conclusion (iv): up to 38 % over all floors | 38 % | "
             f"{_num(summ['ipe_max_pct'])} % (max over the six sweeps) | "
             f"{_at(_argmax_sweep(sw))} | "
             f"{_num(max((v['ipe_net_max_pct'] or -1e9) for v in sw.values()))} % |")
    L.append("")
    L.append("Sensitivity to the human frequency (paper: IPE most sensitive to f_h for "
             "5 < f_h < 20 Hz). `slope` = mean |dIPE/df_h| along the human-frequency axis; "
             "`spread` = mean range of IPE across the swept values at fixed (m_h, f_h); "
             "each inside the 5-20 Hz band and above 20 Hz. Last column: share of the "
             "(swept value, f_h) lines on which IPE does not decrease as m_h grows (paper: "
             "IPE increases with m_h).\n")
    L.append("| sweep | IPE max (%) | IPE min (%) | slope 5-20 Hz (pp/Hz) | slope > 20 Hz "
             "(pp/Hz) | spread 5-20 Hz (pp) | spread > 20 Hz (pp) | IPE non-decreasing in "
             "m_h |")
    L.append("|---|---|---|---|---|---|---|---|")
    for name in SWEEP_NAMES:
        s = sw.get(name)
        if s is None:
            continue
        frac = s.get("frac_nondecreasing_in_mass")
        L.append(f"| ({s['panel']}) {name} | {_num(s['ipe_max_pct'])} | "
                 f"{_num(s['ipe_min_pct'])} | {_num(s.get('slope_band_pp_per_hz'), '.3f')} | "
                 f"{_num(s.get('slope_above_pp_per_hz'), '.3f')} | "
                 f"{_num(s.get('spread_band_pp'), '.2f')} | "
                 f"{_num(s.get('spread_above_pp'), '.2f')} | "
                 f"{_num(None if frac is None else 100 * frac, '.0f')} % |")
    L.append("")
    L.extend(_qualitative_section(sw))
    if ev:
        L.append("## Evidence 1: coupling scheme and time step\n")
        L.append("The same six sweeps rerun with the other coupling scheme (the paper's "
                 "staggered agent-based exchange, §3.2 steps I-IX, vs the coupled monolithic "
                 "Newmark solve) and other time steps. Max IPE (%) per sweep (5-20 Hz band "
                 "for (a), (b), as the paper's claims):\n")
        L.append("| run | " + " | ".join(f"({PANELS[n]})" for n in SWEEP_NAMES if n in sw)
                 + " |")
        L.append("|---" * (1 + len(sw)) + "|")
        rows = [(f"**{main_tag}** (main)", {n: (sw[n]["ipe_max_band_pct"] if n.endswith("zeta")
                                                else sw[n]["ipe_max_pct"]) for n in sw})]
        for variant in sorted(ev, key=lambda v: (ev[v]["coupling"], ev[v]["dt"])):
            e = ev[variant]
            rows.append((f"{e['coupling']}, dt = {e['dt']:g} s",
                         {n: (e["ipe_max_band_pct"][n] if n.endswith("zeta")
                              else e["ipe_max_pct"][n]) for n in e["ipe_max_pct"]}))
        for label, vals in rows:
            L.append(f"| {label} | " + " | ".join(_num(vals.get(n)) for n in SWEEP_NAMES
                                                   if n in sw) + " |")
        L.append("")
    L.extend(_free_mass_section(results))
    L.extend(_released_section(summ))
    L.extend(_differences(results))
    return "\n".join(L) + "\n"


def _grid(results: Mapping[str, Any], key: str) -> str:
    for e in results["sweeps"].values():
        return ", ".join(f"{v:g}" for v in np.asarray(e[key], float))
    return "n/a"


def _at(at: Mapping[str, Any] | None) -> str:
    if not at:
        return "n/a"
    return ", ".join(f"{k} = {v:g}" if isinstance(v, (int, float)) else f"({v})"
                     for k, v in at.items())


def _argmax_sweep(sw: Mapping[str, Any]) -> dict[str, Any]:
    best = max((v for v in sw.values() if v["ipe_max_pct"] is not None),
               key=lambda v: v["ipe_max_pct"], default=None)
    if best is None:
        return {}
    return {"panel": best["panel"], **best["ipe_max_at"]}


def _pct(x: Any) -> str:
    return "n/a" if x is None else f"{100 * x:.0f} %"


def _qualitative_section(sw: Mapping[str, Any]) -> list[str]:
    """The paper's qualitative statements, each next to the measure that tests it."""
    def get(name: str, key: str) -> Any:
        return sw.get(name, {}).get(key)

    def ratio(name: str, a: str, b: str) -> str:
        x, y = get(name, a), get(name, b)
        if x is None or y is None:
            return "n/a"
        return f"{x:.3g} vs {y:.3g}"

    rows = [
        ("IPE increases when m_h increases (a, b)",
         "share of (zeta_h, f_h) lines with IPE non-decreasing in m_h",
         f"(a) {_pct(get('building_zeta', 'frac_nondecreasing_in_mass'))}, "
         f"(b) {_pct(get('raised_zeta', 'frac_nondecreasing_in_mass'))}"),
        ("IPE more sensitive to f_h for 5 < f_h < 20 Hz (a, b)",
         "mean abs(dIPE/df_h), 5-20 Hz vs > 20 Hz (pp/Hz)",
         f"(a) {ratio('building_zeta', 'slope_band_pp_per_hz', 'slope_above_pp_per_hz')}; "
         f"(b) {ratio('raised_zeta', 'slope_band_pp_per_hz', 'slope_above_pp_per_hz')}"),
        ("IPE in general increases as zeta_h increases (a, b)",
         "share of (m_h, f_h) points with IPE non-decreasing in zeta_h",
         f"(a) {_pct(get('building_zeta', 'frac_nondecreasing_in_swept'))}, "
         f"(b) {_pct(get('raised_zeta', 'frac_nondecreasing_in_swept'))}"),
        ("IPE not very sensitive to zeta_h (a, b)",
         "mean range of IPE over zeta_h at fixed (m_h, f_h), 5-20 Hz vs > 20 Hz (pp)",
         f"(a) {ratio('building_zeta', 'spread_band_pp', 'spread_above_pp')}; "
         f"(b) {ratio('raised_zeta', 'spread_band_pp', 'spread_above_pp')}"),
        ("lower floor-to-human mass ratio, larger IPE (c, d)",
         "share of (m_h, f_h) points with IPE non-increasing in m_s",
         f"(c) {_pct(get('building_mass', 'frac_nonincreasing_in_swept'))}, "
         f"(d) {_pct(get('raised_mass', 'frac_nonincreasing_in_swept'))}"),
        ("IPE generally increases as f_s decreases (e, f)",
         "share of (m_h, f_h) points with IPE non-increasing in f_s",
         f"(e) {_pct(get('building_freq', 'frac_nonincreasing_in_swept'))}, "
         f"(f) {_pct(get('raised_freq', 'frac_nonincreasing_in_swept'))}"),
        ("IPE more sensitive to f_s when 5 < f_h < 20 Hz (e, f)",
         "mean range of IPE over f_s at fixed (m_h, f_h), 5-20 Hz vs > 20 Hz (pp)",
         f"(e) {ratio('building_freq', 'spread_band_pp', 'spread_above_pp')}; "
         f"(f) {ratio('raised_freq', 'spread_band_pp', 'spread_above_pp')}"),
    ]
    L = ["The paper's qualitative statements (§5), each with the measure computed here:\n",
         "| paper | measure | this project |", "|---|---|---|"]
    L += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    L.append("")
    return L


def _free_mass_section(results: Mapping[str, Any]) -> list[str]:
    sw = results["summary"]["sweeps"]
    L = ["## Evidence 2: the size of the effect in closed form\n",
         "An undamped human hitting a *free* floor mass (floor spring removed) peaks at "
         "v0 sqrt(k mu), mu = m_h m_s/(m_h + m_s), against v0 sqrt(k m_h) on rigid ground: "
         "IPE = 1 - sqrt(m_s/(m_h + m_s)) (the momentum exchange of paper §4, mechanism 1). "
         "For the heaviest human and the lightest floor of each sweep:\n",
         "| sweep | m_h (kg) | m_s (kg) | closed-form IPE (%) | this project, max (%) | "
         "paper (%) |", "|---|---|---|---|---|---|"]
    paper = {n: p for n, _, p, _ in PAPER_CLAIMS}
    for name in SWEEP_NAMES:
        e = results["sweeps"].get(name)
        if e is None:
            continue
        sweep: Sweep = e["sweep"]
        mh = float(np.max(e["human_mass_kg"]))
        ms = float(np.min(sweep.values)) if sweep.varied == "floor_mass" else sweep.floor_params[0]
        L.append(f"| ({sweep.panel}) {name} | {mh:g} | {ms:g} | "
                 f"{free_mass_estimate_pct(mh, ms):.1f} | {_num(sw[name]['ipe_max_pct'])} | "
                 f"{_num(paper.get(name))} |")
    L.append("")
    return L


def _released_section(summ: Mapping[str, Any]) -> list[str]:
    rel = summ.get("released_floor") or {}
    if not rel:
        return []
    paper = {n: p for n, _, p, _ in PAPER_CLAIMS}
    L = ["## Evidence 3: a reading of the paper's floor equation\n",
         "Eq. 6 of the paper carries the floor's weight (m_f g) on its right-hand side, so "
         "its x_f is measured from the unloaded spring. If the floor also *starts* there "
         "(x_f(0) = 0, at rest) its weight acts from t = 0 and it falls away from the human "
         "during the impact. This project starts the floor at its static equilibrium "
         "(CONTRACTS.md). Both readings solved independently (scipy DOP853) for the "
         "heaviest human, f_h in 5-20 Hz and every swept value; max IPE (%):\n",
         "| sweep | cases | floor at equilibrium (project) | floor released unloaded | "
         "released: where | paper | equilibrium vs kernel (pp) |",
         "|---|---|---|---|---|---|---|"]
    for name in SWEEP_NAMES:
        r = rel.get(name)
        if r is None:
            continue
        L.append(f"| ({PANELS[name]}) {name} | {r['n_cases']} | "
                 f"{_num(r['ipe_max_equilibrium_pct'])} | {_num(r['ipe_max_released_pct'])} | "
                 f"{_at(r['released_at'])} | {_num(paper.get(name))} | "
                 f"{r['max_abs_diff_vs_kernel_pp']:.1e} |")
    L.append("")
    return L


def _differences(results: Mapping[str, Any]) -> list[str]:
    """Where this project differs from the paper, and what the evidence above shows."""
    summ = results["summary"]
    sw, ev = summ["sweeps"], summ.get("evidence", {})
    L = ["## Where the numbers differ, and why\n"]
    gaps = []
    for name, scope, paper, _ in PAPER_CLAIMS:
        s = sw.get(name)
        if s is None:
            continue
        ours = s["ipe_max_band_pct"] if scope == "band" else s["ipe_max_pct"]
        if ours is not None:
            gaps.append((name, paper, ours))
    if gaps:
        L.append("- **Paper vs project** (max IPE): " + "; ".join(
            f"({PANELS[n]}) paper {p:g} %, here {_num(o)} % (ratio {o / p:.2f})"
            for n, p, o in gaps) + f"; conclusion (iv) 38 %, here {_num(summ['ipe_max_pct'])} %.")
    for coupling in COUPLINGS:
        vals = [v for v in ev.values() if v["coupling"] == coupling]
        if not vals:
            continue
        diffs = [abs(v["ipe_max_pct"][n] - sw[n]["ipe_max_pct"]) for v in vals for n in sw
                 if v["ipe_max_pct"].get(n) is not None and sw[n]["ipe_max_pct"] is not None]
        dts = ", ".join(f"{v['dt']:g}" for v in sorted(vals, key=lambda v: v["dt"]))
        if diffs:
            L.append(f"- **Coupling scheme / time step** ({coupling}, dt = {dts} s): the "
                     f"largest change of any sweep's max IPE from the main run is "
                     f"{max(diffs):.2f} percentage points (Evidence 1).")
    zs = [(n, sw[n].get("frac_nondecreasing_in_swept")) for n in ("building_zeta", "raised_zeta")
          if n in sw and sw[n].get("frac_nondecreasing_in_swept") is not None]
    if zs:
        L.append("- **Human damping**: IPE is non-decreasing in zeta_h at " + ", ".join(
            f"({PANELS[n]}) {_pct(v)}" for n, v in zs) + " of the (m_h, f_h) points (paper: "
            "'in general increases as zeta_h increases'); see Fig. 9(a, b) for where the "
            "order of the zeta_h curves changes with f_h.")
    net = max((v["ipe_net_max_pct"] or -1e9) for v in sw.values())
    L.append(f"- **Definition of the force**: with the paper's m_c a_c (weight removed) the "
             f"largest IPE is {_num(net)} % against {_num(summ['ipe_max_pct'])} % (table "
             "above, last column).")
    L.append(f"- **Windows**: the longest window used was "
             f"{max(v['longest_window_s'] for v in sw.values()):g} s and "
             f"{summ['n_peak_not_reached']} case(s) were still in contact at its end.")
    L.append("- **Momentum exchange sets the scale**: Evidence 2 gives the IPE of a free "
             "floor mass from the mass ratio alone; compare its column with the project's "
             "and the paper's.")
    # Summary: how far the tested causes move the maxima, against the gaps to the paper.
    changes = [abs((sw[n]["ipe_net_max_pct"] or 0.0) - (sw[n]["ipe_max_pct"] or 0.0))
               for n in sw]
    for v in ev.values():
        changes += [abs(v["ipe_max_pct"][n] - sw[n]["ipe_max_pct"]) for n in sw
                    if v["ipe_max_pct"].get(n) is not None and sw[n]["ipe_max_pct"] is not None]
    if gaps and changes:
        smallest_gap = min(p - o for _, p, o in gaps)
        verdict = ("smaller than every gap to the paper, so none of them explains the gaps"
                   if max(changes) < smallest_gap else
                   "as large as some gaps to the paper, so they may explain part of them")
        est = {}
        for n, e in results["sweeps"].items():
            sweep: Sweep = e["sweep"]
            ms = (float(np.min(sweep.values)) if sweep.varied == "floor_mass"
                  else sweep.floor_params[0])
            est[n] = free_mass_estimate_pct(float(np.max(e["human_mass_kg"])), ms)
        ours_r = [sw[n]["ipe_max_pct"] / est[n] for n in est if sw[n]["ipe_max_pct"]]
        paper_r = [p / est[n] for n, p, _ in gaps if n in est]
        L.append(f"- **Summary**: coupling scheme, time step and force definition move a "
                 f"sweep's max IPE by at most {max(changes):.2f} percentage points, "
                 f"{verdict} (smallest gap {smallest_gap:.1f} pp). The project's maxima are "
                 f"{min(ours_r):.2f}-{max(ours_r):.2f} times the closed-form free-mass IPE of "
                 f"Evidence 2, the paper's {min(paper_r):.2f}-{max(paper_r):.2f} times it.")
    rel = summ.get("released_floor") or {}
    if rel:
        pairs = [(n, rel[n]["ipe_max_equilibrium_pct"], rel[n]["ipe_max_released_pct"])
                 for n in SWEEP_NAMES
                 if n in rel and rel[n]["ipe_max_released_pct"] is not None]
        L.append("- **Floor initial condition** (Evidence 3): releasing the floor from its "
                 "unloaded position changes the 5-20 Hz maxima to " + "; ".join(
                     f"({PANELS[n]}) {_num(e)} -> {_num(r)} %" for n, e, r in pairs)
                 + ". This is one reading of eq. 6, not a confirmed cause; the paper gives "
                   "neither its initial floor state nor its time step.")
    L.append("")
    return L


def write_report(archive_path: str | os.PathLike, out_md: str | os.PathLike, /) -> str:
    """Write the reproduction notes for the study in ``archive_path`` to ``out_md``.

    Returns the Markdown text. Raises ArchiveError if the study is missing.
    """
    text = report_text(read_results(archive_path))
    arc.write_text_atomic(out_md, text)
    return text


def text(summary_: Mapping[str, Any], /) -> str:
    """Short human-readable form of :func:`run`'s summary (the CLI without --json)."""
    lines = [f"floors: {summary_.get('status', '')} ({summary_['coupling']}, dt = "
             f"{summary_['dt_s']:g} s, {summary_['n_cases']} cases, "
             f"{summary_['seconds_sweeps']:.1f} s)"]
    for name in [n for n in SWEEP_NAMES if n in summary_["sweeps"]]:
        s = summary_["sweeps"][name]
        lines.append(f"  ({s['panel']}) {name:14s} IPE max {_num(s['ipe_max_pct'])} % "
                     f"(5-20 Hz: {_num(s['ipe_max_band_pct'])} %) at {_at(s['ipe_max_at'])}"
                     + (f"  [{s['n_peak_not_reached']} not reached]"
                        if s["n_peak_not_reached"] else ""))
    if "archive" in summary_:
        lines.append(f"  archive: {summary_['archive']}")
    for p in summary_.get("figures", []):
        lines.append(f"  figure: {p}")
    if "report" in summary_:
        lines.append(f"  report: {summary_['report']}")
    return "\n".join(lines)


def case_text(result: Mapping[str, Any], /) -> str:
    """Short human-readable form of :func:`case` (the CLI without --json)."""
    h, f = result["human"], result["floor"]
    return "\n".join([
        f"human {h['mass_kg']:g} kg, {h['freq_hz']:g} Hz, zeta {h['zeta']:g}; floor "
        f"{f['mass_kg']:g} kg, {f['freq_hz']:g} Hz, zeta {f['zeta']:g}; height "
        f"{result['height_m']:g} m ({result['coupling']}, dt = {result['dt_s']:g} s)",
        f"  peak interactive     {result['peak_interactive_N']:.1f} N "
        f"(at {1e3 * result['t_peak_interactive_s']:.2f} ms)",
        f"  peak non-interactive {result['peak_noninteractive_N']:.1f} N "
        f"(at {1e3 * result['t_peak_noninteractive_s']:.2f} ms)",
        f"  IPE {result['ipe_pct']:.2f} %" + ("" if result["peak_reached"] else
                                              "  (contact had not ended: peak not certain)"),
    ])

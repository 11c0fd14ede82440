"""Falls on floors, the stage: run the study of paper §5 (Fig. 9) and store it in ``/floors``.

The numerics (the six sweeps, the IPE of eq. 10, the released-floor reference) are in
:mod:`pipeline.model.floors`; this module reads the config, runs them under one
:func:`pipeline.parallel.mapper`, writes the archive and gives the summary. Figures and
the reproduction notes are made from the stored study by :mod:`pipeline.reporting.floors`
(``write_figures(read_results(path), folder)``, ``write_report(path, md)``).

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

import os
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .. import config as cfgmod
from .. import parallel
from ..config import FloorsConfig
from ..errors import ArchiveError
from ..io import archive as arc
from ..model import floors as model
from ..model.floors import SWEEP_NAMES, VARIED_UNITS, Sweep
from ..progress import task
from . import _common

STAGE = "floors"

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
        scheduler: Any = None, jobs: int | None = None) -> dict[str, Any]:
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
        Where the kernel chunks run (:func:`pipeline.parallel.mapper`): None or
        'inprocess', 'processes', 'local' (a dask LocalCluster), a scheduler address
        ('tcp://HOST:PORT') or a ``distributed.Client``. The numbers do not depend on it.
    jobs
        Worker processes for 'processes' and 'local' (default: one per core).

    Returns
    -------
    dict
        The summary (also stored as ``/floors`` attr ``summary__json``; it records the
        ``scheduler`` used) plus ``status`` ('ran' or 'current') and ``archive``. Figures and
        notes are written by :mod:`pipeline.reporting.floors`, not here.

    Raises
    ------
    ConfigError
        Invalid config or scheduler (field ``scheduler``).
    ArchiveError
        If ``archive_path`` exists but is not an HDF5 file.
    """
    model.validate(config)
    archive_path = Path(archive_path)
    cfg = cfgmod.as_dict(config)
    input_hash = arc.content_hash([])
    if archive_path.exists() and not force:
        with arc.open_read(archive_path) as f:
            current = _common.skip_if_current(f, STAGE, config=cfg, input_hash=input_hash,
                                              force=force) and STAGE in f
        if current:
            return dict(summary(archive_path), status="current", archive=str(archive_path))
    t0 = time.perf_counter()
    variants = [(c, float(dt)) for c in config.evidence_couplings for dt in config.evidence_dt
                if not (c == config.coupling and dt == config.dt)] if config.evidence else []
    with parallel.mapper(scheduler, jobs=jobs) as m, \
            task("floors", unit="cases") as t:
        parts = _Parts(t, 1 + len(variants))
        main = model.compute_sweeps(config, mapper=m, on_progress=parts.next())
        seconds = time.perf_counter() - t0
        evidence = {}
        for coupling, dt in variants:
            evidence[_variant_name(coupling, dt)] = {
                "coupling": coupling, "dt": dt,
                "sweeps": model.compute_sweeps(config, mapper=m, coupling=coupling, dt=dt,
                                               on_progress=parts.next())}
        scheduler_name = m.name
    released = {}
    if config.evidence:
        with task("floors: released-floor check", len(main), unit="sweeps") as t:
            released = model.released_floor_check(main, config=config, on_progress=t.update)
    summ = _study_summary(main, evidence, config=config, seconds=seconds,
                          total_seconds=time.perf_counter() - t0)
    summ["released_floor"] = released
    summ["scheduler"] = scheduler_name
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
    return dict(summ, status="ran", archive=str(archive_path))


class _Parts:
    """One progress task over ``n`` runs of the same study (the main sweeps, then the
    evidence reruns): each run's ``(done, total)`` is added to the runs before it, and the
    runs still to come are counted as large as the first one."""

    def __init__(self, t: Any, n: int) -> None:
        self.t, self.n, self.i = t, n, -1
        self.before = 0      # cases of the runs that ended
        self.size = 0        # cases of the first run (the estimate for the others)
        self.last = 0        # total of the current run, as last told

    def next(self) -> Any:
        """The ``on_progress`` callback of the next run."""
        self.before += self.last
        self.last = 0
        self.i += 1

        def tell(done: int, total: int) -> None:
            self.last = total
            if self.i == 0:
                self.size = total
            rest = (self.n - 1 - self.i) * self.size
            self.t.update(self.before + done, self.before + total + rest)
        return tell


def _study_summary(main: Mapping[str, Any], evidence: Mapping[str, Any], *,
                   config: FloorsConfig, seconds: float, total_seconds: float
                   ) -> dict[str, Any]:
    per = {name: model.sweep_summary(e) for name, e in main.items()}
    ev = {}
    for variant, e in evidence.items():
        ev[variant] = {"coupling": e["coupling"], "dt": e["dt"],
                       "ipe_max_pct": {n: model.sweep_summary(x)["ipe_max_pct"]
                                       for n, x in e["sweeps"].items()},
                       "ipe_max_band_pct": {n: model.sweep_summary(x)["ipe_max_band_pct"]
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



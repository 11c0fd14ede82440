"""Export stage: the session as an MCAP log for Foxglove (``pipeline export-mcap``).

Channels: ``foxglove.*`` are Foxglove's official protobuf schemas, ``pipeline.*`` JSON
schemas of ``schemas/mcap/`` (:mod:`pipeline.io.mcaplog`; header profile ``foxglove``;
frames, lifetimes and the arrow's scale in :mod:`pipeline.stages._mcap_channels`):

========================  =====================  ==============================================
topic                     schema                 messages
========================  =====================  ==============================================
``/trial``                pipeline.TrialInfo     one per trial (also failed ones), at its start
``/plate``                pipeline.PlateSample   one flat message per plate sample (Fx..Mz in
                                                 N, N*m; COP m): plot ``/plate.Fz``
``/peaks``                pipeline.TrialPeaks    one flat message per measured trial: F_*, t_*
``/tf``                   foxglove.FrameTransform  lab -> plate, at each trial's first sample
``/plate/scene``          foxglove.SceneUpdate   plate outline (frame plate) and the ground
                                                 reaction arrow at the CoP (frame lab)
``/markers``              pipeline.MarkerFrame   one per motion-capture frame (m, lab frame)
``/markers/scene``        foxglove.SceneUpdate   the same frames as spheres (frame lab)
``/events``               foxglove.Log           ingest failures, screen verdicts, impact
                                                 (screen) and A-D (peaks) per trial
``/model/<model>``        pipeline.ModelSample   representative trials: simulated child and
                                                 plate force of each identified model and of
                                                 the diagnosis's augmented model
``/residual/<model>``     pipeline.Residual      measured - simulated plate force at the
                                                 measured samples of the representative trial
========================  =====================  ==============================================

Time base. Trials are laid one after another on one time axis, in manifest order, so that
they never overlap: trial *i* starts at a whole second ``origin_i`` at least
``config.trial_gap_s`` after the end of trial *i-1*, and a sample recorded at ``t`` s
since the start of its recording is logged at ``origin_i + t``. The first trial starts at
log time 0 (the epoch; the recordings carry no wall-clock time). Every message's
``timestamp`` equals its log time; ``/trial`` messages carry ``log_offset_s`` so that a
trial can be found in Foxglove. Model and residual messages are aligned at the measured
impact instant (screen's sub-sample ``impact_time_s``): log time ``origin_i +
impact_time_s + t_since_impact``.

Where the simulated histories come from, in this order:

1. stored histories in the archive: a group ``<model group>/history/<test>`` or the
   validate stage's ``/validate/per_test/<test>/models/<model>/<primary coupling>/history``
   holding datasets ``t`` (s since first contact), ``plate_force`` (N) and optionally
   ``child_force`` (N). ``<model group>`` is ``/identify/<model>``;
2. the identify stage's fit ``/identify/<model>/fit`` for the identification test;
3. otherwise, for ``/identify/<model>``, a simulation with the engine from the identified
   parameters (see :func:`simulate_identified`).

The diagnosis's augmented model: ``/diagnose/<baseline>/curves/<height>`` (datasets ``t``
since impact, ``measured``, ``baseline``, ``augmented`` at the measured samples, attr
``trial_id``) gives topics ``/model/augmented_<baseline>`` (plate force of the augmented
model) and ``/residual/augmented_<baseline>`` (its measured - augmented), logged on the
named trial's time base.

The residual is the measured vertical force, tared as every consumer tares it (the one
tare definition, ``[screen] tare_s`` and ``tare_guard_s``, read through
:class:`~pipeline.stages._common.ArchiveView`; the model force is tared too), minus the
simulated plate force interpolated at the measured sample instants.

The export does not modify the archive: its input hash and configuration are recorded in
the MCAP file's ``pipeline`` metadata record, and a rerun with both unchanged is skipped.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from .. import __version__
from ..config import ExportConfig, as_dict
from ..errors import ArchiveError
from ..io import archive as arc
from ..io import mcaplog
from ..model.identification import fitted_curve
from ..progress import progress
from . import _mcap_channels as _mcap
from ._common import ArchiveView, hash_groups

STAGE = "export"
#: Bump when the channel layout changes, so existing files are rewritten.
EXPORT_FORMAT = "3"
PLATE_FIELDS = _mcap.PLATE_FIELDS


def inputs(f: h5py.File, /) -> list[str]:
    """Archive groups the export reads."""
    return ["session", "trials", "tests", "identify", "validate", "diagnose"]


def _input_hash(f: h5py.File, config: ExportConfig) -> str:
    return arc.content_hash(hash_groups(f, inputs(f)), as_dict(config), EXPORT_FORMAT)


def _group(f: h5py.File, path: str) -> h5py.Group | None:
    obj = f.get(path)
    return obj if isinstance(obj, h5py.Group) else None


def _history(g: h5py.Group | None) -> dict[str, np.ndarray] | None:
    if g is None or "t" not in g or "plate_force" not in g:
        return None
    out = {"t": np.asarray(g["t"][()], float), "plate_force": np.asarray(g["plate_force"][()],
                                                                         float)}
    if "child_force" in g:
        out["child_force"] = np.asarray(g["child_force"][()], float)
    return out


def stored_history(f: h5py.File, /, *, model_group: str, model: str, test: str
                   ) -> dict[str, np.ndarray] | None:
    """A stored simulated history of ``test`` for a model (see the module docstring).

    Looked up, in order: ``<model_group>/history/<test>``, ``<model_group>/histories/<test>``,
    ``/validate/<model>/<test>`` (datasets ``t``, ``plate_force``, ``child_force``), and the
    identify stage's own fit ``<model_group>/fit`` (``curve_t``, ``curve_plate_force``,
    ``curve_child_force``) when ``<model_group>`` was identified on ``test``. The returned
    ``t`` is in s since the measured impact instant (identify's fitted time offset, if
    any, removed).
    """
    primary = str(f["validate"].attrs.get("primary_coupling", "")) if "validate" in f else ""
    for path in (f"{model_group}/history/{test}", f"{model_group}/histories/{test}",
                 f"/validate/per_test/{test}/models/{model}/{primary}/history"):
        h = _history(_group(f, path))
        if h is not None:
            return h
    g, fit = _group(f, model_group), _group(f, f"{model_group}/fit")
    if g is not None and fit is not None and str(g.attrs.get("test", "")) == test \
            and "curve_t" in fit and "curve_plate_force" in fit:
        offset = float(g.attrs.get("time_offset_s", 0.0))
        out = {"t": np.asarray(fit["curve_t"][()], float) - offset,
               "plate_force": np.asarray(fit["curve_plate_force"][()], float)}
        if "curve_child_force" in fit:
            out["child_force"] = np.asarray(fit["curve_child_force"][()], float)
        return out
    return None


def simulate_identified(view: ArchiveView, model: str, test: str, drop_height_m: float,
                         dt: float) -> dict[str, np.ndarray] | None:
    """Simulate ``test`` with the parameters the identify stage stored for ``model``.

    Uses the identification's model (:func:`pipeline.model.identification.fitted_curve`:
    body from ``parameters/*_si``, the session's datasheet plate from the archive view,
    the recorded coupling scheme) with the impact velocity
    sqrt(2 g h) of this test's drop height (``g`` as identify recorded it); 30 ms after
    first contact, every ``dt`` s.
    Returns None when the stage stored no parameters for ``model``.

    Raises
    ------
    ArchiveError
        If the stored parameters do not fit the model, or the session has no valid plate.
    """
    f = view.f
    g = _group(f, f"/identify/{model}")
    if g is None or "parameters" not in g:
        return None
    params = arc.read_dict(g["parameters"])
    si = {k[:-3]: float(v) for k, v in params.items() if k.endswith("_si")}
    coupling = str(g.attrs.get("coupling", "monolithic"))
    grav = view.identify_config(model).g  # the g identify used, not a default of its own
    try:
        curve = fitted_curve(model, si, view.surface,
                             impact_velocity=math.sqrt(2 * grav * drop_height_m), dt=dt,
                             coupling=coupling, duration=0.03, sample_times=np.zeros(1),
                             g=grav)
    except (KeyError, TypeError) as exc:  # parameters of another layout
        raise ArchiveError(f"cannot simulate the identified {model} model: {exc}",
                           file=f.filename, field=f"identify/{model}/parameters") from None
    return {k: np.asarray(curve[k], float) for k in ("t", "plate_force", "child_force")}


def _ceil_s(t: float) -> float:
    return float(math.ceil(t - 1e-9))


def time_bases(f: h5py.File, /, *, gap_s: float) -> dict[str, tuple[float, float, float]]:
    """``{trial_id: (origin_s, first_sample_s, last_sample_s)}`` on the log's time axis.

    See the module docstring: trials follow each other in manifest order, each starting at
    a whole second at least ``gap_s`` after the previous one ends; a failed trial takes a
    slot of ``gap_s``.
    """
    out: dict[str, tuple[float, float, float]] = {}
    next_free = 0.0
    for tid in arc.trial_ids(f, status=None):
        g = f["trials"][tid]
        starts, ends = [], []
        for stream in ("raw/plate", "raw/markers"):
            if stream in g and len(g[stream]):
                d = next(iter(g[stream].values()))
                starts.append(float(d.attrs["starting_time"]))
                ends.append(float(d.attrs["starting_time"]) + (d.shape[0] - 1) / float(
                    d.attrs["rate"]))
        t0, t1 = (min(starts), max(ends)) if starts else (0.0, 0.0)
        origin = _ceil_s(next_free - t0)
        out[tid] = (origin, t0, t1)
        next_free = origin + t1 + gap_s
    return out


def _trial_context(f: h5py.File) -> tuple[dict[str, str], dict[str, Any]]:
    """``({trial_id: test it represents}, {test: represent attrs})``."""
    rep, tests = {}, {}
    for test in (f["tests"] if "tests" in f else {}):
        g = _group(f, f"tests/{test}/represent")
        if g is not None:
            a = arc.read_dict(g)
            tests[test] = a
            if a.get("representative"):
                rep[str(a["representative"])] = test
    return rep, tests


def model_sources(f: h5py.File, /) -> list[tuple[str, str]]:
    """``[(model name, archive group)]`` of the identified models."""
    return [(m, f"/identify/{m}") for m in sorted(f["identify"])] if "identify" in f else []


def augmented_curves(f: h5py.File, /) -> dict[str, list[dict[str, Any]]]:
    """``{trial_id: [{model, t, measured, augmented, baseline}]}`` from the diagnosis."""
    out: dict[str, list[dict[str, Any]]] = {}
    for baseline in (f["diagnose"] if "diagnose" in f else []):
        curves = _group(f, f"/diagnose/{baseline}/curves")
        for _h, c in (curves.items() if curves is not None else []):
            if not {"t", "measured", "augmented"} <= set(c):
                continue
            out.setdefault(str(c.attrs.get("trial_id", "")), []).append(
                {"model": f"augmented_{baseline}", **{k: np.asarray(c[k][()], float)
                                                      for k in c}})
    return out


def _model_channels(log: mcaplog.McapLog, model: str) -> tuple[str, str]:
    """Declare ``/model/<model>`` and ``/residual/<model>``; return the two topics."""
    topic, rtopic = f"/model/{model}", f"/residual/{model}"
    log.channel(topic, schema="pipeline.ModelSample")
    log.channel(rtopic, schema="pipeline.Residual")
    return topic, rtopic


def _residual(tid: str, test: str, model: str, t_since_impact: float, measured: float,
              simulated: float) -> dict[str, Any]:
    """One ``pipeline.Residual`` message (measured tared force minus the model's, N)."""
    return {"trial_id": tid, "test": test, "model": model,
            "t_since_impact": float(t_since_impact), "measured": float(measured),
            "simulated": float(simulated), "residual": float(measured - simulated)}


def _write_augmented(log: mcaplog.McapLog, trial: Any, origin: float, test: str,
                     impact: float, curves: list[dict[str, Any]]) -> set[str]:
    written = set()
    for c in curves:
        model = c["model"]
        topic, rtopic = _model_channels(log, model)
        for ts, aug, meas in zip(c["t"], c["augmented"], c["measured"]):
            t_ns = mcaplog.seconds_to_ns(origin + impact + ts)
            log.write(topic, log_time_ns=t_ns, message={
                "trial_id": trial.trial_id, "test": test, "model": model,
                "t_since_impact": float(ts), "plate_force": float(aug), "child_force": None})
            log.write(rtopic, log_time_ns=t_ns,
                      message=_residual(trial.trial_id, test, model, ts, meas, aug))
        written.add(model)
    return written


def run(archive_path: str | Path, /, *, out: str | Path, config: ExportConfig | None = None,
        force: bool = False) -> dict[str, Any]:
    """Write the MCAP log of the archive to ``out`` (atomically).

    Parameters
    ----------
    archive_path : path
        The session archive (read only).
    out : path
        The ``.mcap`` file to write.
    config : ExportConfig, optional
        Defaults if None.
    force : bool
        Rewrite even if the file is current.

    Returns
    -------
    dict
        ``out``, ``skipped``, ``input_hash``, ``trials``, ``messages`` ({topic: count}),
        ``models`` (exported model names), ``representative`` ({test: trial id}),
        ``time_base`` (how log times are laid out).

    Raises
    ------
    ArchiveError
        If the archive is missing or invalid.
    ConfigError
        On an unknown compression.
    """
    config = config or ExportConfig()
    out = Path(out)
    with arc.open_read(archive_path) as f:
        input_hash = _input_hash(f, config)
        meta = mcaplog.read_metadata(out).get("pipeline", {}) if out.exists() else {}
        if (not force and meta.get("input_hash") == input_hash
                and meta.get("config") == arc.dumps(as_dict(config))):
            return {**summary(out), "skipped": True}
        result = _write(f, out, config, input_hash)
    return {**result, "skipped": False}


def _write(f: h5py.File, out: Path, config: ExportConfig, input_hash: str) -> dict[str, Any]:
    bases = time_bases(f, gap_s=config.trial_gap_s)
    view = ArchiveView(f)
    rep_of, tests = _trial_context(f)
    models = model_sources(f)
    augmented = augmented_curves(f)
    ns = mcaplog.seconds_to_ns
    exported_models: set[str] = set()
    with mcaplog.open_log(out, compression=config.compression) as log:
        log.metadata("pipeline", {"input_hash": input_hash,
                                  "config": arc.dumps(as_dict(config)),
                                  "package_version": __version__,
                                  "export_format": EXPORT_FORMAT,
                                  "archive": str(Path(f.filename).name),
                                  "time_base": "sequential trials, see pipeline.stages.export"})
        _mcap.declare(log, markers=config.markers)
        for tid in progress(arc.trial_ids(f, status=None), label="export", unit="trials"):
            g = f["trials"][tid]
            origin, t0, t1 = bases[tid]
            row = view.manifest(tid)
            screen = view.screen(tid) if "screen" in g else {}
            source = str(g.attrs.get("source", ""))
            _mcap.write_trial(log, tid, ns(origin + t0), row=row, status=str(g.attrs["status"]),
                              reason=str(g.attrs.get("reason", "")), source=source,
                              screen=screen, representative_of=rep_of.get(tid),
                              log_offset_s=origin + t0)
            if g.attrs["status"] != "read":
                continue
            trial = view.trial(tid)
            geo = _mcap.plate_geometry(trial, view.session, file=view.file)
            _mcap.write_frame(log, tid, ns(origin + t0), geo, lifetime_ns=ns(t1 - t0))
            _mcap.write_plate(log, trial, origin, str(row.get("test", "")), geo)
            if config.markers and trial.markers is not None:
                _mcap.write_markers(log, trial, origin)
            _mcap.write_results(log, tid, origin, t0, row=row, screen=screen, source=source,
                                peaks=view.peaks(tid) if "peaks" in g else {})
            if tid in rep_of:
                exported_models |= _write_models(view, log, tid, origin, rep_of[tid],
                                                 models, config)
            if tid in augmented:
                exported_models |= _write_augmented(log, trial, origin, view.test_of(tid),
                                                    view.impact_time_s(tid), augmented[tid])
        counts = dict(log.counts)
    return {"out": str(out), "input_hash": input_hash, "trials": len(bases),
            "messages": counts, "models": sorted(exported_models),
            "representative": {t: a.get("representative") for t, a in tests.items()},
            "time_base": f"sequential, whole-second origins, gap >= {config.trial_gap_s} s"}


def _write_models(view: ArchiveView, log: mcaplog.McapLog, tid: str, origin: float,
                  test: str, models: list[tuple[str, str]], config: ExportConfig) -> set[str]:
    """The model and residual channels of the representative trial ``tid`` of ``test``."""
    f = view.f
    impact = view.impact_time_s(tid)
    height = view.drop_height_m(tid)
    t_rel, tared = view.tared(tid)  # the measured side of every model's residual
    written = set()
    for model, group in models:
        hist = stored_history(f, model_group=group, model=model, test=test)
        if hist is None and group.startswith("/identify/"):
            hist = simulate_identified(view, model, test, height, config.sim_dt)
        if hist is None:
            continue
        written.add(model)
        topic, rtopic = _model_channels(log, model)
        child = hist.get("child_force")
        for i, ts in enumerate(hist["t"]):
            log.write(topic, log_time_ns=mcaplog.seconds_to_ns(origin + impact + ts), message={
                "trial_id": tid, "test": test, "model": model,
                "t_since_impact": float(ts), "plate_force": float(hist["plate_force"][i]),
                "child_force": None if child is None else float(child[i])})
        keep = (t_rel >= hist["t"][0]) & (t_rel <= hist["t"][-1])
        sim = np.interp(t_rel[keep], hist["t"], hist["plate_force"])
        t_abs = view.trial(tid).plate.time[keep]
        for tr, m, s, tabs in zip(t_rel[keep], tared[keep], sim, t_abs):
            log.write(rtopic, log_time_ns=mcaplog.seconds_to_ns(origin + tabs),
                      message=_residual(tid, test, model, tr, m, s))
    return written


def summary(out: str | Path, /) -> dict[str, Any]:
    """What an existing MCAP file holds: ``out``, ``messages`` per topic, ``input_hash``.

    Raises
    ------
    InputError
        If the file is not a readable MCAP file.
    """
    out = Path(out)
    counts = mcaplog.message_counts(out)
    meta = mcaplog.read_metadata(out).get("pipeline", {})
    return {"out": str(out), "input_hash": meta.get("input_hash"), "messages": counts}


__all__ = ["run", "summary", "inputs", "time_bases", "stored_history", "model_sources",
           "simulate_identified", "augmented_curves", "STAGE"]

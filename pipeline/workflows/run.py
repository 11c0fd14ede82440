"""The whole pipeline for one session, stage by stage (``pipeline run``).

``run(session, /, *, out, ...)`` calls every stage's own ``run()`` in order, then the
report::

    ingest -> screen -> peaks -> represent -> identify (linear, bilinear) -> validate
           -> diagnose (linear baseline) -> predict (held-out proof, /predict)
           -> tables (CSV + /tables)
           -> sensitivity (Sobol indices, /sensitivity)
           -> floors (defaults, then its Fig. 9 PNGs)
           -> export (MCAP) -> report (HTML, :mod:`pipeline.reporting.html`)

The session is loaded and checked (:func:`pipeline.io.session.load_session`) before any
stage runs: a mistyped path or a broken session.toml/manifest.csv fails at once.

Output layout in ``out``::

    out/archive.h5       the session archive (every stage's groups)
    out/floors.h5        the floors study (its own archive, independent of the session)
    out/floors_figures/  its Fig. 9 PNGs (:mod:`pipeline.reporting.floors`)
    out/session.mcap     the MCAP log (``export``)
    out/report/          index.html + PNG figures (``report``)
    out/tables/          one CSV per tidy table (``tables``)
    out/.stamps/<stage>  one small JSON file per stage, rewritten each time the stage ends
                         ran or current (status, seconds, key result, warnings); the
                         Makefile's targets (see README)
    out/.stamps/<stage>.failed  the same for a stage that failed or was not run (removed
                         when it completes): :func:`summary_from_stamps` reads both, so
                         ``make run`` ends with the same table as ``pipeline run``

The steps are :data:`STAGES` (name, the function called, what it needs, how to call it),
imported statically, each by its own loader function: ``pipeline run --only STAGE``
(``make run``'s one process per stage) imports that stage's modules only, not every
stage's (about 1 s of imports less per process), and :data:`STAGES` is built when first
used. Each step decides itself whether it is current (same inputs, same
config: ``stages._common.skip_if_current``); this module only tells "ran" from "current"
by looking at the stage records in ``/stages`` (or the written file) before and after the
call. A step that raises a pipeline error (or an OSError) is ``failed``, with the error's
type and message, and the steps that need it are ``not run``; any other exception is a
bug and propagates.

How each step is called::

    ingest.run(session, out=archive, config=cfg.ingest, force=force)
    screen|peaks|represent.run(archive, config=cfg.<stage>, force=force)
    validate|sensitivity.run(archive, config=cfg.<stage>, force=force, lock=lock)
    identify.run(archive, config=cfg.identify, model="linear"|"bilinear", force=force)
    diagnose.run(archive, config=cfg.diagnose, identify=cfg.identify,
                 baseline="linear", force=force)
    predict.run(archive, config=cfg.predict, identify=cfg.identify, force=force, lock=lock)
    tables.run(archive, out=out/tables, force=force)
    floors.run(out/floors.h5, config=cfg.floors, force=force), then
        reporting.floors.figures(out/floors.h5)          (redrawn unless current)
    export.run(archive, out=out/session.mcap, config=cfg.export, force=force)
    reporting.html.run(archive, out=out/report, config=cfg.report, floors=out/floors.h5,
                       force=force)

Every other step that writes ``archive.h5`` runs holding :func:`archive_lock`; ``lock``
is that lock for the three steps that take it only while they rewrite the archive (their
computation needs no other stage's result than what ``make run`` waits for, so it runs
beside identify and diagnose).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import difflib
import fcntl
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

import h5py

from .. import config as cfgmod
from ..errors import ArchiveError, ConfigError, PipelineError, error_fields
from ..io import archive as arc
from ..io.session import load_session
from ..progress import duration

ARCHIVE_NAME = "archive.h5"
FLOORS_NAME = "floors.h5"
MCAP_NAME = "session.mcap"
REPORT_DIR = "report"
TABLES_DIR = "tables"
STAMP_DIR = ".stamps"
FAILED_SUFFIX = ".failed"
#: The lock file of ``out/archive.h5``'s writers (:func:`archive_lock`).
LOCK_NAME = ".archive.lock"

#: Statuses a stage can end with. Stamps are written for the first two.
STATUSES = ("ran", "current", "failed", "not run")


@dataclass(frozen=True)
class Context:
    """What the calls need: paths, the loaded configuration, whether to force."""

    session: Path
    out: Path
    config: cfgmod.Config
    force: bool

    @property
    def archive(self) -> Path:
        return self.out / ARCHIVE_NAME

    @property
    def floors(self) -> Path:
        return self.out / FLOORS_NAME


Call = Callable[[Context], tuple[Any, dict[str, Any]]]


@dataclass(frozen=True)
class StageSpec:
    """One stage of the pipeline.

    Attributes
    ----------
    name : str
        The stage's name (``--from``/``--only`` value, stamp file name).
    run : callable
        The function called (a stage's ``run``, or a workflow step).
    requires : tuple of str
        Stages whose results this one reads; if one of them failed (or was not run
        because of a failure) in this run, this one is not run.
    calls : tuple of (label, Call)
        The ``run()`` calls making up the stage (identify: one per model).
    target : str
        Which file the stage writes: 'archive', 'floors', 'mcap', 'report' or 'tables'
        (the archive and the CSV folder).
    locks : str
        How the stage keeps other writers of ``archive.h5`` out (:func:`archive_lock`):
        'stage' (it holds the lock from start to end), 'write' (its ``run`` takes a
        ``lock`` and holds it only while it rewrites the archive, so its computation can
        go on beside another stage's: predict, sensitivity, validate) or 'none' (it
        never writes the archive).
    """

    name: str
    run: Callable[..., Any]
    requires: tuple[str, ...]
    calls: tuple[tuple[str, Call], ...]
    target: str = "archive"
    locks: str = "stage"


def _archive_call(section: str, **extra: Any) -> Call:
    def call(ctx: Context) -> tuple[Any, dict[str, Any]]:
        return ctx.archive, {"config": getattr(ctx.config, section), "force": ctx.force,
                             **extra}
    return call


def _ingest_call(ctx: Context) -> tuple[Any, dict[str, Any]]:
    """Ingest replaces an existing archive only with ``force``: ``pipeline run`` owns its
    output folder, so it forces ingest exactly when the archive is stale (other session
    files or ingest config); a current archive is left alone (ingest skips itself)."""
    force = ctx.force
    if not force and ctx.archive.exists() and h5py.is_hdf5(ctx.archive):
        from ..stages import ingest

        ih = arc.content_hash(ingest.inputs(ctx.session))
        with arc.open_read(ctx.archive) as f:
            force = not arc.stage_is_current(f, "ingest", config=cfgmod.as_dict(
                ctx.config.ingest), input_hash=ih)
    return ctx.session, {"out": ctx.archive, "config": ctx.config.ingest, "force": force}


def _diagnose_call(ctx: Context) -> tuple[Any, dict[str, Any]]:
    return ctx.archive, {"config": ctx.config.diagnose, "identify": ctx.config.identify,
                         "baseline": "linear", "force": ctx.force}


def _floors_call(ctx: Context) -> tuple[Any, dict[str, Any]]:
    return ctx.floors, {"config": ctx.config.floors, "force": ctx.force}


def run_floors(path: Path, /, *, config: cfgmod.FloorsConfig, force: bool = False
               ) -> dict[str, Any]:
    """The floors study into ``path`` and its Fig. 9 PNGs into ``floors_figures/`` beside it.

    The figures of a current study are reused when they all exist (as ``pipeline floors``
    does); otherwise they are drawn from the stored study.

    Returns
    -------
    dict
        The floors stage's summary plus ``figures`` (the PNG paths).

    Raises
    ------
    ConfigError, ArchiveError
        As :func:`pipeline.stages.floors.run`.
    """
    from ..reporting import floors as floors_report
    from ..stages import floors

    result = floors.run(path, config=config, force=force)
    current = isinstance(result, Mapping) and result.get("status") == "current"
    return {**result, "figures": floors_report.figures(path, reuse=current)}


def _export_call(ctx: Context) -> tuple[Any, dict[str, Any]]:
    return ctx.archive, {"out": ctx.out / MCAP_NAME, "config": ctx.config.export,
                         "force": ctx.force}


def _tables_call(ctx: Context) -> tuple[Any, dict[str, Any]]:
    return ctx.archive, {"out": ctx.out / TABLES_DIR, "force": ctx.force}


def _predict_call(ctx: Context) -> tuple[Any, dict[str, Any]]:
    return ctx.archive, {"config": ctx.config.predict, "identify": ctx.config.identify,
                         "force": ctx.force}


def _report_call(ctx: Context) -> tuple[Any, dict[str, Any]]:
    return ctx.archive, {"out": ctx.out / REPORT_DIR, "config": ctx.config.report,
                         "floors": ctx.floors, "force": ctx.force}


# One loader per stage: the function a step calls, imported when the step is built.
def _ingest() -> Callable[..., Any]:
    from ..stages import ingest
    return ingest.run


def _screen() -> Callable[..., Any]:
    from ..stages import screen
    return screen.run


def _peaks() -> Callable[..., Any]:
    from ..stages import peaks
    return peaks.run


def _represent() -> Callable[..., Any]:
    from ..stages import represent
    return represent.run


def _identify() -> Callable[..., Any]:
    from ..stages import identify
    return identify.run


def _validate() -> Callable[..., Any]:
    from ..stages import validate
    return validate.run


def _diagnose() -> Callable[..., Any]:
    from ..stages import diagnose
    return diagnose.run


def _predict() -> Callable[..., Any]:
    from ..stages import predict
    return predict.run


def _tables() -> Callable[..., Any]:
    from ..stages import tables
    return tables.run


def _sensitivity() -> Callable[..., Any]:
    from ..stages import sensitivity
    return sensitivity.run


def _floors() -> Callable[..., Any]:
    return run_floors


def _export() -> Callable[..., Any]:
    from ..stages import export
    return export.run


def _report() -> Callable[..., Any]:
    from ..reporting import html
    return html.run


#: name -> (loader, requires, calls, target, locks): :data:`STAGES` without the imports.
_TABLE: dict[str, tuple[Callable[[], Callable[..., Any]], tuple[str, ...],
                        tuple[tuple[str, Call], ...], str, str]] = {
    "ingest": (_ingest, (), (("ingest", _ingest_call),), "archive", "stage"),
    "screen": (_screen, ("ingest",), (("screen", _archive_call("screen")),), "archive",
               "stage"),
    "peaks": (_peaks, ("screen",), (("peaks", _archive_call("peaks")),), "archive", "stage"),
    "represent": (_represent, ("peaks",), (("represent", _archive_call("represent")),),
                  "archive", "stage"),
    "identify": (_identify, ("represent",),
                 (("identify linear", _archive_call("identify", model="linear")),
                  ("identify bilinear", _archive_call("identify", model="bilinear"))),
                 "archive", "stage"),
    "validate": (_validate, ("identify",), (("validate", _archive_call("validate")),),
                 "archive", "write"),
    "diagnose": (_diagnose, ("identify",), (("diagnose linear", _diagnose_call),), "archive",
                 "stage"),
    "predict": (_predict, ("represent",), (("predict", _predict_call),), "archive", "write"),
    "tables": (_tables, ("ingest",), (("tables", _tables_call),), "tables", "stage"),
    "sensitivity": (_sensitivity, ("ingest",),
                    (("sensitivity", _archive_call("sensitivity")),), "archive", "write"),
    "floors": (_floors, (), (("floors", _floors_call),), "floors", "none"),
    "export": (_export, ("ingest",), (("export", _export_call),), "mcap", "none"),
    "report": (_report, ("ingest",), (("report", _report_call),), "report", "none"),
}

STAGE_NAMES = tuple(_TABLE)


def _build(name: str, /) -> StageSpec:
    load, requires, calls, target, locks = _TABLE[name]
    return StageSpec(name, load(), requires, calls, target=target, locks=locks)


def __getattr__(name: str) -> Any:
    """:data:`STAGES`, every step in order, built (and kept) when first asked for."""
    if name == "STAGES":
        globals()["STAGES"] = table = tuple(_build(n) for n in STAGE_NAMES)
        return table
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _stages() -> tuple[StageSpec, ...]:
    """:data:`STAGES` (as set, e.g. by a test, or built now)."""
    table = globals().get("STAGES")
    return table if table is not None else __getattr__("STAGES")


def spec(name: str, /) -> StageSpec:
    """The :class:`StageSpec` called ``name`` (only its own stage's modules are imported,
    unless :data:`STAGES` has been built or set).

    Raises
    ------
    ConfigError
        If no stage has that name (with a "did you mean").
    """
    table = globals().get("STAGES")
    for s in table if table is not None else ():
        if s.name == name:
            return s
    if table is None and name in _TABLE:
        return _build(name)
    names = tuple(s.name for s in table) if table is not None else STAGE_NAMES
    close = difflib.get_close_matches(name, names, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else f" (stages: {', '.join(names)})"
    raise ConfigError(f"unknown stage {name!r}{hint}", field="stage")


def select(*, from_stage: str | None = None, to_stage: str | None = None,
           only: str | None = None) -> list[StageSpec]:
    """The stages to run: all, from ``from_stage`` on, up to ``to_stage``, or just ``only``.

    Raises
    ------
    ConfigError
        If a name is unknown, ``only`` is combined with another option, or ``to_stage``
        comes before ``from_stage``.
    """
    if only and (from_stage or to_stage):
        raise ConfigError("give either --only or --from/--to, not both", field="stage")
    if only:
        return [spec(only)]
    stages = _stages()
    lo = stages.index(spec(from_stage)) if from_stage else 0
    hi = stages.index(spec(to_stage)) + 1 if to_stage else len(stages)
    if hi <= lo:
        raise ConfigError(f"--to {to_stage} comes before --from {from_stage}", field="stage")
    return list(stages[lo:hi])


def _records(path: Path) -> dict[str, str]:
    """``{record name: completed_utc + input_hash}`` of every stage record in an archive."""
    if not path.exists() or not h5py.is_hdf5(path):
        return {}
    with h5py.File(path, "r") as f:
        stages = f["stages"] if "stages" in f else {}
        return {name: f"{g.attrs.get('completed_utc', '')}|{g.attrs.get('input_hash', '')}"
                for name, g in stages.items()}


def _target_path(ctx: Context, s: StageSpec) -> Path:
    return {"archive": ctx.archive, "floors": ctx.floors, "mcap": ctx.out / MCAP_NAME,
            "report": ctx.out / REPORT_DIR / "index.html",
            "tables": ctx.out / TABLES_DIR}[s.target]


def _fingerprint(path: Path) -> Any:
    """``(inode, mtime, size)`` of a file, of every file in a folder, or None."""
    try:
        if path.is_dir():
            return tuple(sorted((p.name, *_fingerprint(p)) for p in path.iterdir()
                                if p.is_file()))
        st = path.stat()
    except FileNotFoundError:
        return None
    return (st.st_ino, st.st_mtime_ns, st.st_size)


def _snapshot(ctx: Context, s: StageSpec) -> Any:
    """What tells whether the stage wrote anything: stage records and/or files."""
    target = _target_path(ctx, s)
    if s.target in ("archive", "floors"):
        return _records(target)
    if s.target == "tables":
        return (_records(ctx.archive), _fingerprint(target))
    return _fingerprint(target)


def _stamp_path(out: Path, name: str, *, failed: bool = False) -> Path:
    return out / STAMP_DIR / (name + (FAILED_SUFFIX if failed else ""))


def _write_stamp(ctx: Context, entry: Mapping[str, Any]) -> None:
    """Record a stage's end in ``out/.stamps`` (atomically).

    ``<stage>`` (make's target) for ran/current, and the ``.failed`` record of an earlier
    failure is removed; ``<stage>.failed`` for failed/not run, and an older ``<stage>``
    is removed (so make retries the stage, whose last attempt did not complete). Both
    hold the entry without its full summary: status, seconds, key result, warnings,
    reason, error, and when it ended.
    """
    name = entry["stage"]
    doc = {k: v for k, v in entry.items() if k != "summary"}
    doc["finished_utc"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    ok = entry["status"] in ("ran", "current")
    arc.write_text_atomic(_stamp_path(ctx.out, name, failed=not ok), arc.dumps(doc) + "\n")
    _stamp_path(ctx.out, name, failed=ok).unlink(missing_ok=True)


@contextlib.contextmanager
def archive_lock(out: str | Path, /, *, waited: list[float] | None = None) -> Iterator[None]:
    """Hold the exclusive lock of ``out/archive.h5``'s writers (``out/.archive.lock``).

    A stage rewrites the archive by copying it, changing the copy and renaming it over
    the original (:func:`pipeline.io.archive.update`): readers always see a whole file,
    but two writers at once would lose one's changes. ``make run`` runs stages side by
    side, so every writer holds this lock (``flock``: released when the process ends,
    however it ends) while it writes: the whole stage, or only its rewrite for the
    stages whose :attr:`StageSpec.locks` is 'write'. Blocks until the lock is free; the
    seconds it waited are appended to ``waited`` when given.

    Raises
    ------
    OSError
        If the lock file cannot be created in ``out``.
    """
    fd = os.open(Path(out) / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        t0 = time.perf_counter()
        fcntl.flock(fd, fcntl.LOCK_EX)
        if waited is not None:
            waited.append(time.perf_counter() - t0)
        yield
    finally:
        os.close(fd)  # closing the descriptor releases the lock


def _call_stage(ctx: Context, s: StageSpec) -> dict[str, Any]:
    """Run one stage's calls; return its entry of the run summary (``seconds``: the
    stage's time without its waits for the archive's lock, ``lock_wait_s`` when it
    waited).
    """
    t0 = time.perf_counter()
    fn = s.run
    results: dict[str, Any] = {}
    ran = False
    waits: list[float] = []
    held = (archive_lock(ctx.out, waited=waits) if s.locks == "stage"
            else contextlib.nullcontext())
    with held:
        for label, make_call in s.calls:
            before = _snapshot(ctx, s)
            arg, kwargs = make_call(ctx)
            if s.locks == "write":
                kwargs["lock"] = lambda: archive_lock(ctx.out, waited=waits)
            results[label] = fn(arg, **kwargs)
            result = results[label]
            skipped = isinstance(result, Mapping) and bool(result.get("skipped"))
            changed = _snapshot(ctx, s) != before
            ran = ran or (changed and not skipped)
    wait = sum(waits)
    entry: dict[str, Any] = {"stage": s.name, "status": "ran" if ran else "current",
                             "seconds": round(time.perf_counter() - t0 - wait, 3)}
    if wait >= 0.05:
        entry["lock_wait_s"] = round(wait, 3)
    entry["summary"] = results[s.calls[0][0]] if len(s.calls) == 1 else results
    entry["result"] = key_result(s.name, entry["summary"])
    entry["warnings"] = stage_warnings(s.name, entry["summary"])
    return entry


def failed_trials(archive_path: str | Path, /) -> list[dict[str, str]]:
    """Trials recorded as failed at ingest, with their reasons (empty if no archive)."""
    path = Path(archive_path)
    if not path.exists() or not h5py.is_hdf5(path):
        return []
    with h5py.File(path, "r") as f:
        return [{"trial_id": t, "reason": str(f["trials"][t].attrs.get("reason", ""))}
                for t in arc.trial_ids(f, status="failed")]


def run(session: str | Path, /, *, out: str | Path, config: cfgmod.Config | None = None,
        from_stage: str | None = None, to_stage: str | None = None, only: str | None = None,
        force: bool = False) -> dict[str, Any]:
    """Run the pipeline on ``session`` into the folder ``out``.

    Parameters
    ----------
    session : path
        The session folder (``session.toml``, ``manifest.csv``, trial files).
    out : path
        Output folder (created); see the module docstring for its layout.
    config : Config, optional
        All stage sections (defaults if None).
    from_stage, to_stage, only : str, optional
        Run from this stage on, up to this stage (inclusive), or only this stage.
    force : bool
        Rerun the selected stages even if they are current.

    Returns
    -------
    dict
        ``session``, ``out``, ``ok`` (no stage failed), ``complete`` (every selected
        stage ran or was current: none missing), ``stages`` (one entry per
        selected stage: ``stage``, ``status``, ``seconds``, ``summary``, ``result`` (the
        key result), ``warnings`` (lines), or ``reason`` and, for a failed stage,
        ``error`` (``code``, ``type``, ``message``, ``file``, ``trial``, ``field``)),
        ``failed_trials`` (id and reason of every trial that failed at ingest).

    Raises
    ------
    ConfigError
        On an unknown stage name.
    InputError
        If the session folder, its session.toml or manifest.csv is missing or invalid
        (checked before any stage runs).
    Exception
        Whatever a stage raises that is neither a
        :class:`~pipeline.errors.PipelineError` nor an OSError (a bug; the stages that
        ended before it keep their stamps).
    """
    selected = select(from_stage=from_stage, to_stage=to_stage, only=only)
    ctx = Context(Path(session), Path(out), config or cfgmod.Config(), force)
    # before any stage (floors alone takes half a minute): a wrong path fails at once
    load_session(ctx.session)
    ctx.out.mkdir(parents=True, exist_ok=True)
    # leftovers of a killed earlier run (their targets are intact); live writers' are kept
    stale = arc.remove_stale_temporaries(ctx.out)
    status: dict[str, str] = {}
    entries = []
    for s in selected:
        bad = [r for r in s.requires if status.get(r) in ("failed", "not run")]
        if bad:
            entry = {"stage": s.name, "status": "not run",
                     "reason": f"an earlier stage did not complete: {', '.join(bad)}"}
        else:
            try:
                entry = _call_stage(ctx, s)
            except (PipelineError, OSError) as exc:
                # A stage that refuses (bad input or config, a missing earlier result, a
                # file it cannot write) is recorded with the error's type and message, and
                # the stages that need it are "not run"; any other exception is a bug and
                # is raised.
                entry = {"stage": s.name, "status": "failed",
                         "reason": f"{type(exc).__name__}: {exc}", "error": error_fields(exc)}
        status[s.name] = entry["status"]
        _write_stamp(ctx, entry)
        entries.append(entry)
    return {"session": str(ctx.session), "out": str(ctx.out),
            "ok": all(e["status"] not in ("failed", "not run") for e in entries),
            "complete": all(e["status"] in ("ran", "current") for e in entries),
            "stages": entries, "failed_trials": failed_trials(ctx.archive),
            "removed_temporaries": stale}


# =========================================================================== the summary
def _n(v: Any, fmt: str = ".3g") -> str:
    try:
        return format(float(v), fmt)
    except (TypeError, ValueError):
        return "?"


def _models(summary: Any, prefix: str) -> dict[str, Mapping[str, Any]]:
    """``{model: summary}`` of a stage run once per model (``{"identify linear": ...}``)."""
    if not isinstance(summary, Mapping):
        return {}
    if "model" in summary or "baseline" in summary:
        return {str(summary.get("model", summary.get("baseline"))): summary}
    return {k.removeprefix(prefix).strip(): v for k, v in summary.items()
            if isinstance(v, Mapping)}


def key_result(stage: str, summary: Any, /) -> str:
    """The one fact of a stage summary that the summary table shows (a short phrase)."""
    s = summary if isinstance(summary, Mapping) else {}
    try:
        if stage == "ingest":
            text = f"{s['read']} of {s['rows']} trials read"
            return text + (f", {s['failed']} failed" if s.get("failed") else "")
        if stage == "screen":
            return f"{s['accepted']} of {s['total']} accepted"
        if stage == "peaks":
            tab = s.get("table", {})
            means = [t["F_max_pulse"]["mean"] for t in tab.values()
                     if isinstance(t.get("F_max_pulse"), Mapping)]
            rng = (f"; peak (pulse fit) {_n(min(means), '.0f')}-{_n(max(means), '.0f')} N"
                   if means else "")
            return f"{s['n_trials']} trials, {len(tab)} tests{rng}"
        if stage == "represent":
            t = s.get("tests", {})
            return f"{len(t)} tests ({', '.join(str(v.get('n')) for v in t.values())} trials)"
        if stage == "identify":
            return "; ".join(f"{m} rms {_n(v['rms_residual_n'])} N" for m, v in
                             _models(s, "identify").items()) + (
                f" (noise {_n(next(iter(_models(s, 'identify').values()))['noise_sd_n'])} N)"
                if _models(s, "identify") else "")
        if stage == "validate":
            rng = s.get("ranges", {})
            return "peak error " + ", ".join(
                f"{m} {_n(rng[m]['abs_peak_err_pct'][0], '.1f')}-"
                f"{_n(rng[m]['abs_peak_err_pct'][1], '.1f')} %"
                for m in s.get("models", []) if m in rng)
        if stage == "diagnose":
            parts = []
            for b, v in _models(s, "diagnose").items():
                verdict = v["verdict"]
                parts.append(f"gap {_n(v['gap']['value'])} -> {_n(verdict['remaining_gap'])}"
                             f" N: {', '.join(e['effect'] if isinstance(e, dict) else e for e in verdict['effects']) or 'no named effect'}")
            return "; ".join(parts)
        if stage == "tables":
            t = s.get("tables", {})
            return f"{len(t)} tables" + (f" -> {s['out']}" if s.get("out") else "")
        if stage == "predict":
            return "held-out coverage " + "; ".join(
                f"{m} {_n(v['coverage_pct'], '.0f')} % of {v['n']}"
                f"{'' if v['verdict']['ok'] else ' (fails)'}"
                for m, v in s.get("models", {}).items())
        if stage == "sensitivity":
            return str(s["headline"])
        if stage == "floors":
            return f"IPE up to {_n(s['ipe_max_pct'], '.1f')} % over {s['n_cases']} cases"
        if stage == "export":
            msgs = s.get("messages", {})
            return f"{sum(msgs.values())} messages -> {s['out']}"
        if stage == "report":
            return str(s.get("index", s.get("out", "")))
    except (KeyError, TypeError, IndexError, ValueError):
        pass  # a summary without the expected facts: show none rather than fail the run
    return ""


def _message(w: Any) -> str:
    if isinstance(w, Mapping):
        if "message" in w:
            return str(w["message"])
        if "warning" in w:
            return f"{w['trial']}: {w['warning']}" if w.get("trial") else str(w["warning"])
    return str(w)


def stage_warnings(stage: str, summary: Any, /) -> list[str]:
    """What a person should know from a stage summary, one line each.

    Any ``warnings`` list of the summary (or of each model's), plus: trials that failed
    at ingest, trials excluded at screen (with the reasons), accepted trials the diagnosis
    could not use, floors cases whose peak was not reached.
    """
    s = summary if isinstance(summary, Mapping) else {}
    out: list[str] = []
    parts = (_models(s, stage) if stage in ("identify", "diagnose") else {"": s})
    for part in parts.values():
        listed = part.get("warnings")
        # a list of warnings (the report's is a count per kind of the others': not again)
        if isinstance(listed, (list, tuple)):
            out += [_message(w) for w in listed]
    if stage == "ingest" and s.get("failed"):
        out.append(f"{s['failed']} trial(s) failed at ingest: " + ", ".join(
            f"{k} {v}" for k, v in (s.get("failed_by_reason") or {}).items()))
    if stage == "screen":
        excluded = int(s.get("rejected", 0) or 0) + int(s.get("cannot_judge", 0) or 0)
        if excluded:
            reasons = ", ".join(f"{k} {v}" for k, v in (s.get("reasons") or {}).items())
            out.append(f"{excluded} of {s.get('total')} trials excluded"
                       + (f" ({reasons})" if reasons else ""))
    if stage == "diagnose":
        for part in parts.values():
            for t in part.get("excluded_trials", []) or []:
                out.append(f"diagnosis could not use {t['trial_id']}: {t['reason']}")
    if stage == "floors" and s.get("n_peak_not_reached"):
        out.append(f"{s['n_peak_not_reached']} floors case(s) did not reach their peak "
                   "inside the longest window")
    if stage == "tables":
        out += [f"table not written: {w}" for w in s.get("not_written", []) or []]
    return out


def summary_from_stamps(out: str | Path, /) -> dict[str, Any]:
    """The run summary as the stamps in ``out/.stamps`` record it (``make run``'s ending).

    Every stage of :data:`STAGES` appears: as its stamp says, as its ``.failed`` record
    says when that is newer, or ``"not run"`` without either.

    Raises
    ------
    ArchiveError
        If ``out`` has no ``.stamps`` folder (nothing has run into it).
    """
    out = Path(out)
    folder = out / STAMP_DIR
    if not folder.is_dir():
        raise ArchiveError("no stage has run into this folder (no .stamps; run `make run` "
                           "or `pipeline run`)", file=str(out), field=STAMP_DIR)
    entries = []
    for name in STAGE_NAMES:
        docs = []
        for failed in (False, True):
            p = _stamp_path(out, name, failed=failed)
            if p.is_file():
                try:
                    doc = json.loads(p.read_text(encoding="utf-8"))
                except (json.JSONDecodeError, UnicodeDecodeError):
                    doc = {"status": "ran"}  # an older or foreign stamp: only its presence
                docs.append((p.stat().st_mtime_ns, doc))
        if not docs:
            entries.append({"stage": name, "status": "not run", "reason": "no record"})
            continue
        doc = dict(max(docs, key=lambda d: d[0])[1])
        doc["stage"] = name
        doc.setdefault("status", "ran")
        entries.append(doc)
    session = ""
    key = folder / "session-key"
    if key.is_file():
        session = key.read_text(encoding="utf-8").strip()
    return {"session": session, "out": str(out),
            "ok": all(e["status"] not in ("failed", "not run") for e in entries),
            "complete": all(e["status"] in ("ran", "current") for e in entries),
            "stages": entries, "failed_trials": failed_trials(out / ARCHIVE_NAME)}


def _verdict_table(summary: Mapping[str, Any]) -> str:
    """The diagnosis verdict as ``pipeline diagnose`` prints it, indented."""
    from ..reporting import diagnose as diagnose_report

    return "\n".join(("  " + line) if line else "" for line in
                     diagnose_report.format_verdict(summary).splitlines())


def _clip(text: str, width: int) -> str:
    return text if len(text) <= width else text[: width - 3] + "..."


#: Widths of the summary table's columns (the key result is cut to fit).
_RESULT_WIDTH = 64


def table(result: Mapping[str, Any], /) -> str:
    """The run's summary table: stage, status, time, key result, warnings count; then
    the warnings, one line each, and ok / FAILED."""
    rows = [("stage", "status", "time", "result", "warnings")]
    for e in result["stages"]:
        detail = e.get("result") or ""
        if e["status"] in ("failed", "not run"):
            detail = e.get("reason") or detail
        rows.append((e["stage"], e["status"],
                     duration(e["seconds"]) if "seconds" in e else "-",
                     _clip(detail, _RESULT_WIDTH), str(len(e.get("warnings") or []) or "")))
    w = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = ["  ".join((r[0].ljust(w[0]), r[1].ljust(w[1]), r[2].rjust(w[2]),
                        r[3].ljust(w[3]), r[4].rjust(8))).rstrip() for r in rows]
    lines.insert(1, "-" * max(len(x) for x in lines))
    warned = [(e["stage"], m) for e in result["stages"] for m in e.get("warnings") or []]
    if warned:
        lines.append("")
        lines.append(f"warnings ({len(warned)}):")
        lines += [f"  {st}: {m}" for st, m in warned]
    failed = [e for e in result["stages"] if e["status"] == "failed"]
    if failed:
        lines.append("")
        lines += [f"{e['stage']} failed: {e.get('reason', '')}" for e in failed]
    lines.append("")
    lines.append("ok" if result["ok"] else "FAILED (see the stages above)")
    return "\n".join(lines)


def text(result: Mapping[str, Any]) -> str:
    """The human summary ``pipeline run`` prints: the diagnosis verdict (when it ran now),
    the trials that failed at ingest, then the one summary table (:func:`table`)."""
    lines = [f"session {result['session']} -> {result['out']}"]
    for e in result["stages"]:
        if e["stage"] == "diagnose" and isinstance(e.get("summary"), Mapping):
            for one in _models(e["summary"], "diagnose").values():
                lines += ["", _verdict_table(one)]
    if result.get("failed_trials"):
        lines.append("")
        lines.append(f"{len(result['failed_trials'])} trial(s) failed at ingest:")
        lines += [f"  {t['trial_id']}: {t['reason']}" for t in result["failed_trials"]]
    lines += ["", table(result)]
    return "\n".join(lines)


def brief(result: Mapping[str, Any]) -> str:
    """One line per stage (``make run``'s per-stage output; the table comes at the end)."""
    lines = []
    for e in result["stages"]:
        secs = f" in {duration(e['seconds'])}" if "seconds" in e else ""
        detail = e.get("reason") if e["status"] in ("failed", "not run") else e.get("result")
        n = len(e.get("warnings") or [])
        lines.append(f"{e['stage']}: {e['status']}{secs}" + (f" - {detail}" if detail else "")
                     + (f" ({n} warning{'s' if n > 1 else ''})" if n else ""))
    return "\n".join(lines)


__all__ = ["STAGES", "STAGE_NAMES", "StageSpec", "archive_lock", "run", "run_floors",
           "select", "spec",
           "failed_trials", "text", "table", "brief", "key_result", "stage_warnings",
           "summary_from_stamps"]

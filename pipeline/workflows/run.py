"""The whole pipeline for one session, stage by stage (``pipeline run``).

``run(session, /, *, out, ...)`` calls every stage's own ``run()`` in order, then the
report::

    ingest -> screen -> peaks -> represent -> identify (linear, bilinear) -> validate
           -> diagnose (linear baseline) -> floors (defaults, then its Fig. 9 PNGs)
           -> export (MCAP) -> report (HTML, :mod:`pipeline.reporting.html`)

Output layout in ``out``::

    out/archive.h5       the session archive (every stage's groups)
    out/floors.h5        the floors study (its own archive, independent of the session)
    out/floors_figures/  its Fig. 9 PNGs (:mod:`pipeline.reporting.floors`)
    out/session.mcap     the MCAP log (``export``)
    out/report/          index.html + PNG figures (``report``)
    out/.stamps/<stage>  one small JSON file per stage, rewritten each time the stage ends
                         ran or current; the Makefile's targets (see README)

The steps are :data:`STAGES` (name, the function called, what it needs, how to call it),
imported statically. Each step decides itself whether it is current (same inputs, same
config: ``stages._common.skip_if_current``); this module only tells "ran" from "current"
by looking at the stage records in ``/stages`` (or the written file) before and after the
call. A step that raises a pipeline error (or an OSError) is ``failed``, with the error's
type and message, and the steps that need it are ``not run``; any other exception is a
bug and propagates.

How each step is called::

    ingest.run(session, out=archive, config=cfg.ingest, force=force)
    screen|peaks|represent|validate.run(archive, config=cfg.<stage>, force=force)
    identify.run(archive, config=cfg.identify, model="linear"|"bilinear", force=force)
    diagnose.run(archive, config=cfg.diagnose, identify=cfg.identify,
                 baseline="linear", force=force)
    floors.run(out/floors.h5, config=cfg.floors, force=force), then
        reporting.floors.figures(out/floors.h5)          (redrawn unless current)
    export.run(archive, out=out/session.mcap, config=cfg.export, force=force)
    reporting.html.run(archive, out=out/report, config=cfg.report, floors=out/floors.h5,
                       force=force)
"""

from __future__ import annotations

import difflib
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import h5py

from .. import config as cfgmod
from ..errors import ConfigError, PipelineError
from ..io import archive as arc
from ..reporting import diagnose as diagnose_report
from ..reporting import floors as floors_report
from ..reporting import html
from ..stages import (diagnose, export, floors, identify, ingest, peaks, represent, screen,
                      validate)

ARCHIVE_NAME = "archive.h5"
FLOORS_NAME = "floors.h5"
MCAP_NAME = "session.mcap"
REPORT_DIR = "report"
STAMP_DIR = ".stamps"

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
        Which file the stage writes: 'archive', 'floors', 'mcap' or 'report'.
    """

    name: str
    run: Callable[..., Any]
    requires: tuple[str, ...]
    calls: tuple[tuple[str, Call], ...]
    target: str = "archive"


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
    result = floors.run(path, config=config, force=force)
    current = isinstance(result, Mapping) and result.get("status") == "current"
    return {**result, "figures": floors_report.figures(path, reuse=current)}


def _export_call(ctx: Context) -> tuple[Any, dict[str, Any]]:
    return ctx.archive, {"out": ctx.out / MCAP_NAME, "config": ctx.config.export,
                         "force": ctx.force}


def _report_call(ctx: Context) -> tuple[Any, dict[str, Any]]:
    return ctx.archive, {"out": ctx.out / REPORT_DIR, "config": ctx.config.report,
                         "floors": ctx.floors, "force": ctx.force}


STAGES: tuple[StageSpec, ...] = (
    StageSpec("ingest", ingest.run, (), (("ingest", _ingest_call),)),
    StageSpec("screen", screen.run, ("ingest",), (("screen", _archive_call("screen")),)),
    StageSpec("peaks", peaks.run, ("screen",), (("peaks", _archive_call("peaks")),)),
    StageSpec("represent", represent.run, ("peaks",),
              (("represent", _archive_call("represent")),)),
    StageSpec("identify", identify.run, ("represent",),
              (("identify linear", _archive_call("identify", model="linear")),
               ("identify bilinear", _archive_call("identify", model="bilinear")))),
    StageSpec("validate", validate.run, ("identify",),
              (("validate", _archive_call("validate")),)),
    StageSpec("diagnose", diagnose.run, ("identify",),
              (("diagnose linear", _diagnose_call),)),
    StageSpec("floors", run_floors, (), (("floors", _floors_call),), target="floors"),
    StageSpec("export", export.run, ("ingest",), (("export", _export_call),), target="mcap"),
    StageSpec("report", html.run, ("ingest",), (("report", _report_call),), target="report"),
)

STAGE_NAMES = tuple(s.name for s in STAGES)


def spec(name: str, /) -> StageSpec:
    """The :class:`StageSpec` called ``name``.

    Raises
    ------
    ConfigError
        If no stage has that name (with a "did you mean").
    """
    for s in STAGES:
        if s.name == name:
            return s
    close = difflib.get_close_matches(name, STAGE_NAMES, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else f" (stages: {', '.join(STAGE_NAMES)})"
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
    lo = STAGES.index(spec(from_stage)) if from_stage else 0
    hi = STAGES.index(spec(to_stage)) + 1 if to_stage else len(STAGES)
    if hi <= lo:
        raise ConfigError(f"--to {to_stage} comes before --from {from_stage}", field="stage")
    return list(STAGES[lo:hi])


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
            "report": ctx.out / REPORT_DIR / "index.html"}[s.target]


def _fingerprint(path: Path) -> tuple[int, int, int] | None:
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return (st.st_ino, st.st_mtime_ns, st.st_size)


def _write_stamp(ctx: Context, name: str, status: str, detail: Mapping[str, Any]) -> None:
    """Rewrite ``out/.stamps/<name>`` (atomically) so make sees the stage as up to date."""
    text = arc.dumps({"stage": name, "status": status, "detail": detail}) + "\n"
    arc.write_text_atomic(ctx.out / STAMP_DIR / name, text)


def _call_stage(ctx: Context, s: StageSpec) -> dict[str, Any]:
    """Run one stage's calls; return its entry of the run summary."""
    t0 = time.perf_counter()
    fn = s.run
    target = _target_path(ctx, s)
    results: dict[str, Any] = {}
    ran = False
    for label, make_call in s.calls:
        before_rec, before_fp = _records(target), _fingerprint(target)
        arg, kwargs = make_call(ctx)
        result = fn(arg, **kwargs)
        results[label] = result
        skipped = isinstance(result, Mapping) and bool(result.get("skipped"))
        if s.target in ("archive", "floors"):
            changed = _records(target) != before_rec
        else:
            changed = _fingerprint(target) != before_fp
        ran = ran or (changed and not skipped)
    entry: dict[str, Any] = {"stage": s.name, "status": "ran" if ran else "current",
                             "seconds": round(time.perf_counter() - t0, 3)}
    entry["summary"] = results[s.calls[0][0]] if len(s.calls) == 1 else results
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
        selected stage: ``stage``, ``status``, ``seconds``, ``summary`` or ``reason``),
        ``failed_trials`` (id and reason of every trial that failed at ingest).

    Raises
    ------
    ConfigError
        On an unknown stage name.
    Exception
        Whatever a stage raises that is neither a
        :class:`~pipeline.errors.PipelineError` nor an OSError (a bug; the stages that
        ended before it keep their stamps).
    """
    selected = select(from_stage=from_stage, to_stage=to_stage, only=only)
    ctx = Context(Path(session), Path(out), config or cfgmod.Config(), force)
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
                         "reason": f"{type(exc).__name__}: {exc}"}
        status[s.name] = entry["status"]
        if entry["status"] in ("ran", "current"):
            _write_stamp(ctx, s.name, entry["status"],
                         {k: v for k, v in entry.items() if k in ("reason",)})
        entries.append(entry)
    return {"session": str(ctx.session), "out": str(ctx.out),
            "ok": all(e["status"] not in ("failed", "not run") for e in entries),
            "complete": all(e["status"] in ("ran", "current") for e in entries),
            "stages": entries, "failed_trials": failed_trials(ctx.archive),
            "removed_temporaries": stale}


def _brief(summary: Any) -> str:
    """A few scalar facts of a stage summary for the one-line overview."""
    if not isinstance(summary, Mapping):
        return ""
    facts = []
    for k, v in summary.items():
        if isinstance(v, bool) or k in ("skipped",):
            continue
        if isinstance(v, (int, float, str)) and len(str(v)) <= 40:
            facts.append(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}")
        if len(facts) == 4:
            break
    return ", ".join(facts)


def _verdict_table(summary: Mapping[str, Any]) -> str:
    """The diagnosis verdict as ``pipeline diagnose`` prints it, indented."""
    return "\n".join(("    " + line) if line else "" for line in
                     diagnose_report.format_verdict(summary).splitlines())


def text(result: Mapping[str, Any]) -> str:
    """The short human summary ``pipeline run`` prints."""
    lines = [f"session {result['session']} -> {result['out']}"]
    for e in result["stages"]:
        secs = f"{e['seconds']:7.1f} s" if "seconds" in e else " " * 9
        detail = e.get("reason") or ""
        if not detail and "summary" in e:
            summ = e["summary"]
            detail = (_brief(summ) if not all(isinstance(v, Mapping) for v in summ.values())
                      else "; ".join(f"{k}: {_brief(v)}" for k, v in summ.items()))
        lines.append(f"  {e['stage']:<10} {e['status']:<14}{secs}  {detail}".rstrip())
        if e["stage"] == "diagnose" and isinstance(e.get("summary"), Mapping):
            summ = e["summary"]  # one baseline's summary, or {label: summary}
            for one in ([summ] if "verdict" in summ else
                        [v for v in summ.values() if isinstance(v, Mapping)]):
                lines.append(_verdict_table(one))
    if result["failed_trials"]:
        lines.append(f"  {len(result['failed_trials'])} trial(s) failed at ingest:")
        lines += [f"    {t['trial_id']}: {t['reason']}" for t in result["failed_trials"]]
    lines.append("ok" if result["ok"] else "FAILED (see the stages above)")
    return "\n".join(lines)


__all__ = ["STAGES", "STAGE_NAMES", "StageSpec", "run", "run_floors", "select", "spec",
           "failed_trials", "text"]

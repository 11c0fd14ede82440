"""Command-line interface: one command per stage.

This module only parses arguments, calls a stage, prints its summary (as one JSON document
on stdout with ``--json``) and turns library errors into a clear message.

The contract of every command:

* success: the summary on stdout (text, or one JSON document with ``--json``); progress
  on stderr; exit code 0;
* failure: a one-line ``error: ...`` on stderr and, with ``--json``, one JSON document on
  stdout (:func:`error_document`: ``{"ok": false, "error": {"code", "type", "message",
  "file", "trial", "field"}}``); exit code 1 (2 for a bad command line or config value);
  a bug (any other exception) prints the document with code ``internal_error`` too and
  then its traceback.
"""

from __future__ import annotations

import errno as _errno
import functools
import json
import sys
from pathlib import Path
from typing import Annotated, Any, Callable, Optional

import typer
from typer.core import TyperGroup

from . import __version__
from .errors import ConfigError, InputError, PipelineError, error_fields

#: Exit codes: a refused input or a failed stage, and a bad command line or config value.
EXIT_FAILED, EXIT_USAGE = 1, 2


def _click_class(name: str) -> type:
    """click's exception class ``name``, from typer's own click (typer >= 0.16 carries one
    inside; older typer uses the click package): found through ``typer.BadParameter``."""
    return next(c for c in typer.BadParameter.__mro__ if c.__name__ == name)


_ClickException = _click_class("ClickException")
_UsageError = _click_class("UsageError")

#: The error ``code`` of each error class without a code of its own.
def error_document(exc: BaseException, /) -> dict[str, Any]:
    """The JSON document a failing command prints on stdout with ``--json``.

    ``{"ok": false, "error": {"code", "type", "message", "file", "trial", "field"}}``:
    ``code`` is the error's own machine-readable code (ingest's, e.g. ``missing_file``) or
    its kind (``input_error``, ``config_error``, ``archive_error``, ``model_error``,
    ``os_error``, ``usage_error``, ``internal_error``); ``message`` is what was wrong
    without the location; ``file``, ``trial`` and ``field`` locate it (null when not
    known).
    """
    err: dict[str, Any] = error_fields(exc)
    # an error with its own code says it all; click's usage errors and OSErrors say more
    if isinstance(exc, _UsageError) and err["code"] == "internal_error":
        err["code"] = "usage_error"
        err["message"] = exc.format_message()
        param = getattr(exc, "param", None)
        if param is not None and getattr(param, "opts", None):
            err["field"] = param.opts[0]
    elif isinstance(exc, OSError) and err["code"] == "os_error":
        err["message"] = exc.strerror or str(exc)
        if exc.errno is not None:
            err["errno"] = _errno.errorcode.get(exc.errno, str(exc.errno))
        if exc.filename is not None:
            err["file"] = str(exc.filename)
    return {"ok": False, "error": err}


def _json_failure(exc: BaseException) -> None:
    """With --json a failure is still one JSON document on stdout."""
    sys.stdout.write(json.dumps(error_document(exc), indent=2) + "\n")
    sys.stdout.flush()


def _wants_json(args: list[str]) -> bool:
    return "--json" in args[: args.index("--")] if "--" in args else "--json" in args


class _Group(TyperGroup):
    """The top-level command group: with ``--json`` on the command line, a command line
    that click refuses (a missing argument, a bad option value) is one JSON error document
    on stdout too, and so is a bug."""

    def main(self, args: Any = None, prog_name: Any = None, complete_var: Any = None,
             standalone_mode: bool = True, **extra: Any) -> Any:
        argv = list(sys.argv[1:] if args is None else args)
        if not standalone_mode or not _wants_json(argv):
            return super().main(args=args, prog_name=prog_name, complete_var=complete_var,
                                standalone_mode=standalone_mode, **extra)
        try:
            rv = super().main(args=argv, prog_name=prog_name, complete_var=complete_var,
                              standalone_mode=False, **extra)
        except _ClickException as exc:
            _json_failure(exc)
            exc.show()
            sys.exit(exc.exit_code)
        except typer.Abort:
            aborted = InputError("aborted")
            aborted.code = "aborted"  # type: ignore[attr-defined]
            _json_failure(aborted)
            typer.echo("Aborted!", err=True)
            sys.exit(EXIT_FAILED)
        except Exception as exc:  # a bug: still one document, then the traceback
            _json_failure(exc)
            raise
        sys.exit(rv if isinstance(rv, int) else 0)


app = typer.Typer(add_completion=False, no_args_is_help=True, cls=_Group,
                  help="Impact biomechanics pipeline: falls onto force plates and floors.")

# The options every command shares, declared once.
ArchiveArg = Annotated[Path, typer.Argument(help="Session archive (.h5).")]
ConfigOpt = Annotated[Optional[Path], typer.Option(
    "--config", help="TOML config file (one table per stage; unknown keys are refused).")]
ForceOpt = Annotated[bool, typer.Option("--force", help="Rerun even if current.")]
ReplaceOpt = Annotated[bool, typer.Option("--force", help="Replace existing output.")]
JsonOpt = Annotated[bool, typer.Option(
    "--json", help="Print one JSON document on stdout (also on failure).")]
SchedulerOpt = Annotated[Optional[str], typer.Option(
    "--scheduler", help="Where the work runs: 'inprocess' (default), 'processes' (a local "
                        "process pool), 'local' (a dask LocalCluster) or a dask scheduler "
                        "address tcp://HOST:PORT.")]
JobsOpt = Annotated[Optional[int], typer.Option(
    "--jobs", help="Worker processes for 'processes' and 'local' (default: one per core).")]


def emit(summary: Any, *, as_json: bool, text: Callable[[Any], str] | None = None) -> None:
    """Print a stage summary: JSON on stdout, or a short human-readable text."""
    if as_json:
        from .io.archive import dumps
        sys.stdout.write(json.dumps(json.loads(dumps(summary)), indent=2) + "\n")
    else:
        typer.echo(text(summary) if text else _plain(summary))


def _plain(summary: Any, indent: int = 0) -> str:
    if isinstance(summary, dict):
        lines = []
        for k, v in summary.items():
            if isinstance(v, (dict, list)) and v:
                lines.append(" " * indent + f"{k}:")
                lines.append(_plain(v, indent + 2))
            else:
                lines.append(" " * indent + f"{k}: {v}")
        return "\n".join(lines)
    if isinstance(summary, list):
        return "\n".join(" " * indent + f"- {json.dumps(v, default=str)}" for v in summary)
    return " " * indent + str(summary)


def guarded(fn: Callable) -> Callable:
    """Map library errors to a one-line message and exit code 1 (2 for config), and with
    ``--json`` to one JSON error document on stdout (:func:`error_document`)."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        as_json = bool(kwargs.get("as_json"))
        try:
            return fn(*args, **kwargs)
        except ConfigError as exc:
            if as_json:
                _json_failure(exc)
                typer.echo(f"error: {exc}", err=True)
                raise typer.Exit(EXIT_USAGE) from None
            raise typer.BadParameter(str(exc)) from None
        except (PipelineError, OSError) as exc:
            if as_json:
                _json_failure(exc)
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(EXIT_FAILED) from None

    return wrapper


def _version(value: bool) -> None:
    if value:
        typer.echo(__version__)
        raise typer.Exit()


@app.callback()
def main(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="Print the version.")) -> None:
    """Impact biomechanics pipeline (Shahabpoor & Pavic 2017)."""


# Stage commands are added below, one section per stage.


# --------------------------------------------------------------------------- ingest
@app.command("ingest")
@guarded
def ingest_cmd(session: Path = typer.Argument(..., help="Session folder (session.toml, "
                                              "manifest.csv, trial files)."),
               out: Path = typer.Option(..., "--out", help="Archive to write (.h5)."),
               config: ConfigOpt = None,
               force: ReplaceOpt = False,
               as_json: JsonOpt = False
               ) -> None:
    """Read every trial of a session into a new HDF5 archive (failed trials kept with why)."""
    from . import config as cfgmod
    from .stages import ingest

    emit(ingest.run(session, out=out, config=cfgmod.load(config).ingest, force=force),
         as_json=as_json, text=ingest.text)


# --------------------------------------------------------------------------- synth
def _parse_repetitions(text: Optional[str]) -> Any:
    """'small' | 'N' | 'MAIN,OTHER' | 'T01=5,T02=50,...' -> generate()'s repetitions."""
    if text is None:
        return None
    t = text.strip()
    try:
        if t.lower() == "small":
            return "small"
        if "=" in t:
            out = {}
            for part in t.split(","):
                k, _, v = part.partition("=")
                out[k.strip()] = int(v)
            return out
        parts = [int(x) for x in t.split(",")]
    except ValueError:
        raise ConfigError(f"--repetitions {text!r}: expected 'small', N, 'N_T02_T04,N_OTHER' or "
                          "'T01=5,T02=50,...'", field="--repetitions") from None
    if len(parts) == 1:
        return parts[0]
    if len(parts) == 2:
        return tuple(parts)
    raise ConfigError(f"--repetitions {text!r}: give one or two numbers", field="--repetitions")


@app.command("synth")
@guarded
def synth_cmd(out: Path = typer.Option(..., "--out", help="Session folder to write."),
              seed: int = typer.Option(2017, "--seed", help="Random seed (same seed, same "
                                       "bytes)."),
              effect: Optional[list[str]] = typer.Option(
                  None, "--effect", help="NAME[=STRENGTH] (strength a number or weak/clear; "
                  "default clear); repeatable. 'none' for no effect but the plate's dynamics; "
                  "plate_dynamics=0 for a rigid surface. Without --effect: the sample set "
                  "(bilinear_body, plate_parameters)."),
              repetitions: Optional[str] = typer.Option(
                  None, "--repetitions", help="'small' (6/3), N, 'N_T02_T04,N_OTHER' or "
                  "'T01=5,T02=50,...' (default 50 at T02/T04, 8 elsewhere)."),
              fmt: str = typer.Option("c3d", "--format", help="c3d or csv (plate CSV + Nexus "
                                      "trajectories CSV)."),
              force: ReplaceOpt = False,
              as_json: JsonOpt = False
              ) -> None:
    """Generate a synthetic lab session (paper §2) with a known, withheld truth.json."""
    from . import synth

    effects: Optional[dict[str, str]] = None
    if effect:
        effects = {}
        for item in effect:
            name, sep, strength = item.partition("=")
            name = name.strip()
            if name.lower() == "none":
                continue
            effects[name] = strength.strip() if sep else "clear"
    path = synth.generate(out, seed=seed, effects=effects,
                          repetitions=_parse_repetitions(repetitions), fmt=fmt, force=force)
    emit(synth.summary(path), as_json=as_json)


# --------------------------------------------------------------------------- run (whole pipeline)
@app.command("run")
@guarded
def run_cmd(session: Path = typer.Argument(..., help="Session folder."),
            out: Path = typer.Option(..., "--out", help="Output folder (archive.h5, "
                                     "floors.h5, session.mcap, report/)."),
            from_stage: Optional[str] = typer.Option(None, "--from",
                                                     help="Run from this stage on."),
            to_stage: Optional[str] = typer.Option(None, "--to",
                                                   help="Stop after this stage."),
            only: Optional[str] = typer.Option(None, "--only", help="Run only this stage."),
            config: ConfigOpt = None,
            force: ForceOpt = False,
            brief: bool = typer.Option(False, "--brief", help="One line per stage instead "
                                       "of the summary table (make run prints the table "
                                       "once, at the end: `pipeline run-summary`)."),
            as_json: JsonOpt = False
            ) -> None:
    """Run every stage in order (ingest ... report); unchanged stages are skipped.

    Ends with one summary table: stage, status, time, key result, warnings.
    """
    from . import config as cfgmod
    from .workflows import run as runmod

    result = runmod.run(session, out=out, config=cfgmod.load(config), from_stage=from_stage,
                        to_stage=to_stage, only=only, force=force)
    if not result["ok"]:
        _stage_error(result)
    emit(result, as_json=as_json, text=runmod.brief if brief else runmod.text)
    if not result["ok"]:
        raise typer.Exit(EXIT_FAILED)


def _stage_error(result: dict[str, Any]) -> None:
    """A run that did not complete carries the error document's ``error`` too: the
    first failed stage's (its stage named), else why a stage was not run."""
    bad = [e for e in result["stages"] if e["status"] in ("failed", "not run")]
    first = next((e for e in bad if e["status"] == "failed"), bad[0] if bad else None)
    if first is None:
        return
    err = dict(first.get("error") or {"code": "not_run", "type": "NotRun",
                                      "message": first.get("reason", ""), "file": None,
                                      "trial": None, "field": None})
    err["stage"] = first["stage"]
    result["error"] = err


@app.command("run-summary")
@guarded
def run_summary_cmd(out: Path = typer.Option(..., "--out", help="Output folder of "
                                             "`pipeline run` / `make run`."),
                    as_json: JsonOpt = False
                    ) -> None:
    """The summary table of the last run into OUT, from its stamps (``make run``'s end)."""
    from .workflows import run as runmod

    result = runmod.summary_from_stamps(out)
    if not result["ok"]:
        _stage_error(result)
    emit(result, as_json=as_json, text=runmod.table)
    if not result["ok"]:
        raise typer.Exit(EXIT_FAILED)


# --------------------------------------------------------------------------- export-mcap
@app.command("export-mcap")
@guarded
def export_mcap_cmd(archive: ArchiveArg,
                    out: Path = typer.Option(..., "--out", help="MCAP file to write."),
                    config: ConfigOpt = None,
                    force: ForceOpt = False,
                    as_json: JsonOpt = False
                    ) -> None:
    """Write the session as an MCAP log (plate, markers, models, residual) for Foxglove."""
    from . import config as cfgmod
    from .stages import export

    emit(export.run(archive, out=out, config=cfgmod.load(config).export, force=force),
         as_json=as_json)


# --------------------------------------------------------------------------- report
@app.command("report")
@guarded
def report_cmd(archive: ArchiveArg,
               out: Path = typer.Option(..., "--out", help="Report folder (index.html)."),
               floors: Optional[Path] = typer.Option(None, "--floors",
                                                     help="Floors archive to include."),
               config: ConfigOpt = None,
               force: ForceOpt = False,
               as_json: JsonOpt = False
               ) -> None:
    """Write a self-contained HTML report of the session (figures, tables, provenance)."""
    from . import config as cfgmod
    from .reporting import html as report

    emit(report.run(archive, out=out, config=cfgmod.load(config).report, floors=floors,
                    force=force), as_json=as_json)


# --------------------------------------------------------------------------- verify
@app.command("verify")
@guarded
def verify_cmd(archive: ArchiveArg,
               session: Optional[Path] = typer.Option(
                   None, "--session", help="Session folder (default: the one recorded)."),
               as_json: JsonOpt = False
               ) -> None:
    """Re-derive every stage from the raw inputs and compare with the archive."""
    from .workflows import verify

    result = verify.run(archive, session=session)
    emit(result, as_json=as_json, text=verify.text)
    if not result["ok"]:
        raise typer.Exit(1)


# --------------------------------------------------------------------------- floors
floors_app = typer.Typer(add_completion=False, invoke_without_command=True,
                         help="Falls on floors: the impact peak error of a rigid-floor model "
                              "(paper §5, Fig. 9).")
app.add_typer(floors_app, name="floors")


@floors_app.callback(invoke_without_command=True)
@guarded
def floors_cmd(ctx: typer.Context,
               config: Optional[Path] = typer.Option(None, "--config", help="TOML config file "
                                                     "(its floors table: grids, dt, windows)."),
               out: Path = typer.Option(Path("out/floors.h5"), "--out",
                                        help="HDF5 archive to write (its own file; an existing "
                                             "archive gets its /floors group replaced)."),
               figures: Optional[Path] = typer.Option(
                   None, "--figures", help="Folder for the Fig. 9 PNGs "
                                           "(default: floors_figures/ beside the archive)."),
               report: Optional[Path] = typer.Option(
                   None, "--report", help="Also write the reproduction notes (Markdown) here."),
               scheduler: SchedulerOpt = None,
               jobs: JobsOpt = None,
               force: ForceOpt = False,
               as_json: JsonOpt = False
               ) -> None:
    """Run the six sweeps of paper Fig. 9 (a-f) and store them (``floors case`` for one)."""
    if ctx.invoked_subcommand is not None:
        return
    from .model import floors as model
    from .reporting import floors as reporting
    from .stages import floors

    cfg = model.load_config(config)
    result = floors.run(out, config=cfg, force=force, scheduler=scheduler, jobs=jobs)
    result["figures"] = reporting.figures(out, figures, reuse=result["status"] == "current")
    if report is not None:
        reporting.write_report(out, report)
        result["report"] = str(report)
    emit(result, as_json=as_json, text=reporting.text)


@floors_app.command("case")
@guarded
def floors_case_cmd(human_mass: float = typer.Option(..., "--human-mass", help="Human mass, kg."),
                    human_freq: float = typer.Option(..., "--human-freq",
                                                     help="Human natural frequency, Hz."),
                    human_zeta: float = typer.Option(..., "--human-zeta",
                                                     help="Human damping ratio (0.1 = 10 %)."),
                    floor_mass: float = typer.Option(..., "--floor-mass", help="Floor mass, kg."),
                    floor_freq: float = typer.Option(..., "--floor-freq",
                                                     help="Floor natural frequency, Hz."),
                    floor_zeta: float = typer.Option(..., "--floor-zeta",
                                                     help="Floor damping ratio (0.01 = 1 %)."),
                    height: Optional[float] = typer.Option(None, "--height",
                                                           help="Fall height, m (default 0.5)."),
                    dt: Optional[float] = typer.Option(None, "--dt", help="Time step, s."),
                    coupling: Optional[str] = typer.Option(
                        None, "--coupling", help="'monolithic' or 'staggered'."),
                    config: ConfigOpt = None,
                    as_json: JsonOpt = False
                    ) -> None:
    """One what-if case: interactive and rigid-ground peaks (N) and the IPE (%)."""
    from .model import floors as model
    from .reporting import floors as reporting

    over = {k: v for k, v in (("height_m", height), ("dt", dt), ("coupling", coupling))
            if v is not None}
    emit(model.case(human_mass_kg=human_mass, human_freq_hz=human_freq, human_zeta=human_zeta,
                    floor_mass_kg=floor_mass, floor_freq_hz=floor_freq, floor_zeta=floor_zeta,
                    config=model.load_config(config), **over),
         as_json=as_json, text=reporting.case_text)


# --------------------------------------------------------------------------- identify
@app.command("identify")
@guarded
def identify_cmd(archive: ArchiveArg,
                 model: str = typer.Option(..., "--model", help="'linear' or 'bilinear' "
                                           "(bilinear needs the linear result first)."),
                 scheduler: SchedulerOpt = None,
                 jobs: JobsOpt = None,
                 config: ConfigOpt = None,
                 force: ForceOpt = False,
                 as_json: JsonOpt = False
                 ) -> None:
    """Identify the child model on the identification test (paper §4, eq. 7)."""
    from . import config as cfgmod
    from .stages import identify

    emit(identify.run(archive, config=cfgmod.load(config).identify, model=model, force=force,
                      scheduler=scheduler, jobs=jobs), as_json=as_json, text=identify.text)


# --------------------------------------------------------------------------- tables
@app.command("tables")
@guarded
def tables_cmd(archive: ArchiveArg,
               out: Path = typer.Option(..., "--out", help="Folder for the CSV files (one "
                                        "per table; `pipeline run` uses OUT/tables)."),
               force: ForceOpt = False,
               as_json: JsonOpt = False
               ) -> None:
    """Tidy tables with units: /tables in the archive and one CSV per table in OUT."""
    from .stages import tables

    emit(tables.run(archive, out=out, force=force), as_json=as_json, text=tables.text)


# --------------------------------------------------------------------------- validate
@app.command("validate")
@guarded
def validate_cmd(archive: ArchiveArg,
                 reproduction: Optional[Path] = typer.Option(
                     None, "--reproduction", help="Also write the reproduction report "
                                                  "(Markdown) to this file."),
                 figures: Optional[Path] = typer.Option(
                     None, "--figures", help="Also draw paper Figs. 5-8 (PNG) into this folder."),
                 config: ConfigOpt = None,
                 force: ForceOpt = False,
                 as_json: JsonOpt = False
                 ) -> None:
    """Validate the identified models on every drop height (paper §4, Figs. 5-8)."""
    from . import config as cfgmod
    from .io import archive as arc
    from .reporting import validate as report_validate
    from .stages import validate

    out = validate.run(archive, config=cfgmod.load(config).validate, force=force)
    if figures is not None:
        out["figures"] = [str(p) for p in report_validate.figures(archive, out_dir=figures)]
    if reproduction is not None:
        arc.write_text_atomic(reproduction, report_validate.reproduction(archive))
        out["reproduction"] = str(reproduction)
    emit(out, as_json=as_json)


# --------------------------------------------------------------------------- screen
@app.command("screen")
@guarded
def screen_cmd(archive: ArchiveArg,
               config: ConfigOpt = None,
               force: ForceOpt = False,
               as_json: JsonOpt = False
               ) -> None:
    """Screen trials: impact instant, impact angle, limb contact (paper §2)."""
    from . import config as cfgmod
    from .stages import screen

    emit(screen.run(archive, config=cfgmod.load(config).screen, force=force),
         as_json=as_json, text=screen.text)


# --------------------------------------------------------------------------- peaks
@app.command("peaks")
@guarded
def peaks_cmd(archive: ArchiveArg,
              truth: Optional[Path] = typer.Option(
                  None, "--truth", help="A synthetic session's truth.json: also report bias "
                                        "and spread of both estimates against the true peaks."),
              config: ConfigOpt = None,
              force: ForceOpt = False,
              as_json: JsonOpt = False
              ) -> None:
    """Points A-D and peak impact force per accepted trial; Table 1 per test (paper §2)."""
    from . import config as cfgmod
    from .errors import InputError
    from .stages import peaks

    cfg = cfgmod.load(config)
    result = peaks.run(archive, config=cfg.peaks, screen_config=None, force=force)
    if truth is not None:
        try:
            data = json.loads(truth.read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise InputError(f"not valid JSON: {exc}", file=str(truth)) from None
        try:
            result["truth"] = peaks.compare_truth(result, data)
        except InputError as exc:
            raise InputError(exc.detail, file=str(truth), field=exc.field) from None
    emit(result, as_json=as_json, text=peaks.text)


# --------------------------------------------------------------------------- represent
@app.command("represent")
@guarded
def represent_cmd(archive: ArchiveArg,
                  config: ConfigOpt = None,
                  force: ForceOpt = False,
                  as_json: JsonOpt = False
                  ) -> None:
    """Average, envelope and representative trial per test (paper §2, Fig. 2)."""
    from . import config as cfgmod
    from .stages import represent

    emit(represent.run(archive, config=cfgmod.load(config).represent, force=force),
         as_json=as_json, text=represent.text)


# --------------------------------------------------------------------------- sensitivity
@app.command("sensitivity")
@guarded
def sensitivity_cmd(archive: ArchiveArg,
                    config: ConfigOpt = None,
                    force: ForceOpt = False,
                    as_json: JsonOpt = False
                    ) -> None:
    """Sobol indices of the peak child and plate forces and of the floors IPE (SALib)."""
    from . import config as cfgmod
    from .stages import sensitivity

    emit(sensitivity.run(archive, config=cfgmod.load(config).sensitivity, force=force),
         as_json=as_json, text=sensitivity.text)


# --------------------------------------------------------------------------- figures
@app.command("figures")
@guarded
def figures_cmd(archive: ArchiveArg,
                out: Path = typer.Option(..., "--out", help="Folder for the PNG files."),
                trial: Optional[str] = typer.Option(None, "--trial",
                                                    help="Trial of Fig. 1 (default: a "
                                                         "representative trial)."),
                as_json: JsonOpt = False
                ) -> None:
    """Draw paper Fig. 1 (impact phases, polynomial) and Fig. 2 (envelopes) as PNG."""
    from .reporting import figures

    emit(figures.run(archive, out=out, trial=trial), as_json=as_json)


# --------------------------------------------------------------------------- simulate
@app.command("simulate")
@guarded
def simulate_cmd(
        height: float = typer.Option(..., "--height", help="Drop height in m (v0 = sqrt(2 g h))."),
        mass: float = typer.Option(..., "--mass", help="Child model mass in kg."),
        freq: float = typer.Option(..., "--freq", help="Child natural frequency in Hz."),
        zeta: float = typer.Option(..., "--zeta", help="Child damping ratio, 0 <= zeta < 1."),
        surface: str = typer.Option("plate", "--surface", help="plate | rigid | floor."),
        surface_mass: Optional[float] = typer.Option(None, "--surface-mass",
                                                     help="Surface mass in kg (plate: 15)."),
        surface_freq: Optional[float] = typer.Option(None, "--surface-freq",
                                                     help="Surface frequency in Hz (plate: 370)."),
        surface_zeta: Optional[float] = typer.Option(None, "--surface-zeta",
                                                     help="Surface damping ratio (plate: 0.01)."),
        body: str = typer.Option("linear", "--body", help="linear | bilinear."),
        x_bl: Optional[float] = typer.Option(None, "--x-bl", help="Bilinear break, m."),
        v_bl: Optional[float] = typer.Option(None, "--v-bl", help="Bilinear break, m/s."),
        alpha_k: Optional[float] = typer.Option(None, "--alpha-k", help="k2 / k1."),
        alpha_c: Optional[float] = typer.Option(None, "--alpha-c", help="c2 / c1."),
        coupling: Optional[str] = typer.Option(None, "--coupling",
                                               help="monolithic | staggered (config default)."),
        damper: str = typer.Option("clip", "--damper", help="clip (never pulls) | paper."),
        dt: Optional[float] = typer.Option(None, "--dt", help="Time step in s."),
        duration: Optional[float] = typer.Option(None, "--duration",
                                                 help="Simulated time after contact, s."),
        out: Optional[Path] = typer.Option(None, "--out", help="Write the history (.h5|.csv)."),
        config: ConfigOpt = None,
        as_json: JsonOpt = False) -> None:
    """Simulate one fall with the contact model (paper §3) and its rigid-ground twin."""
    import dataclasses

    from . import config as cfgmod
    from .stages import simulate as stage

    cfg = cfgmod.load(config).simulate
    over = {k: v for k, v in dict(coupling=coupling, dt=dt, duration=duration).items()
            if v is not None}
    if over:
        cfg = dataclasses.replace(cfg, **over)
    opts = stage.SimulateOptions(height=height, mass=mass, freq=freq, zeta=zeta, surface=surface,
                                 surface_mass=surface_mass, surface_freq=surface_freq,
                                 surface_zeta=surface_zeta, body=body, x_bl=x_bl, v_bl=v_bl,
                                 alpha_k=alpha_k, alpha_c=alpha_c, damper=damper)
    emit(stage.run(opts, config=cfg, out=out), as_json=as_json)


# --------------------------------------------------------------------------- diagnose
@app.command("diagnose")
@guarded
def diagnose_cmd(archive: ArchiveArg,
                 baseline: Optional[str] = typer.Option(
                     None, "--baseline", help="rigid | linear | bilinear (default: config)."),
                 report: Optional[Path] = typer.Option(
                     None, "--report", help="Folder for the figures (PNG)."),
                 config: ConfigOpt = None,
                 force: ForceOpt = False,
                 as_json: JsonOpt = False
                 ) -> None:
    """Where the model-measurement gap lies, which named effect causes it, how far it shrinks."""
    from . import config as cfgmod
    from .reporting import diagnose as diagnose_report
    from .stages import diagnose

    cfg = cfgmod.load(config)
    summary = diagnose.run(archive, config=cfg.diagnose, identify=cfg.identify,
                           baseline=baseline, force=force)
    if report is not None:
        diagnose_report.write_report(archive, report, baseline=summary["baseline"])
    emit(summary, as_json=as_json, text=diagnose_report.format_verdict)


@app.command("diagnose-check")
@guarded
def diagnose_check_cmd(
        strengths: Optional[str] = typer.Option(
            None, "--strengths", help="Comma-separated strengths of the sweep (numbers on "
                                      "the generator's scale, or weak/clear; default "
                                      "0.1,0.2,0.35,0.5,0.7,1)."),
        seeds: Optional[int] = typer.Option(None, "--seeds",
                                            help="Sessions per effect and strength (3)."),
        effects: Optional[str] = typer.Option(None, "--effects",
                                              help="Comma-separated effects (default: all)."),
        pairs: bool = typer.Option(True, "--pairs/--no-pairs", help="Also pairs of effects."),
        pair_seeds: Optional[int] = typer.Option(
            None, "--pair-seeds", help="Sessions per pair of effects (default: --seeds)."),
        null: bool = typer.Option(True, "--null/--no-null", help="Also the null sessions."),
        null_grid: Optional[int] = typer.Option(
            None, "--null-grid", help="Null sessions of the Latin-hypercube grid (30; 0: "
                                      "--seeds nominal null sessions)."),
        unregistered: bool = typer.Option(
            True, "--unregistered/--no-unregistered",
            help="Also the generator's effects outside the registry."),
        oracle: bool = typer.Option(True, "--oracle/--no-oracle",
                                    help="Compute the oracle's likelihood-ratio statistics."),
        bracket: Optional[int] = typer.Option(
            None, "--bracket", help="Halvings of the smallest strength for the effects "
                                    "whose oracle detects every session there (2; 0: none)."),
        quick: bool = typer.Option(False, "--quick",
                                   help="Smoke run: 2 strengths, 1 seed, 3 null sessions, "
                                        "small searches (not the proof)."),
        repetitions: Optional[str] = typer.Option(
            None, "--repetitions", help="Repetitions per session: 'N_T02_T04,N_OTHER' (8,4)."),
        docs: Optional[Path] = typer.Option(
            None, "--docs", help="Rewrite the marked check-diagnosis block of this Markdown "
                                 "file (docs/diagnose.md) with the tables."),
        jobs: int = typer.Option(1, "--jobs", help="Worker processes."),
        scheduler: Optional[str] = typer.Option(
            None, "--scheduler", help="Where the cases run: 'inprocess', 'processes' (the "
                                      "default with --jobs > 1), 'local' (dask "
                                      "LocalCluster of --jobs workers) or tcp://HOST:PORT."),
        config: ConfigOpt = None,
        as_json: JsonOpt = False) -> None:
    """Proof of the diagnosis: detection limits against an oracle, null grid, calibration,
    pairs, unregistered effects."""
    import dataclasses

    from . import config as cfgmod
    from .workflows import diagnose_check as dc
    from .workflows import diagnose_tables

    q = dc.QUICK if quick else {}
    strs = ([s.strip() for s in strengths.split(",") if s.strip()] if strengths is not None
            else list(q.get("strengths", dc.DEFAULT_SWEEP)))
    effs = [e.strip() for e in effects.split(",") if e.strip()] if effects else None
    cfg = cfgmod.load(config)
    if quick:
        cfg = dataclasses.replace(cfg, diagnose=dataclasses.replace(cfg.diagnose,
                                                                    **q["diagnose"]))
    if docs is not None and not docs.is_file():
        raise ConfigError(f"docs file not found: {docs}", file=str(docs), field="--docs")
    reps = (_parse_repetitions(repetitions) if repetitions is not None
            else q.get("repetitions", dc.DEFAULT_REPETITIONS))
    result = dc.check(strengths=strs, seeds=seeds if seeds is not None else
                      q.get("seeds", dc.DEFAULT_SEEDS), effects=effs,
                      pairs=dc.DEFAULT_PAIRS if pairs else (), null=null,
                      null_grid=null_grid if null_grid is not None else
                      q.get("null_grid", dc.DEFAULT_NULL_GRID),
                      pair_seeds=pair_seeds if pair_seeds is not None else
                      q.get("pair_seeds"),
                      unregistered=None if unregistered else (),
                      unregistered_seeds=q.get("unregistered_seeds"), oracle=oracle,
                      bracket=bracket if bracket is not None else
                      q.get("bracket", dc.DEFAULT_BRACKET),
                      config=cfg, repetitions=reps, jobs=jobs, scheduler=scheduler,
                      live=True)
    if docs is not None:
        given = [("--quick", quick), ("--strengths", strengths), ("--seeds", seeds),
                 ("--effects", effects), ("--pair-seeds", pair_seeds),
                 ("--null-grid", null_grid), ("--bracket", bracket),
                 ("--repetitions", repetitions), ("--no-pairs", not pairs),
                 ("--no-null", not null), ("--no-unregistered", not unregistered),
                 ("--no-oracle", not oracle), ("--jobs", jobs if jobs != 1 else None),
                 ("--scheduler", scheduler), ("--docs", docs)]
        command = " ".join(["pipeline diagnose-check"] + [
            k if v is True else f"{k} {v}" for k, v in given if v not in (None, False)])
        diagnose_tables.write_docs(docs, result, command=command)
        result["docs"] = str(docs)
    emit(result, as_json=as_json, text=dc.format_check)


# --------------------------------------------------------------------------- reproduction
@app.command("reproduction")
@guarded
def reproduction_cmd(
        archive: Path = typer.Argument(..., help="Session archive after `pipeline run`."),
        floors_archive: Optional[Path] = typer.Option(
            None, "--floors", help="The floors study archive (default: floors.h5 beside "
                                   "the session archive)."),
        out: Optional[Path] = typer.Option(
            None, "--out", help="Markdown file to write (default: reproduction.md beside "
                                "the session archive, e.g. out/reproduction.md; `make "
                                "reproduction` writes docs/reproduction.md)."),
        as_json: JsonOpt = False) -> None:
    """Write the reproduction report: this project's numbers beside the paper's."""
    from .reporting import markdown as reproduction

    floors_archive = floors_archive or archive.parent / "floors.h5"
    path = reproduction.write(archive, out or archive.parent / "reproduction.md",
                              floors_archive=floors_archive)
    emit({"out": str(path), "archive": str(archive), "floors": str(floors_archive)},
         as_json=as_json, text=lambda r: f"wrote {r['out']}")


# --------------------------------------------------------------------------- predict
@app.command("predict")
@guarded
def predict_cmd(
        archive: Path = typer.Option(Path("out/archive.h5"), "--archive",
                                     help="Session archive with /identify (default "
                                          "out/archive.h5)."),
        height: Optional[float] = typer.Option(None, "--height",
                                               help="Drop height, m (v = sqrt(2 g h))."),
        speed: Optional[float] = typer.Option(None, "--speed", help="Impact speed, m/s."),
        surface: str = typer.Option("rigid", "--surface",
                                    help="rigid | plate (the session's) | floor (give "
                                         "--surface-mass/-frequency/-damping) | a named "
                                         "surface: building_floor, raised_floor, "
                                         "force_plate (docs/predict.md)."),
        surface_mass: Optional[float] = typer.Option(None, "--surface-mass",
                                                     help="Floor modal mass, kg."),
        surface_frequency: Optional[float] = typer.Option(
            None, "--surface-frequency", help="Floor natural frequency, Hz."),
        surface_damping: Optional[float] = typer.Option(
            None, "--surface-damping", help="Floor damping ratio (0.01 = 1 %)."),
        model: str = typer.Option("bilinear", "--model", help="linear | bilinear."),
        head_mass: Optional[float] = typer.Option(
            None, "--head-mass", help="Effective head mass for accelerations, kg "
                                      "(default: the identified effective mass)."),
        draws: Optional[int] = typer.Option(None, "--draws",
                                            help="Parameter draws (default 10,000)."),
        seed: Optional[int] = typer.Option(None, "--seed", help="Seed of the draws."),
        figure: Optional[Path] = typer.Option(None, "--figure",
                                              help="Write the force and acceleration "
                                                   "histories with their bands (PNG)."),
        heldout: bool = typer.Option(False, "--heldout",
                                     help="Run the held-out proof instead (identify on "
                                          "[predict] fit_tests, predict heldout_tests; "
                                          "writes /predict)."),
        config: ConfigOpt = None,
        force: ForceOpt = False,
        as_json: JsonOpt = False) -> None:
    """What a stated fall does to the head: intervals of forces, acceleration, HIC."""
    from . import config as cfgmod
    from .reporting import predict as report
    from .stages import predict as stage

    cfg = cfgmod.load(config)
    if heldout:
        emit(stage.run(archive, config=cfg.predict, identify=cfg.identify, force=force),
             as_json=as_json, text=stage.text)
        return
    pred = stage.forecast(archive, model=model, height_m=height, speed_m_s=speed,
                          surface=surface, surface_mass_kg=surface_mass,
                          surface_frequency_hz=surface_frequency,
                          surface_damping_ratio=surface_damping, head_mass_kg=head_mass,
                          draws=draws, seed=seed, config=cfg.predict)
    out = pred.summary()
    if figure is not None:
        out["figure"] = str(report.figure(pred, figure))
    emit(out, as_json=as_json, text=stage.forecast_text)

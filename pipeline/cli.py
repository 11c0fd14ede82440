"""Command-line interface: one command per stage.

This module only parses arguments, calls a stage, prints its summary (as one JSON document
on stdout with ``--json``) and turns library errors into a clear message and exit code 1.
"""

from __future__ import annotations

import functools
import json
import sys
from pathlib import Path
from typing import Any, Callable, Optional

import typer

from . import __version__
from .errors import ConfigError, PipelineError

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Impact biomechanics pipeline: falls onto force plates and floors.")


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
    """Map library errors to a one-line message and exit code 1 (BadParameter for config)."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except ConfigError as exc:
            raise typer.BadParameter(str(exc)) from None
        except PipelineError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(1) from None
        except OSError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(1) from None

    return wrapper


def _version(value: bool) -> None:
    if value:
        typer.echo(__version__)
        raise typer.Exit()


@app.callback()
def main(version: Optional[bool] = typer.Option(None, "--version", callback=_version,
                                                 is_eager=True, help="Print the version.")) -> None:
    """Impact biomechanics pipeline (Shahabpoor & Pavic 2017)."""


# Stage commands are added below, one section per stage.

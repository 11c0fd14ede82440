"""The few exceptions the package raises.

Every error names *where* the problem is (file, trial, field) and *what was expected*,
so that the CLI can print it as one clear line instead of a traceback.
"""

from __future__ import annotations


def _where(file: str | None, trial: str | None, field: str | None) -> str:
    parts = []
    if file:
        parts.append(f"file {file}")
    if trial:
        parts.append(f"trial {trial}")
    if field:
        parts.append(f"field {field}")
    return ", ".join(parts)


class PipelineError(ValueError):
    """Base class: a problem the user can fix (bad input, bad config, stale archive)."""

    def __init__(self, message: str, *, file: str | None = None, trial: str | None = None,
                 field: str | None = None):
        self.file = None if file is None else str(file)
        self.trial = trial
        self.field = field
        self.detail = message
        where = _where(self.file, trial, field)
        super().__init__(f"{where}: {message}" if where else message)


class InputError(PipelineError):
    """A raw input (session folder, manifest, C3D/CSV file) is malformed or inconsistent."""


class ConfigError(PipelineError):
    """A user configuration or command-line value is invalid."""


class ArchiveError(PipelineError):
    """The HDF5 archive is missing, incomplete, or lacks a stage's required group."""


class ModelError(PipelineError):
    """Invalid model parameters (negative mass, unstable time step, ...)."""


#: The machine-readable kind of each error class, most specific first.
KINDS = ((InputError, "input_error"), (ConfigError, "config_error"),
         (ArchiveError, "archive_error"), (ModelError, "model_error"),
         (PipelineError, "pipeline_error"))


def error_fields(exc: BaseException, /) -> dict:
    """What a JSON error document says of ``exc``: ``code`` (the error's own code, e.g.
    ingest's ``missing_file``, else its kind, ``os_error`` or ``internal_error``),
    ``type``, ``message`` (without the location), ``file``, ``trial``, ``field`` (None
    when not known)."""
    code = getattr(exc, "code", None)
    if not (isinstance(code, str) and code):
        code = "os_error" if isinstance(exc, OSError) else next(
            (c for cls, c in KINDS if isinstance(exc, cls)), "internal_error")
    return {"code": code, "type": type(exc).__name__,
            "message": str(getattr(exc, "detail", None) or exc),
            **{k: (None if getattr(exc, k, None) is None else str(getattr(exc, k)))
               for k in ("file", "trial", "field")}}

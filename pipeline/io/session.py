"""The session folder: ``session.toml`` + ``manifest.csv`` + trial files, validated.

Both files are checked against the JSON Schemas in ``schemas/`` (``session.schema.json``,
``manifest_row.schema.json``). Messages name the file, the row (1-based line number in
``manifest.csv``, the header being line 1) or trial, and the field. Unknown keys in
session.toml are rejected with a "did you mean" suggestion; unknown manifest columns are
kept (carried into the archive) but a required column that is missing suggests the
closest one present.

Problems of the whole session (no session.toml, invalid TOML, unknown keys, a manifest
without rows or without a required column) raise :class:`~pipeline.errors.InputError`.
Problems of one row (bad value, duplicate trial id, path leaving the session folder,
missing file) are kept on that :class:`ManifestRow` (``error``) so that ingest records the
trial as failed and carries on with the others.
"""

from __future__ import annotations

import csv
import difflib
import json
import os
import tomllib
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping

import jsonschema

from ..errors import InputError
from .recording import input_error

SCHEMA_DIR = Path(__file__).resolve().parents[2] / "schemas"
REQUIRED_COLUMNS = ("trial_id", "test", "drop_height_m")
PATH_COLUMNS = ("c3d", "plate_csv", "mocap_csv")


@lru_cache(maxsize=None)
def load_schema(name: str, /) -> dict[str, Any]:
    """A JSON Schema from ``schemas/`` (cached).

    Raises
    ------
    InputError
        If the schema file is missing (a broken install).
    """
    path = SCHEMA_DIR / name
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError("schema file missing from the installation", file=str(path)) from None


def _suggest(name: str, options: list[str]) -> str:
    close = difflib.get_close_matches(name, options, n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else (
        f" (known: {', '.join(sorted(options))})" if options else "")


def _sub_schema(schema: dict[str, Any], path: list[Any]) -> dict[str, Any]:
    s = schema
    for p in path:
        s = s.get("properties", {}).get(p, {})
    return s


def schema_errors(instance: Any, schema: dict[str, Any], /) -> list[tuple[str, str]]:
    """``(field, message)`` for every violation, unknown keys with a "did you mean"."""
    validator = jsonschema.validators.validator_for(schema)(schema)
    out = []
    for err in sorted(validator.iter_errors(instance), key=lambda e: list(map(str, e.path))):
        path = [str(p) for p in err.absolute_path]
        where = ".".join(path)
        if err.validator == "additionalProperties":
            known = list(_sub_schema(schema, list(err.absolute_path)).get("properties", {}))
            for key in sorted(set(err.instance) - set(known)):
                label = f"{where}.{key}" if where else key
                kind = "table" if isinstance(err.instance[key], dict) else "key"
                out.append((label, f"unknown {kind} {key!r}{_suggest(key, known)}"))
        elif err.validator == "required":
            missing = [k for k in err.validator_value if k not in err.instance]
            present = list(err.instance) if isinstance(err.instance, dict) else []
            for key in missing:
                label = f"{where}.{key}" if where else key
                close = difflib.get_close_matches(key, present, n=1, cutoff=0.6)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                out.append((label, f"required {key!r} is missing{hint}"))
        elif err.validator == "oneOf" and not path:
            out.append(("c3d", "give either c3d, or plate_csv (+ optional mocap_csv), not "
                        "both and not neither"))
        else:
            out.append((where or "(root)", f"{err.message}"))
    return out


def load_session_toml(path: str | os.PathLike, /) -> dict[str, Any]:
    """Read and validate ``session.toml``.

    Raises
    ------
    InputError
        If the file is missing, not TOML, or does not satisfy ``session.schema.json``
        (the message names the file and the field, e.g. ``plate.natural_frequency_hz``).
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise input_error("missing_file", "session.toml not found (a session folder needs "
                          "session.toml and manifest.csv)", file=str(path)) from None
    except tomllib.TOMLDecodeError as exc:
        raise input_error("bad_session", f"not valid TOML: {exc}", file=str(path)) from None
    errors = schema_errors(data, load_schema("session.schema.json"))
    if errors:
        fld, msg = errors[0]
        more = f" (and {len(errors) - 1} more problem(s))" if len(errors) > 1 else ""
        raise input_error("bad_session", msg + more, file=str(path), field=fld)
    return data


@dataclass(frozen=True)
class ManifestRow:
    """One manifest row.

    Attributes
    ----------
    line : int
        Line number in manifest.csv (header is line 1).
    trial_id : str
        As written (may be empty if the row is broken).
    raw : dict
        Every column as text, extra columns included (what the archive keeps).
    values : dict
        Validated values (numbers converted, empty optional cells dropped).
    paths : dict
        ``{column: absolute Path}`` for c3d / plate_csv / mocap_csv.
    error : InputError or None
        Why this row cannot be ingested.
    """

    line: int
    trial_id: str
    raw: Mapping[str, str]
    values: Mapping[str, Any] = field(default_factory=dict)
    paths: Mapping[str, Path] = field(default_factory=dict)
    error: InputError | None = None


@dataclass(frozen=True)
class Session:
    """A loaded session folder."""

    root: Path
    meta: Mapping[str, Any]
    rows: tuple[ManifestRow, ...]
    manifest_path: Path

    @property
    def name(self) -> str:
        return str(self.meta.get("session", {}).get("name", self.root.name))

    def declared_rate(self, stream: str, row: ManifestRow, /) -> tuple[float | None, str]:
        """Declared rate of 'plate' or 'mocap' for ``row`` and where it was declared."""
        col = f"{stream}_rate_hz"
        if col in row.values:
            return float(row.values[col]), f"manifest.csv column {col}"
        val = self.meta.get(stream, {}).get("rate_hz")
        return (float(val), f"session.toml [{stream}] rate_hz") if val is not None else (None, "")


def _coerce_row(raw: dict[str, str], schema: dict[str, Any]) -> dict[str, Any]:
    props = schema.get("properties", {})
    out: dict[str, Any] = {}
    for k, v in raw.items():
        v = (v or "").strip()
        if k in props:
            if v == "":
                continue  # an empty optional cell is absent; a required one is reported
            if props[k].get("type") == "number":
                try:
                    out[k] = float(v)
                    continue
                except ValueError:
                    pass
        out[k] = v
    return out


def _inside(root: Path, rel: str) -> Path | None:
    target = (root / rel).resolve()
    try:
        target.relative_to(root)
    except ValueError:
        return None
    return target


def load_session(folder: str | os.PathLike, /) -> Session:
    """Load and validate a session folder.

    Returns
    -------
    Session
        With one :class:`ManifestRow` per data row, in file order; rows that cannot be
        ingested carry their ``error``.

    Raises
    ------
    InputError
        If the folder, session.toml or manifest.csv is missing or invalid as a whole
        (not TOML, unknown keys, no rows, a required column missing).
    """
    root = Path(folder)
    if not root.is_dir():
        raise input_error("missing_file", "session folder not found", file=str(root))
    root = root.resolve()
    meta = load_session_toml(root / "session.toml")
    mpath = root / "manifest.csv"
    if not mpath.exists():
        raise input_error("missing_file", "manifest.csv not found", file=str(mpath))
    with open(mpath, newline="", encoding="utf-8-sig") as fh:
        reader = csv.DictReader(fh)
        header = [h.strip() for h in (reader.fieldnames or [])]
        records = [(reader.line_num, r) for r in reader]
    if not header:
        raise input_error("empty_manifest", "manifest.csv is empty (expected a header with "
                          f"{', '.join(REQUIRED_COLUMNS)} and one row per trial)",
                          file=str(mpath))
    for col in REQUIRED_COLUMNS:
        if col not in header:
            raise input_error("bad_manifest", f"required column {col!r} is missing"
                              f"{_suggest(col, header)}", file=str(mpath), field=col)
    if not any(c in header for c in ("c3d", "plate_csv")):
        raise input_error("bad_manifest", "needs a 'c3d' column or 'plate_csv' (+ 'mocap_csv')"
                          f" columns{_suggest('plate_csv', header)}", file=str(mpath),
                          field="c3d")
    dups = [h for h in set(header) if header.count(h) > 1]
    if dups:
        raise input_error("bad_manifest", f"column(s) {', '.join(sorted(dups))} appear twice",
                          file=str(mpath), field=sorted(dups)[0])
    records = [(ln, r) for ln, r in records
               if any((v or "").strip() for k, v in r.items() if k is not None)]
    if not records:
        raise input_error("empty_manifest", "manifest.csv has a header but no trial rows",
                          file=str(mpath))
    schema = load_schema("manifest_row.schema.json")
    rows: list[ManifestRow] = []
    first_line: dict[str, int] = {}
    for line, rec in records:
        extra = rec.pop(None, None)  # cells beyond the header
        raw = {k.strip(): (v or "").strip() for k, v in rec.items()}
        tid = raw.get("trial_id", "")
        label = tid or f"(row {line})"
        error = None
        if extra and any(str(x).strip() for x in extra):
            error = input_error("bad_manifest", f"row has {len(extra)} cell(s) more than the "
                                "header", file=str(mpath), trial=label, field=f"row {line}")
        values = _coerce_row(raw, schema)
        if error is None:
            errs = schema_errors(values, schema)
            if errs:
                fld, msg = errs[0]
                error = input_error("bad_manifest", f"row {line}: {msg}", file=str(mpath),
                                    trial=label, field=fld)
        if error is None and tid in first_line:
            error = input_error("duplicate_trial_id", f"row {line}: duplicate trial_id {tid!r} "
                                f"(first used on row {first_line[tid]})", file=str(mpath),
                                trial=tid, field="trial_id")
        paths: dict[str, Path] = {}
        if error is None:
            for col in PATH_COLUMNS:
                if col in values:
                    target = _inside(root, values[col])
                    if target is None:
                        error = input_error("path_escapes_session", f"row {line}: path "
                                            f"{values[col]!r} escapes the session folder "
                                            "(paths must stay inside it)", file=str(mpath),
                                            trial=tid, field=col)
                        break
                    if not target.is_file():
                        error = input_error("missing_file", f"row {line}: file "
                                            f"{values[col]!r} not found in the session folder",
                                            file=str(mpath), trial=tid, field=col)
                        break
                    paths[col] = target
        if tid and tid not in first_line:
            first_line[tid] = line
        rows.append(ManifestRow(line, tid, raw, values if error is None else {}, paths, error))
    return Session(root, meta, tuple(rows), mpath)


__all__ = ["Session", "ManifestRow", "load_session", "load_session_toml", "load_schema",
           "schema_errors", "SCHEMA_DIR"]

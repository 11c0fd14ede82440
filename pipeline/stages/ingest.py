"""Ingest stage: a session folder -> a new HDF5 archive (``pipeline ingest``).

Inputs: the session folder (``session.toml``, ``manifest.csv`` and every trial file the
manifest names); :func:`inputs` hashes them (SHA-256). Config: :class:`pipeline.config.
IngestConfig`. Output: a new archive (``archive.create``, atomic) with

* ``/session`` attrs ``session`` (JSON of session.toml), ``provenance``;
* ``/session/manifest`` attrs ``rows`` (JSON list, every row and column);
* ``/trials/<id>`` per manifest row, ``status`` 'read' (raw plate channels in N, N*m, m
  and markers (n, 3) in m, with ``unit``, ``rate``, ``starting_time`` attrs; the
  manifest row; the source file's SHA-256) or 'failed' with its ``reason``. A row whose
  id is a duplicate is kept as ``<id>__row<line>`` (failed), a row without a usable id as
  ``row<line>``: every row is accounted for;
* ``/stages/ingest`` (config, input hash, summary).

A trial that fails to read does not stop the batch: files are parsed in one isolated
worker process (:mod:`pipeline.io.isolated`), so even a native parser crash, hang or
runaway allocation fails only its trial ('reader_crashed', 'reader_timeout',
'reader_out_of_memory'). Problems of the whole session (no session.toml, unknown keys,
empty manifest) raise :class:`~pipeline.errors.InputError`.
If the archive exists and its ``/stages/ingest`` record has the same input hash and
config, nothing is written (``skipped``); otherwise an existing archive is replaced only
with ``force``.
"""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path
from typing import Any

import h5py

from .. import config as cfgmod
from ..errors import InputError
from ..io import archive as arc
from ..io.checks import check_finite, check_nan_runs, check_rate, check_saturation
from ..io.isolated import IsolatedReader
from ..io.readers import read_recording
from ..io.recording import Recording, error_code, input_error
from ..io.session import ManifestRow, Session, load_session
from ..progress import progress
from ..trial import Trial

STAGE = "ingest"
_GROUP_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


def inputs(session: str | Path, /) -> dict[str, str]:
    """SHA-256 of every input file, keyed by its path relative to the session folder.

    Covers session.toml, manifest.csv and each trial file of a valid manifest row (rows
    whose files are missing or outside the folder are left out: they fail anyway).

    Raises
    ------
    InputError
        If the session as a whole is invalid (see :func:`pipeline.io.session.load_session`).
    """
    sess = load_session(session)
    return _hashes(sess)


def _hashes(sess: Session) -> dict[str, str]:
    out = {"session.toml": arc.sha256_file(sess.root / "session.toml"),
           "manifest.csv": arc.sha256_file(sess.manifest_path)}
    for row in sess.rows:
        for p in row.paths.values():
            rel = p.relative_to(sess.root).as_posix()
            if rel not in out:
                out[rel] = arc.sha256_file(p)
    return out


def _group_ids(rows: tuple[ManifestRow, ...]) -> list[str]:
    """The ``/trials`` group name of every row: valid rows keep their id; a failed row gets
    its id, or ``<id>__row<line>`` for a repeated id, or ``row<line>`` for an unusable one,
    never clashing with a valid row's id."""
    used = {r.trial_id for r in rows if r.error is None}
    out = []
    for row in rows:
        if row.error is None:
            out.append(row.trial_id)
            continue
        tid = row.trial_id
        if not tid or not _GROUP_NAME.match(tid):
            gid = f"row{row.line}"
        else:
            gid = tid if tid not in used else f"{tid}__row{row.line}"
        while gid in used:
            gid += "_"
        used.add(gid)
        out.append(gid)
    return out


def _stored_row(row: ManifestRow) -> dict[str, Any]:
    """The manifest row as stored: all columns, numbers converted where valid."""
    out: dict[str, Any] = dict(row.raw)
    out.update(row.values)
    return out


def load_trial(sess: Session, row: ManifestRow, /, *, config: cfgmod.IngestConfig,
               hashes: dict[str, str], reader: IsolatedReader | None = None) -> Trial:
    """Read and check the trial of one valid manifest row.

    Files are read through ``reader`` (an open :class:`~pipeline.io.isolated.IsolatedReader`,
    as :func:`run` passes) or, if None, in this process (no protection from a native crash).

    Raises
    ------
    InputError
        Naming the trial and the problem: unreadable file, missing plate channels, rate
        other than the declared one, NaN run in Fz, clipped plate channel.
    """
    try:
        return _load_trial(sess, row, config=config, hashes=hashes, reader=reader)
    except InputError as exc:
        raise _in_session(exc, sess, row) from None


def _in_session(exc: InputError, sess: Session, row: ManifestRow) -> InputError:
    """The same error, naming the trial and the file relative to the session folder."""
    file = exc.file
    if file:
        try:
            file = Path(file).resolve().relative_to(sess.root).as_posix()
        except ValueError:
            pass
    return input_error(error_code(exc), exc.detail, file=file,
                       trial=exc.trial or row.trial_id or f"(row {row.line})", field=exc.field)


def _load_trial(sess: Session, row: ManifestRow, /, *, config: cfgmod.IngestConfig,
                hashes: dict[str, str], reader: IsolatedReader | None = None) -> Trial:
    tid = row.trial_id
    read = read_recording if reader is None else reader.read
    plate_meta = dict(sess.meta.get("plate", {}))
    vertical_axis = plate_meta.get("vertical_axis")
    plate_index = int(plate_meta.get("index", config.plate_index))
    kw = {"vertical_axis": vertical_axis, "cop_min_fz_n": config.cop_min_fz_n,
          "lab_vertical_axis": dict(sess.meta.get("lab", {})).get("vertical_axis")}
    if "c3d" in row.paths:
        plate_col, plate_path = "c3d", row.paths["c3d"]
        rec = read(plate_path, kind="c3d", **kw)
        mrec = rec
    else:
        plate_col, plate_path = "plate_csv", row.paths["plate_csv"]
        rec = read(plate_path, **kw)
        mrec = read(row.paths["mocap_csv"], kind="nexus_csv",
                    cop_min_fz_n=config.cop_min_fz_n) if "mocap_csv" in row.paths else None
    rel = {c: p.relative_to(sess.root).as_posix() for c, p in row.paths.items()}
    trial = rec.to_trial(tid, plate_index=plate_index)
    if mrec is not rec:
        trial = dataclasses.replace(trial, markers=None if mrec is None else mrec.markers)
    src = rel[plate_col]
    declared, where = sess.declared_rate("plate", row)
    check_rate(trial.plate.rate, declared, stream="plate", trial=tid, source=where, file=src)
    if trial.markers is not None:
        declared, where = sess.declared_rate("mocap", row)
        check_rate(trial.markers.rate, declared, stream="mocap", trial=tid, source=where,
                   file=rel.get("mocap_csv", src))
    check_finite(trial.plate, trial=tid, file=src)
    check_nan_runs(trial.plate, trial=tid, file=src, max_nan_run_s=config.max_nan_run_s)
    check_saturation(trial.plate, trial=tid, file=src, run=config.saturation_run,
                     min_ratio=config.saturation_min_ratio)
    applied = list(rec.info.get("applied", []))
    plates = rec.info.get("plates") or []
    if plate_index < len(plates):
        applied += list(plates[plate_index].get("applied", []))
    warnings = _warnings(rec, plate_index)
    if mrec is not None and mrec is not rec:
        warnings += [f"{rel['mocap_csv']}: {w}" for w in _warnings(mrec, None)]
    info = dict(trial.info)
    info.update({
        "test": row.values["test"], "drop_height_m": float(row.values["drop_height_m"]),
        "source": src, "sha256": hashes[src],
        "sources": {c: {"path": r, "sha256": hashes[r]} for c, r in rel.items()},
        "manifest": _stored_row(row), "applied": applied, "warnings": warnings,
        "plate_model": plate_meta.get("model", ""),
    })
    return dataclasses.replace(trial, info=info)


def _warnings(rec: Recording, plate_index: int | None) -> list[str]:
    """What the user should know about a read file: the reader's decisions (axis chosen,
    sign flipped, units assumed, header disagreeing) and the file's other plates that
    could not be read (kept out of view otherwise)."""
    out = [str(w) for w in rec.info.get("warnings", [])]
    plates = rec.info.get("plates") or []
    if plate_index is not None and plate_index < len(plates):
        out += [f"plate {plate_index + 1}: {w}" for w in plates[plate_index].get("warnings", [])]
    for k, err in sorted(rec.plate_errors.items()):
        if k != plate_index:
            out.append(f"plate {k + 1} of the file is unreadable (the trial uses plate "
                       f"{(plate_index or 0) + 1}): {err.detail}")
    return out


def _storable(text_: str) -> str:
    """Text HDF5 can store as an attribute: NUL bytes and lone surrogates escaped."""
    return text_.replace("\0", "\\0").encode("utf-8", "backslashreplace").decode("utf-8")


def _grouped(warnings: list[dict[str, str]]) -> list[tuple[str, list[str]]]:
    """Warnings grouped by text, in first-seen order: [(text, [trial, ...])]."""
    groups: dict[str, list[str]] = {}
    for w in warnings:
        groups.setdefault(w["warning"], []).append(w["trial"])
    return list(groups.items())


def _summary_text(s: dict[str, Any]) -> str:
    lines = [f"ingest: {s['read']} read, {s['failed']} failed of {s['rows']} manifest rows"
             + (" (unchanged, skipped)" if s.get("skipped") else "") + f" -> {s['archive']}"]
    for code, n in sorted(s.get("failed_by_reason", {}).items()):
        lines.append(f"  {n} x {code}")
    for fl in s.get("failures", []):
        lines.append(f"  {fl['trial']}: {fl['reason']}")
    warns = s.get("warnings", [])
    if warns:
        lines.append(f"warnings ({len(warns)}; conversions and decisions to check):")
        for text_, trials in _grouped(warns):
            who = trials[0] if len(trials) == 1 else \
                f"{len(trials)} trials ({', '.join(trials[:3])}{', ...' if len(trials) > 3 else ''})"
            lines.append(f"  {who}: {text_}")
    return "\n".join(lines)


text = _summary_text


def run(session: str | Path, /, *, out: str | Path, config: cfgmod.IngestConfig | None = None,
        force: bool = False, command: list[str] | None = None) -> dict[str, Any]:
    """Ingest a session folder into a new archive.

    Parameters
    ----------
    session : path
        The session folder (read only).
    out : path
        The archive to write (HDF5).
    config : IngestConfig, optional
        Defaults if None.
    force : bool
        Replace an existing archive (and re-ingest even if unchanged).
    command : list of str, optional
        Command line recorded in the provenance (default ``sys.argv``).

    Returns
    -------
    dict
        ``stage``, ``session``, ``archive``, ``rows``, ``read``, ``failed``,
        ``failed_by_reason`` ({code: count}), ``failures`` (trial, row, code, reason),
        ``warnings`` (trial, warning: every conversion or decision the user should check,
        and unreadable other plates; trial '(session)' for the session files' own),
        ``skipped``.

    Raises
    ------
    InputError
        If the session as a whole is invalid.
    ArchiveError
        If ``out`` exists, is not current and ``force`` is false.
    """
    config = config or cfgmod.IngestConfig()
    if not isinstance(config, cfgmod.IngestConfig):
        raise TypeError(f"config must be an IngestConfig, got {type(config).__name__}")
    out = Path(out)
    sess = load_session(session)
    hashes = _hashes(sess)
    cfg = cfgmod.as_dict(config)
    input_hash = arc.content_hash(hashes)
    if out.exists() and not force and h5py.is_hdf5(out):
        with arc.open_read(out) as f:
            if arc.stage_is_current(f, STAGE, config=cfg, input_hash=input_hash):
                return {**_stored_summary(f), "skipped": True}
    rows_out: list[dict[str, Any]] = []
    failures: list[dict[str, Any]] = []
    warnings = [{"trial": "(session)", "warning": str(w)} for w in sess.warnings]
    n_read = 0
    # one worker for the batch, started before the archive (a failure to start stops here)
    with IsolatedReader(timeout_s=config.read_timeout_s, memory_mb=config.read_memory_mb) \
            as reader, arc.create(out, force=force) as f:
        g = f.create_group("session")
        g.attrs["session"] = arc.dumps(sess.meta)
        g.attrs["provenance"] = arc.dumps(arc.provenance(command))
        g.attrs["root"] = str(sess.root)
        for row in sess.rows:
            rows_out.append(_stored_row(row))
        g.create_group("manifest").attrs["rows"] = arc.dumps(rows_out)
        gids = _group_ids(sess.rows)
        for row, gid in progress(list(zip(sess.rows, gids)), label="ingest",
                                 length=len(sess.rows)):
            try:
                if row.error is not None:
                    raise _in_session(row.error, sess, row)
                trial = load_trial(sess, row, config=config, hashes=hashes, reader=reader)
                arc.write_trial(f, trial, manifest_row=_stored_row(row))
                n_read += 1
                warnings += [{"trial": gid, "warning": w} for w in trial.info["warnings"]]
            except Exception as exc:  # one bad trial never stops the batch
                src = next(iter(row.paths.values()), None)
                rel = src.relative_to(sess.root).as_posix() if src is not None else \
                    (row.raw.get("c3d") or row.raw.get("plate_csv") or "")
                code = error_code(exc) if isinstance(exc, InputError) else "reader_error"
                reason = str(exc) if isinstance(exc, InputError) else (
                    f"file {rel}, trial {row.trial_id or gid}: unexpected "
                    f"{type(exc).__name__} while reading: {exc}")
                if row.trial_id and f"trial {row.trial_id}" not in reason:
                    reason = f"trial {row.trial_id}: {reason}"
                reason, rel = _storable(reason), _storable(rel)
                arc.write_failed_trial(f, gid, reason=reason, manifest_row=_stored_row(row),
                                       source=rel, source_sha256=hashes.get(rel, ""))
                failures.append({"trial": gid, "row": row.line, "code": code,
                                 "reason": reason})
        by_reason: dict[str, int] = {}
        for fl in failures:
            by_reason[fl["code"]] = by_reason.get(fl["code"], 0) + 1
        summ = {"stage": STAGE, "session": sess.name, "archive": str(out),
                "rows": len(sess.rows), "read": n_read, "failed": len(failures),
                "failed_by_reason": by_reason, "failures": failures, "warnings": warnings,
                "skipped": False}
        arc.write_stage_record(f, STAGE, config=cfg, input_hash=input_hash,
                               extra={"summary_json": arc.dumps(summ)})
    return summ


def _stored_summary(f: h5py.File) -> dict[str, Any]:
    rec = arc.stage_record(f, STAGE)
    if not rec or "summary_json" not in rec:
        from ..errors import ArchiveError

        raise ArchiveError("archive has no ingest record (run `pipeline ingest`)",
                           file=f.filename, field="/stages/ingest")
    return json.loads(rec["summary_json"])


def summary(archive_path: str | Path, /) -> dict[str, Any]:
    """The stored summary of the last ingest (JSON-ready).

    Raises
    ------
    ArchiveError
        If the archive is missing or was not written by ingest.
    """
    with arc.open_read(archive_path) as f:
        return _stored_summary(f)


__all__ = ["run", "summary", "inputs", "load_trial", "text", "STAGE"]

"""What every stage shares: the archive's input hash and the skip-if-unchanged rule.

Each stage module has the same four parts:

* ``inputs(archive) -> dict``: what it reads (used for the input hash);
* its config section (a dataclass in :mod:`pipeline.config`);
* ``run(archive, /, *, config, force=False, ...) -> dict``: does the work, writes its own
  group(s) atomically, returns the summary;
* ``summary(archive) -> dict``: the stored summary, JSON-ready (what ``--json`` prints).
"""

from __future__ import annotations

from typing import Any, Mapping

import h5py

from ..errors import ArchiveError
from ..io import archive as arc


def hash_groups(f: h5py.File, paths: list[str]) -> str:
    """Content hash of the named archive groups/datasets (absent ones hash as absent)."""
    parts = []
    for p in paths:
        parts.append([p, arc.group_hash(f[p]) if p in f else None])
    return arc.content_hash(parts)


def skip_if_current(f: h5py.File, stage: str, *, config: Mapping[str, Any],
                    input_hash: str, force: bool) -> bool:
    """True if the stage can be skipped: same config, same inputs, not forced."""
    return (not force) and arc.stage_is_current(f, stage, config=config, input_hash=input_hash)


def require_stage(f: h5py.File, stage: str, /, *, file: str, first: bool = False) -> dict:
    """The stage record of ``stage`` (see :func:`pipeline.io.archive.stage_record`).

    Parameters
    ----------
    f : h5py.File
        The open archive.
    stage : str
        Stage name (also its CLI command).
    file : str
        Archive path named in the error.
    first : bool
        The caller needs ``stage`` as its input: the message says to run it first.

    Raises
    ------
    ArchiveError
        If ``stage`` has not run (field ``stages/<stage>``).
    """
    rec = arc.stage_record(f, stage)
    if rec is None:
        raise ArchiveError(f"{stage} has not run (run `pipeline {stage}`"
                           f"{' first' if first else ''})", file=file, field=f"stages/{stage}")
    return rec


def accepted_ids(f: h5py.File, /) -> list[str]:
    """Ids of read trials whose screen verdict is 'accepted' (manifest order).

    Raises
    ------
    ArchiveError
        If screen has not run.
    """
    require_stage(f, "screen", file=f.filename, first=True)
    out = []
    for tid in arc.trial_ids(f, status="read"):
        g = f["trials"][tid]
        if "screen" in g and bool(g["screen"].attrs.get("accepted", False)):
            out.append(tid)
    return out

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

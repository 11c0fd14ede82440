"""Fixtures shared by the whole test suite.

* ``sample_session``  (session scope): Path to ``sample_data/session`` in the repository
  (written by ``make sample-data`` / ``pipeline synth``); the test is skipped with the
  reason if it has not been generated.
* ``ingested_archive`` (session scope): that session ingested once into a temporary
  archive (read it, never modify it: use ``archive_copy`` for that).
* ``archive_copy`` (function scope): a private copy of ``ingested_archive`` to modify.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

os.environ.setdefault("PIPELINE_PROGRESS", "0")

REPO = Path(__file__).resolve().parents[1]
SAMPLE_SESSION = REPO / "sample_data" / "session"


@pytest.fixture(scope="session")
def sample_session() -> Path:
    """The repository's sample session folder (skip if not generated yet)."""
    if not (SAMPLE_SESSION / "manifest.csv").is_file() or \
            not (SAMPLE_SESSION / "session.toml").is_file():
        pytest.skip(f"sample session not generated: {SAMPLE_SESSION} has no session.toml/"
                    "manifest.csv (run `make sample-data`)")
    return SAMPLE_SESSION


@pytest.fixture(scope="session")
def ingested_archive(sample_session: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The sample session ingested once (default ingest config) into a temporary archive."""
    from pipeline.config import IngestConfig
    from pipeline.stages import ingest

    out = tmp_path_factory.mktemp("ingested") / "archive.h5"
    ingest.run(sample_session, out=out, config=IngestConfig(), command=["pytest"])
    return out


@pytest.fixture()
def archive_copy(ingested_archive: Path, tmp_path: Path) -> Path:
    """A copy of the ingested sample archive that the test may modify."""
    dst = tmp_path / "archive.h5"
    shutil.copyfile(ingested_archive, dst)
    return dst

"""A small real session for end-to-end tests: a few trials copied from the sample session.

The trial files are the generator's own C3D files (copied, never modified); the manifest
keeps the first ``per_test`` rows of each listed test. ``bad=True`` adds two rows that
must fail at ingest: a file that is not a C3D, and a file that does not exist.
"""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "sample_data" / "session"


def make_small_session(dst: Path, /, *, tests: tuple[str, ...] = ("T01", "T02"),
                       per_test: int = 4, bad: bool = False) -> Path:
    """Write the small session folder ``dst`` and return it."""
    import pytest

    if not (SAMPLE / "manifest.csv").exists():
        pytest.skip("sample session not generated (run `make sample-data`)")
    dst.mkdir(parents=True)
    shutil.copy(SAMPLE / "session.toml", dst / "session.toml")
    with open(SAMPLE / "manifest.csv", newline="") as fh:
        reader = csv.DictReader(fh)
        fields = list(reader.fieldnames or [])
        rows = list(reader)
    keep = []
    for test in tests:
        keep += [r for r in rows if r["test"] == test][:per_test]
    col = "c3d" if "c3d" in fields else None
    if col is None:
        pytest.skip("sample session is not a C3D session")
    for r in keep:
        (dst / r[col]).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(SAMPLE / r[col], dst / r[col])
    if bad:
        template = dict(keep[-1])
        (dst / "trials" / "BAD_01.c3d").write_bytes(b"this is not a C3D file\n" * 10)
        keep.append({**template, "trial_id": "BAD_01", col: "trials/BAD_01.c3d"})
        keep.append({**template, "trial_id": "BAD_02", col: "trials/missing.c3d"})
    with open(dst / "manifest.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        w.writerows(keep)
    return dst

"""Progress bars on stderr, so that ``--json`` output on stdout stays one clean document."""

from __future__ import annotations

import os
import sys
from typing import Iterable, Iterator, TypeVar

import click

T = TypeVar("T")


def progress(items: Iterable[T], *, label: str, length: int | None = None) -> Iterator[T]:
    """Iterate over ``items`` showing a progress bar on stderr.

    Hidden when ``PIPELINE_PROGRESS=0`` (tests, batch logs).
    """
    if os.environ.get("PIPELINE_PROGRESS", "1") == "0":
        yield from items
        return
    with click.progressbar(items, length=length, label=label, file=sys.stderr,
                           show_pos=True) as bar:
        yield from bar

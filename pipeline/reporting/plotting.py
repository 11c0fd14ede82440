"""The one plotting setup: a non-interactive matplotlib backend and an atomic figure save.

Every figure of the package is made with :func:`pyplot` and written with :func:`save`
(or :func:`png_bytes` for figures embedded in HTML), so no module sets the backend on its
own and no half-written PNG is ever left behind.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

from ..io.archive import atomic_path

#: Resolution of saved PNG figures unless a caller asks for another.
DPI = 110


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the non-interactive Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def save(fig: Any, path: str | Path, /, *, dpi: int = DPI) -> Path:
    """Write ``fig`` as PNG to ``path`` atomically, close it, and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, format="png", dpi=dpi, bbox_inches="tight")
    finally:
        pyplot().close(fig)
    return path


def png_bytes(fig: Any, /, *, dpi: int = DPI) -> bytes:
    """``fig`` as PNG bytes (for embedding), then closed."""
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    finally:
        pyplot().close(fig)
    return buf.getvalue()

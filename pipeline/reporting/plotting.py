"""The one plotting setup: a non-interactive matplotlib backend and one atomic figure save.

Every figure of the package is made with :func:`pyplot` and written with :func:`save`
(or :func:`png_bytes` for figures embedded in HTML), so no module sets the backend on its
own, every figure is written at :data:`MIN_DPI` or more, and no half-written file is ever
left behind. :func:`save` writes the PNG the caller names and an SVG beside it with the
same stem (``fig1_impact_phases.png`` + ``fig1_impact_phases.svg``): the PNG for pages
and quick looks, the SVG for print and papers (text stays text, so it can be edited and
searched).
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

from ..io.archive import atomic_path

#: The lowest resolution any figure is written at, dpi (issue 13: "150 dpi or more").
MIN_DPI = 150
#: Resolution of saved PNG figures unless a caller asks for more, dpi.
DPI = MIN_DPI
#: The vector sibling written beside every PNG (same stem).
VECTOR_SUFFIX = ".svg"

# SVG text as <text> (not glyph paths): smaller files, searchable and editable labels.
# A fixed hash salt and no date make the same figure give the same bytes.
_SVG_RC = {"svg.fonttype": "none", "svg.hashsalt": "pipeline"}


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the non-interactive Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def resolution(dpi: float | None = None, /) -> int:
    """The dpi a figure is written at: ``dpi`` raised to :data:`MIN_DPI` if lower.

    A lower request (for instance an older ``[report] dpi = 90``) is raised rather than
    refused, so an old config still gives readable figures.
    """
    return max(int(round(dpi if dpi is not None else DPI)), MIN_DPI)


def vector_path(png: str | Path, /) -> Path:
    """The SVG written beside the PNG ``png`` (same folder, same stem)."""
    return Path(png).with_suffix(VECTOR_SUFFIX)


def save(fig: Any, path: str | Path, /, *, dpi: float = DPI) -> Path:
    """Write ``fig`` as PNG to ``path`` and as SVG beside it, atomically; close it.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    path : path
        The PNG file (must end in ``.png``); the SVG goes to :func:`vector_path`.
    dpi : float, keyword-only
        PNG resolution, dots per inch; at least :data:`MIN_DPI` is used
        (:func:`resolution`). The PNG records it (pHYs chunk).

    Returns
    -------
    Path
        The PNG path (callers embed or list PNGs; the SVG is its sibling).

    Raises
    ------
    ValueError
        If ``path`` does not end in ``.png``.
    """
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"figure path must end in .png (the SVG goes beside it), got {path}")
    plt = pyplot()
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        bbox = _laid_out(fig, dpi=resolution(dpi))
        # both written to temporaries first: a failure in either leaves neither half-written
        with atomic_path(vector_path(path), suffix=VECTOR_SUFFIX) as tmp_svg, \
                atomic_path(path, suffix=".png") as tmp_png:
            fig.savefig(tmp_png, format="png", dpi=resolution(dpi), bbox_inches=bbox)
            with plt.rc_context(_SVG_RC):
                fig.savefig(tmp_svg, format="svg", bbox_inches=bbox, metadata={"Date": None})
    finally:
        plt.close(fig)
    return path


def _laid_out(fig: Any, /, *, dpi: int) -> Any:
    """Lay ``fig`` out once at the PNG's ``dpi`` and return its tight bounding box
    (inches, padded by 0.1): both files are then drawn with that layout and box.

    ``bbox_inches="tight"`` and a layout engine made each ``savefig`` draw the figure
    twice and lay it out each time (four layouts for a PNG and its SVG); the SVG now has
    the PNG's very layout (and its raster parts the PNG's dpi)."""
    fig.set_dpi(dpi)
    fig.draw_without_rendering()           # runs the layout engine, if any
    # keep that layout for both files: no engine (None, not "none", whose placeholder
    # would still make savefig lay the figure out again)
    with _rc_no_autolayout():
        fig.set_layout_engine(None)
    return fig.get_tightbbox(fig.canvas.get_renderer()).padded(0.1)


def _rc_no_autolayout() -> Any:
    """rcParams under which ``set_layout_engine(None)`` removes the engine."""
    import matplotlib

    return matplotlib.rc_context({"figure.autolayout": False,
                                  "figure.constrained_layout.use": False})


def png_bytes(fig: Any, /, *, dpi: float = DPI) -> bytes:
    """``fig`` as PNG bytes (for embedding) at :func:`resolution` ``(dpi)``, then closed."""
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=resolution(dpi), bbox_inches="tight",
                    pad_inches=0.1)
    finally:
        pyplot().close(fig)
    return buf.getvalue()


__all__ = ["pyplot", "save", "png_bytes", "resolution", "vector_path", "MIN_DPI", "DPI",
           "VECTOR_SUFFIX"]

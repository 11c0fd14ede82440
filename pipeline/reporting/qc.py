"""Quality-control figures of the report: every accepted trial's force curve at a glance.

:func:`force_grid` draws one small cell per trial (small multiples), the tared vertical
plate force around the impact exactly as every stage sees it
(:meth:`pipeline.stages._common.ArchiveView.window`: screen's impact instant and tare, the
trial's own rate), all on one force and time scale (scale bars right of the first row) so an
odd amplitude or shape stands out, coloured by test, with the polynomial peak estimate
marked and the trials with an estimate peaks did not trust labelled in red. Nothing here
re-tares or re-windows a trial.

The cells share one matplotlib axes (each curve shifted into its cell): a hundred trials
draw and save in well under a second, where a hundred separate axes take several.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from ..stages._common import ArchiveView
from . import plotting

#: File name of the small-multiples figure in the report folder.
QC_FORCES = "qc_force_curves.png"
#: Window drawn around each impact, s relative to the impact instant.
WINDOW_S = (-0.003, 0.025)
#: Cells per row, and the width and height of one cell, inches.
COLUMNS, CELL_W_IN, CELL_H_IN = 10, 1.22, 0.82
#: Gaps between cells as fractions of a cell's time span and force range.
_GAP_X, _GAP_Y = 0.10, 0.32


def _nice(x: float) -> float:
    """A round number (1, 2 or 5 x 10^k) not above ``x`` (> 0)."""
    k = 10.0 ** math.floor(math.log10(x))
    return max(m * k for m in (1, 2, 5) if m * k <= x)


def force_grid(view: ArchiveView, trial_ids: Sequence[str], /, *,
               columns: int = COLUMNS) -> Any:
    """Small multiples of the tared force of ``trial_ids`` (a matplotlib figure).

    Parameters
    ----------
    view : ArchiveView
        The archive view (the windows and peaks are read through it).
    trial_ids : sequence of str
        The trials to draw, in this order (the report passes the accepted ones, manifest
        order); at least one.
    columns : int, keyword-only
        Cells per row (fewer if there are fewer trials).

    Returns
    -------
    matplotlib.figure.Figure
        One axes. ``fig.qc_cells`` maps each trial id to ``(line, (dx_ms, dy_N))``: its
        curve (x data the time from the impact instant in ms, y data the tared force in N)
        and the shift that put it into its cell.

    Raises
    ------
    ValueError
        If ``trial_ids`` is empty or ``columns`` < 1.
    ArchiveError
        If a trial has no screen result or its window cannot be read.
    """
    if not trial_ids:
        raise ValueError("force_grid needs at least one trial")
    if columns < 1:
        raise ValueError(f"columns must be >= 1, got {columns}")
    plt = plotting.pyplot()
    windows = [view.window(t, start_s=WINDOW_S[0], stop_s=WINDOW_S[1]) for t in trial_ids]
    lo = min(0.0, min(float(np.min(w.force)) for w in windows))
    hi = max(float(np.max(w.force)) for w in windows)
    hi = hi if hi > lo else lo + 1.0
    span_ms = 1e3 * (WINDOW_S[1] - WINDOW_S[0])
    dx, dy = span_ms * (1 + _GAP_X), (hi - lo) * (1 + _GAP_Y)
    ncol = min(columns, len(trial_ids))
    nrow = math.ceil(len(trial_ids) / ncol)
    fig = plt.figure(figsize=(CELL_W_IN * (ncol + 0.62), CELL_H_IN * nrow + 0.45))
    ax = fig.add_axes((0.0, 0.0, 1.0, 1 - 0.4 / fig.get_figheight()))
    tests = sorted({w.test for w in windows})
    heights = {w.test: w.drop_height_m for w in windows}
    cells: dict[str, tuple[Any, tuple[float, float]]] = {}
    colours = {T: plt.get_cmap("tab10")(i % 10) for i, T in enumerate(tests)}
    for i, (tid, w) in enumerate(zip(trial_ids, windows)):
        r, c = divmod(i, ncol)
        ox, oy = c * dx - 1e3 * WINDOW_S[0], -r * dy - lo
        (line,) = ax.plot(w.t * 1e3 + ox, w.force + oy, "-", lw=0.7, color=colours[w.test])
        line.set_gid(f"qc-{tid}")
        cells[tid] = (line, (ox, oy))
        x0 = ox + 1e3 * WINDOW_S[0]
        ax.plot([x0, x0 + span_ms], [oy, oy], color="0.8", lw=0.4)  # zero force
        ax.add_patch(plt.Rectangle((x0, oy + lo), span_ms, hi - lo, fill=False, lw=0.4,
                                   ec="0.6"))
        trusted = True
        if "peaks" in view.f["trials"][tid]:
            pk = view.peaks(tid)
            trusted = bool(pk.get("F_max_poly_trusted", True)) and bool(
                pk.get("F_max_pulse_trusted", True))
            fmax, t_b = pk.get("F_max_poly"), pk.get("t_B")
            if fmax is not None and t_b is not None and np.isfinite([fmax, t_b]).all():
                ax.plot((float(t_b) - w.impact_time_s) * 1e3 + ox, float(fmax) + oy, "+",
                        ms=4, mew=0.8, color="k")
        name = tid if trusted else f"{tid}  (!)"
        ax.text(x0 + 0.97 * span_ms, oy + hi - 0.04 * (hi - lo), name, ha="right", va="top",
                fontsize=6, color="0.2" if trusted else "tab:red")
    # scale bars right of the first row: force up from its zero line, time along it
    bar_f, bar_t = _nice(0.5 * (hi - lo)), _nice(0.4 * span_ms)
    xb, yb = (ncol - 1) * dx + span_ms * 1.08, -lo
    ax.plot([xb, xb + bar_t], [yb, yb], "k-", lw=1.2)
    ax.plot([xb, xb], [yb, yb + bar_f], "k-", lw=1.2)
    ax.text(xb + bar_t / 2, yb - 0.04 * (hi - lo), f"{bar_t:g} ms", ha="center", va="top",
            fontsize=6.5)
    ax.text(xb + 0.05 * span_ms, yb + bar_f, f"{bar_f:g} N", ha="left", va="top",
            fontsize=6.5)
    ax.set_xlim(-0.01 * dx, (ncol - 1) * dx + span_ms * 1.62)
    ax.set_ylim(-(nrow - 1) * dy - 0.01 * dy, (hi - lo) * 1.01)
    ax.set_axis_off()
    handles = [plt.Line2D([], [], color=colours[T], lw=1.5) for T in tests]
    handles.append(plt.Line2D([], [], ls="none", marker="+", color="k"))
    fig.legend(handles, [*(f"{T} ({heights[T]:g} m)" for T in tests), "polynomial F_max at B"],
               loc="upper left", ncol=len(tests) + 1, fontsize=7, frameon=False,
               bbox_to_anchor=(0.0, 1.0))
    fig.qc_cells = cells
    return fig


__all__ = ["force_grid", "QC_FORCES", "WINDOW_S", "COLUMNS"]

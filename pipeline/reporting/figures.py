"""Paper Fig. 1 and Fig. 2 from a session archive (``pipeline figures``, the report).

* :func:`fig1`: one trial's sampled vertical force, tared as every consumer sees it
  (:meth:`pipeline.stages._common.ArchiveView.tared`), with points A-D, the fitted
  polynomial (the paper's dashed curve) and the fitted pulse model
  (``fig1_impact_phases.png``).
* :func:`fig2`: per test with a ``represent`` result, the min/max envelope of the aligned
  accepted trials, their average and the representative trial, dashed
  (``fig2_envelopes.png``).

:func:`run` writes both (atomically, through :mod:`.plotting`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ..errors import ArchiveError
from ..io import archive as arc
from ..stages._common import ArchiveView
from . import plotting

FIG1 = "fig1_impact_phases.png"
FIG2 = "fig2_envelopes.png"
#: Resolution of the PNG files written by :func:`run`.
DPI = 120


def represented_tests(f: h5py.File, /) -> list[str]:
    """Tests with a ``represent`` result, sorted."""
    return [T for T in sorted(f["tests"]) if "represent" in f["tests"][T]] \
        if "tests" in f else []


def pick_trial(f: h5py.File, trial: str | None = None, /) -> str:
    """The trial of Fig. 1: ``trial`` if given, else the first representative with peaks,
    else the first read trial with peaks.

    Raises
    ------
    ArchiveError
        If ``trial`` has no peaks result, or no trial has one.
    """
    if trial is not None:
        if "trials" not in f or trial not in f["trials"] or "peaks" not in f["trials"][trial]:
            raise ArchiveError("trial has no peaks result", file=f.filename, trial=trial,
                               field="peaks")
        return trial
    view = ArchiveView(f)
    reps = [view.representative(T) for T in represented_tests(f)]
    for tid in reps + arc.trial_ids(f, status="read"):
        if "peaks" in f["trials"][tid]:
            return tid
    raise ArchiveError("no trial has a peaks result (run `pipeline peaks`)", file=f.filename,
                       field="peaks")


def fig1(view: ArchiveView, trial_id: str, /) -> Any:
    """Paper Fig. 1 of one trial (a matplotlib figure; forces in N, time in ms from A).

    Raises
    ------
    ArchiveError
        If the trial has no screen or peaks result, or its tare fails.
    """
    plt = plotting.pyplot()
    pk = view.peaks(trial_id)
    t_rel, y = view.tared(trial_id)
    imp = view.impact_time_s(trial_id)
    t = t_rel + imp  # the recording's clock, as the peaks instants
    rate = float(view.trial(trial_id).plate.rate)
    t0 = float(pk["t_A"])
    sel = (t >= t0 - 0.005) & (t <= t0 + 0.030)
    fig, ax = plt.subplots(figsize=(7, 4.2))
    ax.plot((t[sel] - t0) * 1e3, y[sel], "k.-", lw=0.8,
            label=f"measured, tared ({rate:g} Hz samples)")
    if "poly_coef_scaled" in pk:
        P = np.polynomial.Polynomial(pk["poly_coef_scaled"])
        uu = np.linspace(0, 1, 300)
        tp = pk["poly_t_ref"] + uu * pk["poly_t_span"]
        ax.plot((tp - t0) * 1e3, P(uu), "r--",
                label=f"6th-order polynomial, F_max {pk['F_max_poly']:.1f} N")
    if "pulse_curve_t" in pk:
        ax.plot((pk["pulse_curve_t"] - t0) * 1e3, pk["pulse_curve_F"], "b-", lw=0.8,
                alpha=0.7, label=f"pulse model, F_max {pk['F_max_pulse']:.1f} N")
    for name in "ABCD":
        tv = pk.get(f"t_{name}")
        if tv is None or not np.isfinite(tv):
            continue
        fv = float(np.interp(tv, t, y))
        ax.plot((tv - t0) * 1e3, fv, "o", mfc="none", mec="g", ms=9)
        ax.annotate(f"({name})", ((tv - t0) * 1e3, fv), textcoords="offset points",
                    xytext=(6, 6))
    ax.axhline(0, color="0.6", lw=0.5)
    ax.set_xlabel("time from impact (ms)")
    ax.set_ylabel("vertical force (N)")
    ax.set_title(f"Impact force of trial {trial_id} (cf. paper Fig. 1)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def fig2(f: h5py.File, tests: list[str], /) -> Any:
    """Paper Fig. 2: envelope, average and representative trial of each of ``tests``.

    Raises
    ------
    ArchiveError
        If a test has no represent result.
    """
    plt = plotting.pyplot()
    fig, axes = plt.subplots(len(tests), 1, figsize=(7, 2.6 * len(tests)), squeeze=False)
    for ax, T in zip(axes[:, 0], tests):
        path = f"tests/{T}/represent"
        if path not in f:
            raise ArchiveError(f"no /{path} (run `pipeline represent` first)",
                               file=f.filename, field=path)
        g = arc.read_dict(f[path])
        tt = g["t"] * 1e3
        ax.fill_between(tt, g["lower"], g["upper"], color="0.8",
                        label=f"envelope of {g['n_trials']} trials")
        ax.plot(tt, g["mean"], "k-", lw=1, label="average")
        ids = list(g["trials"])
        rep = str(g["representative"])
        ax.plot(tt, g["traces"][ids.index(rep)], "r--", lw=1.2,
                label=f"representative {rep}")
        ax.set_title(f"{T}", fontsize=9)
        ax.set_ylabel("force (N)")
        ax.legend(fontsize=7)
    axes[-1, 0].set_xlabel("time from impact (ms)")
    fig.suptitle("Envelopes of the measured impact forces (cf. paper Fig. 2)")
    fig.tight_layout()
    return fig


def run(archive: str | Path, /, *, out: str | Path, trial: str | None = None
        ) -> dict[str, Any]:
    """Write Fig. 1 (one trial) and Fig. 2 (envelopes) into folder ``out``.

    Parameters
    ----------
    archive : path
        Archive after ``peaks`` (Fig. 1) and ``represent`` (Fig. 2).
    out : path
        Output folder (created).
    trial : str, optional
        Trial of Fig. 1 (default: the first representative trial with peaks).

    Returns
    -------
    dict
        ``files`` written, the ``trial`` of Fig. 1 and the ``tests`` of Fig. 2.

    Raises
    ------
    ArchiveError
        If the archive lacks the peaks results.
    """
    out = Path(out)
    files = []
    with arc.open_read(archive) as f:
        view = ArchiveView(f)
        tid = pick_trial(f, trial)
        files.append(str(plotting.save(fig1(view, tid), out / FIG1, dpi=DPI)))
        tests = represented_tests(f)
        if tests:
            files.append(str(plotting.save(fig2(f, tests), out / FIG2, dpi=DPI)))
    return {"files": files, "trial": tid, "tests": tests}


__all__ = ["run", "fig1", "fig2", "pick_trial", "represented_tests", "FIG1", "FIG2"]

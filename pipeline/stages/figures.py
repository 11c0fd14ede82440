"""Paper Fig. 1 and Fig. 2 from an archive, as PNG files (matplotlib, Agg backend).

* ``fig1_impact_phases.png``: one accepted trial's sampled vertical force with points A-D,
  the fitted polynomial (the paper's dashed curve) and the fitted pulse model.
* ``fig2_envelopes.png``: per test with a ``represent`` result, the min/max envelope of the
  aligned accepted trials, their average and the representative trial (dashed).

Each file is written atomically (temporary file in the same folder, then renamed).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ArchiveError
from ..io import archive as arc

FIG1 = "fig1_impact_phases.png"
FIG2 = "fig2_envelopes.png"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, target: Path) -> None:
    with arc.atomic_path(target, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=120)


def _pick_trial(f: Any, trial: str | None) -> str:
    if trial is not None:
        if "trials" not in f or trial not in f["trials"] or "peaks" not in f["trials"][trial]:
            raise ArchiveError("trial has no peaks result", file=f.filename, trial=trial,
                               field="peaks")
        return trial
    reps = []
    for test in sorted(f["tests"]) if "tests" in f else []:
        if "represent" in f["tests"][test]:
            reps.append(str(f["tests"][test]["represent"].attrs["representative"]))
    for tid in reps + arc.trial_ids(f, status="read"):
        if "peaks" in f["trials"][tid]:
            return tid
    raise ArchiveError("no trial has a peaks result (run `pipeline peaks`)", file=f.filename,
                       field="peaks")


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
        ``files`` written and the ``trial`` of Fig. 1.

    Raises
    ------
    ArchiveError
        If the archive lacks the peaks results.
    """
    plt = _pyplot()
    out = Path(out)
    files = []
    with arc.open_read(archive) as f:
        tid = _pick_trial(f, trial)
        tr = arc.read_trial(f, tid)
        pk = arc.read_dict(f["trials"][tid]["peaks"])
        level = float(pk["baseline_level_N"])
        t, y = tr.plate.time, tr.plate["Fz"] - level
        t0 = float(pk["t_A"])
        sel = (t >= t0 - 0.005) & (t <= t0 + 0.030)
        fig, ax = plt.subplots(figsize=(7, 4.2))
        ax.plot((t[sel] - t0) * 1e3, y[sel], "k.-", lw=0.8, label="measured (1 kHz samples)")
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
        ax.set_title(f"Impact force of trial {tid} (cf. paper Fig. 1)")
        ax.legend(fontsize=8)
        fig.tight_layout()
        _save(fig, out / FIG1)
        plt.close(fig)
        files.append(str(out / FIG1))
        tests = [T for T in sorted(f["tests"]) if "represent" in f["tests"][T]] \
            if "tests" in f else []
        if tests:
            fig, axes = plt.subplots(len(tests), 1, figsize=(7, 2.6 * len(tests)),
                                     squeeze=False)
            for ax, T in zip(axes[:, 0], tests):
                g = arc.read_dict(f["tests"][T]["represent"])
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
            _save(fig, out / FIG2)
            plt.close(fig)
            files.append(str(out / FIG2))
    return {"files": files, "trial": tid, "tests": tests}

"""Paper Fig. 1, Fig. 2 and the screening figure from a session archive (``pipeline
figures``, the report).

* :func:`fig1`: one trial's sampled vertical force, tared as every consumer sees it
  (:meth:`pipeline.stages._common.ArchiveView.tared`), with points A, B, C (when the
  peaks stage found one) and D marked, the fitted polynomial (the paper's dashed curve)
  drawn only over the span of samples it was fitted to, and the fitted pulse model
  (``fig1_impact_phases.png``).
* :func:`fig2`: per test with a ``represent`` result, the min/max envelope of the aligned
  accepted trials, their average and the representative trial, dashed; the drop height in
  each panel's title (``fig2_envelopes.png``).
* :func:`screen_angles`: the impact angle of every screened trial against the screen's
  recorded accept limit (``max_angle_deg``, a horizontal line), tilt rejects told apart
  from limb-strike rejects (``screen_angles.png``).

:func:`run` writes Figs. 1 and 2 (PNG at :data:`pipeline.reporting.plotting.MIN_DPI` dpi or
more, with an SVG beside each, atomically, through :mod:`.plotting`). Nothing here
computes a stage's numbers: every value is read from the archive.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ..config import ScreenConfig
from ..errors import ArchiveError
from ..io import archive as arc
from ..stages._common import ArchiveView
from . import plotting

FIG1 = "fig1_impact_phases.png"
FIG2 = "fig2_envelopes.png"
FIG_SCREEN = "screen_angles.png"
#: Resolution of the PNG files written by :func:`run`, dpi.
DPI = plotting.DPI

#: How each point of the impact is drawn: (marker, colour, what it is).
POINTS = {"A": ("o", "tab:green", "start of impact"),
          "B": ("s", "tab:red", "maximum deformation (largest sample)"),
          "C": ("^", "tab:purple", "secondary peak"),
          "D": ("v", "tab:blue", "end of restitution (plate into tension)")}

#: Screening categories, in legend order: (label, marker, colour).
SCREEN_CATEGORIES = {
    "accepted": ("accepted", "o", "tab:green"),
    "tilt": ("rejected: tilted", "^", "tab:red"),
    "limb": ("rejected: limb strike", "s", "tab:orange"),
    "tilt+limb": ("rejected: tilted and limb strike", "D", "tab:purple"),
    "other": ("rejected: other reason", "P", "tab:brown"),
    "cannot_judge": ("cannot judge", "x", "tab:gray")}


def represented_tests(f: h5py.File, /) -> list[str]:
    """Tests with a ``represent`` result, sorted."""
    return [T for T in sorted(f["tests"]) if "represent" in f["tests"][T]] \
        if "tests" in f else []


def _has_c(f: h5py.File, tid: str) -> bool:
    tc = f["trials"][tid]["peaks"].attrs.get("t_C")
    return tc is not None and bool(np.isfinite(float(tc)))


def pick_trial(f: h5py.File, trial: str | None = None, /) -> str:
    """The trial of Fig. 1: ``trial`` if given, else the first representative with peaks
    whose secondary peak C was found (the paper's Fig. 1 shows one), else the first
    representative with peaks, else the first read trial with peaks.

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
    with_peaks = [t for t in dict.fromkeys(reps + arc.trial_ids(f, status="read"))
                  if "peaks" in f["trials"][t]]
    for tid in [t for t in with_peaks if t in reps and _has_c(f, t)] + with_peaks:
        return tid
    raise ArchiveError("no trial has a peaks result (run `pipeline peaks`)", file=f.filename,
                       field="peaks")


def poly_span_s(peaks: dict[str, Any], /) -> tuple[float, float] | None:
    """``(first, last)`` instant of the samples the polynomial was fitted to, s on the
    recording's clock (``poly_t_ref``, ``poly_t_ref + poly_t_span``); None without a fit."""
    if "poly_coef_scaled" not in peaks or "poly_t_ref" not in peaks:
        return None
    lo = float(peaks["poly_t_ref"])
    return lo, lo + float(peaks["poly_t_span"])


def fitted_indices(peaks: dict[str, Any], /) -> np.ndarray | None:
    """Indices of the samples the polynomial was fitted to, or None if the archive does
    not say exactly which (``poly_samples = 'upper'`` drops interior minima).

    The peaks stage fits every sample ``i_A .. i_D`` (both included) with ``'all'``; the
    count must equal its ``poly_n_fitted``.
    """
    if peaks.get("poly_samples", "all") != "all" or "i_A" not in peaks or "i_D" not in peaks:
        return None
    iA, iD = int(peaks["i_A"]), int(peaks["i_D"])
    if iA < 0 or iD < iA or int(peaks.get("poly_n_fitted", iD - iA + 1)) != iD - iA + 1:
        return None
    return np.arange(iA, iD + 1)


def fig1(view: ArchiveView, trial_id: str, /) -> Any:
    """Paper Fig. 1 of one trial (a matplotlib figure; forces in N, time in ms from A).

    The samples are tared by the archive view. The polynomial and the pulse model were
    fitted by ``peaks`` above its own baseline level; they are shifted by the (small)
    difference between that level and the tare so that all curves share one zero. The
    polynomial is drawn only over its fitted span, which is shaded.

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
    shift = float(pk.get("baseline_level_N", view.tare(trial_id).level)) - \
        float(view.tare(trial_id).level)
    t0 = float(pk["t_A"])
    tD = float(pk.get("t_D", float("nan")))
    # the impulse and a few plate oscillations after D, as the paper's Fig. 1
    stop = max(0.015, (tD - t0) + 0.010) if np.isfinite(tD) else 0.030
    sel = (t >= t0 - 0.004) & (t <= t0 + stop)

    def ms(x: Any) -> Any:
        return (np.asarray(x, float) - t0) * 1e3

    fig, ax = plt.subplots(figsize=(9.0, 4.6))
    ax.plot(ms(t[sel]), y[sel], "-", color="0.6", lw=0.7, zorder=2)
    ax.plot(ms(t[sel]), y[sel], "k.", ms=5, zorder=3,
            label=f"measured samples, tared ({rate:g} Hz)")
    span = poly_span_s(pk)
    if span is not None:
        ax.axvspan(ms(span[0]), ms(span[1]), color="tab:red", alpha=0.07, lw=0, zorder=0,
                   label="span the polynomial was fitted to")
        idx = fitted_indices(pk)
        if idx is not None:
            ax.plot(ms(t[idx]), y[idx], "o", mfc="none", mec="tab:red", ms=7, mew=0.8,
                    zorder=4, label=f"samples fitted ({idx.size})")
        coef = np.asarray(pk["poly_coef_scaled"], float)
        P = np.polynomial.Polynomial(coef)
        uu = np.linspace(0.0, 1.0, 400)
        n_fit = int(pk.get("poly_n_fitted", 0))
        # with as many samples as coefficients the polynomial interpolates them: say so,
        # since it may swing between samples (that is the estimator, not the drawing)
        dof = (f"; {n_fit} samples, {coef.size} coefficients"
               + (": interpolates, no residual" if n_fit == coef.size else "")) if n_fit else ""
        trusted = "" if pk.get("F_max_poly_trusted", True) else "; NOT TRUSTED by peaks"
        (line,) = ax.plot(ms(span[0] + uu * (span[1] - span[0])), P(uu) + shift, "r--",
                          lw=1.4, zorder=5,
                          label=f"order-{coef.size - 1} polynomial (the paper's), F_max "
                                f"{float(pk['F_max_poly']):.1f} ± "
                                f"{float(pk.get('F_max_poly_sigma', float('nan'))):.1f} N"
                                f"{dof}{trusted}")
        line.set_gid("polynomial")
    if "pulse_curve_t" in pk:
        (line,) = ax.plot(ms(pk["pulse_curve_t"]), np.asarray(pk["pulse_curve_F"]) + shift,
                          "-", color="tab:blue", lw=0.9, alpha=0.7, zorder=4,
                          label=f"pulse model, F_max {float(pk['F_max_pulse']):.1f} ± "
                                f"{float(pk.get('F_max_pulse_sigma', float('nan'))):.1f} N")
        line.set_gid("pulse")
    for name, (marker, colour, what) in POINTS.items():
        tv = pk.get(f"t_{name}")
        if tv is None or not np.isfinite(float(tv)):
            # said in the legend, so a missing C is not mistaken for an omission
            ax.plot([], [], " ", label=f"({name}) {what}: not found in this trial")
            continue
        fv = float(np.interp(float(tv), t, y))
        (pt,) = ax.plot(ms(tv), fv, marker, mfc="none", mec=colour, mew=1.6, ms=11, zorder=6,
                        label=f"({name}) {what}, {ms(tv):.1f} ms")
        pt.set_gid(f"point-{name}")
        ax.annotate(f"({name})", (float(ms(tv)), fv), textcoords="offset points",
                    xytext=(7, 7), color=colour, fontsize=10, fontweight="bold", zorder=7)
    ax.axhline(0, color="0.6", lw=0.5)
    ax.set_xlabel("time from the start of impact A (ms)")
    ax.set_ylabel("vertical force, tared (N)")
    ax.set_title(f"Impact force of trial {trial_id} ({view.test_of(trial_id)}, drop height "
                 f"{view.drop_height_m(trial_id):g} m; cf. paper Fig. 1)", fontsize=10)
    ax.grid(alpha=0.25)
    # below the axes: inside it would hide the plate ringing after D
    ax.legend(fontsize=7.5, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2,
              frameon=False)
    fig.tight_layout()
    return fig


def fig2(f: h5py.File, tests: list[str], /) -> Any:
    """Paper Fig. 2: envelope, average and representative trial of each of ``tests``, one
    panel per test titled with its drop height (forces in N, time in ms from impact).

    Raises
    ------
    ArchiveError
        If a test has no represent result.
    """
    plt = plotting.pyplot()
    view = ArchiveView(f)
    ncol = 1 if len(tests) < 2 else 2
    nrow = max(1, math.ceil(len(tests) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 3.0 * nrow + 0.6),
                             squeeze=False)
    letters = "abcdefghijklmnopqrstuvwxyz"
    for k, (ax, T) in enumerate(zip(axes.ravel(), tests)):
        g = view.represent(T)
        rep = str(g["representative"])
        height = view.drop_height_m(rep)
        tt = np.asarray(g["t"], float) * 1e3
        ax.fill_between(tt, g["lower"], g["upper"], color="0.82", lw=0,
                        label=f"envelope of {int(g['n_trials'])} trials")
        ax.plot(tt, g["mean"], "k-", lw=1, label="average")
        ids = list(g["trials"])
        ax.plot(tt, np.asarray(g["traces"])[ids.index(rep)], "r--", lw=1.2,
                label=f"representative {rep}")
        ax.set_title(f"({letters[k % 26]}) {T}: drop height {height:g} m", fontsize=10)
        ax.set_xlabel("time from impact (ms)")
        ax.set_ylabel("vertical force, tared (N)")
        ax.grid(alpha=0.25)
        ax.legend(fontsize=7)
    for ax in axes.ravel()[len(tests):]:
        ax.set_visible(False)
    fig.suptitle("Envelopes of the measured impact forces (cf. paper Fig. 2)", fontsize=11)
    fig.tight_layout()
    return fig


def screen_limit_deg(f: h5py.File, /) -> tuple[float, bool]:
    """The screen's accept limit on the impact angle, deg, and whether it was recorded.

    Read from the config the screen stage recorded (``/stages/screen``); if the record
    has none, today's default :attr:`pipeline.config.ScreenConfig.max_angle_deg` with
    ``False``.
    """
    rec = arc.stage_record(f, "screen") or {}
    cfg = rec.get("config") or {}
    if isinstance(cfg, str):
        cfg = json.loads(cfg) if cfg else {}
    if "max_angle_deg" in cfg:
        return float(cfg["max_angle_deg"]), True
    return float(ScreenConfig().max_angle_deg), False


def screen_category(result: dict[str, Any], /, *, limit_deg: float) -> str:
    """The key of :data:`SCREEN_CATEGORIES` of one screen result.

    Rejects are told apart by their recorded reason codes (``tilted: ...``,
    ``limb_contact: ...``); a rejected trial whose angle is at or above ``limit_deg``
    counts as tilted even if its reason is worded otherwise.
    """
    verdict = str(result.get("verdict"))
    if verdict != "rejected":
        return verdict if verdict in SCREEN_CATEGORIES else "cannot_judge"
    codes = {str(r).split(":", 1)[0].strip() for r in result.get("reasons") or []}
    ang = result.get("angle_deg")
    tilt = "tilted" in codes or (ang is not None and np.isfinite(float(ang))
                                 and float(ang) >= limit_deg)
    limb = "limb_contact" in codes
    return "tilt+limb" if tilt and limb else "tilt" if tilt else "limb" if limb else "other"


def screen_angles(f: h5py.File, /) -> Any:
    """The screening figure: the impact angle of every screened trial (manifest order,
    deg) coloured and shaped by its category (:data:`SCREEN_CATEGORIES`), with the
    recorded accept limit as a horizontal line and the tests separated.

    Trials without an angle (no markers) are counted in the legend, not drawn.

    Raises
    ------
    ArchiveError
        If screen has not run.
    """
    plt = plotting.pyplot()
    if arc.stage_record(f, "screen") is None:
        raise ArchiveError("screen has not run (run `pipeline screen` first)",
                           file=f.filename, field="stages/screen")
    view = ArchiveView(f)
    limit, recorded = screen_limit_deg(f)
    rows = []
    for tid in arc.trial_ids(f, status="read"):
        if "screen" not in f["trials"][tid]:
            continue
        s = view.screen(tid)
        ang = s.get("angle_deg")
        rows.append((tid, view.test_of(tid), screen_category(s, limit_deg=limit),
                     float(ang) if ang is not None else float("nan")))
    fig, ax = plt.subplots(figsize=(9, 3.6))
    for key, (label, marker, colour) in SCREEN_CATEGORIES.items():
        sel = [(i, a) for i, (_, _, c, a) in enumerate(rows) if c == key]
        if not sel:
            continue
        pts = [(i, a) for i, a in sel if np.isfinite(a)]
        n_nan = len(sel) - len(pts)
        full = f"{label} ({len(sel)}" + (f"; {n_nan} without an angle" if n_nan else "") + ")"
        x = [i for i, _ in pts]
        yv = [a for _, a in pts]
        (line,) = ax.plot(x, yv, marker, ls="none", ms=5, color=colour, mfc="none"
                          if key != "accepted" else colour, mew=1.2, label=full)
        line.set_gid(f"screen-{key}")
    ln = ax.axhline(limit, color="k", ls="--", lw=1.0,
                    label=f"accept limit {limit:g}°" + ("" if recorded else
                                                        " (default; not recorded)"))
    ln.set_gid("angle-limit")
    tests = [r[1] for r in rows]
    for i in range(1, len(tests)):
        if tests[i] != tests[i - 1]:
            ax.axvline(i - 0.5, color="0.55", ls=":", lw=0.9, zorder=0)
    starts = [i for i in range(len(tests)) if i == 0 or tests[i] != tests[i - 1]]
    for j, i in enumerate(starts):
        end = starts[j + 1] if j + 1 < len(starts) else len(tests)
        ax.text((i + end - 1) / 2, 1.01, tests[i], transform=ax.get_xaxis_transform(),
                ha="center", va="bottom", fontsize=8, color="0.3")
    ax.set_xlabel("trial (manifest order)")
    ax.set_ylabel("impact angle, head-torso line\nfrom the vertical (°)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.25, axis="y")
    ax.legend(fontsize=7.5, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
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
        Trial of Fig. 1 (default: :func:`pick_trial`).

    Returns
    -------
    dict
        ``files`` (the PNGs written; an SVG with the same stem is beside each), the
        ``trial`` of Fig. 1 and the ``tests`` of Fig. 2.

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


__all__ = ["run", "fig1", "fig2", "screen_angles", "screen_category", "screen_limit_deg",
           "pick_trial", "represented_tests", "poly_span_s", "fitted_indices", "FIG1",
           "FIG2", "FIG_SCREEN", "POINTS", "SCREEN_CATEGORIES"]

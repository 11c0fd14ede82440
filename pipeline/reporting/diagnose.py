"""Text and figures of the diagnosis (``pipeline diagnose --report``), read from the archive.

:func:`format_verdict` is the table ``pipeline diagnose`` and ``make run`` print;
:func:`write_report` writes the three diagnosis figures (PNG) from ``/diagnose/<baseline>``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..model import diagnosis as dg
from ..model import residuals as res
from ..stages import diagnose
from . import plotting

DPI = plotting.DPI
"""Resolution of the diagnosis figures, dpi (at least :data:`.plotting.MIN_DPI`)."""


# --------------------------------------------------------------------------- text
def _f(v: Any, fmt: str = ".3g") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) \
        else format(v, fmt)


def _fitted(summary: Mapping[str, Any], effect: str, round_: int, /) -> str:
    """The effect's fitted parameters (and derived quantities) in round ``round_``."""
    rounds = summary.get("rounds") or []
    r = rounds[round_ - 1] if 0 < round_ <= len(rounds) else {}
    entry = next((e for e in r.get("ranking") or [] if e.get("effect") == effect), {})
    return ", ".join(f"{k} {_f(v, '.4g')}" for k, v in (entry.get("effect_params") or {}).items())


def format_verdict(summary: Mapping[str, Any], /) -> str:
    """A short human-readable table of the diagnosis (what ``make run`` prints).

    Parameters
    ----------
    summary : mapping
        The ``--json`` document of ``/diagnose/<baseline>``
        (:func:`pipeline.stages.diagnose.summary`).

    Raises
    ------
    KeyError
        If ``summary`` is not a diagnosis document.
    """
    v = summary["verdict"]
    gap = summary["gap"]
    loc = summary["located"]
    names = dg.named(v)
    floor = v.get("floor")
    lines = [f"diagnosis against the {summary['baseline']} baseline "
             f"(held-out gap, {gap['metric']}):",
             f"  gap {_f(gap['value'])} N = {_f(gap['ratio_to_noise'], '.1f')} x noise floor "
             f"{_f(gap['noise_floor'])} N on {gap['n_trials']} held-out trials",
             f"  where: {v['where']['phase']} ({100 * v['where']['phase_share']:.0f} % of "
             f"the residual energy), {v['where']['band']} band "
             f"({100 * v['where']['band_share']:.0f} %), amplitude-dependent: "
             f"{'yes' if loc['height_trend']['amplitude_dependent'] else 'no'}",
             *([f"  held-out gap floor {_f(floor['rms_n'])} N (what an exact model leaves: "
                f"repetitions {_f(floor['repetition_rms_n'])} N, estimation "
                f"{_f(floor['estimation_rms_n'])} N; white noise {_f(floor['white_rms_n'])} N)"]
               if floor else []),
             "",
             f"  {'effect':<20} {'gap before':>10} {'gap after':>10} {'shrink':>8}  note"]
    for e in summary["ranking"]:
        note = "selected" if (e["effect"] == (names[0] if names else None)) \
            else ("" if e.get("status") == "fitted" else e.get("reason", ""))
        lines.append(f"  {e['effect']:<20} {_f(e['gap_before']):>10} {_f(e['gap_after']):>10} "
                     f"{(_f(e['shrink_pct'], '.1f') + ' %') if e.get('shrink_pct') is not None else '-':>8}"
                     f"  {note}".rstrip())
    lines.append("")
    if names:
        lines.append("  verdict (forward selection):")
        for i, s in enumerate(v["steps"], 1):
            basis = s.get("basis", "held_out_gap")
            conf = s.get("confidence")
            lines.append(f"    {i}. + {s['effect']:<20} gap -> {_f(s['gap_after'])} N "
                         f"({_f(s['gap_to_noise'], '.1f')} x noise)"
                         + ("" if conf is None else f", confidence {_f(conf, '.2f')}")
                         + ("" if basis == "held_out_gap" else f", by {basis}"))
            fitted = _fitted(summary, s["effect"], i)
            if fitted:
                lines.append(f"       fitted: {fitted}")
    else:
        lines.append("  verdict: no named effect explains the gap "
                     f"(it lies mostly in {v['where']['phase']}, {v['where']['band']} band)")
    un = v.get("unexplained")
    if un:
        lines.append(f"  UNEXPLAINED: {un['statement']}")
        sig = un.get("signature") or {}
        mp = sig.get("mean_by_phase_n") or {}
        lines.append("    mean residual per phase (N): " + ", ".join(
            f"{k} {_f(x, '+.3g')}" for k, x in mp.items()) + f"; after D: "
            f"{sig.get('sign_after_D', '-')}; Ljung-Box p {_f(sig.get('ljung_box_p'), '.2g')}")
    for ev in v.get("evidence", []):
        if ev["effect"] in names:
            continue  # already in the verdict, established by the measurement
        lines.append(f"  evidence without a gap change: {ev['effect']} (impact speed "
                     f"{100 * ev['speed_ratio']:.1f} +- {100 * ev['sem']:.1f} % of sqrt(2gh), "
                     f"{ev['source']})")
    rf = v.get("floor")
    to_floor = (f" = {_f(v['remaining_gap'] / rf['rms_n'], '.2f')} x its floor "
                f"{_f(rf['rms_n'])} N" if rf and rf.get("rms_n") else "")
    lines.append(f"  remaining gap {_f(v['remaining_gap'])} N = "
                 f"{_f(v['remaining_gap_to_noise'], '.1f')} x noise{to_floor}; stopped: "
                 f"{v['stopped_because']}")
    lines += [f"  warning: {w}" for w in summary.get("warnings") or []]
    return "\n".join(lines)


# --------------------------------------------------------------------------- figures
def write_report(archive_path: str | Path, out: str | Path, /, *,
                 baseline: str = "linear") -> list[str]:
    """Write the diagnosis figures (PNG, an SVG beside each) into ``out``; return the PNGs.

    ``diagnose_<baseline>_curves.png`` (measured vs baseline vs augmented model per
    height), ``diagnose_<baseline>_residual_map.png`` (share of residual energy per phase
    within each height), ``diagnose_<baseline>_ranking.png`` (held-out shrink per
    candidate).

    Raises
    ------
    ArchiveError
        If the archive holds no ``/diagnose/<baseline>``.
    """
    plt = plotting.pyplot()
    doc, curves = diagnose.load(archive_path, baseline=baseline)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    final = " + ".join(doc["final_fit"]["effects"]) or baseline
    hs = sorted(curves, key=float)
    # at most three panels a row, so that each stays readable at page width
    ncol = min(max(len(hs), 1), 3)
    nrow = max(1, math.ceil(len(hs) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol, 3.3 * nrow + 0.7),
                             sharey=False, squeeze=False)
    for ax, h in zip(axes.ravel(), hs):
        c = curves[h]
        t = 1e3 * np.asarray(c["t"])
        ax.plot(t, c["measured"], "k.", ms=4, label="measured")
        ax.plot(t, c["baseline"], "-", color="tab:red", label=f"baseline ({baseline})")
        ax.plot(t, c["augmented"], "-", color="tab:blue", label=f"augmented ({final})")
        ax.set_title(f"drop height {h} m (trial {c['trial_id']})", fontsize=9)
        ax.set_xlabel("time after impact (ms)")
        ax.set_ylabel("plate force (N)")
        ax.axhline(0, color="0.8", lw=0.5)
        ax.grid(alpha=0.25)
    handles, labels = axes[0][0].get_legend_handles_labels()
    spare = axes.ravel()[len(hs):]
    for ax in spare:
        ax.set_visible(False)
    if len(spare):  # the legend goes into the first empty panel
        spare[0].set_visible(True)
        spare[0].axis("off")
        spare[0].legend(handles, labels, loc="center", fontsize=8, frameon=False)
        fig.tight_layout()
    else:
        fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False)
        fig.tight_layout(rect=(0, 0.6 / (3.3 * nrow + 0.7), 1, 1))
    p = out / f"diagnose_{baseline}_curves.png"
    plotting.save(fig, p, dpi=DPI)
    paths.append(str(p))

    pbh = doc["located"]["phase_by_height"]
    hk = sorted(pbh, key=float)
    phases = list(res.PHASES)
    M = np.array([[pbh[h][ph] for ph in phases] for h in hk]) if hk else np.zeros((0, 4))
    share = [doc["located"]["height"][h]["energy_share"] for h in hk]
    fig, ax = plt.subplots(figsize=(6, 0.6 * len(hk) + 1.6))
    im = ax.imshow(M, aspect="auto", cmap="viridis", vmin=0, vmax=1)
    ax.set_xticks(range(len(phases)), phases, fontsize=8)
    ax.set_yticks(range(len(hk)), [f"{h} m ({100 * s:.0f} %)" for h, s in zip(hk, share)],
                  fontsize=8)
    for i in range(M.shape[0]):
        for j in range(M.shape[1]):
            ax.text(j, i, f"{100 * M[i, j]:.0f}", ha="center", va="center", fontsize=7,
                    color="w" if M[i, j] < 0.6 else "k")
    ax.set_title(f"residual energy share per phase, {baseline} baseline\n"
                 "(rows: drop height, its share of all residual energy)", fontsize=9)
    fig.colorbar(im, ax=ax, label="share within height")
    fig.tight_layout()
    p = out / f"diagnose_{baseline}_residual_map.png"
    plotting.save(fig, p, dpi=DPI)
    paths.append(str(p))

    rk = [e for e in doc["ranking"] if e.get("status") == "fitted"]
    fig, ax = plt.subplots(figsize=(6, 0.4 * len(rk) + 1.4))
    first = (dg.named(doc["verdict"]) or [None])[0]
    vals = [e["shrink_pct"] for e in rk]
    colors = ["tab:green" if e["effect"] == first else "tab:gray" for e in rk]
    ax.barh(range(len(rk)), vals, color=colors)
    ax.set_yticks(range(len(rk)), [e["effect"] for e in rk], fontsize=8)
    ax.invert_yaxis()
    ax.axvline(doc["settings"]["min_shrink_pct"], color="k", ls=":", lw=0.8,
               label=f"least shrink to select: {doc['settings']['min_shrink_pct']:g} %")
    ax.legend(fontsize=7, loc="lower right")
    ax.set_xlabel("held-out gap shrink (%)")
    ax.set_title(f"candidates on the {baseline} baseline (green: selected first)", fontsize=9)
    fig.tight_layout()
    p = out / f"diagnose_{baseline}_ranking.png"
    plotting.save(fig, p, dpi=DPI)
    paths.append(str(p))
    return paths


__all__ = ["format_verdict", "write_report"]

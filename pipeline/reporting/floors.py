"""Falls on floors for people: Fig. 9 figures, the reproduction notes and the CLI text.

Everything here reads a stored study (:func:`pipeline.stages.floors.read_results`) or a
summary; the numbers come from :mod:`pipeline.model.floors` through the archive. Figures go
through :mod:`pipeline.reporting.plotting` (one backend setup, one atomic save).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..config import FloorsConfig
from ..io import archive as arc
from ..model.floors import COUPLINGS, PANELS, SENSITIVE_BAND_HZ, SWEEP_NAMES, Sweep
from ..model.free_mass import free_mass_estimate_pct
from ..stages.floors import read_results
from . import plotting

#: Folder of the Fig. 9 PNGs beside a floors archive unless another is given.
FIGURES_DIR = "floors_figures"

# =========================================================================== figures
#: Full axis label (with unit) of each swept quantity.
VARIED_LABEL = {"human_zeta": "human damping ratio ζ_h (%)",
                "floor_mass": "floor mass m_s (kg)",
                "floor_freq": "floor natural frequency f_s (Hz)"}
#: Symbol of each swept quantity in legends and map titles.
VARIED_SYMBOL = {"human_zeta": "ζ_h", "floor_mass": "m_s", "floor_freq": "f_s"}
FLOOR_LABEL = {"building": "building floor", "raised": "raised floor"}
#: Axis labels of Fig. 9 (every panel carries them, with units).
X_LABEL = "human natural frequency f_h (Hz)"
Y_LABEL = "impact peak error, IPE (%)"
MASS_LABEL = "human mass m_h (kg)"


def _fmt(varied: str, v: float) -> str:
    """A swept value with its unit (ζ_h in %, masses in kg, frequencies in Hz)."""
    return {"human_zeta": f"{100 * v:g} %", "floor_mass": f"{v:g} kg",
            "floor_freq": f"{v:g} Hz"}.get(varied, f"{v:g}")


def _floor_text(s: Sweep) -> str:
    """The parameters held fixed in a sweep (floor, and the human damping where it is not
    swept), for the panel titles."""
    m, f, z = s.floor_params
    parts = {"floor_mass": f"f_s = {f:g} Hz", "floor_freq": f"m_s = {m:g} kg"}
    fixed = [f"m_s = {m:g} kg", f"f_s = {f:g} Hz"] if s.varied == "human_zeta" else \
        [parts[s.varied]]
    human = [] if s.varied == "human_zeta" else [f"ζ_h = {100 * s.human_zeta_fixed:g} %"]
    return ", ".join(fixed + [f"ζ_s = {100 * z:g} %"] + human)


def figure_names(config: FloorsConfig | None = None, /) -> list[str]:
    """File names (PNG) :func:`write_figures` writes for the six sweeps (``config`` is
    unused); an SVG with the same stem is written beside each."""
    return ["fig9.png"] + [f"fig9{PANELS[n]}_{n}.png" for n in SWEEP_NAMES]


def figures(archive_path: str | os.PathLike, figures_dir: str | os.PathLike | None = None,
            /, *, reuse: bool = False) -> list[str]:
    """Fig. 9 of the study stored in ``archive_path``, written to ``figures_dir``.

    Parameters
    ----------
    archive_path
        The floors archive (its ``/floors`` group).
    figures_dir
        Folder of the figures (default: ``floors_figures/`` beside the archive).
    reuse
        If every figure of :func:`figure_names` and its SVG already exist there, return
        their paths without drawing (for a study that was current, as ``pipeline floors``
        does).

    Returns
    -------
    list of str
        The PNG paths, ``fig9.png`` first (an SVG beside each).

    Raises
    ------
    ArchiveError
        If the archive has no ``/floors`` group.
    """
    archive_path = Path(archive_path)
    out = (archive_path.parent / FIGURES_DIR if figures_dir is None else Path(figures_dir))
    names = figure_names()
    if reuse and all((out / n).exists() and plotting.vector_path(out / n).exists()
                     for n in names):
        return [str(out / n) for n in names]
    return write_figures(read_results(archive_path), out)


def write_figures(results: Mapping[str, Any], out_dir: str | os.PathLike, /) -> list[str]:
    """Figures like paper Fig. 9 (a-f), PNG with an SVG beside each, written atomically;
    returns the PNG paths.

    ``fig9.png``: six panels (rows: human damping, floor mass, floor frequency; columns:
    building, raised floor), IPE (%) against the human natural frequency (Hz) for the
    largest and a middle human mass, one colour per swept value; every panel has its axis
    labels and units. ``fig9<panel>_<sweep>.png``: the IPE over the whole human grid
    (mass in kg x frequency in Hz), one map per swept value.

    Parameters
    ----------
    results
        The stored study (:func:`pipeline.stages.floors.read_results`).
    out_dir
        Folder to write into (created if missing).

    Returns
    -------
    list of str
        The PNG paths written, ``fig9.png`` first.
    """
    plt = plotting.pyplot()
    out_dir = Path(out_dir)
    paths = []
    entries = results["sweeps"]
    fig, axes = plt.subplots(3, 2, figsize=(12, 13), squeeze=False)
    for name, ax in zip(SWEEP_NAMES, axes.ravel()):  # rows (a b), (c d), (e f)
        if name not in entries:
            ax.set_visible(False)
            continue
        e = entries[name]
        s, mh, fh = e["sweep"], e["human_mass_kg"], e["human_freq_hz"]
        ipe = np.asarray(e["ipe_pct"], float)
        cmap = plt.get_cmap("viridis")
        jm = [mh.size - 1] + ([mh.size // 2] if mh.size > 2 else [])
        for iv, v in enumerate(s.values):
            col = cmap(iv / max(1, s.values.size - 1))
            for k, im in enumerate(jm):
                ax.plot(fh, ipe[iv, im], "-" if k == 0 else "--", color=col, lw=1.4,
                        label=f"{VARIED_SYMBOL[s.varied]} = {_fmt(s.varied, v)}"
                        if k == 0 else None)
        ax.axvspan(*SENSITIVE_BAND_HZ, color="0.9", zorder=0,
                   label=f"{SENSITIVE_BAND_HZ[0]:g}-{SENSITIVE_BAND_HZ[1]:g} Hz band")
        ax.set_title(f"({s.panel}) {FLOOR_LABEL[s.floor]}, varying "
                     f"{VARIED_LABEL[s.varied].split(' (')[0]}\n{_floor_text(s)}; solid: m_h = "
                     f"{mh[jm[0]]:g} kg" + (f", dashed: {mh[jm[1]]:g} kg" if len(jm) > 1 else ""),
                     fontsize=9)
        ax.set_xlabel(X_LABEL)
        ax.set_ylabel(Y_LABEL)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6.5, ncol=2)
    fig.suptitle("Impact peak error of a rigid-floor model (eq. 10), fall height "
                 f"{results['summary']['height_m']:g} m (cf. paper Fig. 9)", fontsize=11)
    fig.tight_layout()
    p = out_dir / "fig9.png"
    plotting.save(fig, p)
    paths.append(str(p))
    for name in SWEEP_NAMES:
        if name not in entries:
            continue
        e = entries[name]
        s, mh, fh = e["sweep"], e["human_mass_kg"], e["human_freq_hz"]
        ipe = np.asarray(e["ipe_pct"], float)
        nv = s.values.size
        ncol = min(nv, 5)
        nrow = int(math.ceil(nv / ncol))
        fig, axs = plt.subplots(nrow, ncol, figsize=(3.2 * ncol + 1.4, 2.9 * nrow + 0.9),
                                squeeze=False, sharex=True, sharey=True, layout="constrained")
        vmax = float(np.nanmax(ipe)) if np.isfinite(ipe).any() else 1.0
        vmin = min(0.0, float(np.nanmin(ipe))) if np.isfinite(ipe).any() else 0.0
        im = None
        any_bad = False
        for iv, ax in enumerate(axs.ravel()):
            if iv >= nv:
                ax.set_visible(False)
                continue
            im = ax.pcolormesh(fh, mh, ipe[iv], shading="nearest", vmin=vmin, vmax=vmax,
                               cmap="magma")
            bad = ~np.asarray(e["peak_reached"], bool)[iv]
            if bad.any():
                any_bad = True
                jj, kk = np.nonzero(bad)
                ax.plot(fh[kk], mh[jj], "x", color="c", ms=4)
            ax.set_title(f"{VARIED_SYMBOL[s.varied]} = {_fmt(s.varied, s.values[iv])}",
                         fontsize=9)
        for ax in axs[-1]:
            ax.set_xlabel(X_LABEL, fontsize=8)
        for ax in axs[:, 0]:
            ax.set_ylabel(MASS_LABEL, fontsize=8)
        if im is not None:
            fig.colorbar(im, ax=axs, label=Y_LABEL, shrink=0.9)
        fig.suptitle(f"Fig. 9({s.panel}) {FLOOR_LABEL[s.floor]} ({_floor_text(s)}), swept "
                     f"{VARIED_LABEL[s.varied]}"
                     + ("; x: contact not ended within the window" if any_bad else ""),
                     fontsize=10)
        p = out_dir / f"fig9{s.panel}_{name}.png"
        plotting.save(fig, p)
        paths.append(str(p))
    return paths


def copy_or_write_figures(archive_path: str | os.PathLike, results: Mapping[str, Any],
                          out_dir: str | os.PathLike, /) -> list[str]:
    """The Fig. 9 figures in ``out_dir``: copied from the floors step's folder
    (``floors_figures/`` beside ``archive_path``) when every PNG of :func:`figure_names`
    and its SVG are there and none is older than the archive, else drawn from ``results``
    by :func:`write_figures`.

    The step draws those files from the stored study, and drawing is deterministic (the
    same study gives the same bytes), so a copy is what a new drawing would write, without
    drawing the seven figures twice in one run (the report used to: about 10 s).

    Parameters
    ----------
    archive_path
        The floors archive the results were read from.
    results
        The stored study (:func:`pipeline.stages.floors.read_results`), drawn from if the
        step's figures are missing or older than the archive.
    out_dir
        Folder to write into (created if missing).

    Returns
    -------
    list of str
        The PNG paths in ``out_dir``, ``fig9.png`` first (an SVG beside each).
    """
    src = Path(archive_path).parent / FIGURES_DIR
    out = Path(out_dir)
    names = figure_names()
    files = [src / n for n in names] + [plotting.vector_path(src / n) for n in names]
    try:
        made = Path(archive_path).stat().st_mtime
        fresh = all(p.stat().st_mtime >= made for p in files)
    except FileNotFoundError:
        fresh = False
    if not fresh or src.resolve() == out.resolve():
        return write_figures(results, out)
    for p in files:
        with arc.atomic_path(out / p.name, suffix=p.suffix) as tmp:
            tmp.write_bytes(p.read_bytes())
    return [str(out / n) for n in names]


# =========================================================================== reproduction
#: The paper's claims (§5 and conclusion iv), each with the sweeps and band it refers to.
PAPER_CLAIMS = (
    ("building_zeta", "band", 8.0, "§5: up to 8 % for 5 < f_h < 20 Hz, building floor, "
                                   "zeta_h 5-30 %"),
    ("raised_zeta", "band", 18.0, "§5: up to 18 % for 5 < f_h < 20 Hz, raised floor, "
                                  "zeta_h 5-30 %"),
    ("building_mass", "all", 12.0, "§5: up to 12 %, building floor mass 1000-8000 kg"),
    ("raised_mass", "all", 37.0, "§5: up to 37 %, raised floor mass 100-1000 kg"),
)


def _num(x: Any, fmt: str = ".1f") -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) \
        else format(x, fmt)


def report_text(results: Mapping[str, Any], /) -> str:
    """The reproduction notes (Markdown) generated from a stored study.

    Every number comes from ``results`` (:func:`read_results`); nothing is typed in. The
    prose states only what the numbers next to it show.
    """
    summ = results["summary"]
    sw = summ["sweeps"]
    ev = summ.get("evidence", {})
    main_tag = f"{summ['coupling']}, dt = {summ['dt_s']:g} s"
    L: list[str] = []
    L.append("# Reproduction: falls on floors (paper §5, Fig. 9)\n")
    L.append("Generated by `pipeline floors --report FILE.md` "
             "(`pipeline.reporting.floors.write_report`) from the stored study; every number "
             "below is read from the archive or computed from it: `floors.h5` "
             "`/floors/summary` (per-sweep maxima, `summary/sweeps/<sweep>`), "
             "`/floors/<sweep>` (the IPE grids) and `/floors/evidence/<variant>` (the "
             "coupling/time-step/force-definition reruns); closed forms are named where "
             "used.\n")
    L.append(f"Setup: linear human SDOF falling {summ['height_m']:g} m (impact velocity "
             f"sqrt(2 g h)) onto an SDOF floor (interactive, 2-DOF) and onto rigid ground "
             f"(non-interactive), same human parameters; main run {main_tag}; "
             f"{summ['n_cases']} interactive cases. Human masses "
             f"{_grid(results, 'human_mass_kg')} kg (the paper's 3-100 kg at 10 kg intervals, "
             "with both ends included), frequencies "
             f"{_grid(results, 'human_freq_hz')} Hz. Each case's window starts at one human "
             "period and doubles until the contact has ended; "
             f"{summ['n_peak_not_reached']} case(s) still in contact at the longest window "
             "(flagged `peak_reached = False`). Wall time of the six sweeps in this run: "
             f"{summ['seconds_sweeps']:.1f} s (including any numba compilation; "
             "`benchmarks/bench_floors.py` measures them warm).\n")
    L.append("IPE = (F_max,non-int - F_max,int) / F_max,non-int x 100 (eq. 10) with F the "
             "force between the human and floor DOFs (spring + damper, compression "
             "positive; the interactive peak of the paper's §4). `IPE_net` uses the paper's "
             "m_c a_c instead, i.e. that force minus the human's weight (F - m_h g) in both "
             "peaks.\n")
    L.append("## The paper's claims next to this project's numbers\n")
    L.append("| claim (paper) | paper | this project | where (swept value, m_h, f_h) | "
             "IPE_net |")
    L.append("|---|---|---|---|---|")
    for name, scope, paper, text_ in PAPER_CLAIMS:
        s = sw.get(name)
        if s is None:
            continue
        key = "ipe_max_band_pct" if scope == "band" else "ipe_max_pct"
        at = s["ipe_max_band_at"] if scope == "band" else s["ipe_max_at"]
        L.append(f"| {text_} | {paper:g} % | {_num(s[key])} % | {_at(at)} | "
                 f"{_num(s['ipe_net_max_pct'])} % |")
    L.append(f"| conclusion (iv): up to 38 % over all floors | 38 % | "
             f"{_num(summ['ipe_max_pct'])} % (max over the six sweeps) | "
             f"{_at(_argmax_sweep(sw))} | "
             f"{_num(max((v['ipe_net_max_pct'] or -1e9) for v in sw.values()))} % |")
    L.append("")
    L.append("Sensitivity to the human frequency (paper: IPE most sensitive to f_h for "
             "5 < f_h < 20 Hz). `slope` = mean |dIPE/df_h| along the human-frequency axis; "
             "`spread` = mean range of IPE across the swept values at fixed (m_h, f_h); "
             "each inside the 5-20 Hz band and above 20 Hz. Last column: share of the "
             "(swept value, f_h) lines on which IPE does not decrease as m_h grows (paper: "
             "IPE increases with m_h).\n")
    L.append("| sweep | IPE max (%) | IPE min (%) | slope 5-20 Hz (pp/Hz) | slope > 20 Hz "
             "(pp/Hz) | spread 5-20 Hz (pp) | spread > 20 Hz (pp) | IPE non-decreasing in "
             "m_h |")
    L.append("|---|---|---|---|---|---|---|---|")
    for name in SWEEP_NAMES:
        s = sw.get(name)
        if s is None:
            continue
        frac = s.get("frac_nondecreasing_in_mass")
        L.append(f"| ({s['panel']}) {name} | {_num(s['ipe_max_pct'])} | "
                 f"{_num(s['ipe_min_pct'])} | {_num(s.get('slope_band_pp_per_hz'), '.3f')} | "
                 f"{_num(s.get('slope_above_pp_per_hz'), '.3f')} | "
                 f"{_num(s.get('spread_band_pp'), '.2f')} | "
                 f"{_num(s.get('spread_above_pp'), '.2f')} | "
                 f"{_num(None if frac is None else 100 * frac, '.0f')} % |")
    L.append("")
    L.extend(_qualitative_section(sw))
    if ev:
        L.append("## Evidence 1: coupling scheme and time step\n")
        L.append("The same six sweeps rerun with the other coupling scheme (the paper's "
                 "staggered agent-based exchange, §3.2 steps I-IX, vs the coupled monolithic "
                 "Newmark solve) and other time steps. Max IPE (%) per sweep (5-20 Hz band "
                 "for (a), (b), as the paper's claims):\n")
        L.append("| run | " + " | ".join(f"({PANELS[n]})" for n in SWEEP_NAMES if n in sw)
                 + " |")
        L.append("|---" * (1 + len(sw)) + "|")
        rows = [(f"**{main_tag}** (main)", {n: (sw[n]["ipe_max_band_pct"] if n.endswith("zeta")
                                                else sw[n]["ipe_max_pct"]) for n in sw})]
        for variant in sorted(ev, key=lambda v: (ev[v]["coupling"], ev[v]["dt"])):
            e = ev[variant]
            rows.append((f"{e['coupling']}, dt = {e['dt']:g} s",
                         {n: (e["ipe_max_band_pct"][n] if n.endswith("zeta")
                              else e["ipe_max_pct"][n]) for n in e["ipe_max_pct"]}))
        for label, vals in rows:
            L.append(f"| {label} | " + " | ".join(_num(vals.get(n)) for n in SWEEP_NAMES
                                                   if n in sw) + " |")
        L.append("")
    L.extend(_free_mass_section(results))
    L.extend(_released_section(summ))
    L.extend(_differences(results))
    return "\n".join(L) + "\n"


def _grid(results: Mapping[str, Any], key: str) -> str:
    for e in results["sweeps"].values():
        return ", ".join(f"{v:g}" for v in np.asarray(e[key], float))
    return "n/a"


def _at(at: Mapping[str, Any] | None) -> str:
    if not at:
        return "n/a"
    return ", ".join(f"{k} = {v:g}" if isinstance(v, (int, float)) else f"({v})"
                     for k, v in at.items())


def _argmax_sweep(sw: Mapping[str, Any]) -> dict[str, Any]:
    best = max((v for v in sw.values() if v["ipe_max_pct"] is not None),
               key=lambda v: v["ipe_max_pct"], default=None)
    if best is None:
        return {}
    return {"panel": best["panel"], **best["ipe_max_at"]}


def _pct(x: Any) -> str:
    return "n/a" if x is None else f"{100 * x:.0f} %"


def _qualitative_section(sw: Mapping[str, Any]) -> list[str]:
    """The paper's qualitative statements, each next to the measure that tests it."""
    def get(name: str, key: str) -> Any:
        return sw.get(name, {}).get(key)

    def ratio(name: str, a: str, b: str) -> str:
        x, y = get(name, a), get(name, b)
        if x is None or y is None:
            return "n/a"
        return f"{x:.3g} vs {y:.3g}"

    rows = [
        ("IPE increases when m_h increases (a, b)",
         "share of (zeta_h, f_h) lines with IPE non-decreasing in m_h",
         f"(a) {_pct(get('building_zeta', 'frac_nondecreasing_in_mass'))}, "
         f"(b) {_pct(get('raised_zeta', 'frac_nondecreasing_in_mass'))}"),
        ("IPE more sensitive to f_h for 5 < f_h < 20 Hz (a, b)",
         "mean abs(dIPE/df_h), 5-20 Hz vs > 20 Hz (pp/Hz)",
         f"(a) {ratio('building_zeta', 'slope_band_pp_per_hz', 'slope_above_pp_per_hz')}; "
         f"(b) {ratio('raised_zeta', 'slope_band_pp_per_hz', 'slope_above_pp_per_hz')}"),
        ("IPE in general increases as zeta_h increases (a, b)",
         "share of (m_h, f_h) points with IPE non-decreasing in zeta_h",
         f"(a) {_pct(get('building_zeta', 'frac_nondecreasing_in_swept'))}, "
         f"(b) {_pct(get('raised_zeta', 'frac_nondecreasing_in_swept'))}"),
        ("IPE not very sensitive to zeta_h (a, b)",
         "mean range of IPE over zeta_h at fixed (m_h, f_h), 5-20 Hz vs > 20 Hz (pp)",
         f"(a) {ratio('building_zeta', 'spread_band_pp', 'spread_above_pp')}; "
         f"(b) {ratio('raised_zeta', 'spread_band_pp', 'spread_above_pp')}"),
        ("lower floor-to-human mass ratio, larger IPE (c, d)",
         "share of (m_h, f_h) points with IPE non-increasing in m_s",
         f"(c) {_pct(get('building_mass', 'frac_nonincreasing_in_swept'))}, "
         f"(d) {_pct(get('raised_mass', 'frac_nonincreasing_in_swept'))}"),
        ("IPE generally increases as f_s decreases (e, f)",
         "share of (m_h, f_h) points with IPE non-increasing in f_s",
         f"(e) {_pct(get('building_freq', 'frac_nonincreasing_in_swept'))}, "
         f"(f) {_pct(get('raised_freq', 'frac_nonincreasing_in_swept'))}"),
        ("IPE more sensitive to f_s when 5 < f_h < 20 Hz (e, f)",
         "mean range of IPE over f_s at fixed (m_h, f_h), 5-20 Hz vs > 20 Hz (pp)",
         f"(e) {ratio('building_freq', 'spread_band_pp', 'spread_above_pp')}; "
         f"(f) {ratio('raised_freq', 'spread_band_pp', 'spread_above_pp')}"),
    ]
    L = ["The paper's qualitative statements (§5), each with the measure computed here:\n",
         "| paper | measure | this project |", "|---|---|---|"]
    L += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    L.append("")
    return L


def _free_mass_section(results: Mapping[str, Any]) -> list[str]:
    sw = results["summary"]["sweeps"]
    L = ["## Evidence 2: the size of the effect in closed form\n",
         "An undamped human hitting a *free* floor mass (floor spring removed) peaks at "
         "v0 sqrt(k mu), mu = m_h m_s/(m_h + m_s), against v0 sqrt(k m_h) on rigid ground: "
         "IPE = 1 - sqrt(m_s/(m_h + m_s)) (the momentum exchange of paper §4, mechanism 1). "
         "For the heaviest human and the lightest floor of each sweep:\n",
         "| sweep | m_h (kg) | m_s (kg) | closed-form IPE (%) | this project, max (%) | "
         "paper (%) |", "|---|---|---|---|---|---|"]
    paper = {n: p for n, _, p, _ in PAPER_CLAIMS}
    for name in SWEEP_NAMES:
        e = results["sweeps"].get(name)
        if e is None:
            continue
        sweep: Sweep = e["sweep"]
        mh = float(np.max(e["human_mass_kg"]))
        ms = float(np.min(sweep.values)) if sweep.varied == "floor_mass" else sweep.floor_params[0]
        L.append(f"| ({sweep.panel}) {name} | {mh:g} | {ms:g} | "
                 f"{free_mass_estimate_pct(mh, ms):.1f} | {_num(sw[name]['ipe_max_pct'])} | "
                 f"{_num(paper.get(name))} |")
    L.append("")
    return L


def _released_section(summ: Mapping[str, Any]) -> list[str]:
    rel = summ.get("released_floor") or {}
    if not rel:
        return []
    paper = {n: p for n, _, p, _ in PAPER_CLAIMS}
    L = ["## Evidence 3: a reading of the paper's floor equation\n",
         "Eq. 6 of the paper carries the floor's weight (m_f g) on its right-hand side, so "
         "its x_f is measured from the unloaded spring. If the floor also *starts* there "
         "(x_f(0) = 0, at rest) its weight acts from t = 0 and it falls away from the human "
         "during the impact. This project starts the floor at its static equilibrium "
         "(CONTRACTS.md). Both readings solved independently (scipy DOP853) for the "
         "heaviest human, f_h in 5-20 Hz and every swept value; max IPE (%):\n",
         "| sweep | cases | floor at equilibrium (project) | floor released unloaded | "
         "released: where | paper | equilibrium vs kernel (pp) |",
         "|---|---|---|---|---|---|---|"]
    for name in SWEEP_NAMES:
        r = rel.get(name)
        if r is None:
            continue
        L.append(f"| ({PANELS[name]}) {name} | {r['n_cases']} | "
                 f"{_num(r['ipe_max_equilibrium_pct'])} | {_num(r['ipe_max_released_pct'])} | "
                 f"{_at(r['released_at'])} | {_num(paper.get(name))} | "
                 f"{r['max_abs_diff_vs_kernel_pp']:.1e} |")
    L.append("")
    return L


def _differences(results: Mapping[str, Any]) -> list[str]:
    """Where this project differs from the paper, and what the evidence above shows."""
    summ = results["summary"]
    sw, ev = summ["sweeps"], summ.get("evidence", {})
    L = ["## Where the numbers differ, and why\n"]
    gaps = []
    for name, scope, paper, _ in PAPER_CLAIMS:
        s = sw.get(name)
        if s is None:
            continue
        ours = s["ipe_max_band_pct"] if scope == "band" else s["ipe_max_pct"]
        if ours is not None:
            gaps.append((name, paper, ours))
    if gaps:
        L.append("- **Paper vs project** (max IPE): " + "; ".join(
            f"({PANELS[n]}) paper {p:g} %, here {_num(o)} % (ratio {o / p:.2f})"
            for n, p, o in gaps) + f"; conclusion (iv) 38 %, here {_num(summ['ipe_max_pct'])} %.")
    for coupling in COUPLINGS:
        vals = [v for v in ev.values() if v["coupling"] == coupling]
        if not vals:
            continue
        diffs = [abs(v["ipe_max_pct"][n] - sw[n]["ipe_max_pct"]) for v in vals for n in sw
                 if v["ipe_max_pct"].get(n) is not None and sw[n]["ipe_max_pct"] is not None]
        dts = ", ".join(f"{v['dt']:g}" for v in sorted(vals, key=lambda v: v["dt"]))
        if diffs:
            L.append(f"- **Coupling scheme / time step** ({coupling}, dt = {dts} s): the "
                     f"largest change of any sweep's max IPE from the main run is "
                     f"{max(diffs):.2f} percentage points (Evidence 1).")
    zs = [(n, sw[n].get("frac_nondecreasing_in_swept")) for n in ("building_zeta", "raised_zeta")
          if n in sw and sw[n].get("frac_nondecreasing_in_swept") is not None]
    if zs:
        L.append("- **Human damping**: IPE is non-decreasing in zeta_h at " + ", ".join(
            f"({PANELS[n]}) {_pct(v)}" for n, v in zs) + " of the (m_h, f_h) points (paper: "
            "'in general increases as zeta_h increases'); see Fig. 9(a, b) for where the "
            "order of the zeta_h curves changes with f_h.")
    net = max((v["ipe_net_max_pct"] or -1e9) for v in sw.values())
    L.append(f"- **Definition of the force**: with the paper's m_c a_c (weight removed) the "
             f"largest IPE is {_num(net)} % against {_num(summ['ipe_max_pct'])} % (table "
             "above, last column).")
    L.append(f"- **Windows**: the longest window used was "
             f"{max(v['longest_window_s'] for v in sw.values()):g} s and "
             f"{summ['n_peak_not_reached']} case(s) were still in contact at its end.")
    L.append("- **Momentum exchange sets the scale**: Evidence 2 gives the IPE of a free "
             "floor mass from the mass ratio alone; compare its column with the project's "
             "and the paper's.")
    # Summary: how far the tested causes move the maxima, against the gaps to the paper.
    changes = [abs((sw[n]["ipe_net_max_pct"] or 0.0) - (sw[n]["ipe_max_pct"] or 0.0))
               for n in sw]
    for v in ev.values():
        changes += [abs(v["ipe_max_pct"][n] - sw[n]["ipe_max_pct"]) for n in sw
                    if v["ipe_max_pct"].get(n) is not None and sw[n]["ipe_max_pct"] is not None]
    if gaps and changes:
        smallest_gap = min(p - o for _, p, o in gaps)
        verdict = ("smaller than every gap to the paper, so none of them explains the gaps"
                   if max(changes) < smallest_gap else
                   "as large as some gaps to the paper, so they may explain part of them")
        est = {}
        for n, e in results["sweeps"].items():
            sweep: Sweep = e["sweep"]
            ms = (float(np.min(sweep.values)) if sweep.varied == "floor_mass"
                  else sweep.floor_params[0])
            est[n] = free_mass_estimate_pct(float(np.max(e["human_mass_kg"])), ms)
        ours_r = [sw[n]["ipe_max_pct"] / est[n] for n in est if sw[n]["ipe_max_pct"]]
        paper_r = [p / est[n] for n, p, _ in gaps if n in est]
        L.append(f"- **Summary**: coupling scheme, time step and force definition move a "
                 f"sweep's max IPE by at most {max(changes):.2f} percentage points, "
                 f"{verdict} (smallest gap {smallest_gap:.1f} pp). The project's maxima are "
                 f"{min(ours_r):.2f}-{max(ours_r):.2f} times the closed-form free-mass IPE of "
                 f"Evidence 2, the paper's {min(paper_r):.2f}-{max(paper_r):.2f} times it.")
    rel = summ.get("released_floor") or {}
    if rel:
        pairs = [(n, rel[n]["ipe_max_equilibrium_pct"], rel[n]["ipe_max_released_pct"])
                 for n in SWEEP_NAMES
                 if n in rel and rel[n]["ipe_max_released_pct"] is not None]
        L.append("- **Floor initial condition** (Evidence 3): releasing the floor from its "
                 "unloaded position changes the 5-20 Hz maxima to " + "; ".join(
                     f"({PANELS[n]}) {_num(e)} -> {_num(r)} %" for n, e, r in pairs)
                 + ". This is one reading of eq. 6, not a confirmed cause; the paper gives "
                   "neither its initial floor state nor its time step.")
    L.append("")
    return L


def write_report(archive_path: str | os.PathLike, out_md: str | os.PathLike, /) -> str:
    """Write the reproduction notes for the study in ``archive_path`` to ``out_md``.

    Returns
    -------
    str
        The Markdown text.

    Raises
    ------
    ArchiveError
        If the archive has no ``/floors`` group.
    """
    text = report_text(read_results(archive_path))
    arc.write_text_atomic(out_md, text)
    return text


def text(summary_: Mapping[str, Any], /) -> str:
    """Short human-readable form of the stage summary (the CLI without --json)."""
    lines = [f"floors: {summary_.get('status', '')} ({summary_['coupling']}, dt = "
             f"{summary_['dt_s']:g} s, {summary_['n_cases']} cases, "
             f"{summary_['seconds_sweeps']:.1f} s)"]
    for name in [n for n in SWEEP_NAMES if n in summary_["sweeps"]]:
        s = summary_["sweeps"][name]
        lines.append(f"  ({s['panel']}) {name:14s} IPE max {_num(s['ipe_max_pct'])} % "
                     f"(5-20 Hz: {_num(s['ipe_max_band_pct'])} %) at {_at(s['ipe_max_at'])}"
                     + (f"  [{s['n_peak_not_reached']} not reached]"
                        if s["n_peak_not_reached"] else ""))
    if "archive" in summary_:
        lines.append(f"  archive: {summary_['archive']}")
    for p in summary_.get("figures", []):
        lines.append(f"  figure: {p}")
    if "report" in summary_:
        lines.append(f"  report: {summary_['report']}")
    return "\n".join(lines)


def case_text(result: Mapping[str, Any], /) -> str:
    """Short human-readable form of :func:`pipeline.model.floors.case` (CLI without --json)."""
    h, f = result["human"], result["floor"]
    return "\n".join([
        f"human {h['mass_kg']:g} kg, {h['freq_hz']:g} Hz, zeta {h['zeta']:g}; floor "
        f"{f['mass_kg']:g} kg, {f['freq_hz']:g} Hz, zeta {f['zeta']:g}; height "
        f"{result['height_m']:g} m ({result['coupling']}, dt = {result['dt_s']:g} s)",
        f"  peak interactive     {result['peak_interactive_N']:.1f} N "
        f"(at {1e3 * result['t_peak_interactive_s']:.2f} ms)",
        f"  peak non-interactive {result['peak_noninteractive_N']:.1f} N "
        f"(at {1e3 * result['t_peak_noninteractive_s']:.2f} ms)",
        f"  IPE {result['ipe_pct']:.2f} %" + ("" if result["peak_reached"] else
                                              "  (contact had not ended: peak not certain)"),
    ])

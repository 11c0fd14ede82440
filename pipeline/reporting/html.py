"""The HTML report: one self-contained page about a session (``pipeline report``).

``run(archive, /, *, out, floors=None, ...)`` writes ``out/index.html`` with every figure
embedded as a base64 PNG (the same PNGs are also written beside it, ``out/*.png``), plus
``out/report.json`` (what was rendered, input hash, provenance). It renders what the
archive holds and says "not run" for every section whose stage has not run yet:

* the session (dummy, plate, trials) and the pipeline's stage status;
* screening: counts per drop height, every trial's verdict, angle and reasons, the trials
  that failed at ingest and why, the angle figure;
* peaks: paper Fig. 1 (one trial with A-D and the peak estimates) and Table 1 (mean,
  spread and count of F_max per drop height, both estimators);
* represent: paper Fig. 2 (envelopes, mean and representative trial per height);
* identify: the identified parameters with their uncertainty (repetitions), the fit;
* validate: paper Figs. 5 and 6 (time histories and peak forces per height, measured vs
  the models), the validation errors, and Figs. 7/8 when validate stores them;
* diagnose: the verdict, the ranking of candidate effects, measured vs baseline vs
  augmented model;
* floors: paper Fig. 9 from the floors archive (through :mod:`pipeline.reporting.floors`);
* provenance: package version, git commit, command, and every stage's config and
  input hash.

A section says "not run" exactly when its stage has no record in ``/stages`` (or the
floors archive has no floors record); once a stage has run, its section is drawn by the
owning module (:mod:`.figures`, :mod:`.validate`, :mod:`.diagnose`, :mod:`.floors`) and
any error there is raised, never hidden. Trials are read through
:class:`pipeline.stages._common.ArchiveView` (one tare for every consumer).

The report is not a stage: it does not modify the archive and writes no record there; it
is skipped when the archive's content, the floors archive and the report config are
unchanged (recorded in ``out/report.json``).
"""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path
from typing import Any, Callable, Mapping

import h5py
import numpy as np

from .. import __version__
from ..config import ReportConfig, as_dict
from ..errors import ArchiveError
from ..io import archive as arc
from ..stages import diagnose as diagnose_stage
from ..stages import export as export_stage
from ..stages import floors as floors_stage
from ..stages import identify as identify_stage
from ..stages import validate as validate_stage
from ..stages._common import ArchiveView, hash_groups, identify_record
from . import diagnose as diagnose_report
from . import figures as paper_figures
from . import floors as floors_report
from . import plotting
from . import validate as validate_report

STAGE = "report"
#: Bump when the page's layout or its figures change, so existing reports are rewritten.
REPORT_FORMAT = "2"
SESSION_STAGES = ("ingest", "screen", "peaks", "represent", "identify", "validate", "diagnose")


def inputs(f: h5py.File, /) -> list[str]:
    """Archive groups the report reads (everything except the stage records' times)."""
    return ["session", "trials", "tests", "identify", "validate", "diagnose", "floors",
            "stages"]


def _input_hash(f: h5py.File, floors: Path | None, config: ReportConfig) -> str:
    fl = None
    if floors is not None and floors.exists() and h5py.is_hdf5(floors):
        with h5py.File(floors, "r") as g:
            fl = hash_groups(g, ["floors", "stages"])
    return arc.content_hash(hash_groups(f, inputs(f)), fl, as_dict(config), REPORT_FORMAT,
                            __version__)


# --------------------------------------------------------------------------- html helpers
def esc(x: Any) -> str:
    return html.escape(str(x))


def fmt(v: Any) -> str:
    """A value for a table cell: numbers to 4 significant digits, NaN/None as '-'."""
    if v is None:
        return "-"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return "-" if not math.isfinite(float(v)) else f"{float(v):.4g}"
    if isinstance(v, (list, tuple)) and all(not isinstance(x, (dict, list)) for x in v):
        return ", ".join(fmt(x) for x in v) if v else "-"
    if isinstance(v, np.ndarray):
        return f"array {v.shape}" if v.size > 6 else fmt(v.tolist())
    if isinstance(v, Mapping):
        return "; ".join(f"{k}: {fmt(x)}" for k, x in v.items())
    return str(v)


def table(rows: list[Mapping[str, Any]], *, columns: list[str] | None = None,
          headers: Mapping[str, str] | None = None) -> str:
    """An HTML table of ``rows`` (dicts), one column per key."""
    if not rows:
        return "<p><em>(none)</em></p>"
    columns = columns or list(dict.fromkeys(k for r in rows for k in r))
    headers = headers or {}
    head = "".join(f"<th>{esc(headers.get(c, c))}</th>" for c in columns)
    body = "".join("<tr>" + "".join(f"<td>{esc(fmt(r.get(c)))}</td>" for c in columns)
                   + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def kv_table(d: Mapping[str, Any]) -> str:
    """A two-column table of a mapping (nested mappings flattened with dots)."""
    rows = []

    def walk(prefix: str, x: Any) -> None:
        if isinstance(x, Mapping) and x and len(prefix.split(".")) < 3:
            for k, v in x.items():
                walk(f"{prefix}.{k}" if prefix else str(k), v)
        else:
            rows.append({"item": prefix, "value": x})

    walk("", d)
    return table(rows, columns=["item", "value"])


def not_run(stage: str, why: str = "") -> str:
    return (f'<p class="notrun"><strong>not run</strong>: the {esc(stage)} stage has no results '
            f"in this archive{(' (' + esc(why) + ')') if why else ''}.</p>")


class Figures:
    """Collects the report's figures: written as PNG beside the page and embedded in it.

    Parameters
    ----------
    out : Path
        The report folder.
    dpi : int
        Resolution of the PNG files.
    """

    def __init__(self, out: Path, dpi: int) -> None:
        self.plt = plotting.pyplot()
        self.out, self.dpi = out, dpi
        self.files: list[str] = []

    def html(self, fig: Any, name: str, caption: str) -> str:
        """Save ``fig`` as ``out/<name>.png`` (atomically, closed) and embed it."""
        path = plotting.save(fig, self.out / f"{name}.png", dpi=self.dpi)
        self.files.append(f"{name}.png")
        return self.embed(path.read_bytes(), caption)

    def embed_files(self, paths: list[str] | list[Path], captions: Mapping[str, str]) -> str:
        """Embed PNG files another module wrote (those named in ``captions`` first, in
        that order, then the others by name)."""
        ps = sorted((Path(p) for p in paths if Path(p).suffix == ".png"),
                    key=lambda p: (list(captions).index(p.name) if p.name in captions
                                   else len(captions), p.name))
        parts = []
        for p in ps:
            self.files.append(str(p.relative_to(self.out)) if p.is_relative_to(self.out)
                              else str(p))
            parts.append(self.embed(p.read_bytes(), captions.get(p.name, p.stem)))
        return "".join(parts)

    @staticmethod
    def embed(data: bytes, caption: str) -> str:
        """An HTML figure of PNG bytes (base64)."""
        b64 = base64.b64encode(data).decode()
        return (f'<figure><img src="data:image/png;base64,{b64}" alt="{esc(caption)}">'
                f"<figcaption>{esc(caption)}</figcaption></figure>")


# --------------------------------------------------------------------------- archive facts
def _attrs(g: Any) -> dict[str, Any]:
    return arc.read_dict(g) if isinstance(g, h5py.Group) else {}


def _done(f: h5py.File, record: str) -> bool:
    """True if the stage record ``record`` exists (the stage has run)."""
    return arc.stage_record(f, record) is not None


def _records(f: h5py.File) -> dict[str, dict[str, Any]]:
    return {name: _attrs(g) for name, g in f["stages"].items()} if "stages" in f else {}


def _trial_rows(f: h5py.File) -> list[dict[str, Any]]:
    rows, view = [], ArchiveView(f)
    for tid in arc.trial_ids(f, status=None):
        g = f["trials"][tid]
        man = view.manifest(tid)
        r = {"trial": tid, "test": man.get("test"), "height_m": man.get("drop_height_m"),
             "ingest": str(g.attrs["status"])}
        if g.attrs["status"] != "read":
            r["reasons"] = [str(g.attrs.get("reason", ""))]
        if "screen" in g:
            s = _attrs(g["screen"])
            r.update(verdict=s.get("verdict"), angle_deg=s.get("angle_deg"),
                     reasons=s.get("reasons", []), impact_time_s=s.get("impact_time_s"),
                     limb_evidence=s.get("limb_evidence"))
        if "peaks" in g:
            p = _attrs(g["peaks"])
            r.update({k: p.get(k) for k in ("F_B", "F_max_poly", "F_max_poly_sigma",
                                            "F_max_pulse", "F_max_pulse_sigma")})
        rows.append(r)
    return rows


def table1(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Paper Table 1: per drop height mean, standard deviation and count of F_max (N)."""
    out = []
    for test in sorted({r["test"] for r in rows if r.get("F_max_poly") is not None}):
        sel = [r for r in rows if r["test"] == test and r.get("F_max_poly") is not None]
        poly = np.array([r["F_max_poly"] for r in sel], float)
        pulse = np.array([r.get("F_max_pulse", np.nan) for r in sel], float)
        samp = np.array([r.get("F_B", np.nan) for r in sel], float)
        out.append({"test": test, "height_m": sel[0]["height_m"], "n": len(sel),
                    "F_max_poly_mean_N": poly.mean(),
                    "F_max_poly_std_N": poly.std(ddof=1) if len(sel) > 1 else float("nan"),
                    "F_max_pulse_mean_N": np.nanmean(pulse) if np.isfinite(pulse).any()
                    else float("nan"),
                    "F_max_pulse_std_N": np.nanstd(pulse, ddof=1)
                    if np.isfinite(pulse).sum() > 1 else float("nan"),
                    "F_sampled_max_mean_N": np.nanmean(samp) if np.isfinite(samp).any()
                    else float("nan")})
    return out


# --------------------------------------------------------------------------- sections
def _section_session(f: h5py.File, rows: list[dict[str, Any]]) -> str:
    meta = arc.session_meta(f) if "session" in f else {}
    counts: dict[str, int] = {}
    for r in rows:
        counts[r["ingest"]] = counts.get(r["ingest"], 0) + 1
    tests = sorted({str(r["test"]) for r in rows})
    per_test = [{"test": t, "height_m": next(r["height_m"] for r in rows if str(r["test"]) == t),
                 "trials": sum(1 for r in rows if str(r["test"]) == t)} for t in tests]
    intro = (f"<p>{len(rows)} trials in the manifest: "
             + ", ".join(f"{n} {esc(k)}" for k, n in counts.items()) + ".</p>")
    return ("<h2>Session</h2>" + kv_table(meta) + intro
            + table(per_test, headers={"height_m": "drop height (m)"}))


def _section_status(records: Mapping[str, Any], floors_path: Path | None) -> str:
    rows = []
    for st in SESSION_STAGES:
        recs = {k: v for k, v in records.items() if k == st or k.startswith(st + "_")}
        if recs:
            for k, v in recs.items():
                rows.append({"stage": k, "status": "done", "completed (UTC)":
                             v.get("completed_utc"), "version": v.get("version")})
        else:
            rows.append({"stage": st, "status": "not run"})
    rec = _floors_record(floors_path)
    rows.append({"stage": "floors", "status": "done" if rec else "not run",
                 "completed (UTC)": (rec or {}).get("completed_utc"),
                 "version": (rec or {}).get("version")})
    return "<h2>Pipeline status</h2>" + table(rows)


def _section_screen(figs: Figures, rows: list[dict[str, Any]], config: ReportConfig) -> str:
    out = ["<h2>Screening</h2>"]
    failed = [r for r in rows if r["ingest"] != "read"]
    if failed:
        out.append(f"<h3>Trials that failed at ingest ({len(failed)})</h3>")
        out.append(table(failed, columns=["trial", "test", "reasons"]))
    screened = [r for r in rows if r.get("verdict") is not None]
    if not screened:
        out.append(not_run("screen"))
        return "".join(out)
    tests = sorted({str(r["test"]) for r in screened})
    verdicts = ("accepted", "rejected", "cannot_judge")
    summ = [{"test": t, **{v: sum(1 for r in screened if str(r["test"]) == t and
                                  r["verdict"] == v) for v in verdicts}} for t in tests]
    summ.append({"test": "all", **{v: sum(1 for r in screened if r["verdict"] == v)
                                   for v in verdicts}})
    reasons: dict[str, int] = {}
    for r in screened:
        for why in r.get("reasons") or []:
            key = str(why).split(":")[0].split("(")[0].strip()[:60]
            reasons[key] = reasons.get(key, 0) + 1
    out.append("<p>Each trial is accepted (angle of the head-torso line below the limit, no "
               "limb striking the plate within the limb window) or rejected with its reasons; "
               "a trial whose markers cannot show it is 'cannot judge'.</p>")
    out.append(table(summ))
    if reasons:
        out.append("<h3>Reasons for rejection</h3>")
        out.append(table([{"reason": k, "trials": n} for k, n in
                          sorted(reasons.items(), key=lambda kv: -kv[1])]))
    plt = figs.plt
    fig, ax = plt.subplots(figsize=(8, 3))
    colors = {"accepted": "tab:green", "rejected": "tab:red", "cannot_judge": "tab:gray"}
    for v in verdicts:
        sel = [(i, r["angle_deg"]) for i, r in enumerate(screened) if r["verdict"] == v
               and r.get("angle_deg") is not None]
        if sel:
            ax.plot(*zip(*sel), "o", ms=4, color=colors[v], label=v)
    ax.set_xlabel("trial (manifest order)")
    ax.set_ylabel("impact angle (deg)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    out.append(figs.html(fig, "screen_angles", "Impact angle of every screened trial, "
                         "coloured by verdict."))
    out.append("<h3>Every trial</h3>")
    out.append(table(screened[: config.max_trials_table],
                     columns=["trial", "test", "verdict", "angle_deg", "reasons",
                              "impact_time_s", "limb_evidence"]))
    if len(screened) > config.max_trials_table:
        out.append(f"<p>({len(screened) - config.max_trials_table} more trials not shown.)</p>")
    return "".join(out)


_FIG1_CAPTION = ("Fig. 1: one trial's sampled vertical force (tared) with the impact phases "
                 "A (contact), B (maximum deformation), C (secondary peak), D (plate into "
                 "tension), the fitted polynomial and the pulse model.")
_FIG2_CAPTION = ("Fig. 2: envelope and mean of the accepted trials per drop height, aligned "
                 "at their impact instants, with the representative trial (least squared "
                 "error to the mean).")


def _section_peaks(f: h5py.File, figs: Figures, rows: list[dict[str, Any]]) -> str:
    out = ["<h2>Impact phases and peak force (paper Fig. 1, Table 1)</h2>"]
    if not _done(f, "peaks"):
        return "".join(out) + not_run("peaks")
    tid = paper_figures.pick_trial(f)
    fig = paper_figures.fig1(ArchiveView(f), tid)
    out.append(figs.html(fig, Path(paper_figures.FIG1).stem, _FIG1_CAPTION))
    out.append("<h3>Table 1: peak impact force per drop height</h3>")
    out.append(table(table1(rows)))
    return "".join(out)


def _section_represent(f: h5py.File, figs: Figures) -> str:
    out = ["<h2>Representative trials (paper Fig. 2)</h2>"]
    tests = paper_figures.represented_tests(f)
    if not _done(f, "represent") or not tests:
        return "".join(out) + not_run("represent")
    out.append(figs.html(paper_figures.fig2(f, tests), Path(paper_figures.FIG2).stem,
                         _FIG2_CAPTION))
    rows = []
    for test in tests:
        r = _attrs(f["tests"][test]["represent"])
        rep = str(r.get("representative", ""))
        dist = r.get("distances") or {}
        rows.append({"test": test, "representative": rep, "trials averaged": len(dist),
                     "rss to mean (representative)": dist.get(rep)})
    out.append(table(rows))
    return "".join(out)


def _section_identify(archive_path: Path, f: h5py.File, figs: Figures) -> str:
    out = ["<h2>Identified child model (paper §4)</h2>"]
    models = [m for m in (sorted(f["identify"]) if "identify" in f else [])
              if _done(f, identify_record(m))]
    if not models:
        return "".join(out) + not_run("identify")
    plt = figs.plt
    for model in models:
        s = identify_stage.summary(archive_path, model=model)
        g = f["identify"][model]
        out.append(f"<h3>{esc(model)} model</h3>")
        unc = s.get("uncertainty") or {}
        prow = [{"parameter": k, "value": v,
                 "repetitions mean": (unc.get(k) or {}).get("mean"),
                 "repetitions std": (unc.get(k) or {}).get("std")}
                for k, v in s["parameters"].items()]
        out.append(f"<p>Identified on test {esc(s['test'])}, trial {esc(s['trial'])}; cost "
                   f"(RSS) {esc(fmt(s['cost_n2']))} N² over {esc(s['n_samples'])} samples"
                   + (f"; {unc['n_repetitions']} repetitions give the spread"
                      if "n_repetitions" in unc else "") + ".</p>")
        out.append(table(prow))
        if "global" in s:
            out.append("<p>Global search evidence: " + esc(fmt(s["global"])) + "</p>")
        if "fit" in g:
            fit = _attrs(g["fit"])
            fig, ax = plt.subplots(figsize=(7, 3.2))
            if "curve_t" in fit:
                ax.plot(np.asarray(fit["curve_t"]) * 1e3, fit["curve_plate_force"],
                        color="tab:blue", label=f"{model} model plate force")
                if "curve_child_force" in fit:
                    ax.plot(np.asarray(fit["curve_t"]) * 1e3, fit["curve_child_force"], ":",
                            color="tab:blue", label=f"{model} model child force")
            if "sample_times" in fit:
                ax.plot(np.asarray(fit["sample_times"]) * 1e3, fit["measured"], "ko", ms=4,
                        label="measured (cost samples)")
            ax.set_xlabel("time since impact (ms)")
            ax.set_ylabel("force (N)")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
            out.append(figs.html(fig, f"identify_{model}", f"Fit of the {model} model on the "
                                 "identification trial: the cost is the RSS at the samples."))
    return "".join(out)


def _model_histories(view: ArchiveView, test: str) -> dict[str, dict[str, np.ndarray]]:
    """Simulated histories of ``test`` per identified model: stored ones (see
    :func:`pipeline.stages.export.stored_history`), else simulated from the identified
    parameters (models without stored parameters are left out)."""
    f = view.f
    hist = {}
    height = _test_height(view, test)
    for model, group in export_stage.model_sources(f):
        h = export_stage.stored_history(f, model_group=group, model=model, test=test)
        if h is None and group.startswith("/identify/") and height is not None:
            h = export_stage.simulate_identified(view, model, test, height, 1e-5)
        if h is not None:
            hist[model] = h
    return hist


def _test_height(view: ArchiveView, test: str) -> float | None:
    """The drop height of the first trial of ``test`` in the manifest, m (None if none)."""
    for tid in arc.trial_ids(view.f, status=None):
        if view.test_of(tid) == test:
            return view.drop_height_m(tid)
    return None


def validation_tables(s: Mapping[str, Any], /) -> str:
    """The validate summary as tables: one row per (test, model) with its scalar errors,
    then everything else (ranges over the heights, settings)."""
    rows = []
    for test, t in (s.get("per_test") or {}).items():
        if not isinstance(t, Mapping):
            continue
        for model, m in (t.get("models") or {}).items():
            if isinstance(m, Mapping):
                rows.append({"test": test, "trial": t.get("trial"), "model": model,
                             "measured peak (N)": t.get("measured_peak_poly_n"),
                             **{k: v for k, v in m.items() if not isinstance(v, Mapping)}})
    rest = {k: v for k, v in s.items() if k != "per_test"}
    return (table(rows) if rows else "") + kv_table(rest)


_VALIDATE_CAPTIONS = {
    "fig5_time_histories.png": "Fig. 5: measured and simulated plate force (linear and "
    "bilinear models with the identified parameters).",
    "fig6_peaks.png": "Fig. 6: peak forces per drop height: measured, total (plate) and child "
    "forces of the models.",
    "fig7_interaction.png": "Fig. 7: child force with and without the plate's dynamics "
    "(interactive vs non-interactive model).",
    "fig8_displacements.png": "Fig. 8: displacements of the child and plate DOFs."}


def _section_validate(archive_path: Path, f: h5py.File, figs: Figures,
                      rows: list[dict[str, Any]]) -> str:
    out = ["<h2>Validation on the other drop heights (paper Figs. 5-8)</h2>"]
    if "identify" not in f:
        return "".join(out) + not_run("validate", "needs identify")
    if _done(f, "validate"):
        s = validate_stage.summary(archive_path)
        paths = validate_report.figures(archive_path, out_dir=figs.out)
        return ("".join(out) + figs.embed_files(paths, _VALIDATE_CAPTIONS)
                + "<h3>Validation errors (validate stage)</h3>" + validation_tables(s))
    out.append(not_run("validate") + "<p>Below: the identified models simulated here on "
               "every drop height, as a preview.</p>")
    view = ArchiveView(f)
    tests = paper_figures.represented_tests(f)
    histories = {test: _model_histories(view, test) for test in tests}
    plt = figs.plt
    shown = [t for t in ("T02", "T04") if t in tests] or tests[:2]
    if shown:
        fig, axes = plt.subplots(1, len(shown), figsize=(5 * len(shown), 3.4), squeeze=False)
        for ax, test in zip(axes[0], shown):
            rep = view.representative(test)
            w = view.window(rep, start_s=-0.002, stop_s=0.025)
            ax.plot(w.t * 1e3, w.force, "ko-", ms=3, lw=0.8, label=f"measured {rep}")
            for model, h in histories[test].items():
                ax.plot(np.asarray(h["t"]) * 1e3, h["plate_force"], label=f"{model} model")
            ax.set_title(test)
            ax.set_xlabel("time since impact (ms)")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        axes[0][0].set_ylabel("plate force (N)")
        out.append(figs.html(fig, "fig5", "Fig. 5: measured and simulated plate force of the "
                             "representative trials (models with the identified parameters)."))
    t1 = {r["test"]: r for r in table1(rows)}
    prow = []
    for test in tests:
        entry: dict[str, Any] = {"test": test, "measured F_max (N)":
                                 t1.get(test, {}).get("F_max_poly_mean_N")}
        for model, h in histories[test].items():
            entry[f"{model} plate peak (N)"] = float(np.max(h["plate_force"]))
            if "child_force" in h:
                entry[f"{model} child peak (N)"] = float(np.max(h["child_force"]))
            meas = entry["measured F_max (N)"]
            if meas:
                entry[f"{model} error (%)"] = 100 * (float(np.max(h["plate_force"])) - meas) / meas
        prow.append(entry)
    if prow and any(len(r) > 2 for r in prow):
        fig, ax = plt.subplots(figsize=(7, 3.4))
        x = np.arange(len(prow))
        ax.plot(x, [r["measured F_max (N)"] for r in prow], "ks-", label="measured (Table 1)")
        for key in sorted({k for r in prow for k in r if k.endswith("peak (N)")}):
            ax.plot(x, [r.get(key, np.nan) for r in prow], "o--", label=key.replace(" (N)", ""))
        ax.set_xticks(x, [r["test"] for r in prow])
        ax.set_ylabel("peak force (N)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        out.append(figs.html(fig, "fig6", "Fig. 6: peak forces per drop height, measured and "
                             "simulated (plate = total force, child = between the DOFs)."))
        out.append(table(prow))
    return "".join(out)


def _section_diagnose(archive_path: Path, f: h5py.File, figs: Figures) -> str:
    out = ["<h2>Sim-to-real gap diagnosis</h2>"]
    baselines = [b for b in (sorted(f["diagnose"]) if "diagnose" in f else [])
                 if _done(f, f"diagnose_{b}")]
    if not baselines:
        return "".join(out) + not_run("diagnose")
    for b in baselines:
        s = diagnose_stage.summary(archive_path, baseline=b)
        verdict = s["verdict"]
        effects = verdict.get("effects") or []
        out.append(f"<h3>Against the {esc(b)} baseline</h3><p><strong>Verdict</strong>: "
                   + (esc(" then ".join(map(str, effects))) if effects else
                      "no named effect explains the gap")
                   + f"; remaining gap {esc(fmt(verdict.get('remaining_gap')))} N.</p>")
        out.append(f"<pre>{esc(diagnose_report.format_verdict(s))}</pre>")
        if s.get("gap"):
            out.append("<h4>Gap</h4>" + kv_table(s["gap"]))
        if s.get("ranking"):
            out.append("<h4>Ranking of the candidate effects (held-out data)</h4>")
            out.append(table(list(s["ranking"]), columns=["effect", "status", "gap_before",
                                                          "gap_after", "shrink_pct",
                                                          "effect_params"]))
        paths = diagnose_report.write_report(archive_path, figs.out, baseline=b)
        out.append(figs.embed_files(paths, {
            f"diagnose_{b}_curves.png": "Measured vs baseline vs augmented model per height.",
            f"diagnose_{b}_residual_map.png": "Share of the residual energy per impact phase "
            "within each drop height.",
            f"diagnose_{b}_ranking.png": "Held-out gap shrink per candidate effect."}))
    return "".join(out)


def _floors_record(floors_path: Path | None) -> dict[str, Any] | None:
    """The floors stage record of the floors archive (None if absent or not run)."""
    if floors_path is None or not floors_path.exists() or not h5py.is_hdf5(floors_path):
        return None
    with h5py.File(floors_path, "r") as g:
        return arc.stage_record(g, "floors")


def _section_floors(floors_path: Path | None, figs: Figures) -> str:
    out = ["<h2>Falls on floors (paper §5, Fig. 9)</h2>"]
    if _floors_record(floors_path) is None:
        why = "no floors archive" if floors_path is None or not floors_path.exists() else \
            f"no floors record in {floors_path}"
        return "".join(out) + not_run("floors", why)
    results = floors_stage.read_results(floors_path)
    paths = floors_report.write_figures(results, figs.out / "floors")
    main = next((p for p in paths if Path(p).name == "fig9.png"), None)
    if main:
        out.append(figs.embed(Path(main).read_bytes(), "Fig. 9: impact peak error (eq. 10) of "
                              "a rigid-floor model over the six sweeps."))
    figs.files += [str(Path(p).relative_to(figs.out)) for p in paths]
    out.append(kv_table(results.get("summary") or {}))
    return "".join(out)


def _section_provenance(f: h5py.File, records: Mapping[str, Any]) -> str:
    prov = json.loads(f["session"].attrs["provenance"]) if "session" in f and \
        "provenance" in f["session"].attrs else {}
    rows = [{"stage": k, "config": v.get("config"), "input_hash": str(v.get("input_hash"))[:16],
             "version": v.get("version"), "git_commit": str(v.get("git_commit") or "-")[:12],
             "completed_utc": v.get("completed_utc")} for k, v in records.items()]
    return ("<h2>Provenance</h2><p>Ingest:</p>" + kv_table(prov)
            + f"<p>Report written by pipeline {esc(__version__)} (git "
            f"{esc(arc.git_commit() or 'unknown')}).</p>" + table(rows))


CSS = """body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:0.5em 0 1em;font-size:0.85em}
td,th{border:1px solid #ccc;padding:2px 6px;text-align:left;vertical-align:top}
th{background:#f0f0f0}figure{margin:1em 0}img{max-width:100%}
figcaption{font-size:0.85em;color:#555}.notrun{color:#a33}h2{border-bottom:1px solid #ddd}"""


def render(archive_path: str | Path, /, *, out: str | Path, floors: str | Path | None = None,
           config: ReportConfig | None = None) -> dict[str, Any]:
    """Render the report (no skip check); returns what was rendered.

    Parameters and the returned keys as :func:`run` (without ``skipped``, ``input_hash``).

    Raises
    ------
    ArchiveError
        If the archive is missing or invalid, or a stage that has run left results that
        its section cannot read (never shown as "not run").
    """
    config = config or ReportConfig()
    archive_path, out = Path(archive_path), Path(out)
    floors_path = Path(floors) if floors is not None else None
    out.mkdir(parents=True, exist_ok=True)
    figs = Figures(out, config.dpi)
    sections: dict[str, str] = {}
    with arc.open_read(archive_path) as f:
        rows = _trial_rows(f)
        records = _records(f)
        builders: list[tuple[str, Callable[[], str]]] = [
            ("session", lambda: _section_session(f, rows)),
            ("status", lambda: _section_status(records, floors_path)),
            ("screen", lambda: _section_screen(figs, rows, config)),
            ("peaks", lambda: _section_peaks(f, figs, rows)),
            ("represent", lambda: _section_represent(f, figs)),
            ("identify", lambda: _section_identify(archive_path, f, figs)),
            ("validate", lambda: _section_validate(archive_path, f, figs, rows)),
            ("diagnose", lambda: _section_diagnose(archive_path, f, figs)),
            ("floors", lambda: _section_floors(floors_path, figs)),
            ("provenance", lambda: _section_provenance(f, records))]
        for name, build in builders:
            sections[name] = build()
        name = (arc.session_meta(f).get("session", {}) or {}).get("name", archive_path.stem) \
            if "session" in f else archive_path.stem
    not_run_sections = [k for k, v in sections.items() if 'class="notrun"' in v]
    page = (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>Session "
            f"{esc(name)}</title><style>{CSS}</style></head><body>"
            f"<h1>Session {esc(name)}: impact pipeline report</h1>"
            "<p>Drops of an infant dummy onto a force plate, analysed as in Shahabpoor &amp; "
            "Pavic (2017): screening of the trials, impact phases and peak forces, "
            "representative trials per drop height, identification of a contact model of the "
            "child, its validation on the other heights, the diagnosis of the remaining "
            "model-measurement gap, and the floor study. Forces in N (compression "
            "positive), times in s or ms, lengths in m.</p>"
            + "".join(sections.values()) + "</body></html>")
    arc.write_text_atomic(out / "index.html", page)
    return {"out": str(out), "index": str(out / "index.html"), "figures": figs.files,
            "sections": list(sections), "not_run": not_run_sections}


def run(archive_path: str | Path, /, *, out: str | Path, config: ReportConfig | None = None,
        floors: str | Path | None = None, force: bool = False) -> dict[str, Any]:
    """Write ``out/index.html`` (skipped if the archive, floors and config are unchanged).

    Parameters
    ----------
    archive_path : path
        The session archive (read only).
    out : path
        The report folder (created).
    config : ReportConfig, optional
    floors : path, optional
        The floors archive to include (``out/../floors.h5`` in ``pipeline run``).
    force : bool
        Rewrite even if current.

    Returns
    -------
    dict
        ``out``, ``index``, ``figures`` (PNG file names), ``sections``, ``not_run``
        (sections whose stage has no results), ``skipped``, ``input_hash``.

    Raises
    ------
    ArchiveError
        If the archive is missing or invalid, or a stage's results cannot be read.
    """
    config = config or ReportConfig()
    out = Path(out)
    floors_path = Path(floors) if floors is not None else None
    with arc.open_read(archive_path) as f:
        ih = _input_hash(f, floors_path, config)
    meta_path = out / "report.json"
    if not force and meta_path.exists() and (out / "index.html").exists():
        try:
            meta = json.loads(meta_path.read_text())
        except ValueError:
            meta = {}
        if meta.get("input_hash") == ih:
            return {**meta["result"], "skipped": True, "input_hash": ih}
    result = render(archive_path, out=out, floors=floors_path, config=config)
    arc.write_text_atomic(meta_path, arc.dumps({"input_hash": ih, "result": result,
                                                "config": as_dict(config),
                                                "provenance": arc.provenance()}))
    return {**result, "skipped": False, "input_hash": ih}


def summary(out: str | Path, /) -> dict[str, Any]:
    """What the report in folder ``out`` holds (from its ``report.json``).

    Raises
    ------
    ArchiveError
        If the folder holds no report.
    """
    p = Path(out) / "report.json"
    if not p.exists():
        raise ArchiveError("no report here (run `pipeline report`)", file=str(out))
    return json.loads(p.read_text())["result"]


__all__ = ["run", "render", "summary", "inputs", "table1", "STAGE"]

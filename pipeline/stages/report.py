"""Report stage: one self-contained HTML page about a session (``pipeline report``).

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
* floors: paper Fig. 9 from the floors archive (through the floors stage's own figures);
* provenance: package version, git commit, command, and every stage's config and
  input hash.

The report does not modify the archive; it is skipped when the archive's content, the
floors archive and the report config are unchanged (recorded in ``report.json``).
"""

from __future__ import annotations

import base64
import html
import importlib
import importlib.util
import io
import json
import math
from pathlib import Path
from typing import Any, Callable, Mapping

import h5py
import numpy as np

from .. import __version__
from ..config import ReportConfig, as_dict
from ..io import archive as arc
from ._common import hash_groups

STAGE = "report"
REPORT_FORMAT = "1"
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
    """Collects matplotlib figures: written as PNG beside the page and embedded in it."""

    def __init__(self, out: Path, dpi: int) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        self.plt = plt
        self.out, self.dpi = out, dpi
        self.files: list[str] = []

    def html(self, fig: Any, name: str, caption: str) -> str:
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=self.dpi, bbox_inches="tight")
        self.plt.close(fig)
        data = buf.getvalue()
        with arc.atomic_path(self.out / f"{name}.png", suffix=".png") as tmp:
            tmp.write_bytes(data)
        self.files.append(f"{name}.png")
        return self.embed(data, caption)

    @staticmethod
    def embed(data: bytes, caption: str) -> str:
        b64 = base64.b64encode(data).decode()
        return (f'<figure><img src="data:image/png;base64,{b64}" alt="{esc(caption)}">'
                f"<figcaption>{esc(caption)}</figcaption></figure>")


def stage_figures(figs: "Figures", stage: str, draw: Callable[[Any], Any],
                  captions: Mapping[str, str]) -> str | None:
    """Embed the PNGs a stage's own figure function writes (None if it is unavailable).

    ``draw(module)`` calls the function; the PNGs written into the report folder whose
    names are keys of ``captions`` are embedded in that order (others after them).
    """
    name = f"pipeline.stages.{stage}"
    if importlib.util.find_spec(name) is None:
        return None
    try:
        res = draw(importlib.import_module(name))
    except Exception:  # noqa: BLE001 - no results for the figure: the caller falls back
        return None
    if isinstance(res, Mapping):
        res = res.get("files", [])
    paths = [Path(p) for p in res or []]
    paths.sort(key=lambda p: (list(captions).index(p.name) if p.name in captions else 99,
                              p.name))
    parts = []
    for p in paths:
        if p.suffix == ".png" and p.exists():
            figs.files.append(str(p.relative_to(figs.out)) if p.is_relative_to(figs.out)
                              else str(p))
            parts.append(figs.embed(p.read_bytes(), captions.get(p.name, p.stem)))
    return "".join(parts) if parts else None


# --------------------------------------------------------------------------- archive facts
def _attrs(g: Any) -> dict[str, Any]:
    return arc.read_dict(g) if isinstance(g, h5py.Group) else {}


def _stage_summary(stage: str, archive_path: Path, **kw: Any) -> dict[str, Any] | None:
    """The stage module's own ``summary()``, or None if unavailable / not run."""
    name = f"pipeline.stages.{stage}"
    if importlib.util.find_spec(name) is None:
        return None
    try:
        mod = importlib.import_module(name)
        return mod.summary(archive_path, **kw)
    except Exception:  # noqa: BLE001 - a missing group is "not run", said in the page
        return None


def _records(f: h5py.File) -> dict[str, dict[str, Any]]:
    return {name: _attrs(g) for name, g in f["stages"].items()} if "stages" in f else {}


def _trial_rows(f: h5py.File) -> list[dict[str, Any]]:
    rows = []
    for tid in arc.trial_ids(f, status=None):
        g = f["trials"][tid]
        man = json.loads(g.attrs["manifest_row"])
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
    rec = None
    if floors_path is not None and floors_path.exists() and h5py.is_hdf5(floors_path):
        with h5py.File(floors_path, "r") as g:
            rec = arc.stage_record(g, "floors")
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


def _pick_trial(f: h5py.File, rows: list[dict[str, Any]]) -> str | None:
    """The identification test's representative trial, else the first with peaks."""
    for test in ("T02",):
        g = f.get(f"tests/{test}/represent")
        if g is not None and g.attrs.get("representative"):
            tid = str(g.attrs["representative"])
            if tid in f["trials"] and "peaks" in f["trials"][tid]:
                return tid
    return next((r["trial"] for r in rows if r.get("F_max_poly") is not None), None)


def _section_peaks(f: h5py.File, figs: Figures, rows: list[dict[str, Any]]) -> str:
    out = ["<h2>Impact phases and peak force (paper Fig. 1, Table 1)</h2>"]
    tid = _pick_trial(f, rows)
    if tid is None:
        return "".join(out) + not_run("peaks")
    owned = stage_figures(figs, "figures", lambda m: [p for p in m.run(
        f.filename, out=figs.out)["files"] if Path(p).name.startswith("fig1")],
        {"fig1_impact_phases.png": "Fig. 1: one trial's sampled vertical force with the "
         "impact phases A (contact), B (maximum deformation), C (secondary peak), D (plate "
         "into tension), the fitted polynomial and the pulse model."})
    if owned:
        out.append(owned)
    else:
        out.append(_own_fig1(f, figs, tid))
    out.append("<h3>Table 1: peak impact force per drop height</h3>")
    out.append(table(table1(rows)))
    return "".join(out)


def _own_fig1(f: h5py.File, figs: "Figures", tid: str) -> str:
    """Fig. 1 drawn here (when the figures module is not available)."""
    out = []
    tr = arc.read_trial(f, tid)
    p = _attrs(f["trials"][tid]["peaks"])
    t_a = float(p["t_A"])
    plt = figs.plt
    fig, ax = plt.subplots(figsize=(8, 4))
    t = tr.plate.time
    sel = (t >= t_a - 0.01) & (t <= t_a + 0.04)
    ax.plot((t[sel] - t_a) * 1e3, tr.plate["Fz"][sel], ".-", color="k", lw=1,
            label="measured Fz (1 kHz samples)")
    for name in "ABCD":
        tk = p.get(f"t_{name}")
        if tk is not None and np.isfinite(tk):
            fk = float(np.interp(tk, t, tr.plate["Fz"]))
            ax.plot((tk - t_a) * 1e3, fk, "o", color="tab:red")
            ax.annotate(name, ((tk - t_a) * 1e3, fk), textcoords="offset points",
                        xytext=(4, 6), color="tab:red")
    if "poly_t" in p and "poly_F" in p:
        ax.plot((np.asarray(p["poly_t"]) - t_a) * 1e3, p["poly_F"], "--", color="tab:blue",
                label="sixth-order polynomial")
    for key, style, lab in (("F_max_poly", ":", "F_max polynomial"),
                            ("F_max_pulse", "-.", "F_max pulse fit")):
        if p.get(key) is not None and np.isfinite(p[key]):
            ax.axhline(p[key], ls=style, color="tab:blue" if key == "F_max_poly"
                       else "tab:purple", lw=1, label=f"{lab} = {p[key]:.1f} N")
    ax.set_xlabel("time since A (ms)")
    ax.set_ylabel("vertical plate force (N)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    out.append(figs.html(fig, "fig1", f"Fig. 1: trial {tid}, impact phases A (contact), B "
                         "(maximum deformation), C (secondary peak), D (plate into tension)."))
    return "".join(out)


def _section_represent(f: h5py.File, figs: Figures) -> str:
    out = ["<h2>Representative trials (paper Fig. 2)</h2>"]
    tests = [t for t in sorted(f["tests"]) if "represent" in f["tests"][t]] \
        if "tests" in f else []
    if not tests:
        return "".join(out) + not_run("represent")
    owned = stage_figures(figs, "figures", lambda m: [p for p in m.run(
        f.filename, out=figs.out)["files"] if Path(p).name.startswith("fig2")],
        {"fig2_envelopes.png": "Fig. 2: envelope and mean of the accepted trials per drop "
         "height, aligned at their impact instants, with the representative trial (least "
         "squared error to the mean)."})
    plt = figs.plt
    fig, axes = plt.subplots(1, len(tests), figsize=(3.2 * len(tests) + 1, 3.2), squeeze=False)
    rows = []
    for ax, test in zip(axes[0], tests):
        r = _attrs(f["tests"][test]["represent"])
        tt = np.asarray(r["t"]) * 1e3
        ax.fill_between(tt, r["lower"], r["upper"], color="0.85", label="envelope")
        ax.plot(tt, r["mean"], color="k", lw=1.2, label="mean")
        rep = str(r.get("representative", ""))
        if rep and rep in f["trials"]:
            tr = arc.read_trial(f, rep)
            imp = float(r.get("impact_time_s", np.nan))
            sel = ((tr.plate.time - imp) >= tt[0] / 1e3) & ((tr.plate.time - imp) <= tt[-1] / 1e3)
            ax.plot((tr.plate.time[sel] - imp) * 1e3, tr.plate["Fz"][sel], "--",
                    color="tab:red", lw=1, label=f"representative {rep}")
        ax.set_title(test)
        ax.set_xlabel("time since impact (ms)")
        ax.grid(alpha=0.3)
        dist = r.get("distances") or {}
        rows.append({"test": test, "representative": rep, "trials averaged": len(dist),
                     "rss to mean (representative)": dist.get(rep)})
    axes[0][0].set_ylabel("vertical plate force (N)")
    axes[0][0].legend(fontsize=7)
    if owned:
        plt.close(fig)
        out.append(owned)
    else:
        out.append(figs.html(fig, "fig2", "Fig. 2: envelope and mean of the accepted trials "
                             "per drop height, aligned at their impact instants, with the "
                             "representative trial (least squared error to the mean)."))
    out.append(table(rows))
    return "".join(out)


def _section_identify(archive_path: Path, f: h5py.File, figs: Figures) -> str:
    out = ["<h2>Identified child model (paper §4)</h2>"]
    models = sorted(f["identify"]) if "identify" in f else []
    if not models:
        return "".join(out) + not_run("identify")
    plt = figs.plt
    for model in models:
        s = _stage_summary("identify", archive_path, model=model) or {}
        g = f["identify"][model]
        out.append(f"<h3>{esc(model)} model</h3>")
        params = s.get("parameters") or (_attrs(g["parameters"]) if "parameters" in g else {})
        unc = s.get("uncertainty") or {}
        prow = [{"parameter": k, "value": v,
                 "repetitions mean": (unc.get(k) or {}).get("mean"),
                 "repetitions std": (unc.get(k) or {}).get("std")} for k, v in params.items()]
        out.append(f"<p>Identified on test {esc(s.get('test', g.attrs.get('test', '?')))}, trial "
                   f"{esc(s.get('trial', g.attrs.get('trial', '?')))}; cost (RSS) "
                   f"{esc(fmt(s.get('cost_n2', g.attrs.get('cost'))))} N²"
                   + (f" over {esc(s['n_samples'])} samples" if "n_samples" in s else "")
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


def _model_histories(f: h5py.File, test: str) -> dict[str, dict[str, np.ndarray]]:
    from . import export

    hist = {}
    for model, group in export._model_sources(f):
        h = export.stored_history(f, model_group=group, model=model, test=test)
        if h is None and group.startswith("/identify/"):
            height = _test_height(f, test)
            if height is not None:
                try:
                    h = export._simulate_identified(f, model, test, height, 1e-5)
                except Exception:  # noqa: BLE001 - no engine yet: the figure says so
                    h = None
        if h is not None:
            hist[model] = h
    return hist


def _test_height(f: h5py.File, test: str) -> float | None:
    for tid in arc.trial_ids(f, status=None):
        row = json.loads(f["trials"][tid].attrs["manifest_row"])
        if str(row.get("test")) == test:
            try:
                return float(row["drop_height_m"])
            except (KeyError, TypeError, ValueError):
                return None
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


def _section_validate(archive_path: Path, f: h5py.File, figs: Figures,
                      rows: list[dict[str, Any]]) -> str:
    from . import export

    out = ["<h2>Validation on the other drop heights (paper Figs. 5-8)</h2>"]
    if "identify" not in f:
        return "".join(out) + not_run("validate", "needs identify")
    s = _stage_summary("validate", archive_path) if "validate" in f else None
    owned = None if s is None else stage_figures(
        figs, "validate", lambda m: m.figures(archive_path, out_dir=figs.out), {
            "fig5_time_histories.png": "Fig. 5: measured and simulated plate force (linear "
            "and bilinear models with the identified parameters).",
            "fig6_peaks.png": "Fig. 6: peak forces per drop height: measured, total (plate) "
            "and child forces of the models.",
            "fig7_interaction.png": "Fig. 7: child force with and without the plate's "
            "dynamics (interactive vs non-interactive model).",
            "fig8_displacements.png": "Fig. 8: displacements of the child and plate DOFs."})
    if owned:
        return "".join(out) + owned + "<h3>Validation errors (validate stage)</h3>" + \
            validation_tables(s)
    out.append(not_run("validate") + "<p>Below: the identified models simulated here on "
               "every drop height, as a preview.</p>")
    tests = [t for t in sorted(f["tests"]) if "represent" in f["tests"][t]] \
        if "tests" in f else []
    plt = figs.plt
    shown = [t for t in ("T02", "T04") if t in tests] or tests[:2]
    if shown:
        fig, axes = plt.subplots(1, len(shown), figsize=(5 * len(shown), 3.4), squeeze=False)
        for ax, test in zip(axes[0], shown):
            r = _attrs(f["tests"][test]["represent"])
            rep = str(r.get("representative", ""))
            tr = arc.read_trial(f, rep)
            imp = float(f["trials"][rep]["screen"].attrs.get("impact_time_s",
                                                             r.get("impact_time_s")))
            trel = tr.plate.time - imp
            sel = (trel >= -0.002) & (trel <= 0.025)
            ax.plot(trel[sel] * 1e3, tr.plate["Fz"][sel] - export.tare(tr, imp), "ko-", ms=3,
                    lw=0.8, label=f"measured {rep}")
            for model, h in _model_histories(f, test).items():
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
        for model, h in _model_histories(f, test).items():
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
    baselines = sorted(f["diagnose"]) if "diagnose" in f else []
    if not baselines:
        return "".join(out) + not_run("diagnose")
    for b in baselines:
        s = _stage_summary("diagnose", archive_path, baseline=b)
        if s is None:
            g = f["diagnose"][b]
            s = json.loads(g.attrs["summary__json"]) if "summary__json" in g.attrs else {}
        verdict = s.get("verdict") or {}
        effects = verdict.get("effects") or []
        out.append(f"<h3>Against the {esc(b)} baseline</h3><p><strong>Verdict</strong>: "
                   + (esc(" then ".join(map(str, effects))) if effects else
                      "no named effect explains the gap")
                   + f"; remaining gap {esc(fmt(verdict.get('remaining_gap')))} N.</p>")
        try:
            from . import diagnose

            out.append(f"<pre>{esc(diagnose.format_verdict(s))}</pre>")
        except Exception:  # noqa: BLE001 - the tables below say the same
            pass
        if s.get("gap"):
            out.append("<h4>Gap</h4>" + kv_table(s["gap"]))
        if s.get("ranking"):
            out.append("<h4>Ranking of the candidate effects (held-out data)</h4>")
            out.append(table(list(s["ranking"]), columns=["effect", "status", "gap_before",
                                                          "gap_after", "shrink_pct",
                                                          "effect_params"]))
        owned = stage_figures(figs, "diagnose", lambda m, b=b: m.write_report(
            archive_path, figs.out, baseline=b), {
            f"diagnose_{b}_curves.png": "Measured vs baseline vs augmented model per height.",
            f"diagnose_{b}_residual_map.png": "Share of the residual energy per impact phase "
            "within each drop height.",
            f"diagnose_{b}_ranking.png": "Held-out gap shrink per candidate effect."})
        if owned:
            out.append(owned)
    return "".join(out)


def _section_floors(floors_path: Path | None, figs: Figures) -> str:
    out = ["<h2>Falls on floors (paper §5, Fig. 9)</h2>"]
    if floors_path is None or not floors_path.exists():
        return "".join(out) + not_run("floors")
    try:
        from . import floors
        results = floors.read_results(floors_path)
    except Exception as exc:  # noqa: BLE001 - say why, do not fail the whole report
        return "".join(out) + not_run("floors", str(exc))
    paths = floors.write_figures(results, figs.out / "floors")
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

    Raises
    ------
    ArchiveError
        If the archive is missing or invalid.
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
        If the archive is missing or invalid.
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
    from ..errors import ArchiveError

    p = Path(out) / "report.json"
    if not p.exists():
        raise ArchiveError("no report here (run `pipeline report`)", file=str(out))
    return json.loads(p.read_text())["result"]


__all__ = ["run", "render", "summary", "inputs", "table1", "STAGE"]

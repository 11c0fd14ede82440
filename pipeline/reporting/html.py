"""The HTML report: one self-contained page about a session (``pipeline report``).

``run(archive, /, *, out, floors=None, ...)`` writes ``out/index.html`` plus
``out/report.json`` (what was rendered, input hash, provenance). Every figure is embedded
in the page as a base64 PNG, so ``index.html`` alone shows everything (it can be mailed or
attached to a lab notebook); the same PNGs, and the SVG the figure modules write beside
each, stay in ``out/`` and every caption links them (full resolution, print).

The page, top to bottom, each part an anchor of the contents list at the top:

* a one-screen **summary**: the session (name, date, counts of rows, read, failed,
  accepted, rejected, cannot judge), Table 1 (F_max of the polynomial, mean ± sd per drop
  height, next to the paper's), the identified parameters with their spread over the
  repetitions and any parameter at a search bound, the diagnosis verdict with its gap
  waterfall (held-out gap after each named effect, down to the noise floor), the floors
  headline;
* the **warnings** that matter: the ingest summary's warnings, plate errors, peak
  estimates peaks did not trust, parameters at a search bound, trials left out and why;
* pipeline status, session, screening, every trial (a small-multiples figure of every
  accepted trial's force, :mod:`.qc`, and the per-trial table collapsed), peaks (Fig. 1,
  Table 1), represent (Fig. 2), identify, validate (Figs. 5-8), diagnose, floors (Fig. 9),
  the global sensitivity (Sobol indices, :mod:`.sensitivity`), the tidy tables of
  ``out/../tables`` (linked when present), provenance (collapsed).

Column names are people's labels with units (:func:`pipeline.reporting.labels.label`).
Tables sit in their own horizontal scroll boxes and long values wrap, so the page never
runs wider than the window; figures show at their drawn size (the PNG's dpi), never wider
than the page, and one drawn wider than the page scrolls inside its own box.

A section says "not run" exactly when its stage has no record in ``/stages`` (or the
floors archive has no floors record); once a stage has run, its section is drawn by the
owning module (:mod:`.figures`, :mod:`.validate`, :mod:`.diagnose`, :mod:`.floors`) and
any error there is raised, never hidden. Trials are read through
:class:`pipeline.stages._common.ArchiveView` (one tare for every consumer).

The report is not a stage: it does not modify the archive and writes no record there; it
is skipped when the archive's content, the floors archive, the tables beside it and the
report config are unchanged (recorded in ``out/report.json``).
"""

from __future__ import annotations

import base64
import html
import json
import math
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import h5py
import numpy as np

from .. import __version__
from ..config import ReportConfig, as_dict
from ..errors import ArchiveError
from ..io import archive as arc
from ..model.identification import NOT_IDENTIFIABLE_FRAC, PAPER
from ..model.identification.space import space_of
from ..progress import task
from ..stages import diagnose as diagnose_stage
from ..stages import export as export_stage
from ..stages import floors as floors_stage
from ..stages import identify as identify_stage
from ..stages import ingest as ingest_stage
from ..stages import peaks as peaks_stage
from ..stages import predict as predict_stage
from ..stages import sensitivity as sensitivity_stage
from ..stages import validate as validate_stage
from ..stages._common import ArchiveView, hash_groups, identify_record
from . import diagnose as diagnose_report
from . import figures as paper_figures
from . import floors as floors_report
from . import plotting, qc
from . import predict as predict_report
from . import sensitivity as sensitivity_report
from . import validate as validate_report
from .labels import label

STAGE = "report"
#: Bump when the page's layout or its figures change, so existing reports are rewritten.
REPORT_FORMAT = "3"
SESSION_STAGES = ("ingest", "screen", "peaks", "represent", "identify", "validate", "diagnose",
                  "predict", "sensitivity")
#: The page's sections in order: (anchor id, title). The contents list links every one.
SECTIONS = (
    ("summary", "Summary"),
    ("warnings", "Warnings"),
    ("status", "Pipeline status"),
    ("session", "Session"),
    ("screen", "Screening"),
    ("trials", "Every trial (quality control)"),
    ("peaks", "Impact phases and peak force (paper Fig. 1, Table 1)"),
    ("represent", "Representative trials (paper Fig. 2)"),
    ("identify", "Identified child model (paper §4)"),
    ("validate", "Validation on the other drop heights (paper Figs. 5-8)"),
    ("diagnose", "Sim-to-real gap diagnosis"),
    ("predict", "Forecasts: held-out proof of the prediction intervals"),
    ("floors", "Falls on floors (paper §5, Fig. 9)"),
    ("sensitivity", "Global sensitivity (Sobol indices)"),
    ("tables", "Tables (CSV)"),
    ("provenance", "Provenance"),
)
#: Width of the page's content column, CSS px (the CSS below); figures drawn wider than
#: this by more than :data:`WIDE_FACTOR` scroll inside their own box instead of shrinking.
CONTENT_PX = 1208
WIDE_FACTOR = 1.2
#: Ingest failure codes that are errors of the force plate's data.
PLATE_CODES = frozenset({"missing_plate", "implausible_vertical", "saturated", "bad_geometry",
                         "non_physical", "nan_run", "no_analog_data"})
#: Folder of the tidy tables, relative to the report folder (``out/tables``).
TABLES_DIR = Path("..") / "tables"


def inputs(f: h5py.File, /) -> list[str]:
    """Archive groups the report reads (everything except the stage records' times)."""
    return ["session", "trials", "tests", "identify", "validate", "diagnose", "floors",
            "sensitivity", "predict", "stages"]


def _table_files(out: Path) -> list[Path]:
    d = out / TABLES_DIR
    return sorted(d.glob("*.csv")) if d.is_dir() else []


def _input_hash(f: h5py.File, floors: Path | None, config: ReportConfig, out: Path) -> str:
    fl = None
    if floors is not None and floors.exists() and h5py.is_hdf5(floors):
        with h5py.File(floors, "r") as g:
            fl = hash_groups(g, ["floors", "stages"])
    tables = [p.name for p in _table_files(out)]  # the links change with the files there
    return arc.content_hash(hash_groups(f, inputs(f)), fl, as_dict(config), REPORT_FORMAT,
                            __version__, tables)


# --------------------------------------------------------------------------- html helpers
def esc(x: Any) -> str:
    return html.escape(str(x))


def _num(x: float) -> str:
    a = abs(x)
    if a == 0:
        return "0"
    if 1e-3 <= a < 1e4:
        return f"{x:.4g}"
    if 1e4 <= a < 1e9:
        return f"{x:,.0f}"
    return f"{x:.3e}"


def fmt(v: Any) -> str:
    """A value for a table cell: numbers to 4 significant digits (no exponent between
    1e-3 and 1e9), NaN/None as '-', lists joined, mappings as ``key: value``."""
    if v is None:
        return "-"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return "-" if not math.isfinite(float(v)) else _num(float(v))
    if isinstance(v, (list, tuple)) and all(not isinstance(x, (dict, list)) for x in v):
        return "; ".join(fmt(x) for x in v) if v else "-"
    if isinstance(v, np.ndarray):
        return f"array {v.shape}" if v.size > 6 else fmt(v.tolist())
    if isinstance(v, Mapping):
        return "; ".join(f"{label(str(k))}: {fmt(x)}" for k, x in v.items()) or "-"
    return str(v)


def mean_sd(mean: Any, sd: Any, digits: int = 1) -> str:
    """``mean ± sd`` (``mean`` alone without a finite sd; '-' without a mean)."""
    def ok(x: Any) -> bool:
        return x is not None and math.isfinite(float(x))
    if not ok(mean):
        return "-"
    return f"{float(mean):.{digits}f}" + (f" ± {float(sd):.{digits}f}" if ok(sd) else "")


def pm(mean: Any, sd: Any) -> str:
    """``mean ± sd`` with the mean to 4 and the sd to 2 significant digits."""
    if mean is None or not math.isfinite(float(mean)):
        return "-"
    return fmt(float(mean)) + (f" ± {float(sd):.2g}" if sd is not None and
                               math.isfinite(float(sd)) else "")


@dataclass(frozen=True)
class Raw:
    """Cell content that is already HTML (escaped by whoever built it)."""

    html: str
    num: bool = False


def _cell(v: Any) -> str:
    if isinstance(v, Raw):
        return f'<td class="num">{v.html}</td>' if v.num else f"<td>{v.html}</td>"
    text = fmt(v)
    num = isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
    return f'<td class="num">{esc(text)}</td>' if num else f"<td>{esc(text)}</td>"


def table(rows: Sequence[Mapping[str, Any]], *, columns: Sequence[str] | None = None,
          headers: Mapping[str, str] | None = None, cls: str = "") -> str:
    """An HTML table of ``rows`` (dicts), one column per key, in its own scroll box.

    Headers are :func:`~pipeline.reporting.labels.label` of the keys unless ``headers``
    names them; numbers are right-aligned.
    """
    if not rows:
        return '<p class="muted"><em>(none)</em></p>'
    columns = list(columns or dict.fromkeys(k for r in rows for k in r))
    headers = headers or {}
    head = "".join(f"<th>{esc(headers.get(c, label(c)))}</th>" for c in columns)
    body = "".join("<tr>" + "".join(_cell(r.get(c)) for c in columns) + "</tr>"
                   for r in rows)
    klass = f' class="{cls}"' if cls else ""
    return (f'<div class="scroll"><table{klass}><thead><tr>{head}</tr></thead>'
            f"<tbody>{body}</tbody></table></div>")


def kv_table(d: Mapping[str, Any], *, depth: int = 3) -> str:
    """A two-column table of a mapping (nested mappings flattened to ``a: b: c``)."""
    rows = []

    def walk(prefix: str, x: Any) -> None:
        if isinstance(x, Mapping) and x and len(prefix.split(": ")) < depth:
            for k, v in x.items():
                name = label(str(k))
                walk(f"{prefix}: {name}" if prefix else name, v)
        else:
            rows.append({"item": prefix, "value": x})

    walk("", d)
    return table(rows, columns=["item", "value"], cls="kv")


def details(summary: str, body: str, *, open_: bool = False) -> str:
    """A collapsed block (``<details>``) titled ``summary`` (plain text)."""
    return (f"<details{' open' if open_ else ''}><summary>{esc(summary)}</summary>"
            f"{body}</details>")


def not_run(stage: str, why: str = "") -> str:
    return (f'<p class="notrun"><strong>not run</strong>: the {esc(stage)} stage has no results '
            f"in this archive{(' (' + esc(why) + ')') if why else ''}.</p>")


def _warn(text: str) -> str:
    return f'<p class="warnbox">&#9888; {text}</p>'


def png_geometry(data: bytes, /) -> tuple[int, int, float | None]:
    """Width and height (pixels) and resolution (dpi, None if unrecorded) of a PNG.

    Raises
    ------
    ValueError
        If ``data`` is not a PNG.
    """
    if data[:8] != b"\x89PNG\r\n\x1a\n" or data[12:16] != b"IHDR":
        raise ValueError("not a PNG file")
    w, h = struct.unpack(">II", data[16:24])
    pos, dpi = 8, None
    while pos + 8 <= len(data):  # walk the chunks up to the image data for pHYs
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        if kind == b"pHYs" and n == 9:
            ppx, _, unit = struct.unpack(">IIB", data[pos + 8:pos + 17])
            dpi = ppx * 0.0254 if unit == 1 and ppx > 0 else None
            break
        if kind == b"IDAT":
            break
        pos += 12 + n
    return int(w), int(h), dpi


class Figures:
    """Collects the report's figures: PNG files in the report folder, embedded in the page.

    Parameters
    ----------
    out : Path
        The report folder.
    dpi : int
        Resolution of the figures this module draws (raised to the plotting minimum).
    """

    def __init__(self, out: Path, dpi: int) -> None:
        self.plt = plotting.pyplot()
        self.out, self.dpi = out, dpi
        self.files: list[str] = []

    def html(self, fig: Any, name: str, caption: str) -> str:
        """Save ``fig`` as ``out/<name>.png`` (and its SVG; atomically, closed), embed it."""
        path = plotting.save(fig, self.out / f"{name}.png", dpi=self.dpi)
        return self.file(path, caption)

    def file(self, path: str | Path, caption: str) -> str:
        """Embed the PNG ``path`` (written by this module or another one)."""
        p = Path(path)
        rel = p.relative_to(self.out).as_posix() if p.is_relative_to(self.out) else str(p)
        self.files.append(rel)
        return self.embed(p.read_bytes(), caption, links=self._links(p))

    def embed_files(self, paths: Sequence[str | Path], captions: Mapping[str, str]) -> str:
        """Embed PNG files another module wrote (those named in ``captions`` first, in
        that order, then the others by name)."""
        ps = sorted((Path(p) for p in paths if Path(p).suffix == ".png"),
                    key=lambda p: (list(captions).index(p.name) if p.name in captions
                                   else len(captions), p.name))
        return "".join(self.file(p, captions.get(p.name, p.stem)) for p in ps)

    def _links(self, png: Path) -> list[tuple[str, str]]:
        """(label, relative href) of the PNG and of its SVG sibling, when beside the page."""
        if not png.is_relative_to(self.out):
            return []
        out = [("PNG", png.relative_to(self.out).as_posix())]
        svg = plotting.vector_path(png)
        if svg.exists():
            out.append(("SVG", svg.relative_to(self.out).as_posix()))
        return out

    @staticmethod
    def embed(data: bytes, caption: str, *, links: Sequence[tuple[str, str]] = ()) -> str:
        """An HTML figure of PNG bytes (base64), shown at its drawn size (its dpi at
        96 CSS px per inch), never wider than the page; a figure drawn much wider than
        the page scrolls inside its own box."""
        w, h, dpi = png_geometry(data)
        css_w = round(w * 96 / dpi) if dpi else w
        css_h = round(h * css_w / w)
        wide = css_w > WIDE_FACTOR * CONTENT_PX
        b64 = base64.b64encode(data).decode()
        img = (f'<img src="data:image/png;base64,{b64}" alt="{esc(caption)}" '
               f'width="{css_w}" height="{css_h}">')
        more = " ".join(f'<a href="{esc(href)}">{esc(name)}</a>' for name, href in links)
        note = " (drawn wider than the page: scroll sideways, or open the file)" if wide \
            else ""
        cap = esc(caption) + note + (f" <span class=\"files\">[{more}]</span>" if more else "")
        if wide:
            return (f'<figure class="wide"><div class="scroll">{img}</div>'
                    f"<figcaption>{cap}</figcaption></figure>")
        # as wide as drawn, so that figures that fit side by side flow into one row
        return (f'<figure style="width:{css_w}px">{img}<figcaption>{cap}</figcaption>'
                "</figure>")


# --------------------------------------------------------------------------- archive facts
def _attrs(g: Any) -> dict[str, Any]:
    return arc.read_dict(g) if isinstance(g, h5py.Group) else {}


def _done(f: h5py.File, record: str) -> bool:
    """True if the stage record ``record`` exists (the stage has run)."""
    return arc.stage_record(f, record) is not None


def _records(f: h5py.File) -> dict[str, dict[str, Any]]:
    return {name: _attrs(g) for name, g in f["stages"].items()} if "stages" in f else {}


def _trial_rows(f: h5py.File) -> list[dict[str, Any]]:
    """One row per manifest trial: ingest status, screen verdict, peaks (code names)."""
    rows, view = [], ArchiveView(f)
    for tid in arc.trial_ids(f, status=None):
        g = f["trials"][tid]
        man = view.manifest(tid)
        r: dict[str, Any] = {"trial": tid, "test": man.get("test"),
                             "height_m": man.get("drop_height_m"),
                             "ingest": str(g.attrs["status"]), "reasons": []}
        if g.attrs["status"] != "read":
            r["reasons"] = [str(g.attrs.get("reason", ""))]
        if "screen" in g:
            s = _attrs(g["screen"])
            r.update(verdict=s.get("verdict"), angle_deg=s.get("angle_deg"),
                     reasons=list(s.get("reasons") or []), impact_time_s=s.get("impact_time_s"))
        if "peaks" in g:
            p = _attrs(g["peaks"])
            r.update({k: p.get(k) for k in ("F_B", "F_max_poly", "F_max_poly_sigma",
                                            "F_max_pulse", "F_max_pulse_sigma")})
            r["F_max_poly_trusted"] = bool(p.get("F_max_poly_trusted", True))
            r["F_max_pulse_trusted"] = bool(p.get("F_max_pulse_trusted", True))
            r["peak_warnings"] = list(p.get("warnings") or [])
        rows.append(r)
    return rows


def table1(peaks_summary: Mapping[str, Any], /) -> list[dict[str, Any]]:
    """Paper Table 1 from the peaks summary (:func:`pipeline.stages.peaks.summary`).

    One row per test: ``test``, ``height_m``, ``n`` (trials with a trusted polynomial
    peak), ``n_untrusted``, ``F_max_poly_mean_N`` / ``_std_N``, ``F_max_pulse_mean_N`` /
    ``_std_N``, ``F_sampled_max_mean_N`` (the largest sample, B), ``paper_F_max_N`` (the
    paper's Table 1, None for a test it does not have) and ``diff_paper_pct``. Estimates
    peaks did not trust are left out of the means, as in the CLI's table.
    """
    out = []
    for test, t in (peaks_summary.get("table") or {}).items():
        poly, pulse, fb = t["F_max_poly"], t["F_max_pulse"], t["F_B"]
        paper = PAPER["table1_n"].get(test)
        diff = (100 * (poly["mean"] - paper) / paper
                if paper and poly["mean"] is not None else None)
        out.append({"test": test, "height_m": t["drop_height_m"], "n": poly["n"],
                    "n_untrusted": poly.get("n_untrusted", 0),
                    "F_max_poly_mean_N": poly["mean"], "F_max_poly_std_N": poly["sd"],
                    "F_max_pulse_mean_N": pulse["mean"], "F_max_pulse_std_N": pulse["sd"],
                    "F_sampled_max_mean_N": fb["mean"], "paper_F_max_N": paper,
                    "diff_paper_pct": diff})
    return out


@dataclass
class Facts:
    """Everything the page shows, read once from the archives."""

    path: Path
    f: h5py.File
    floors_path: Path | None
    rows: list[dict[str, Any]]
    records: dict[str, dict[str, Any]]
    meta: dict[str, Any]
    provenance: dict[str, Any]
    ingest: dict[str, Any] | None
    peaks: dict[str, Any] | None
    identify: dict[str, dict[str, Any]]
    diagnose: dict[str, dict[str, Any]]
    floors: dict[str, Any] | None
    tables: list[Path] = field(default_factory=list)

    @property
    def name(self) -> str:
        return str((self.meta.get("session") or {}).get("name") or self.path.stem)

    def counts(self) -> dict[str, int]:
        """Manifest rows, read, failed at ingest and the screen verdicts."""
        c = {"rows": len(self.rows), "read": sum(r["ingest"] == "read" for r in self.rows)}
        c["failed"] = c["rows"] - c["read"]
        for v in ("accepted", "rejected", "cannot_judge"):
            c[v] = sum(r.get("verdict") == v for r in self.rows)
        return c


def _bounds(view: ArchiveView, s: Mapping[str, Any]) -> dict[str, tuple[float, float]]:
    """The search range of each parameter of the identify summary ``s``."""
    sp = space_of(view.identify_config(s["model"]), s["model"], dummy_mass=view.dummy_mass_kg,
                  x_max=s["x_max_m"], v_max=s["v_max_m_s"])
    return {n: (float(lo), float(hi)) for n, (lo, hi) in zip(sp.names, sp.bounds)}


def _warning_text(w: Any) -> str:
    """A stored warning as text: its ``message`` when it is a record, else itself."""
    if isinstance(w, Mapping):
        return str(w.get("message") or fmt(w))
    return str(w)


def _identify_facts(path: Path, view: ArchiveView, model: str) -> dict[str, Any]:
    s = identify_stage.summary(path, model=model)
    s["bounds"] = _bounds(view, s)
    order = list(s["bounds"])  # the model's own order; names it does not know go last
    s["names"] = sorted(s["parameters"], key=lambda n: (order.index(n) if n in order
                                                        else len(order), n))
    warnings = s.get("warnings")
    if warnings is None:  # the identify stage's own list, when it stores one
        warnings = identify_stage.load_result(path, model=model).get("warnings")
    derived: dict[str, str] = {}
    for n in s.get("at_bounds") or []:
        v = s["parameters"].get(n)
        lo, hi = s["bounds"].get(n, (float("nan"), float("nan")))
        side = "lower" if v is not None and abs(v - lo) <= abs(v - hi) else "upper"
        derived[n] = (f"{model} {n} = {fmt(v)} is at its {side} search bound (range "
                      f"{fmt(lo)} to {fmt(hi)}): the optimum may lie outside the searched "
                      "range")
    if s.get("offset_at_bound") and s.get("time_offset_fitted"):  # a fixed offset has no bound
        derived["time_offset_s"] = (f"{model}: the fitted time offset "
                                    f"{fmt(s.get('time_offset_s'))} s is at its search bound")
    # the stage's own warnings first; a parameter listed at a bound that none of them
    # names is still said (an archive written before identify stored its warnings)
    texts = [_warning_text(w) for w in warnings or []]
    named = {str(w.get("parameter")) for w in warnings or [] if isinstance(w, Mapping)
             and w.get("code", "parameter_at_bound") == "parameter_at_bound"}
    s["bound_warnings"] = texts + [t for n, t in derived.items() if n not in named and not any(
        re.search(rf"\b{re.escape(n)}\b", x) for x in texts)]
    s["bound_params"] = (set(s.get("at_bounds") or []) | named) - {"None"}
    return s


def _gather(path: Path, f: h5py.File, floors_path: Path | None, out: Path) -> Facts:
    view = ArchiveView(f)
    meta = arc.session_meta(f) if "session" in f else {}
    prov = json.loads(f["session"].attrs["provenance"]) if "session" in f and \
        "provenance" in f["session"].attrs else {}
    rec = arc.stage_record(f, "ingest") or {}
    ingest = ingest_stage.summary(path) if "summary_json" in rec else None
    peaks = peaks_stage.summary(path) if _done(f, "peaks") else None
    models = [m for m in (sorted(f["identify"]) if "identify" in f else [])
              if _done(f, identify_record(m))]
    baselines = [b for b in (sorted(f["diagnose"]) if "diagnose" in f else [])
                 if _done(f, f"diagnose_{b}")]
    fl = floors_stage.read_results(floors_path) if _floors_record(floors_path) else None
    return Facts(path, f, floors_path, _trial_rows(f), _records(f), meta, prov, ingest, peaks,
                 {m: _identify_facts(path, view, m) for m in models},
                 {b: diagnose_stage.summary(path, baseline=b) for b in baselines}, fl,
                 _table_files(out))


def _floors_record(floors_path: Path | None) -> dict[str, Any] | None:
    """The floors stage record of the floors archive (None if absent or not run)."""
    if floors_path is None or not floors_path.exists() or not h5py.is_hdf5(floors_path):
        return None
    with h5py.File(floors_path, "r") as g:
        return arc.stage_record(g, "floors")


# --------------------------------------------------------------------------- warnings
@dataclass
class Warnings:
    """The warnings that matter, by kind (each a list of table rows)."""

    ingest: list[dict[str, Any]]
    plate: list[dict[str, Any]]
    peaks: list[dict[str, Any]]
    bounds: list[dict[str, Any]]
    excluded: list[dict[str, Any]]
    analysis: list[dict[str, Any]]

    def counts(self) -> dict[str, int]:
        return {"ingest": len(self.ingest), "plate": len(self.plate), "peaks": len(self.peaks),
                "bounds": len(self.bounds), "analysis": len(self.analysis),
                "excluded": len(self.excluded)}


_PLATE_WARNING = re.compile(r"^plate \d+\b")


def _warnings(fx: Facts) -> Warnings:
    ingest, plate = [], []
    for w in (fx.ingest or {}).get("warnings", []):
        row = {"trial": w.get("trial"), "warning": w.get("warning")}
        (plate if _PLATE_WARNING.match(str(w.get("warning", ""))) else ingest).append(row)
    for fl in (fx.ingest or {}).get("failures", []):
        if fl.get("code") in PLATE_CODES:
            plate.append({"trial": fl.get("trial"), "warning": f"{fl['code']}: {fl['reason']}"})
    peaks = [{"trial": r["trial"], "warning": w} for r in fx.rows
             for w in r.get("peak_warnings", [])]
    bounds = [{"model": m, "warning": w} for m, s in fx.identify.items()
              for w in s["bound_warnings"]]
    excluded = []
    for r in fx.rows:
        if r["ingest"] != "read":
            excluded.append({"trial": r["trial"], "test": r["test"], "stage": "ingest",
                             "reason": r["reasons"]})
        elif r.get("verdict") in ("rejected", "cannot_judge"):
            excluded.append({"trial": r["trial"], "test": r["test"],
                             "stage": f"screen ({label(r['verdict'])})", "reason": r["reasons"]})
    analysis = []
    for b, doc in fx.diagnose.items():
        for e in doc.get("excluded_trials") or []:
            excluded.append({"trial": e.get("trial_id"), "test": None,
                             "stage": f"diagnose ({b})", "reason": e.get("reason")})
        analysis += [{"stage": f"diagnose ({b})", "warning": str(t)}
                     for t in doc.get("warnings") or []]
    return Warnings(ingest, plate, peaks, bounds, excluded, analysis)


def _grouped(rows: list[dict[str, Any]], show: int = 8) -> list[dict[str, Any]]:
    """Rows of the same warning text merged: warning, how many trials, which."""
    groups: dict[str, list[str]] = {}
    for r in rows:
        groups.setdefault(str(r["warning"]), []).append(str(r["trial"]))
    return [{"warning": w, "trials": len(ts), "which": ", ".join(ts[:show])
             + (f" and {len(ts) - show} more" if len(ts) > show else "")}
            for w, ts in sorted(groups.items(), key=lambda kv: -len(kv[1]))]


_GROUP_HEADERS = {"trials": "trials (n)", "which": "which trials"}


def _section_warnings(fx: Facts, w: Warnings) -> str:
    out = ["<p>What a reader should check before trusting the numbers below. Each kind is "
           "empty when nothing was found.</p>"]
    out.append("<h3>Ingest: conversions and decisions to check</h3>")
    out.append(table(_grouped(w.ingest), headers=_GROUP_HEADERS) if fx.ingest
               else '<p class="muted">(the ingest record holds no summary)</p>')
    out.append("<h3>Plate errors</h3>" + table(_grouped(w.plate), headers=_GROUP_HEADERS))
    out.append("<h3>Peak estimates not trusted</h3>")
    if fx.peaks is None:
        out.append('<p class="muted">(peaks has not run)</p>')
    else:
        out.append("<p>An estimate peaks did not trust (it disagrees with the sampled maximum "
                   "beyond its sigma, or too few samples fit it) is left out of Table 1's "
                   "means.</p>" + table(w.peaks))
    out.append("<h3>Identified parameters: search bounds, identifiability, convergence</h3>"
               + table(w.bounds))
    out.append("<h3>Analysis: data used otherwise than configured, named effects at a "
               "search bound</h3>" + table(w.analysis))
    out.append(f"<h3>Trials left out ({len(w.excluded)})</h3>")
    by: dict[str, int] = {}
    for r in w.excluded:
        by[r["stage"]] = by.get(r["stage"], 0) + 1
    if w.excluded:
        out.append("<p>" + "; ".join(f"{esc(k)}: {n}" for k, n in by.items()) + ".</p>")
        out.append(details(f"The {len(w.excluded)} trials and why",
                           table(w.excluded, columns=["trial", "test", "stage", "reason"])))
    else:
        out.append('<p class="muted">(none: every manifest row was read and accepted)</p>')
    return "".join(out)


# --------------------------------------------------------------------------- summary
def _tile(n: Any, what: str, cls: str = "") -> str:
    return f'<div class="tile {cls}"><b>{esc(fmt(n))}</b>{esc(what)}</div>'


def _session_date(fx: Facts) -> str:
    s = fx.meta.get("session") or {}
    if s.get("date"):
        return str(s["date"])
    created = str(fx.provenance.get("created_utc") or "")
    return f"ingested {created[:10]}" if created else "date not recorded"


_WARNING_KINDS = {"ingest": "from ingest", "plate": "plate errors",
                  "peaks": "untrusted peak estimates",
                  "bounds": "on identified parameters",
                  "analysis": "from the diagnosis"}


def _card_session(fx: Facts, w: Warnings) -> str:
    c = fx.counts()
    plate = fx.meta.get("plate") or {}
    dummy = fx.meta.get("dummy") or {}
    screened = any(r.get("verdict") is not None for r in fx.rows)
    tiles = [_tile(c["rows"], "manifest rows"), _tile(c["read"], "read"),
             _tile(c["failed"], "failed", "bad" if c["failed"] else "")]
    if screened:
        tiles += [_tile(c["accepted"], "accepted", "good"), _tile(c["rejected"], "rejected"),
                  _tile(c["cannot_judge"], "cannot judge")]
    n_warn = sum(v for k, v in w.counts().items() if k != "excluded")
    kinds = ", ".join(f"{n} {_WARNING_KINDS[k]}" for k, n in w.counts().items()
                      if n and k != "excluded")
    return ('<div class="card"><h3>Session</h3>'
            f"<p><strong>{esc(fx.name)}</strong>, {esc(_session_date(fx))}. Plate "
            f"{esc(plate.get('model', '-'))} ({esc(fmt(plate.get('natural_frequency_hz')))} Hz, "
            f"top mass {esc(fmt(plate.get('top_mass_kg')))} kg); dummy "
            f"{esc(fmt(dummy.get('mass_kg')))} kg.</p>"
            f'<div class="tiles">{"".join(tiles)}</div>'
            + (f'<p class="warn">&#9888; <a href="#warnings">{n_warn} warning'
               f"{'s' if n_warn != 1 else ''}</a> ({esc(kinds)}).</p>" if n_warn else
               '<p class="muted">No warnings (<a href="#warnings">details</a>).</p>')
            + (f'<p class="muted">{len(w.excluded)} trials left out '
               f'(<a href="#warnings">why</a>).</p>' if w.excluded else "")
            + (f'<p class="notrun-s">screen has not run.</p>' if not screened else "")
            + "</div>")


def _card_table1(fx: Facts) -> str:
    head = '<div class="card"><h3>Table 1: peak impact force per drop height</h3>'
    if fx.peaks is None:
        return head + '<p class="muted">peaks has not run.</p></div>'
    rows = [{"test": r["test"], "height_m": r["height_m"],
             "n": Raw(esc(r["n"]) + (f' <span class="warn">(+{r["n_untrusted"]} not trusted)'
                                     "</span>" if r["n_untrusted"] else ""), num=True),
             "F_max_poly_mean_sd_N": Raw(esc(mean_sd(r["F_max_poly_mean_N"],
                                                     r["F_max_poly_std_N"])), num=True),
             "paper_F_max_N": r["paper_F_max_N"]} for r in table1(fx.peaks)]
    return head + table(rows, headers={"paper_F_max_N": "paper (N)"}) + "</div>"


def _card_identify(fx: Facts) -> str:
    head = '<div class="card half"><h3>Identified child model</h3>'
    if not fx.identify:
        return head + '<p class="muted">identify has not run.</p></div>'
    models = sorted(fx.identify, key=lambda m: (m != "linear", m))
    names = list(dict.fromkeys(n for m in models for n in fx.identify[m]["names"]))
    rows = []
    for n in names:
        row: dict[str, Any] = {"parameter": label(n)}
        for m in models:
            s = fx.identify[m]
            v = s["parameters"].get(n)
            sd = ((s.get("uncertainty") or {}).get(n) or {}).get("std")
            at = n in s["bound_params"]
            ni = not ((s.get("posterior") or {}).get("identifiable") or {}).get(n, True)
            row[m] = Raw(("" if v is None else esc(fmt(v)))
                         + (f" ± {sd:.2g}" if sd is not None and v is not None else "")
                         + (' <span class="warn" title="at a search bound">&#9888; bound'
                            "</span>" if at else "")
                         + (' <span class="warn" title="its posterior interval spans nearly '
                            'all of its search range">&#9888; not identifiable</span>'
                            if ni else ""), num=True)
        paper = PAPER.get("bilinear", {}).get(n, PAPER.get("linear", {}).get(n))
        row["paper_value"] = paper
        rows.append(row)
    reps = {m: (fx.identify[m].get("uncertainty") or {}).get("n_repetitions") for m in models}
    note = "; ".join(f"{m}: {n} repetitions" for m, n in reps.items() if n)
    warns = [f"{esc(m)}: {esc(w)}" for m, s in fx.identify.items() for w in s["bound_warnings"]]
    return (head + table(rows, headers={m: f"{m} (± sd)" for m in models})
            + (f'<p class="muted">± is the sd over the repetitions ({esc(note)}).</p>'
               if note else "")
            + "".join(_warn(x) for x in warns) + "</div>")


def waterfall(doc: Mapping[str, Any], /) -> str:
    """The gap waterfall of a diagnosis: the held-out gap of the baseline, after each
    named effect of the verdict in turn, and the noise floor, as a table with bars."""
    gap, v = doc["gap"], doc["verdict"]
    noise = gap.get("noise_floor")
    steps = [(f"{doc['baseline']} baseline", gap["value"], gap.get("ratio_to_noise"), "")]
    steps += [(f"+ {s['effect']}", s["gap_after"], s.get("gap_to_noise"), "")
              for s in v.get("steps") or []]
    if noise is not None:
        steps.append(("noise floor", noise, 1.0, "noise"))
    top = max(float(x[1]) for x in steps if x[1] is not None) or 1.0
    body = []
    for name, val, ratio, cls in steps:
        pct = 0.0 if val is None else max(100 * float(val) / top, 0.4)
        body.append(f"<tr><th>{esc(name)}</th><td class=\"bar\"><span class=\"{cls}\" "
                    f'style="width:{pct:.1f}%"></span></td><td class="num">{esc(fmt(val))} N'
                    f'</td><td class="num">{esc(fmt(ratio))} &times; noise</td></tr>')
    return ('<div class="scroll"><table class="waterfall"><thead><tr><th>model</th><th>'
            f"held-out gap, {esc(label(str(gap.get('metric', 'rms'))))}</th><th>gap (N)</th>"
            f"<th>gap / noise floor</th></tr></thead><tbody>{''.join(body)}</tbody>"
            "</table></div>")


def _verdict_text(doc: Mapping[str, Any]) -> str:
    v = doc["verdict"]
    effects = [e if isinstance(e, dict) else {"effect": e} for e in v.get("effects") or []]
    what = (" then ".join(f"<code>{esc(e['effect'])}</code>" + (
        f" (confidence {esc(fmt(e['confidence']))})" if e.get("confidence") is not None
        else "") for e in effects) if effects else "no named effect explains the gap")
    un = v.get("unexplained")
    return (f"<p><strong>Verdict</strong> ({esc(doc['baseline'])} baseline): {what}; remaining "
            f"gap {esc(fmt(v.get('remaining_gap')))} N = "
            f"{esc(fmt(v.get('remaining_gap_to_noise')))} &times; noise, held-out gap floor "
            f"{esc(fmt((v.get('floor') or {}).get('rms_n')))} N (stopped: "
            f"{esc(v.get('stopped_because', '-'))}).</p>"
            + (f"<p><strong>Unexplained:</strong> {esc(un['statement'])}.</p>" if un else ""))


def _card_diagnose(fx: Facts) -> str:
    head = '<div class="card half"><h3>Diagnosis of the model-measurement gap</h3>'
    if not fx.diagnose:
        return head + '<p class="muted">diagnose has not run.</p></div>'
    return head + "".join(_verdict_text(d) + waterfall(d) for d in fx.diagnose.values()) \
        + "</div>"


def _floors_claims(fl: Mapping[str, Any]) -> list[dict[str, Any]]:
    sw = fl["summary"]["sweeps"]
    rows = []
    for name, scope, paper, _ in floors_report.PAPER_CLAIMS:
        s = sw.get(name)
        if s is None:
            continue
        key = "ipe_max_band_pct" if scope == "band" else "ipe_max_pct"
        rows.append({"sweep": label(name) + (" (5-20 Hz)" if scope == "band" else ""),
                     "paper_pct": paper, "ipe_max_pct": s.get(key)})
    return rows


def _card_floors(fx: Facts) -> str:
    head = '<div class="card"><h3>Falls on floors</h3>'
    if fx.floors is None:
        return head + '<p class="muted">floors has not run.</p></div>'
    summ = fx.floors["summary"]
    return (head + f"<p>A rigid-floor model misses the impact peak by up to "
            f"<strong>{esc(fmt(summ.get('ipe_max_pct')))} %</strong> over the six sweeps "
            "(impact peak error, eq. 10; paper: up to 38 %).</p>"
            + table(_floors_claims(fx.floors), headers={"ipe_max_pct": "here, IPE max (%)"})
            + "</div>")


def _section_summary(fx: Facts, w: Warnings) -> str:
    return ('<div class="cards">' + _card_session(fx, w) + _card_table1(fx)
            + _card_floors(fx) + _card_identify(fx) + _card_diagnose(fx) + "</div>")


# --------------------------------------------------------------------------- sections
def _section_session(fx: Facts) -> str:
    tests = sorted({str(r["test"]) for r in fx.rows})
    per_test = [{"test": t, "height_m": next(r["height_m"] for r in fx.rows
                                             if str(r["test"]) == t),
                 "trials": sum(1 for r in fx.rows if str(r["test"]) == t)} for t in tests]
    c = fx.counts()
    return (f"<p>{c['rows']} trials in the manifest: {c['read']} read, {c['failed']} failed "
            "at ingest.</p>" + '<div class="row"><div>' + table(per_test) + "</div><div>"
            + "<h3>session.toml</h3>" + kv_table(fx.meta) + "</div></div>")


def _section_status(records: Mapping[str, Any], floors_path: Path | None) -> str:
    rows = []
    for st in SESSION_STAGES:
        recs = {k: v for k, v in records.items() if k == st or k.startswith(st + "_")}
        if recs:
            for k, v in recs.items():
                rows.append({"stage": k, "status": "done", "completed_utc":
                             v.get("completed_utc"), "version": v.get("version")})
        else:
            rows.append({"stage": st, "status": "not run"})
    rec = _floors_record(floors_path)
    rows.append({"stage": "floors", "status": "done" if rec else "not run",
                 "completed_utc": (rec or {}).get("completed_utc"),
                 "version": (rec or {}).get("version")})
    return table(rows, columns=["stage", "status", "completed_utc", "version"])


def _section_screen(fx: Facts, figs: Figures) -> str:
    out = []
    failed = [r for r in fx.rows if r["ingest"] != "read"]
    if failed:
        out.append(f"<h3>Trials that failed at ingest ({len(failed)})</h3>")
        out.append(table(failed, columns=["trial", "test", "reasons"]))
    screened = [r for r in fx.rows if r.get("verdict") is not None]
    if not screened:
        return "".join(out) + not_run("screen")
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
    out.append('<div class="row">' + table(summ))
    if reasons:
        out.append(table([{"reason": label(k), "trials": n} for k, n in
                          sorted(reasons.items(), key=lambda kv: -kv[1])],
                         headers={"reason": "reason for rejection"}))
    out.append("</div>")
    out.append(figs.html(paper_figures.screen_angles(fx.f), Path(paper_figures.FIG_SCREEN).stem,
                         "Impact angle of every screened trial by verdict (tilt and limb-strike "
                         "rejects told apart), with the accept limit."))
    return "".join(out)


_TRIAL_COLUMNS = ["trial", "test", "height_m", "verdict", "angle_deg", "impact_time_s",
                  "F_max_poly", "F_max_pulse", "F_B", "reasons"]


def _trial_table_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    for r in rows:
        d = {k: r.get(k) for k in _TRIAL_COLUMNS}
        d["verdict"] = label(str(r.get("verdict") or ("failed at ingest" if r["ingest"] != "read"
                                                        else "-")))
        for est in ("poly", "pulse"):
            v, s = r.get(f"F_max_{est}"), r.get(f"F_max_{est}_sigma")
            if v is None:
                continue
            flag = "" if r.get(f"F_max_{est}_trusted", True) else \
                ' <span class="warn" title="not trusted by peaks">&#9888;</span>'
            d[f"F_max_{est}"] = Raw(esc(mean_sd(v, s)) + flag, num=True)
        d["reasons"] = list(r.get("reasons") or []) + list(r.get("peak_warnings") or [])
        out.append(d)
    return out


def _section_trials(fx: Facts, figs: Figures, config: ReportConfig) -> str:
    screened = [r for r in fx.rows if r.get("verdict") is not None]
    if not screened:
        return not_run("screen", "no verdicts to show")
    view = ArchiveView(fx.f)
    ids = view.accepted()
    out = []
    if ids:
        out.append(figs.html(qc.force_grid(view, ids), Path(qc.QC_FORCES).stem,
                             f"Every accepted trial's tared vertical force ({len(ids)} trials, "
                             "as every stage reads it), on one force axis, coloured by test; "
                             "+ marks the polynomial peak at B; a red title (!) marks a trial "
                             "with a peak estimate the peaks stage did not trust."))
    else:
        out.append('<p class="muted">No trial was accepted: nothing to draw.</p>')
    shown = fx.rows[: config.max_trials_table]
    more = (f"<p>({len(fx.rows) - len(shown)} more trials not shown.)</p>"
            if len(fx.rows) > len(shown) else "")
    out.append(details(f"Every trial ({len(fx.rows)}): verdict, angle, impact instant, peaks "
                       "± sigma, reasons",
                       table(_trial_table_rows(shown), columns=_TRIAL_COLUMNS, headers={
                           "F_max_poly": "F_max, polynomial ± sigma (N)",
                           "F_max_pulse": "F_max, pulse fit ± sigma (N)"}) + more))
    return "".join(out)


_FIG1_CAPTION = ("Fig. 1: one trial's sampled vertical force (tared) with the impact phases "
                 "A (contact), B (maximum deformation), C (secondary peak), D (plate into "
                 "tension), the fitted polynomial and the pulse model.")
_FIG2_CAPTION = ("Fig. 2: envelope and mean of the accepted trials per drop height, aligned "
                 "at their impact instants, with the representative trial (least squared "
                 "error to the mean).")


def _section_peaks(fx: Facts, figs: Figures) -> str:
    if fx.peaks is None:
        return not_run("peaks")
    f = fx.f
    tid = paper_figures.pick_trial(f)
    out = [figs.html(paper_figures.fig1(ArchiveView(f), tid), Path(paper_figures.FIG1).stem,
                     _FIG1_CAPTION)]
    out.append("<h3>Table 1: peak impact force per drop height</h3>")
    rows = []
    for r in table1(fx.peaks):
        rows.append({"test": r["test"], "height_m": r["height_m"], "n": r["n"],
                     "n_untrusted": r["n_untrusted"],
                     "F_max_poly_mean_sd_N": Raw(esc(mean_sd(r["F_max_poly_mean_N"],
                                                             r["F_max_poly_std_N"])), num=True),
                     "F_max_pulse_mean_sd_N": Raw(esc(mean_sd(r["F_max_pulse_mean_N"],
                                                              r["F_max_pulse_std_N"])), num=True),
                     "F_sampled_max_mean_N": r["F_sampled_max_mean_N"],
                     "paper_F_max_N": r["paper_F_max_N"], "diff_paper_pct": r["diff_paper_pct"]})
    out.append(table(rows))
    out.append("<p>n counts the trials whose polynomial peak peaks trusted (the others are "
               "listed under <a href=\"#warnings\">Warnings</a>). At 1 kHz the polynomial "
               "tends to underestimate the true peak and the pulse fit is closer (see "
               "docs/screening.md).</p>")
    return "".join(out)


def _section_represent(fx: Facts, figs: Figures) -> str:
    f = fx.f
    tests = paper_figures.represented_tests(f)
    if not _done(f, "represent") or not tests:
        return not_run("represent")
    out = [figs.html(paper_figures.fig2(f, tests), Path(paper_figures.FIG2).stem, _FIG2_CAPTION)]
    rows = []
    for test in tests:
        r = _attrs(f["tests"][test]["represent"])
        rep = str(r.get("representative", ""))
        dist = r.get("distances") or {}
        rows.append({"test": test, "representative": rep, "trials_averaged": len(dist),
                     "rss_to_mean_N2": dist.get(rep)})
    out.append(table(rows))
    return "".join(out)


def _section_identify(fx: Facts, figs: Figures) -> str:
    if not fx.identify:
        return not_run("identify")
    plt = figs.plt
    out: list[str] = []
    fits: list[str] = []
    for model in sorted(fx.identify, key=lambda m: (m != "linear", m)):
        s = fx.identify[model]
        g = fx.f["identify"][model]
        out.append(f"<h3>{esc(model)} model</h3>")
        unc = s.get("uncertainty") or {}
        paper = PAPER.get(model, {})
        prow = []
        for k in s["names"]:
            v = s["parameters"][k]
            lo, hi = s["bounds"].get(k, (None, None))
            u = unc.get(k) or {}
            iv = ((s.get("posterior") or {}).get("intervals") or {}).get(k)
            flag = not ((s.get("posterior") or {}).get("identifiable") or {}).get(k, True)
            prow.append({"parameter": label(k), "value": v,
                         "interval": f"{fmt(iv['lo'])} to {fmt(iv['hi'])}" if iv else "",
                         "rep_mean_sd": Raw(esc(pm(u.get("mean"), u.get("std"))), num=True),
                         "search_range": f"{fmt(lo)} to {fmt(hi)}",
                         "paper_value": paper.get(k),
                         "bound_warning": "; ".join(
                             ["at a search bound"] * (k in s["bound_params"])
                             + ["not identifiable"] * flag)})
        out.append(f"<p>Identified on test {esc(s['test'])}, trial {esc(s['trial'])}; cost "
                   f"(RSS) {esc(fmt(s['cost_n2']))} N² over {esc(s['n_samples'])} samples; RMS "
                   f"residual {esc(fmt(s.get('rms_residual_n')))} N against a noise sd of "
                   f"{esc(fmt(s.get('noise_sd_n')))} N"
                   + (f"; {unc['n_repetitions']} repetitions ({esc(unc.get('method', ''))}) give "
                      "the spread" if "n_repetitions" in unc else "") + ".</p>")
        po = s.get("posterior")
        lvl = next(iter(po["intervals"].values()))["level"] if po and po["intervals"] else 0.9
        if po:
            out.append(f"<p>{100 * lvl:.0f} % interval: equal-tailed, of the posterior on the "
                       f"identification trial ({esc(po['method'])}; {po['n_samples']} samples, "
                       f"{po['steps']} steps = {fmt(po['steps_per_autocorr'])} autocorrelation "
                       f"times, acceptance {fmt(po['acceptance_mean'])}: "
                       + ("converged" if po["converged"] else "<b>not converged</b>, the "
                          "intervals are indicative")
                       + "). A parameter whose interval spans at least "
                       f"{100 * NOT_IDENTIFIABLE_FRAC:.0f} % of its search range is flagged "
                       "not identifiable.</p>")
        out.append(table(prow, headers={"rep_mean_sd": "repetitions, mean ± sd",
                                        "interval": f"{100 * lvl:.0f} % interval",
                                        "search_range": "search range",
                                        "bound_warning": "flag"}))
        out += [_warn(esc(w)) for w in s["bound_warnings"]]
        if "global" in s:
            gl = s["global"]
            out.append(details("Global search evidence", kv_table({
                "restart costs (N²)": gl.get("restart_costs_n2"),
                "cost spread, relative (-)": gl.get("cost_spread_rel"),
                "largest parameter spread, scaled (-)": gl.get("max_param_spread_scaled"),
                "evaluations": gl.get("n_evaluations")})))
        if "fit" in g:
            fit = _attrs(g["fit"])
            fig, ax = plt.subplots(figsize=(5.6, 3.0))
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
            fits.append(figs.html(fig, f"identify_{model}", f"Fit of the {model} model on the "
                                  "identification trial: the cost is the RSS at the samples."))
    return "".join(out) + "".join(fits)  # the fits side by side, after the tables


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
    then everything else (ranges over the heights, settings) collapsed."""
    rows = []
    for test, t in (s.get("per_test") or {}).items():
        if not isinstance(t, Mapping):
            continue
        models = t.get("models") or {}
        for model in sorted(models, key=lambda m: (m.startswith("paper"), m != "linear"
                                                   and m != "paper_linear", m)):
            m = models[model]
            if isinstance(m, Mapping):
                rows.append({"test": test, "trial": t.get("trial"), "model": model,
                             "measured_peak_poly_n": t.get("measured_peak_poly_n"),
                             **{k: v for k, v in m.items() if not isinstance(v, Mapping)}})
    first = ["test", "trial", "model", "measured_peak_poly_n", "peak_plate_n", "peak_err_pct",
             "peak_err_sampled_pct", "nrmse"]
    columns = [c for c in first if any(c in r for r in rows)] + [
        c for c in dict.fromkeys(k for r in rows for k in r) if c not in first]
    rest = {k: v for k, v in s.items() if k != "per_test"}
    # the identified models in view; the same models with the paper's parameters collapsed
    ours = [r for r in rows if not str(r["model"]).startswith("paper")]
    paper = [r for r in rows if str(r["model"]).startswith("paper")]
    return ((table(ours, columns=columns) if ours else "")
            + (details("The same models with the paper's parameters",
                       table(paper, columns=columns)) if paper else "")
            + (details("Ranges over the heights and settings", kv_table(rest)) if rest
               else ""))


_VALIDATE_CAPTIONS = {
    "fig5_time_histories.png": "Fig. 5: measured and simulated plate force (linear and "
    "bilinear models with the identified parameters).",
    "fig6_peaks.png": "Fig. 6: peak forces per drop height: measured, total (plate) and child "
    "forces of the models.",
    "fig7_interaction.png": "Fig. 7: child force with and without the plate's dynamics "
    "(interactive vs non-interactive model).",
    "fig8_displacements.png": "Fig. 8: displacements of the child and plate DOFs."}


def _section_validate(fx: Facts, figs: Figures) -> str:
    f, archive_path = fx.f, fx.path
    if "identify" not in f:
        return not_run("validate", "needs identify")
    if _done(f, "validate"):
        s = validate_stage.summary(archive_path)
        paths = validate_report.figures(archive_path, out_dir=figs.out)
        return (figs.embed_files(paths, _VALIDATE_CAPTIONS)
                + "<h3>Validation errors (validate stage)</h3>" + validation_tables(s))
    out = [not_run("validate") + "<p>Below: the identified models simulated here on "
           "every drop height, as a preview.</p>"]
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
    t1 = {r["test"]: r for r in table1(fx.peaks)} if fx.peaks else {}
    prow = []
    for test in tests:
        meas = t1.get(test, {}).get("F_max_poly_mean_N")
        entry: dict[str, Any] = {"test": test, "measured (Table 1) F_max (N)": meas}
        for model, h in histories[test].items():
            peak = float(np.max(h["plate_force"]))
            entry[f"{model} plate peak (N)"] = peak
            if "child_force" in h:
                entry[f"{model} child peak (N)"] = float(np.max(h["child_force"]))
            if meas:
                entry[f"{model} error (%)"] = 100 * (peak - meas) / meas
        prow.append(entry)
    if prow and any(len(r) > 2 for r in prow):
        fig, ax = plt.subplots(figsize=(7, 3.4))
        x = np.arange(len(prow))
        ax.plot(x, [r["measured (Table 1) F_max (N)"] or np.nan for r in prow], "ks-",
                label="measured (Table 1)")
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


def _ranking_rows(doc: Mapping[str, Any]) -> list[dict[str, Any]]:
    first = (doc["verdict"].get("effects") or [None])[0]
    first = first["effect"] if isinstance(first, dict) else first
    rows = []
    for e in doc.get("ranking") or []:
        note = "selected first" if e["effect"] == first else (
            "" if e.get("status") == "fitted" else str(e.get("reason", e.get("status", ""))))
        rows.append({"effect": Raw(f"<code>{esc(e['effect'])}</code>"),
                     "gap_before": e.get("gap_before"), "gap_after": e.get("gap_after"),
                     "shrink_pct": e.get("shrink_pct"), "note": note,
                     "effect_params": e.get("effect_params")})
    return rows


def _section_diagnose(fx: Facts, figs: Figures) -> str:
    if not fx.diagnose:
        return not_run("diagnose")
    out = []
    for b, s in fx.diagnose.items():
        gap = s["gap"]
        out.append(f"<h3>Against the {esc(b)} baseline</h3>" + _verdict_text(s))
        out.append(f"<p>Held-out gap {esc(fmt(gap.get('value')))} N on "
                   f"{esc(fmt(gap.get('n_trials')))} held-out trials, "
                   f"{esc(fmt(gap.get('ratio_to_noise')))} &times; the noise floor "
                   f"({esc(fmt(gap.get('noise_floor')))} N). Each row below adds one named "
                   "effect of the verdict to the model and refits it.</p>")
        out.append(waterfall(s))
        if s.get("ranking"):
            out.append("<h4>Ranking of the candidate effects (held-out data)</h4>")
            out.append(table(_ranking_rows(s)))
        paths = diagnose_report.write_report(fx.path, figs.out, baseline=b)
        out.append(figs.embed_files(paths, {
            f"diagnose_{b}_curves.png": "Measured vs baseline vs augmented model per height.",
            f"diagnose_{b}_residual_map.png": "Share of the residual energy per impact phase "
            "within each drop height.",
            f"diagnose_{b}_ranking.png": "Held-out gap shrink per candidate effect."}))
        out.append(details("The diagnosis as the console prints it",
                           f"<pre>{esc(diagnose_report.format_verdict(s))}</pre>"))
        if s.get("gap"):
            out.append(details("Gap: every stored value", kv_table(s["gap"])))
    return "".join(out)


def _section_floors(fx: Facts, figs: Figures) -> str:
    if fx.floors is None:
        fp = fx.floors_path
        why = "no floors archive" if fp is None or not fp.exists() else \
            f"no floors record in {fp}"
        return not_run("floors", why)
    results = fx.floors
    summ = results.get("summary") or {}
    # the floors step drew them from this study: copied, not drawn again
    paths = floors_report.copy_or_write_figures(fx.floors_path, results,
                                                figs.out / "floors")
    out = [f"<p>A linear human SDOF falling {esc(fmt(summ.get('height_m')))} m onto an SDOF "
           "floor, against the same fall onto rigid ground: the impact peak error (IPE, eq. 10) "
           "is what the rigid-floor assumption gets wrong. "
           f"{esc(fmt(summ.get('n_cases')))} interactive cases, "
           f"{esc(summ.get('coupling', '-'))} coupling, dt = {esc(fmt(summ.get('dt_s')))} s."
           "</p>"]
    main = next((p for p in paths if Path(p).name == "fig9.png"), None)
    if main:
        out.append(figs.file(main, "Fig. 9: impact peak error (eq. 10) of a rigid-floor model "
                             "over the six sweeps."))
    others = [Path(p) for p in paths if Path(p).name != "fig9.png"]
    if others:
        out.append("<p>Each panel on its own: " + ", ".join(
            f'<a href="{esc(p.relative_to(figs.out).as_posix())}">{esc(p.stem)}</a>'
            for p in others) + ".</p>")
    out.append("<h3>The paper's claims</h3>" + table(_floors_claims(results), headers={
        "ipe_max_pct": "this project, IPE max (%)"}))
    rows = []
    sweeps = summ.get("sweeps") or {}
    for name, s in sorted(sweeps.items(), key=lambda kv: str(kv[1].get("panel", kv[0]))):
        rows.append({"sweep": label(name), "panel": s.get("panel"),
                     "ipe_max_pct": s.get("ipe_max_pct"),
                     "ipe_max_band_pct": s.get("ipe_max_band_pct"),
                     "ipe_min_pct": s.get("ipe_min_pct"),
                     "ipe_net_max_pct": s.get("ipe_net_max_pct"),
                     "where": s.get("ipe_max_at"),
                     "n_peak_not_reached": s.get("n_peak_not_reached")})
    out.append("<h3>Per sweep</h3>" + table(rows))
    out.append(details("Every stored summary value", kv_table(summ)))
    return "".join(out)


def _section_sensitivity(fx: Facts, figs: Figures) -> str:
    if not _done(fx.f, "sensitivity"):
        return not_run("sensitivity")
    s = sensitivity_stage.summary(fx.path)
    path = sensitivity_report.figure(s, figs.out / sensitivity_report.FIGURE_NAME,
                                     dpi=figs.dpi)
    keys = sensitivity_report.reference_keys(s)
    out = ["<p>How much of the variance of each output each parameter explains over the "
           "paper's ranges: first-order Sobol index S1 (the parameter alone) and total index "
           "ST (with all its interactions), by SALib.</p>",
           "<ul>" + "".join(f"<li>{esc(n)}</li>" for n in sensitivity_report.notes(s)) + "</ul>",
           figs.file(path, "Sobol indices S1 and ST with their bootstrap intervals."),
           table(sensitivity_report.rows(s, keys)),
           details("Every analysis (all heights)", table(sensitivity_report.rows(s)))]
    return "".join(out)


def _section_predict(fx: Facts, figs: Figures) -> str:
    if not _done(fx.f, "predict"):
        return not_run("predict")
    s = predict_stage.summary(fx.path)
    path = predict_report.heldout_figure(s, predict_stage.rows(fx.path),
                                         figs.out / predict_report.HELDOUT_FIGURE)
    return predict_report.section_html(s, figure_html=figs.file(
        path, "Held-out 90 % intervals of the peak plate force (bars, median line) and the "
              "measured peaks (black inside, red outside)."))


def _section_tables(fx: Facts, out_dir: Path) -> str:
    if not fx.tables:
        return (f'<p class="muted">No tidy tables beside this report (looked in '
                f"<code>{esc((out_dir / TABLES_DIR).resolve().as_posix())}</code>).</p>")
    items = "".join(f'<li><a href="{esc((TABLES_DIR / p.name).as_posix())}">{esc(p.name)}</a>'
                    f" ({esc(fmt(p.stat().st_size / 1024))} kB)</li>" for p in fx.tables)
    return ("<p>One tidy CSV per result (units in the column names), for a spreadsheet or "
            f"pandas:</p><ul class=\"files\">{items}</ul>")


def _section_provenance(fx: Facts) -> str:
    rows = []
    for k, v in fx.records.items():
        cfg = v.get("config")
        if isinstance(cfg, str) and cfg.strip().startswith("{"):
            cfg = json.loads(cfg)
        # spaces after the separators let the long config wrap between its items
        cfg_text = cfg if isinstance(cfg, str) else json.dumps(cfg, sort_keys=True,
                                                                separators=(", ", ": "))
        rows.append({"stage": k, "completed_utc": v.get("completed_utc"),
                     "version": v.get("version"),
                     "git_commit": str(v.get("git_commit") or "-")[:12],
                     "input_hash": str(v.get("input_hash"))[:16],
                     "config": Raw(details("show", f'<code class="cfg">{esc(cfg_text)}</code>')
                                   if cfg_text and cfg_text not in ("{}", "null") else "-")})
    return (f"<p>Report written by pipeline {esc(__version__)} (git "
            f"{esc(arc.git_commit() or 'unknown')}).</p>"
            + details("Ingest: command, versions, libraries", kv_table(fx.provenance))
            + details(f"Every stage's record ({len(rows)}): time, version, input hash, config",
                      table(rows, cls="prov")))


CSS = """*{box-sizing:border-box}
body{font:15px/1.45 system-ui,-apple-system,"Segoe UI",sans-serif;color:#222;margin:0}
main{max-width:1240px;margin:0 auto;padding:0 16px 48px}
h1{font-size:1.55em;margin:.7em 0 .1em}h2{font-size:1.3em;border-bottom:1px solid #ddd;
margin:1.6em 0 .5em;padding-bottom:.15em}h3{font-size:1.08em;margin:1.1em 0 .3em}
h4{margin:.9em 0 .3em}p{margin:.35em 0 .6em}.lead{color:#444;margin-top:0}
nav#contents{border:1px solid #ddd;border-radius:6px;padding:4px 12px;margin:.6em 0 .8em}
nav#contents h2{font-size:1em;border:0;margin:.2em 0;padding:0}
nav#contents ol{columns:4 13em;column-gap:2em;margin:.1em 0 .3em;padding-left:1.6em;
font-size:.92em}
.cards{display:grid;grid-template-columns:repeat(6,minmax(0,1fr));gap:10px 14px}
.card{grid-column:span 2}.card.half{grid-column:span 3}
@media (max-width:900px){.cards{grid-template-columns:minmax(0,1fr)}.card,.card.half{
grid-column:auto}}
.card{border:1px solid #ddd;border-radius:6px;padding:4px 12px 6px;min-width:0}
.card h3{margin:.35em 0 .3em}.card table{margin-bottom:.3em}.card p{margin:.3em 0}
.tiles{display:flex;flex-wrap:wrap;gap:6px;margin:.3em 0}
.tile{border:1px solid #e0e0e0;border-radius:4px;padding:1px 9px;text-align:center;
font-size:.85em;color:#555}.tile b{display:block;font-size:1.35em;color:#222}
.tile.good b{color:#1a7f37}.tile.bad b{color:#b42318}
.scroll{overflow-x:auto;max-width:100%}
table{border-collapse:collapse;margin:.3em 0 .9em;font-size:.86em}
td,th{border:1px solid #ccc;padding:2px 6px;text-align:left;vertical-align:top;
overflow-wrap:break-word}th{background:#f3f3f3;font-weight:600}
table.kv td,table.long td{overflow-wrap:anywhere;min-width:5em}
table.prov td{white-space:nowrap}table.prov td:last-child{white-space:normal;
overflow-wrap:anywhere;min-width:16em}
td.num{text-align:right;white-space:nowrap;font-variant-numeric:tabular-nums}
table.kv td:first-child{white-space:nowrap}table.kv td.num{text-align:left}
td>code{white-space:nowrap}
.row{display:flex;flex-wrap:wrap;gap:0 24px;align-items:flex-start}.row>div{min-width:0;
max-width:100%}.row>div:last-child{flex:1 1 420px}.row>div h3{margin-top:.3em}
figure{display:inline-block;vertical-align:top;max-width:100%;margin:.8em 16px 1.1em 0}
figure img{max-width:100%;height:auto;display:block}
figure.wide{display:block;margin-right:0}figure.wide img{max-width:none}
figcaption{font-size:.86em;color:#555;max-width:60em}.files{font-size:.95em}
.notrun{color:#a33}.notrun-s{color:#a33;font-size:.9em}.muted{color:#666}
.warn{color:#9a5b00}.warnbox{background:#fff6e5;border-left:4px solid #e0a030;
padding:3px 8px;margin:.3em 0;font-size:.92em;overflow-wrap:anywhere}
table.waterfall{width:100%}table.waterfall tbody th{white-space:nowrap}
table.waterfall td.bar{width:55%}
.bar span{display:block;height:.95em;background:#4a7fb5;border-radius:2px}
.bar span.noise{background:#9a9a9a}
pre{overflow-x:auto;font-size:.8em;background:#f7f7f7;padding:6px;max-width:100%}
details{margin:.4em 0}summary{cursor:pointer;font-weight:600;color:#245}
td details summary{font-weight:normal}code{font-size:.92em}
code.cfg{overflow-wrap:anywhere;display:block;max-width:60em}"""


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
    with arc.open_read(archive_path) as f:
        out.mkdir(parents=True, exist_ok=True)
        figs = Figures(out, config.dpi)
        fx = _gather(archive_path, f, floors_path, out)
        warns = _warnings(fx)
        builders: dict[str, Callable[[], str]] = {
            "summary": lambda: _section_summary(fx, warns),
            "warnings": lambda: _section_warnings(fx, warns),
            "status": lambda: _section_status(fx.records, floors_path),
            "session": lambda: _section_session(fx),
            "screen": lambda: _section_screen(fx, figs),
            "trials": lambda: _section_trials(fx, figs, config),
            "peaks": lambda: _section_peaks(fx, figs),
            "represent": lambda: _section_represent(fx, figs),
            "identify": lambda: _section_identify(fx, figs),
            "validate": lambda: _section_validate(fx, figs),
            "diagnose": lambda: _section_diagnose(fx, figs),
            "floors": lambda: _section_floors(fx, figs),
            "sensitivity": lambda: _section_sensitivity(fx, figs),
            "predict": lambda: _section_predict(fx, figs),
            "tables": lambda: _section_tables(fx, out),
            "provenance": lambda: _section_provenance(fx)}
        sections = {}
        with task("report", len(SECTIONS), unit="sections") as t:  # figures are drawn here
            for key, _ in SECTIONS:
                sections[key] = builders[key]()
                t.advance()
        name = fx.name
    titles = dict(SECTIONS)
    not_run_sections = [k for k, v in sections.items() if 'class="notrun"' in v]
    contents = "".join(f'<li><a href="#{k}">{esc(titles[k])}</a></li>' for k, _ in SECTIONS)
    body = "".join(f'<section id="{k}"><h2>{esc(titles[k])}</h2>{v}</section>'
                   for k, v in sections.items())
    page = (f"<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\">"
            '<meta name="viewport" content="width=device-width, initial-scale=1">'
            f"<title>Session {esc(name)}: impact pipeline report</title><style>{CSS}</style>"
            f"</head><body><main><h1>Session {esc(name)}: impact pipeline report</h1>"
            '<p class="lead">Drops of an infant dummy onto a force plate, analysed as in '
            "Shahabpoor &amp; Pavic (2017). Forces in N (compression positive), times in s or "
            "ms, lengths in m.</p>"
            f'<nav id="contents"><h2>Contents</h2><ol>{contents}</ol></nav>'
            + body + "</main></body></html>")
    arc.write_text_atomic(out / "index.html", page)
    return {"out": str(out), "index": str(out / "index.html"), "figures": figs.files,
            "sections": list(sections), "not_run": not_run_sections,
            "warnings": warns.counts()}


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
        ``out``, ``index``, ``figures`` (the embedded PNGs, relative to ``out``, in page
        order), ``sections``, ``not_run`` (sections whose stage has no results),
        ``warnings`` (count per kind: ingest, plate, peaks, bounds, excluded),
        ``skipped``, ``input_hash``.

    Raises
    ------
    ArchiveError
        If the archive is missing or invalid, or a stage's results cannot be read.
    """
    config = config or ReportConfig()
    out = Path(out)
    floors_path = Path(floors) if floors is not None else None
    with arc.open_read(archive_path) as f:
        ih = _input_hash(f, floors_path, config, out)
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


__all__ = ["run", "render", "summary", "inputs", "table1", "waterfall", "png_geometry",
           "STAGE", "SECTIONS"]

"""The HTML report (pipeline.reporting.html): renders what the archive holds, says what is
not run, reads like a report (contents, summary, labels, warnings, collapsed detail)."""

from __future__ import annotations

import base64
import json
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pipeline.errors import ArchiveError
from pipeline.io import archive as arc
from pipeline.reporting import html as report
from pipeline.reporting import labels, plotting, qc
from pipeline.stages import floors
from pipeline.stages._common import ArchiveView

from _floors_data import small_config
from _tiny_archive import DIAGNOSIS, make_archive

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def tiny_archive(path: Path, **kw) -> Path:
    """The tiny archive, with the ``model`` attribute the identify stage writes in each
    ``/identify/<model>`` (its summary reads it)."""
    p = make_archive(path, **kw)
    with arc.update(p) as f:
        for m in f.get("identify", {}):
            f["identify"][m].attrs["model"] = m
    return p


# --------------------------------------------------------------------------- page parsing
class _Page(HTMLParser):
    """Sections (by id) with their tables (header cells, rows of cell texts) and text."""

    def __init__(self) -> None:
        super().__init__()
        self.sections: dict[str, dict] = {}
        self.nav: list[str] = []
        self._sec: dict | None = None
        self._table: dict | None = None
        self._row: list[str] | None = None
        self._cell: list[str] | None = None
        self._in_nav = False
        self._stack: list[str] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "nav" and a.get("id") == "contents":
            self._in_nav = True
        elif tag == "a" and self._in_nav:
            self.nav.append(a["href"])
        elif tag == "section":
            self._sec = {"tables": [], "text": [], "details": 0}
            self.sections[a["id"]] = self._sec
        elif tag == "table" and self._sec is not None:
            self._table = {"head": [], "rows": [], "cls": a.get("class", ""),
                           "in_details": "details" in self._stack}
            self._sec["tables"].append(self._table)
        elif tag == "tr" and self._table is not None:
            self._row = []
        elif tag in ("td", "th") and self._row is not None:
            self._cell = []
        elif tag == "details" and self._sec is not None:
            self._sec["details"] += 1
        if tag not in ("img", "meta", "br", "input"):
            self._stack.append(tag)

    def handle_endtag(self, tag):
        if tag == "nav":
            self._in_nav = False
        elif tag in ("td", "th") and self._cell is not None and self._row is not None:
            self._row.append(" ".join("".join(self._cell).split()))
            if tag == "th" and self._table is not None and not self._table["rows"] and \
                    len(self._table["head"]) < 50 and self._in_head():
                self._table["head"].append(self._row[-1])
            self._cell = None
        elif tag == "tr" and self._row is not None and self._table is not None:
            if not self._in_head():
                self._table["rows"].append(self._row)
            self._row = None
        elif tag == "table":
            self._table = None
        elif tag == "section":
            self._sec = None
        if self._stack and tag in self._stack:
            while self._stack and self._stack.pop() != tag:
                pass

    def _in_head(self) -> bool:
        return "thead" in self._stack

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)
        if self._sec is not None:
            self._sec["text"].append(data)


def parse(page: str) -> _Page:
    p = _Page()
    p.feed(page)
    for s in p.sections.values():
        s["text"] = " ".join(" ".join(s["text"]).split())
    return p


def rows_with(section: dict, *heads: str) -> list[list[str]]:
    """The body rows of the first table whose headers begin with ``heads``."""
    for t in section["tables"]:
        if tuple(t["head"][:len(heads)]) == heads:
            return t["rows"]
    raise AssertionError(f"no table headed {heads}: {[t['head'] for t in section['tables']]}")


def rows_of(section: dict, head_startswith: str) -> list[list[str]]:
    """The body rows of the first table whose first header starts with the given text."""
    for t in section["tables"]:
        if t["head"] and t["head"][0].startswith(head_startswith):
            return t["rows"]
    raise AssertionError(f"no table headed {head_startswith!r}: "
                         f"{[t['head'][:2] for t in section['tables']]}")


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def full(tmp_path_factory):
    """The tiny archive (every stage but validate) and a small floors study, reported."""
    tmp = tmp_path_factory.mktemp("full")
    p = tiny_archive(tmp / "a.h5")
    study = tmp / "floors.h5"
    floors.run(study, config=small_config())
    res = report.run(p, out=tmp / "rep", floors=study)
    return p, study, res, (tmp / "rep" / "index.html").read_text()


# --------------------------------------------------------------------------- tests
def test_ingest_and_screen_only_renders_and_lists_missing_sections(tmp_path):
    p = tiny_archive(tmp_path / "a.h5", stages=("screen",))
    res = report.run(p, out=tmp_path / "rep")
    assert set(res["not_run"]) == {"peaks", "represent", "identify", "validate", "diagnose",
                                   "predict", "sensitivity", "floors"}
    page = parse((tmp_path / "rep" / "index.html").read_text())
    assert list(page.sections) == [k for k, _ in report.SECTIONS]
    for key in res["not_run"]:
        assert "not run" in page.sections[key]["text"], key
    for key in ("summary", "warnings", "status", "session", "screen", "trials", "provenance"):
        assert "not run: the" not in page.sections[key]["text"], key
    status = {r[0]: r[1] for r in rows_of(page.sections["status"], "stage")}
    assert status == {"ingest": "done", "screen": "done", "peaks": "not run",
                      "represent": "not run", "identify": "not run", "validate": "not run",
                      "diagnose": "not run", "predict": "not run",
                      "sensitivity": "not run", "floors": "not run"}
    # screening counts add up: 3 screened (2 accepted, 1 rejected), the failed trial listed
    screen = page.sections["screen"]
    assert ["all", "2", "1", "0"] in rows_of(screen, "test")
    assert "T02_03" in screen["text"] and "not a C3D file" in screen["text"]
    assert "angle 7.2 deg > 5 deg" in page.sections["trials"]["text"]
    assert res["figures"] == ["screen_angles.png", "qc_force_curves.png"]


def test_contents_list_links_every_section_once_in_page_order(full):
    *_, page_html = full
    page = parse(page_html)
    ids = [k for k, _ in report.SECTIONS]
    assert page.nav == [f"#{k}" for k in ids]
    assert list(page.sections) == ids
    assert all(page_html.count(f'id="{k}"') == 1 for k in ids)


def test_figures_are_embedded_pngs_written_beside_the_page_with_their_svg(full):
    p, _, res, page = full
    out = Path(res["out"])
    assert {"screen_angles.png", "qc_force_curves.png", "fig1_impact_phases.png",
            "fig2_envelopes.png", "fig5.png", "fig6.png",
            "diagnose_linear_curves.png", "diagnose_linear_residual_map.png",
            "diagnose_linear_ranking.png", "floors/fig9.png"} <= set(res["figures"])
    embedded = re.findall(r'src="data:image/png;base64,([^"]+)"', page)
    assert len(embedded) == len(res["figures"])
    for b64, name in zip(embedded, res["figures"]):
        data = base64.b64decode(b64)
        assert data.startswith(PNG_MAGIC)
        assert (out / name).read_bytes() == data
        assert f'href="{name}"' in page  # the caption links the file
        svg = plotting.vector_path(out / name)
        assert svg.exists() and f'href="{svg.relative_to(out).as_posix()}"' in page
    assert set(res["not_run"]) == {"validate", "predict", "sensitivity"}


def test_the_summary_shows_counts_table1_parameters_verdict_waterfall_and_floors(full):
    p, study, res, page_html = full
    summary = parse(page_html).sections["summary"]
    text = summary["text"]
    assert "tiny" in text
    for n, what in ((4, "manifest rows"), (3, "read"), (1, "failed"), (2, "accepted"),
                    (1, "rejected"), (0, "cannot judge")):
        assert f"{n} {what}" in text, what
    t1 = rows_of(summary, "test")
    assert t1 == [["T01", "0.3", "1", "151.0", "242.3"], ["T02", "0.5", "1", "151.0", "321.4"]]
    params = rows_of(summary, "parameter")
    assert ["child mass (kg)", "0.21", "0.21", "-"] in params
    # the waterfall: baseline gap, after each named effect, the noise floor; bars to scale
    wf = rows_of(summary, "model")
    assert [r[0] for r in wf] == ["linear baseline", "+ plate_parameters", "noise floor"]
    assert [r[2] for r in wf] == ["6 N", "1.2 N", "0.2 N"]
    assert [r[3] for r in wf] == ["30 × noise", "6 × noise", "1 × noise"]
    bars = [float(x) for x in re.findall(r'<td class="bar"><span class="[a-z]*" '
                                         r'style="width:([0-9.]+)%"', page_html)]
    assert_allclose(bars[:3], [100.0, 100 * 1.2 / 6, 100 * 0.2 / 6], atol=0.06)
    ipe = floors.summary(study)["ipe_max_pct"]
    assert f"up to {report.fmt(ipe)} % over the six sweeps" in text
    assert "plate_parameters" in text and "remaining gap 1.2 N" in text


def test_table_headers_are_labels_with_units_never_code_names(full):
    *_, page_html = full
    page = parse(page_html)
    heads = [h for s in page.sections.values() for t in s["tables"] for h in t["head"]]
    assert len(heads) > 40
    assert [h for h in heads if labels.is_code_name(h)] == []
    assert "F_max_poly_mean_N" not in page_html
    assert "F_max, polynomial, mean ± sd (N)" in heads
    assert "held-out gap before (N)" in heads and "IPE max (%)" in heads


def test_labels_map_code_names_and_derive_the_rest_from_unit_suffixes():
    assert labels.label("F_max_poly_mean_N") == "F_max, polynomial, mean (N)"
    assert labels.label("angle_deg") == "impact angle (deg)"
    assert labels.label("gap_after_N") == "gap after (N)"  # not listed: from its suffix
    assert labels.label("speed_m_s") == "speed (m/s)"
    assert labels.label("share_pct") == "share (%)"
    assert labels.label("plain_words") == "plain words"
    assert labels.label("already a label (N)") == "already a label (N)"
    assert labels.label("n") == "n"
    assert labels.is_code_name("F_max_poly_mean_N") and not labels.is_code_name("F_max (N)")


def test_per_trial_detail_is_collapsed_under_a_force_grid_of_the_accepted_trials(full):
    p, _, res, page_html = full
    trials = parse(page_html).sections["trials"]
    table = next(t for t in trials["tables"])
    assert table["in_details"]  # collapsed
    assert [r[0] for r in table["rows"]] == ["T01_01", "T02_01", "T02_02", "T02_03"]
    assert "<details open" not in page_html
    i = res["figures"].index("qc_force_curves.png")
    assert "qc_force_curves.png" in res["figures"][i]


def test_the_force_grid_draws_every_trial_as_the_view_windows_it(tmp_path):
    p = tiny_archive(tmp_path / "a.h5")
    with arc.update(p) as f:
        f["trials"]["T02_01"]["peaks"].attrs["F_max_pulse_trusted"] = False
    with arc.open_read(p) as f:
        view = ArchiveView(f)
        ids = view.accepted()
        fig = qc.force_grid(view, ids, columns=1)
        assert list(fig.qc_cells) == ids == ["T01_01", "T02_01"]
        offsets = []
        for tid in ids:
            line, (ox, oy) = fig.qc_cells[tid]
            w = view.window(tid, start_s=qc.WINDOW_S[0], stop_s=qc.WINDOW_S[1])
            assert_allclose(line.get_xdata() - ox, w.t * 1e3, rtol=0, atol=1e-9)
            assert_allclose(line.get_ydata() - oy, w.force, rtol=0, atol=1e-9)  # not re-tared
            offsets.append((ox, oy))
        assert offsets[0][0] == offsets[1][0] and offsets[1][1] < offsets[0][1]  # one column
        names = {t.get_text(): t.get_color() for t in fig.axes[0].texts}
        assert names["T01_01"] == "0.2" and names["T02_01  (!)"] == "tab:red"  # not trusted
        plotting.pyplot().close(fig)
        with pytest.raises(ValueError, match="at least one trial"):
            qc.force_grid(view, [])
        with pytest.raises(ValueError, match="columns must be >= 1"):
            qc.force_grid(view, ids, columns=0)


def test_the_report_plots_the_tare_every_consumer_uses(tmp_path, monkeypatch):
    p = tiny_archive(tmp_path / "a.h5")
    seen = []
    window = ArchiveView.window

    def spy(self, tid, **kw):
        w = window(self, tid, **kw)
        seen.append((tid, w.tare.level))
        return w

    monkeypatch.setattr(ArchiveView, "window", spy)
    report.run(p, out=tmp_path / "rep")
    with arc.open_read(p) as f:
        view = ArchiveView(f)
        assert {t for t, _ in seen} >= set(view.accepted())  # the grid read them all
        assert all(level == view.tare(tid).level for tid, level in seen)


def test_warnings_that_matter_are_shown_with_the_trials_they_concern(tmp_path):
    p = tiny_archive(tmp_path / "a.h5")
    summ = {"stage": "ingest", "rows": 4, "read": 3, "failed": 1, "failures": [
        {"trial": "T02_03", "row": 5, "code": "implausible_vertical",
         "reason": "file bad.c3d: the vertical carries no load"}],
        "warnings": [{"trial": "T01_01", "warning": "units assumed N"},
                     {"trial": "T02_01", "warning": "units assumed N"},
                     {"trial": "T02_02", "warning": "plate 2 of the file is unreadable"}]}
    doc = json.loads(json.dumps(DIAGNOSIS))
    doc["excluded_trials"] = [{"trial_id": "T02_01", "reason": "window holds a NaN"}]
    doc["warnings"] = ["[diagnose] joint_tests: T04 has no usable represented trial in this "
                       "session; identified without it"]
    with arc.update(p) as f:
        arc.write_stage_record(f, "ingest", config={}, input_hash="h-ingest",
                               extra={"summary_json": arc.dumps(summ)})
        g = f["trials"]["T02_01"]["peaks"]
        g.attrs["F_max_poly_trusted"] = False
        g.attrs["warnings__json"] = json.dumps(["poly: 151 N is 9 sigma above the samples"])
        arc.write_dict(f["identify"]["linear"], {"at_bounds": ["damping"]})
        f["diagnose"]["linear"].attrs["summary__json"] = arc.dumps(doc)
    res = report.run(p, out=tmp_path / "rep")
    page = parse((tmp_path / "rep" / "index.html").read_text())
    w = page.sections["warnings"]
    groups = [t["rows"] for t in w["tables"] if t["head"][:1] == ["warning"]]
    assert groups[0] == [["units assumed N", "2", "T01_01, T02_01"]]  # ingest, grouped
    assert sorted(r[0] for r in groups[1]) == [  # plate errors: a warning and a failure
        "implausible_vertical: file bad.c3d: the vertical carries no load",
        "plate 2 of the file is unreadable"]
    assert rows_with(w, "trial", "warning") == [
        ["T02_01", "poly: 151 N is 9 sigma above the samples"]]
    assert any(r[0] == "linear" and "damping" in r[1] for r in rows_with(w, "model"))
    left = {r[0]: r for r in rows_with(w, "trial", "test", "stage", "reason")}
    assert left["T02_03"][2] == "ingest" and left["T02_02"][2] == "screen (rejected)"
    assert left["T02_01"][2] == "diagnose (linear)" and "NaN" in left["T02_01"][3]
    assert rows_with(w, "stage", "warning") == [["diagnose (linear)", doc["warnings"][0]]]
    assert res["warnings"] == {"ingest": 1 + 1, "plate": 2, "peaks": 1, "bounds": 1,
                               "analysis": 1, "excluded": 3}
    # the summary says how many and links them; the untrusted estimate left Table 1
    s = page.sections["summary"]["text"]
    assert "7 warnings" in s
    assert ["T02", "0.5", "0 (+1 not trusted)", "-", "321.4"] in rows_of(
        page.sections["summary"], "test")


def test_table1_matches_the_stored_peaks_and_leaves_untrusted_estimates_out(tmp_path):
    from pipeline.stages import peaks

    p = tiny_archive(tmp_path / "a.h5")
    with arc.open_read(p) as f:
        stored = arc.read_dict(f["trials"]["T02_01"]["peaks"])["F_max_poly"]
    t1 = {r["test"]: r for r in report.table1(peaks.summary(p))}
    assert t1["T01"]["n"] == 1 and t1["T02"]["n"] == 1  # T02_02 has no peaks (rejected)
    assert_allclose(t1["T02"]["F_max_poly_mean_N"], stored, rtol=1e-12)
    assert t1["T02"]["F_max_poly_std_N"] is None  # one trial: no spread claimed
    assert t1["T02"]["paper_F_max_N"] == 321.4
    assert_allclose(t1["T02"]["diff_paper_pct"], 100 * (stored - 321.4) / 321.4, rtol=1e-12)
    with arc.update(p) as f:
        f["trials"]["T02_01"]["peaks"].attrs["F_max_poly_trusted"] = False
    t1 = {r["test"]: r for r in report.table1(peaks.summary(p))}
    assert t1["T02"]["n"] == 0 and t1["T02"]["n_untrusted"] == 1
    assert t1["T02"]["F_max_poly_mean_N"] is None and t1["T02"]["diff_paper_pct"] is None


def test_wide_figures_scroll_in_their_own_box_and_others_show_at_their_drawn_size():
    plt = plotting.pyplot()
    fig, _ = plt.subplots(figsize=(6, 2))
    small = plotting.png_bytes(fig, dpi=150)
    w, h, dpi = report.png_geometry(small)
    assert_allclose(dpi, 150, atol=0.1)  # the PNG's pHYs chunk
    html = report.Figures.embed(small, "small")
    assert f'width="{round(w * 96 / dpi)}"' in html and 'class="wide"' not in html
    fig, _ = plt.subplots(figsize=(22, 2))
    html = report.Figures.embed(plotting.png_bytes(fig, dpi=150), "wide")
    assert '<figure class="wide"><div class="scroll">' in html and "scroll sideways" in html
    with pytest.raises(ValueError, match="not a PNG"):
        report.png_geometry(b"GIF89a" + b"\0" * 30)


def test_tables_beside_the_report_are_linked_and_rerender_it(tmp_path):
    p = tiny_archive(tmp_path / "a.h5", stages=("screen",))
    out = tmp_path / "out" / "report"
    report.run(p, out=out)
    assert "No tidy tables" in (out / "index.html").read_text()
    (tmp_path / "out" / "tables").mkdir()
    (tmp_path / "out" / "tables" / "trials.csv").write_text("trial,angle_deg\nT01_01,1.0\n")
    again = report.run(p, out=out)
    assert again["skipped"] is False  # a new table changes the page
    assert 'href="../tables/trials.csv"' in (out / "index.html").read_text()


def test_a_stage_that_ran_but_left_unreadable_results_raises_not_hidden(tmp_path):
    p = tiny_archive(tmp_path / "a.h5")
    with arc.update(p) as f:
        del f["tests"]["T01"]["represent"]["traces"]
    with pytest.raises(KeyError, match="traces"):
        report.run(p, out=tmp_path / "rep")
    with arc.update(p) as f:  # a stage that has no record is "not run", not an error
        del f["stages"]["represent"]
    res = report.run(p, out=tmp_path / "rep")
    assert "represent" in res["not_run"]


def test_rerun_is_skipped_when_unchanged_and_redone_after_a_change(tmp_path):
    p = tiny_archive(tmp_path / "a.h5", stages=("screen",))
    out = tmp_path / "rep"
    assert report.run(p, out=out)["skipped"] is False
    mtime = (out / "index.html").stat().st_mtime_ns
    assert report.run(p, out=out)["skipped"] is True
    assert (out / "index.html").stat().st_mtime_ns == mtime
    with arc.update(p) as f:
        f["trials"]["T01_01"]["screen"].attrs["verdict"] = "rejected"
    again = report.run(p, out=out)
    assert again["skipped"] is False
    page = parse((out / "index.html").read_text())
    assert ["all", "1", "2", "0"] in rows_of(page.sections["screen"], "test")


def test_missing_archive_is_a_clear_error(tmp_path):
    with pytest.raises(ArchiveError, match="archive not found"):
        report.run(tmp_path / "none.h5", out=tmp_path / "rep")
    assert not (tmp_path / "rep" / "index.html").exists()


def test_validation_summary_becomes_one_row_per_test_and_model():
    s = {"per_test": {"T01": {"trial": "T01_07", "measured_peak_poly_n": 381.7, "models": {
        "bilinear": {"peak_err_pct": 2.7, "nrmse": 0.18},
        "linear": {"peak_err_pct": -27.5, "nrmse": 0.19, "coupling_diff_pct": {"x": 1.0}}}}},
        "dt": 1e-5}
    page = parse("<section id='v'>" + report.validation_tables(s) + "</section>")
    sec = page.sections["v"]
    assert sec["tables"][0]["head"] == ["test", "trial", "model", "measured peak, polynomial (N)",
                                        "peak error (%)", "NRMSE (-)"]
    assert rows_of(sec, "test") == [["T01", "T01_07", "linear", "381.7", "-27.5", "0.19"],
                                    ["T01", "T01_07", "bilinear", "381.7", "2.7", "0.18"]]
    assert "coupling" not in " ".join(sec["tables"][0]["head"])  # nested detail left out
    assert ["dt", "1.000e-05"] in rows_of(sec, "item")
    assert sec["tables"][1]["in_details"]

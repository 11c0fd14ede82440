"""The HTML report (pipeline.reporting.html): renders what the archive holds, says what is not run."""

from __future__ import annotations

import base64
import re

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pipeline.errors import ArchiveError
from pipeline.io import archive as arc
from pipeline.reporting import html as report

from _tiny_archive import make_archive

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _sections(page: str) -> dict[str, str]:
    parts = re.split(r"<h2>", page)[1:]
    return {p.split("</h2>")[0]: p for p in parts}


def test_ingest_and_screen_only_renders_and_lists_missing_sections(tmp_path):
    p = make_archive(tmp_path / "a.h5", stages=("screen",))
    res = report.run(p, out=tmp_path / "rep")
    assert set(res["not_run"]) == {"peaks", "represent", "identify", "validate", "diagnose",
                                   "floors"}
    page = (tmp_path / "rep" / "index.html").read_text()
    secs = _sections(page)
    for title, sec in secs.items():
        done = title.startswith(("Session", "Pipeline status", "Screening", "Provenance"))
        assert ('class="notrun"' in sec) != done, title
    # the stage status table names each missing stage as not run
    status = secs["Pipeline status"]
    for st in ("peaks", "represent", "identify", "validate", "diagnose", "floors"):
        assert re.search(rf"<td>{st}</td><td>not run</td>", status), st
    assert "<td>screen</td><td>done</td>" in status
    # screening counts add up: 3 screened (2 accepted, 1 rejected), the failed trial listed
    screen = secs["Screening"]
    assert "<td>all</td><td>2</td><td>1</td><td>0</td>" in screen
    assert "T02_03" in screen and "not a C3D file" in screen
    assert "angle 7.2 deg &gt; 5 deg" in screen
    assert res["figures"] == ["screen_angles.png"]


def test_figures_are_embedded_pngs_and_written_beside_the_page(tmp_path):
    p = make_archive(tmp_path / "a.h5")
    res = report.run(p, out=tmp_path / "rep")
    assert {"fig1_impact_phases.png", "fig2_envelopes.png", "fig5.png", "fig6.png",
            "diagnose_linear_curves.png", "diagnose_linear_residual_map.png",
            "diagnose_linear_ranking.png"} <= set(res["figures"])
    page = (tmp_path / "rep" / "index.html").read_text()
    embedded = re.findall(r'src="data:image/png;base64,([^"]+)"', page)
    assert len(embedded) == len(res["figures"])
    for b64, name in zip(embedded, res["figures"]):
        data = base64.b64decode(b64)
        assert data.startswith(PNG_MAGIC)
        assert (tmp_path / "rep" / name).read_bytes() == data
    assert "no named effect" not in page and "plate_parameters" in page  # diagnosis verdict
    assert set(res["not_run"]) == {"validate", "floors"}
    assert "diagnosis against the linear baseline" in page  # the verdict table


def test_a_stage_that_ran_but_left_unreadable_results_raises_not_hidden(tmp_path):
    p = make_archive(tmp_path / "a.h5")
    with arc.update(p) as f:
        del f["tests"]["T01"]["represent"]["traces"]
    with pytest.raises(KeyError, match="traces"):
        report.run(p, out=tmp_path / "rep")
    with arc.update(p) as f:  # a stage that has no record is "not run", not an error
        del f["stages"]["represent"]
    res = report.run(p, out=tmp_path / "rep")
    assert "represent" in res["not_run"]


def test_the_preview_plots_the_tare_every_consumer_uses(tmp_path, monkeypatch):
    from pipeline.stages._common import ArchiveView

    p = make_archive(tmp_path / "a.h5")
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
        assert seen and all(level == view.tare(tid).level for tid, level in seen)


def test_table1_matches_the_stored_peaks(tmp_path):
    p = make_archive(tmp_path / "a.h5")
    with arc.open_read(p) as f:
        rows = report._trial_rows(f)
        stored = {tid: arc.read_dict(f["trials"][tid]["peaks"])["F_max_poly"]
                  for tid in arc.trial_ids(f) if "peaks" in f["trials"][tid]}
    t1 = {r["test"]: r for r in report.table1(rows)}
    assert t1["T01"]["n"] == 1 and t1["T02"]["n"] == 1  # T02_02 has no peaks (rejected)
    assert_allclose(t1["T02"]["F_max_poly_mean_N"], stored["T02_01"], rtol=1e-12)
    assert np.isnan(t1["T02"]["F_max_poly_std_N"])  # one trial: no spread claimed


def test_rerun_is_skipped_when_unchanged_and_redone_after_a_change(tmp_path):
    p = make_archive(tmp_path / "a.h5", stages=("screen",))
    out = tmp_path / "rep"
    assert report.run(p, out=out)["skipped"] is False
    mtime = (out / "index.html").stat().st_mtime_ns
    assert report.run(p, out=out)["skipped"] is True
    assert (out / "index.html").stat().st_mtime_ns == mtime
    with arc.update(p) as f:
        f["trials"]["T01_01"]["screen"].attrs["verdict"] = "rejected"
    again = report.run(p, out=out)
    assert again["skipped"] is False
    assert "<td>all</td><td>1</td><td>2</td><td>0</td>" in (out / "index.html").read_text()


def test_missing_archive_is_a_clear_error(tmp_path):
    with pytest.raises(ArchiveError, match="archive not found"):
        report.run(tmp_path / "none.h5", out=tmp_path / "rep")
    assert not (tmp_path / "rep" / "index.html").exists()


def test_validation_summary_becomes_one_row_per_test_and_model():
    s = {"per_test": {"T01": {"trial": "T01_07", "measured_peak_poly_n": 381.7, "models": {
        "linear": {"peak_err_pct": -27.5, "nrmse": 0.19, "coupling_diff_pct": {"x": 1.0}},
        "bilinear": {"peak_err_pct": 2.7, "nrmse": 0.18}}}}, "dt": 1e-5}
    page = report.validation_tables(s)
    assert "<td>T01</td><td>T01_07</td><td>linear</td><td>381.7</td><td>-27.5</td>" \
           "<td>0.19</td></tr>" in page
    assert "<td>T01</td><td>T01_07</td><td>bilinear</td><td>381.7</td><td>2.7</td>" in page
    assert "coupling_diff_pct" not in page  # nested detail left out of the row
    assert "<td>dt</td><td>1e-05</td>" in page

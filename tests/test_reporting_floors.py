"""Tests of the floors figures and notes (pipeline.reporting.floors), from a stored study."""

from __future__ import annotations

import pytest

from pipeline.errors import ArchiveError
from pipeline.model import floors as model
from pipeline.model.free_mass import free_mass_estimate_pct
from pipeline.reporting import floors as reporting
from pipeline.stages import floors

from _floors_data import small_config

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A small stored study with one evidence rerun and the released-floor check."""
    path = tmp_path_factory.mktemp("floors") / "floors.h5"
    cfg = small_config(evidence=True, evidence_couplings=["staggered"], evidence_dt=[2e-5])
    floors.run(path, config=cfg)
    return path


def test_write_figures_writes_every_named_png(study, tmp_path):
    import xml.etree.ElementTree as ET
    from pathlib import Path

    from PIL import Image

    paths = reporting.write_figures(floors.read_results(study), tmp_path / "figs")
    assert [p.rsplit("/", 1)[-1] for p in paths] == reporting.figure_names()
    for p in paths:
        with open(p, "rb") as fh:
            assert fh.read(8) == PNG
        with Image.open(p) as im:  # issue 13: 150 dpi or more, an SVG beside each PNG
            assert min(im.info["dpi"]) >= 149.5
        assert ET.parse(Path(p).with_suffix(".svg")).getroot().tag.endswith("svg")


def test_fig9_labels_every_panel_with_units_and_nothing_is_cut(study, tmp_path, monkeypatch):
    from PIL import Image

    from pipeline.reporting import plotting

    seen = []
    real = plotting.save

    def save(fig, path, /, **kw):
        fig.set_dpi(plotting.resolution(kw.get("dpi")))  # text extents depend on the dpi
        fig.canvas.draw()  # a constrained layout is laid out when drawn
        seen.append((fig, path, fig.get_tightbbox(fig.canvas.get_renderer())))
        return real(fig, path, **kw)

    monkeypatch.setattr(plotting, "save", save)
    reporting.write_figures(floors.read_results(study), tmp_path / "figs")
    fig9 = seen[0][0]
    panels = [ax for ax in fig9.axes if ax.get_visible()]
    assert len(panels) == 6
    for ax, name in zip(panels, model.SWEEP_NAMES):
        assert ax.get_xlabel() == "human natural frequency f_h (Hz)"
        assert ax.get_ylabel() == "impact peak error, IPE (%)"
        assert ax.get_title().startswith(f"({model.PANELS[name]}) ")
        assert any(t.get_text().endswith((" %", " kg", " Hz")) for t in
                   ax.get_legend().get_texts())  # the swept values carry their units
    for fig, path, bbox in seen[1:]:  # the maps: human mass x frequency, IPE colour bar
        axes = [ax for ax in fig.axes if ax.get_visible()]
        assert "human mass m_h (kg)" in [ax.get_ylabel() for ax in axes]
        assert "human natural frequency f_h (Hz)" in [ax.get_xlabel() for ax in axes]
        assert "impact peak error, IPE (%)" in [ax.get_ylabel() for ax in axes]
    for fig, path, bbox in seen:  # the saved image is the whole tight box: nothing cut
        with Image.open(path) as im:
            w, h = im.size
            dpi = im.info["dpi"][0]
        assert abs(w - (bbox.width + 0.2) * dpi) <= 3 and abs(h - (bbox.height + 0.2) * dpi) <= 3


def test_figures_default_folder_and_reuse(study):
    paths = reporting.figures(study)
    assert paths[0] == str(study.parent / "floors_figures" / "fig9.png")
    before = [(study.parent / "floors_figures" / n).stat().st_mtime_ns
              for n in reporting.figure_names()]
    assert reporting.figures(study, reuse=True) == paths
    after = [(study.parent / "floors_figures" / n).stat().st_mtime_ns
             for n in reporting.figure_names()]
    assert after == before  # reused, not redrawn


def test_report_carries_the_stored_numbers(study, tmp_path):
    s = floors.summary(study)
    md = reporting.write_report(study, tmp_path / "repro.md")
    assert (tmp_path / "repro.md").read_text() == md
    assert "| §5: up to 37 %, raised floor mass 100-1000 kg | 37 % | " \
           f"{s['sweeps']['raised_mass']['ipe_max_pct']:.1f} %" in md
    assert "staggered, dt = 2e-05 s" in md
    for section in ("## Evidence 1", "## Evidence 2", "## Evidence 3",
                    "## Where the numbers differ, and why"):
        assert section in md
    # Evidence 2: the closed form of the heaviest human on the lightest raised floor
    assert f"| {free_mass_estimate_pct(100.0, 100.0):.1f} |" in md


def test_report_of_an_archive_without_floors(tmp_path):
    import h5py

    p = tmp_path / "x.h5"
    with h5py.File(p, "w"):
        pass
    with pytest.raises(ArchiveError, match=r"x\.h5: archive has no /floors group"):
        reporting.write_report(p, tmp_path / "r.md")
    with pytest.raises(ArchiveError, match=r"x\.h5: archive has no /floors group"):
        reporting.figures(p)


def test_text_and_case_text(study):
    s = dict(floors.summary(study), status="ran", figures=["a.png"])
    t = reporting.text(s)
    assert t.startswith(f"floors: ran (monolithic, dt = 2e-05 s, {s['n_cases']} cases")
    assert "(d) raised_mass" in t and "figure: a.png" in t
    r = model.case(human_mass_kg=60, human_freq_hz=10, human_zeta=0.1, floor_mass_kg=500,
                   floor_freq_hz=20, floor_zeta=0.01)
    t = reporting.case_text(r)
    assert t.startswith("human 60 kg, 10 Hz, zeta 0.1; floor 500 kg, 20 Hz, zeta 0.01")
    assert f"IPE {r['ipe_pct']:.2f} %" in t


def test_report_copies_the_steps_figures_byte_for_byte_and_draws_when_they_are_stale(
        study, tmp_path, monkeypatch):
    import os
    import shutil

    arch = tmp_path / "floors.h5"
    shutil.copy(study, arch)
    drawn = reporting.write_figures(floors.read_results(arch), tmp_path / reporting.FIGURES_DIR)
    real = reporting.write_figures
    calls = []

    def counting(results, out_dir, /):
        calls.append(out_dir)
        return real(results, out_dir)

    monkeypatch.setattr(reporting, "write_figures", counting)
    got = reporting.copy_or_write_figures(arch, floors.read_results(arch), tmp_path / "rep")
    assert calls == []  # the step's figures are current: copied, not drawn
    assert [p.rsplit("/", 1)[-1] for p in got] == reporting.figure_names()
    for src, dst in zip(drawn, got):
        for a, b in [(src, dst), (src[:-4] + ".svg", dst[:-4] + ".svg")]:
            with open(a, "rb") as fa, open(b, "rb") as fb:
                assert fa.read() == fb.read()
    # a study written after its figures (here: one figure set back in time) is drawn again
    old = os.stat(arch).st_mtime - 10
    os.utime(drawn[0], (old, old))
    reporting.copy_or_write_figures(arch, floors.read_results(arch), tmp_path / "rep2")
    assert calls == [tmp_path / "rep2"]

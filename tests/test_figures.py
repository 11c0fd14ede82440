"""The paper's figures (pipeline.reporting.figures, .validate, .plotting): what they show.

Figures are checked for content, not only for files: the artists and labels each figure
must carry, and that they carry the archive's numbers (the points A-D, the fitted span of
the polynomial, the model at the plate's own sample instants, the measured mean ± sd, the
difference in %, the screen's accept limit). Figs. 1, 2 and the screening figure are drawn
from drops of the exact 2-DOF solution (``tests/trial_factory.py``) run through screen,
peaks and represent; Figs. 5-8 from a ``/validate`` group built here with known values in
the layout the validate stage writes (the stage itself is tested in tests/test_validate.py).
"""

from __future__ import annotations

import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import h5py
import numpy as np
import pytest
from numpy.testing import assert_allclose
from PIL import Image

from pipeline.config import PeaksConfig, RepresentConfig, ScreenConfig
from pipeline.io import archive as arc
from pipeline.reporting import figures, plotting
from pipeline.reporting import validate as rv
from pipeline.stages import peaks, represent, screen
from pipeline.stages._common import ArchiveView

from _tiny_archive import make_archive as make_tiny
from trial_factory import make_trial, write_archive

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def png_dpi(path: Path) -> tuple[float, float]:
    """The resolution a PNG records (its pHYs chunk), dpi."""
    with Image.open(path) as im:
        return tuple(float(x) for x in im.info["dpi"])


def assert_png_and_svg(png: Path) -> ET.Element:
    """``png`` is a PNG of >= 150 dpi with a parseable SVG beside it; returns the SVG root."""
    png = Path(png)
    assert png.read_bytes()[:8] == PNG_MAGIC
    assert min(png_dpi(png)) >= 149.5, png_dpi(png)  # pHYs stores dots per metre (rounded)
    svg = png.with_suffix(".svg")
    assert svg.exists(), svg
    root = ET.parse(svg).getroot()
    assert root.tag.endswith("svg")
    return root


def legend_texts(ax) -> list[str]:
    leg = ax.get_legend()
    return [t.get_text() for t in leg.get_texts()] if leg is not None else []


def by_gid(ax, gid: str):
    found = [a for a in ax.get_children() + list(ax.lines) if a.get_gid() == gid]
    return found[0] if found else None


# =========================================================================== archives
@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """Seven drops: T02 x3 and T04 x2 accepted, one tilted (8 deg), one limb strike."""
    trials = []
    for i in range(5):
        test, h = ("T02", 0.5) if i < 3 else ("T04", 0.9)
        trials.append(make_trial(f"{test}_{i:02d}", seed=60 + i, height=h, test=test)[0])
    trials.append(make_trial("T02_05", seed=70, height=0.5, test="T02", tilt_deg=8.0)[0])
    trials.append(make_trial("T04_06", seed=71, height=0.9, test="T04", limb="LFIN")[0])
    path = tmp_path_factory.mktemp("figures") / "a.h5"
    write_archive(path, trials)
    screen.run(path, config=ScreenConfig())
    peaks.run(path, config=PeaksConfig(bootstrap_n=8))
    represent.run(path, config=RepresentConfig())
    return path


@pytest.fixture()
def session_copy(session, tmp_path):
    dst = tmp_path / "a.h5"
    shutil.copyfile(session, dst)
    return dst


@pytest.fixture()
def captured(monkeypatch):
    """Every figure given to plotting.save: (figure, path, its tight box in inches, taken
    before the save), then saved as usual."""
    seen: list[tuple[object, Path, object]] = []
    real = plotting.save

    def save(fig, path, /, **kw):
        dpi = fig.dpi
        fig.set_dpi(plotting.resolution(kw.get("dpi")))  # text extents depend on the dpi
        fig.canvas.draw()  # a constrained layout is laid out when drawn
        seen.append((fig, Path(path), fig.get_tightbbox(fig.canvas.get_renderer())))
        fig.set_dpi(dpi)
        return real(fig, path, **kw)

    monkeypatch.setattr(plotting, "save", save)
    return seen


# =========================================================================== plotting.save
def test_save_writes_png_at_150_dpi_or_more_and_an_svg_beside_it(tmp_path):
    plt = plotting.pyplot()
    before = set(plt.get_fignums())  # figures other tests of this worker left open
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    ax.set_xlabel("time (ms)")
    p = plotting.save(fig, tmp_path / "x.png", dpi=90)  # an old [report] dpi = 90
    assert p == tmp_path / "x.png"
    root = assert_png_and_svg(p)
    assert_allclose(png_dpi(p), (150, 150), atol=0.5)
    # text stays text in the SVG (searchable, editable)
    assert "time (ms)" in "".join(root.itertext())
    assert not list(tmp_path.glob(".tmp-*"))  # atomic: no temporaries left
    assert set(plt.get_fignums()) == before  # closed
    fig, _ = plt.subplots()
    p2 = plotting.save(fig, tmp_path / "y.png", dpi=300)
    assert_allclose(png_dpi(p2), (300, 300), atol=0.5)
    fig, _ = plt.subplots()
    with pytest.raises(ValueError, match=r"figure path must end in \.png .*z\.svg"):
        plotting.save(fig, tmp_path / "z.svg")
    assert not (tmp_path / "z.svg").exists()



@pytest.mark.parametrize("layout", ["constrained", "tight_once", None])
def test_save_lays_out_once_and_draws_what_a_tight_savefig_draws(tmp_path, monkeypatch,
                                                                  layout):
    # save lays the figure out once (at the PNG's dpi) and writes both files with that
    # layout and its tight box: the PNG is the one savefig(bbox_inches="tight") writes,
    # pixel for pixel, with a layout engine and a colorbar too
    plt = plotting.pyplot()

    def make():
        fig, axs = plt.subplots(1, 2, figsize=(6, 3),
                                layout="constrained" if layout == "constrained" else None)
        im = axs[0].imshow(np.arange(12.0).reshape(3, 4))
        fig.colorbar(im, ax=axs[0], label="IPE (%)")
        axs[1].plot([0, 1], [2, 3])
        axs[1].set_xlabel("human natural frequency (Hz)")
        if layout == "tight_once":
            fig.tight_layout()
        return fig

    import matplotlib.layout_engine as le

    ref = make()
    ref.savefig(tmp_path / "ref.png", dpi=150, bbox_inches="tight", pad_inches=0.1)
    plt.close(ref)
    runs = []
    execute = le.ConstrainedLayoutEngine.execute
    monkeypatch.setattr(le.ConstrainedLayoutEngine, "execute",
                        lambda self, fig: runs.append(1) or execute(self, fig))
    p = plotting.save(make(), tmp_path / "new.png")
    assert len(runs) == (1 if layout == "constrained" else 0)   # once, for both files
    with Image.open(tmp_path / "ref.png") as a, Image.open(p) as b:
        assert a.size == b.size
        assert np.array_equal(np.asarray(a.convert("RGB")), np.asarray(b.convert("RGB")))
    root = assert_png_and_svg(p)
    assert "human natural frequency (Hz)" in "".join(root.itertext())

def test_png_bytes_has_at_least_150_dpi():
    import io

    plt = plotting.pyplot()
    fig, _ = plt.subplots()
    with Image.open(io.BytesIO(plotting.png_bytes(fig, dpi=72))) as im:
        assert min(im.info["dpi"]) >= 149.5


# =========================================================================== Fig. 1
def test_fig1_marks_a_b_c_d_and_draws_the_polynomial_over_its_fitted_span(session):
    with arc.open_read(session) as f:
        view = ArchiveView(f)
        tid = figures.pick_trial(f)
        pk = view.peaks(tid)
        assert np.isfinite(pk["t_C"]), "the factory drops have a secondary peak"
        fig = figures.fig1(view, tid)
        ax = fig.axes[0]
        t0 = pk["t_A"]
        texts = [t.get_text() for t in ax.texts]
        for name in "ABCD":
            assert f"({name})" in texts, name
            pt = by_gid(ax, f"point-{name}")
            assert pt is not None, name
            assert_allclose(pt.get_xdata()[0], 1e3 * (pk[f"t_{name}"] - t0), atol=1e-9)
        # B sits on the largest sample, on the figure's (tared) zero
        t_rel, y = view.tared(tid)
        iB = int(pk["i_B"])
        assert_allclose(by_gid(ax, "point-B").get_ydata()[0], y[iB], atol=1e-9)
        # the polynomial: only over the span of the fitted samples i_A .. i_D
        line = by_gid(ax, "polynomial")
        x = np.asarray(line.get_xdata())
        lo, hi = figures.poly_span_s(pk)
        t = t_rel + view.impact_time_s(tid)
        assert_allclose([lo, hi], [t[int(pk["i_A"])], t[int(pk["i_D"])]], atol=1e-12)
        assert x.min() >= 1e3 * (lo - t0) - 1e-9 and x.max() <= 1e3 * (hi - t0) + 1e-9
        assert_allclose([x.min(), x.max()], [1e3 * (lo - t0), 1e3 * (hi - t0)], atol=1e-9)
        # ... and it is the stored polynomial, on the same zero as the samples: its maximum
        # is the stored F_max_poly (shifted from the peaks baseline to the tare)
        shift = pk["baseline_level_N"] - view.tare(tid).level
        assert_allclose(np.max(line.get_ydata()), pk["F_max_poly"] + shift, rtol=2e-3)
        # the fitted samples are marked, all of them; the legend says how many there are
        # for how many coefficients (7 for 7 here: the polynomial interpolates them, which
        # is why it may swing between samples)
        n_fit = int(pk["poly_n_fitted"])
        idx = np.arange(int(pk["i_A"]), int(pk["i_D"]) + 1)
        assert idx.size == n_fit
        marked = [ln for ln in ax.lines if ln.get_label() == f"samples fitted ({n_fit})"][0]
        assert_allclose(marked.get_xdata(), 1e3 * (t[idx] - t0), atol=1e-9)
        assert_allclose(marked.get_ydata(), y[idx], atol=1e-12)
        n_coef = len(pk["poly_coef_scaled"])
        assert f"; {n_fit} samples, {n_coef} coefficients" in line.get_label()
        if n_fit == n_coef:
            assert "interpolates, no residual" in line.get_label()
            assert_allclose(np.polynomial.Polynomial(pk["poly_coef_scaled"])(
                (t[idx] - lo) / (hi - lo)), y[idx] - shift, atol=1e-6 * np.max(y))
        plotting.pyplot().close(fig)


def test_fig1_without_c_says_so_and_pick_prefers_a_trial_with_c(session_copy):
    with arc.update(session_copy) as f:
        reps = [ArchiveView(f).representative(T) for T in ("T02", "T04")]
        f["trials"][reps[0]]["peaks"].attrs["t_C"] = np.nan  # first representative: no C
    with arc.open_read(session_copy) as f:
        view = ArchiveView(f)
        assert figures.pick_trial(f) == reps[1]  # the representative that has a C
        fig = figures.fig1(view, reps[0])
        ax = fig.axes[0]
        assert by_gid(ax, "point-C") is None and "(C)" not in [t.get_text() for t in ax.texts]
        assert "(C) secondary peak: not found in this trial" in legend_texts(ax)
        for name in "ABD":
            assert by_gid(ax, f"point-{name}") is not None
        plotting.pyplot().close(fig)


# =========================================================================== Fig. 2
def test_fig2_titles_carry_the_heights_and_every_axis_is_labelled(session):
    with arc.open_read(session) as f:
        fig = figures.fig2(f, figures.represented_tests(f))
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title() for ax in axes] == ["(a) T02: drop height 0.5 m",
                                               "(b) T04: drop height 0.9 m"]
    for ax in axes:
        assert ax.get_xlabel() == "time from impact (ms)"
        assert ax.get_ylabel() == "vertical force, tared (N)"
    plotting.pyplot().close(fig)


def test_run_writes_fig1_and_fig2_as_png_and_svg(session, tmp_path):
    res = figures.run(session, out=tmp_path / "figs")
    assert [Path(p).name for p in res["files"]] == [figures.FIG1, figures.FIG2]
    for p in res["files"]:
        root = assert_png_and_svg(Path(p))
        if Path(p).name == figures.FIG1:  # the SVG keeps the points' ids
            ids = {el.get("id") for el in root.iter()}
            assert {"point-A", "point-B", "point-C", "point-D", "polynomial"} <= ids


# =========================================================================== screening
def test_screen_figure_has_the_recorded_limit_and_tells_tilt_from_limb(session):
    with arc.open_read(session) as f:
        assert figures.screen_limit_deg(f) == (5.0, True)
        view = ArchiveView(f)
        cats = {tid: figures.screen_category(view.screen(tid), limit_deg=5.0)
                for tid in arc.trial_ids(f, status="read")}
        fig = figures.screen_angles(f)
    assert cats["T02_05"] == "tilt" and cats["T04_06"] == "limb"
    assert sum(c == "accepted" for c in cats.values()) == 5
    ax = fig.axes[0]
    limit = by_gid(ax, "angle-limit")
    assert_allclose(limit.get_ydata(), [5.0, 5.0])
    tilt, limb = by_gid(ax, "screen-tilt"), by_gid(ax, "screen-limb")
    assert tilt.get_marker() != limb.get_marker() and tilt.get_color() != limb.get_color()
    # the tilted trial is drawn at its angle (manifest position 5), above the limit
    assert_allclose(tilt.get_xdata(), [5])
    assert tilt.get_ydata()[0] > 5.0
    labels = legend_texts(ax)
    assert "rejected: tilted (1)" in labels and "rejected: limb strike (1)" in labels
    assert "accepted (5)" in labels and "accept limit 5°" in labels
    plotting.pyplot().close(fig)


def test_screen_limit_follows_the_recorded_config(session_copy):
    screen.run(session_copy, config=ScreenConfig(max_angle_deg=9.0))
    with arc.open_read(session_copy) as f:
        assert figures.screen_limit_deg(f) == (9.0, True)
        fig = figures.screen_angles(f)
    ax = fig.axes[0]
    assert_allclose(by_gid(ax, "angle-limit").get_ydata(), [9.0, 9.0])
    assert by_gid(ax, "screen-tilt") is None  # 8 deg is accepted under a 9 deg limit
    plotting.pyplot().close(fig)


def test_screen_figure_without_a_recorded_limit_says_default(tmp_path):
    p = make_tiny(tmp_path / "t.h5", stages=("screen",))  # screen record without config
    with arc.open_read(p) as f:
        assert figures.screen_limit_deg(f) == (5.0, False)
        fig = figures.screen_angles(f)
    ax = fig.axes[0]
    assert "accept limit 5° (default; not recorded)" in legend_texts(ax)
    # the rejected trial (7.2 deg, reason worded without a code) counts as tilted by angle
    assert_allclose(by_gid(ax, "screen-tilt").get_ydata(), [7.2])
    plotting.pyplot().close(fig)


# =========================================================================== Figs. 5-8
def _history(h_m: float, scale: float, rigid: float) -> dict[str, np.ndarray]:
    """A known 0.1 ms history: a 6 ms half-sine pulse and 370 Hz ringing after it."""
    t = np.arange(0, 0.0301, 1e-4)
    pulse = np.sin(np.pi * np.clip(t / 0.006, 0, 1))
    ring = np.where(t > 0.006, 20 * np.sin(2 * np.pi * 370 * (t - 0.006)) *
                    np.exp(-(t - 0.006) / 0.01), 0.0)
    child = 300 * h_m * scale * pulse
    return {"t": t, "plate_force": 280 * h_m * scale * pulse + ring, "child_force": child,
            "child_force_rigid": child * rigid, "x_child": 0.004 * h_m * pulse,
            "x_surface": 4e-6 * h_m * pulse, "x_child_rigid": 0.0039 * h_m * pulse}


@pytest.fixture(scope="module")
def validated(session, tmp_path_factory):
    """The session with a hand-built /validate (the validate stage's layout)."""
    path = tmp_path_factory.mktemp("validated") / "a.h5"
    shutil.copyfile(session, path)
    with arc.update(path) as f:
        view = ArchiveView(f)
        v = {"models": ["linear", "bilinear"], "tests": ["T02", "T04"], "dt": 1e-5,
             "primary_coupling": "staggered", "window_s": 0.015, "per_test": {}}
        for t in v["tests"]:
            rep = view.representative(t)
            w = view.window(rep, start_s=-0.005, stop_s=0.030)
            polys = [view.peaks(x)["F_max_poly"] for x in view.accepted(t)]
            e = {"trial": rep, "drop_height_m": w.drop_height_m, "measured_t": w.t,
                 "measured_f": w.force, "table1_mean": float(np.mean(polys)),
                 "table1_std": float(np.std(polys, ddof=1)), "table1_n": len(polys),
                 "measured_peak_poly": float(view.peaks(rep)["F_max_poly"]), "models": {}}
            for m, scale, rigid in (("linear", 1.0, 1.0005), ("bilinear", 1.03, 1.001)):
                hist = _history(w.drop_height_m, scale, rigid)
                d = {"history": hist, "peak_plate": float(np.max(hist["plate_force"])),
                     "peak_child": float(np.max(hist["child_force"])),
                     "peak_child_rigid": float(np.max(hist["child_force_rigid"]))}
                d["interaction_pct"] = 100 * (d["peak_child_rigid"] - d["peak_child"]) / \
                    d["peak_child_rigid"]
                e["models"][m] = {"staggered": d}
            v["per_test"][t] = e
        arc.write_dict(arc.replace_group(f, "validate"), v)
    return path


def test_fig5_samples_the_model_at_the_plates_own_instants(validated):
    v = rv.load(validated)
    fig = rv.fig5(v, ["T02", "T04"])
    for ax, t in zip(fig.axes, ["T02", "T04"]):
        e = v["per_test"][t]
        mt = e["measured_t"]
        # the measurement instants are not on the model's 0.1 ms grid (sub-sample impact)
        assert np.max(np.abs(mt * 1e4 - np.round(mt * 1e4))) > 1e-3
        assert_allclose(by_gid(ax, "measured").get_xdata(), 1e3 * mt, rtol=0, atol=1e-12)
        for m in v["models"]:
            line = by_gid(ax, f"sampled-{m}")
            assert_allclose(line.get_xdata(), 1e3 * mt, rtol=0, atol=1e-12)
            h = e["models"][m]["staggered"]["history"]
            expect = np.where(mt < 0, 0.0, np.interp(mt, h["t"], h["plate_force"]))
            assert_allclose(line.get_ydata(), expect, rtol=0, atol=1e-9)
            assert line.get_marker() != "None"
        faint = [ln for ln in ax.lines if ln.get_label().endswith("continuous")]
        assert len(faint) == 2 and all(ln.get_alpha() < 0.5 for ln in faint)
        assert all(np.ptp(np.diff(ln.get_xdata())) < 1e-9 for ln in faint)  # 0.1 ms grid
        assert ax.get_title().startswith(f"({'ab'[t == 'T04']}) {t}: drop height ")
    plotting.pyplot().close(fig)


def test_fig6_draws_the_measured_mean_and_sd_per_height(validated):
    v = rv.load(validated)
    with arc.open_read(validated) as f:
        view = ArchiveView(f)
        sampled = {t: rv.measured_peak_stats(view, t, window_s=0.015) for t in v["tests"]}
        # independently: each accepted trial's force minus the tare level screen recorded,
        # its maximum over (0, 15 ms] after the impact
        for t in v["tests"]:
            mx = []
            for tid in view.accepted(t):
                tr = arc.read_trial(f, tid)
                scr = f["trials"][tid]["screen"].attrs
                rel = tr.plate.time - scr["impact_time_s"]
                sel = (rel > 0) & (rel <= 0.015 + 1e-9)
                mx.append(np.max(tr.plate["Fz"][sel] - scr["tare_level_N"]))
            assert sampled[t]["n"] == len(mx) == (3 if t == "T02" else 2)
            assert_allclose(sampled[t]["mean"], np.mean(mx), rtol=1e-12)
            assert_allclose(sampled[t]["sd"], np.std(mx, ddof=1), rtol=1e-12)
    fig = rv.fig6(v, sampled)
    ax = fig.axes[0]
    h = [0.5, 0.9]
    poly = by_gid(ax, "measured-poly-mean")
    assert_allclose(np.asarray(poly.get_ydata(), float),
                    [v["per_test"][t]["table1_mean"] for t in v["tests"]], rtol=1e-12)
    samp = by_gid(ax, "measured-sampled-mean")
    assert_allclose(np.asarray(samp.get_ydata(), float),
                    [sampled[t]["mean"] for t in v["tests"]], rtol=1e-12)
    # the error bars are +- sd: one vertical segment per height, 2 sd long
    bars = {id(c.lines[0]): c for c in ax.containers}
    for line, sds in ((poly, [v["per_test"][t]["table1_std"] for t in v["tests"]]),
                      (samp, [sampled[t]["sd"] for t in v["tests"]])):
        seg = bars[id(line)].lines[2][0].get_segments()
        assert len(seg) == 2
        assert_allclose([s[1, 1] - s[0, 1] for s in seg], 2 * np.asarray(sds), rtol=1e-12)
        assert_allclose([s[0, 0] for s in seg], h, atol=0.01)
    labels = legend_texts(ax)
    assert any(s.startswith("measured F_max, polynomial: mean ± sd (n = 2-3") for s in labels)
    assert "representative trial, polynomial" in labels
    for m in v["models"]:
        for what in ("total force (plate)", "child force, on the plate",
                     "child force, rigid ground"):
            assert f"{m}: {what}" in labels
    plotting.pyplot().close(fig)


def test_fig7_has_a_difference_panel_in_percent(validated):
    v = rv.load(validated)
    fig = rv.fig7(v, ["T02", "T04"])
    assert len(fig.axes) == 4
    for k, t in enumerate(["T02", "T04"]):
        bot = fig.axes[2 + k]  # row-major: the top row, then the difference row
        assert "%" in bot.get_ylabel() and bot.get_xlabel() == "time after impact (ms)"
        for m, rigid in (("linear", 1.0005), ("bilinear", 1.001)):
            line = by_gid(bot, f"difference-{m}")
            h = v["per_test"][t]["models"][m]["staggered"]["history"]
            expect = 100 * (h["child_force_rigid"] - h["child_force"]) / \
                np.max(h["child_force_rigid"])
            assert_allclose(line.get_ydata(), expect, rtol=1e-12, atol=1e-12)
            # the interaction is visible there: at the peak it is (rigid - 1) / rigid
            assert_allclose(np.max(line.get_ydata()), 100 * (rigid - 1) / rigid, rtol=1e-6)
            pct = v["per_test"][t]["models"][m]["staggered"]["interaction_pct"]
            assert pct > 0  # the same sign as validate's interaction_pct
            assert f"{m}: peaks differ by {pct:.3g} %" in legend_texts(bot)
        # the time axis shows the contact (last child force at 5.9 ms here) with 3 ms to
        # spare, not all 30 ms
        assert_allclose(bot.get_xlim(), (0.0, 5.9 + 3.0), atol=1e-9)
    plotting.pyplot().close(fig)


def test_fig8_labels_both_dofs_with_units(validated):
    v = rv.load(validated)
    fig = rv.fig8(v, ["T02", "T04"])
    a, b = fig.axes
    assert a.get_title() == "(a) child DOF, during contact"
    assert a.get_ylabel() == "displacement, down + (mm)"
    assert b.get_title() == "(b) force-plate DOF"
    assert b.get_ylabel() == "displacement, down + (µm)"
    # the child panel ends 1 ms after the contact (last child force at 5.9 ms here; one
    # 0.1 ms history step of tolerance), the plate's runs on
    assert_allclose(max(np.max(ln.get_xdata()) for ln in a.lines), 6.9, atol=0.11)
    assert_allclose(max(np.max(ln.get_xdata()) for ln in b.lines), 30.0, atol=0.11)
    plate = [ln for ln in b.lines if ln.get_label() == "T04 (0.9 m), linear"][0]
    assert_allclose(np.max(plate.get_ydata()), 1e6 * 4e-6 * 0.9, rtol=1e-9)
    plotting.pyplot().close(fig)


def test_validate_figures_write_the_four_names_as_png_and_svg(validated, tmp_path, captured):
    files = rv.figures(validated, out_dir=tmp_path / "v")
    assert [p.name for p in files] == list(rv.FIGURE_NAMES)
    for p in files:
        assert_png_and_svg(p)
    # nothing is cut: the saved image is the whole tight box around every artist
    assert [p.name for _, p, _ in captured] == list(rv.FIGURE_NAMES)
    for fig, path, bbox in captured:
        with Image.open(path) as im:
            w, h = im.size
        dpi = png_dpi(path)[0]
        assert_allclose([w, h], [(bbox.width + 0.2) * dpi, (bbox.height + 0.2) * dpi],
                        atol=3)


# =========================================================================== diagnosis
def test_diagnosis_figures_are_labelled_and_written_as_png_and_svg(tmp_path, captured):
    from pipeline.reporting import diagnose as rd

    p = make_tiny(tmp_path / "t.h5")
    paths = rd.write_report(p, tmp_path / "d", baseline="linear")
    assert [Path(x).name for x in paths] == [f"diagnose_linear_{n}.png" for n in
                                             ("curves", "residual_map", "ranking")]
    for x in paths:
        assert_png_and_svg(Path(x))
    curves, _, ranking = (fig for fig, _, _ in captured)
    ax = curves.axes[0]
    assert ax.get_title() == "drop height 0.5 m (trial T02_02)"
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("time after impact (ms)", "plate force (N)")
    assert [t.get_text() for t in curves.legends[0].get_texts()] == [
        "measured", "baseline (linear)", "augmented (plate_parameters)"]
    rax = ranking.axes[0]
    assert rax.get_xlabel() == "held-out gap shrink (%)"
    assert legend_texts(rax) == ["least shrink to select: 10 %"]

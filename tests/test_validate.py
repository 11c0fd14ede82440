"""Tests of pipeline.stages.validate on known-truth drops at all five heights.

The drops come from the generator's integrator (``tests/_identify_data.py``) with a linear
child (45 % of the dummy, 85 Hz, zeta 18 %); identification runs on reduced grids (see
tests/test_identify.py). With the right child identified, the validation on the other
heights must show near-zero errors, and the rigid-ground child must match the closed-form
damped SDOF solution.
"""

from __future__ import annotations

import json
from pathlib import Path
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pipeline.config import IdentifyConfig, ValidateConfig
from pipeline.errors import ArchiveError
from pipeline.io import archive as arc
from pipeline.reporting import validate as rv
from pipeline.stages import identify as idm
from pipeline.stages import validate as vm
from pipeline.stages._common import ArchiveView

import _identify_data as data

TRUTH = dict(mass_frac=0.45, freq_hz=85.0, zeta=0.18)
CFG = IdentifyConfig(mass_range_frac=(0.35, 0.55), freq_range_hz=(70.0, 100.0),
                     zeta_range=(0.10, 0.30), bilinear_restarts=2, bilinear_popsize=8,
                     bilinear_maxiter=30, rep_bilinear_popsize=4, rep_bilinear_maxiter=5,
                     rep_mass_step_frac=0.05, rep_freq_step_hz=5.0, rep_zeta_step=0.05)


@pytest.fixture(scope="module")
def validated(tmp_path_factory):
    path = tmp_path_factory.mktemp("val") / "v.h5"
    data.make_archive(path, body=TRUTH, reps=2, seed=4)
    idm.run(path, config=CFG, model="linear")
    idm.run(path, config=CFG, model="bilinear")
    summ = vm.run(path, config=ValidateConfig())
    return path, summ


def closed_form_peak(m: float, k: float, c: float, v0: float, g: float = 9.81) -> float:
    """Peak of k x + c x' for m x'' + c x' + k x = m g, x(0) = 0, x'(0) = v0 (underdamped)."""
    w = math.sqrt(k / m)
    z = c / (2 * math.sqrt(k * m))
    wd = w * math.sqrt(1 - z * z)
    xs = m * g / k
    a = -xs
    b = (v0 + z * w * a) / wd
    t = np.linspace(0.0, math.pi / wd, 200001)
    e = np.exp(-z * w * t)
    x = xs + e * (a * np.cos(wd * t) + b * np.sin(wd * t))
    v = e * ((-z * w * a + wd * b) * np.cos(wd * t) + (-z * w * b - wd * a) * np.sin(wd * t))
    return float(np.max(k * x + c * v))


def test_known_truth_validates_on_every_height(validated):
    path, s = validated
    assert s["tests"] == ["T01", "T02", "T03", "T04", "T05"]
    for t in s["tests"]:
        lin = s["per_test"][t]["models"]["linear"]
        # The identified child is the generating one: errors well below the paper's 5-13 %.
        assert abs(lin["peak_err_pct"]) < 1.0, (t, lin)
        assert lin["nrmse"] < 0.01, (t, lin)
    # Bilinear nests linear; on linear truth it must validate too.
    for t in s["tests"]:
        assert abs(s["per_test"][t]["models"]["bilinear"]["peak_err_pct"]) < 2.0


def test_rigid_ground_child_matches_closed_form(validated):
    path, s = validated
    r = idm.load_result(path, model="linear")
    si = {k[:-3]: v for k, v in r["parameters"].items() if k.endswith("_si")}
    for t in ("T01", "T05"):
        v0 = math.sqrt(2 * 9.81 * data.HEIGHTS[t])
        ref = closed_form_peak(si["mass"], si["stiffness"], si["damping"], v0)
        got = s["per_test"][t]["models"]["linear"]["peak_child_rigid_n"]
        assert_allclose(got, ref, rtol=1e-4)


def test_interaction_and_coupling_numbers_are_consistent(validated):
    path, s = validated
    v = vm.load(path)
    for t in v["tests"]:
        for m in ("linear", "bilinear", "paper_linear", "paper_bilinear"):
            d = v["per_test"][t]["models"][m]["staggered"]
            assert_allclose(d["interaction_pct"],
                            100 * (d["peak_child_rigid"] - d["peak_child"]) / d["peak_child_rigid"],
                            rtol=1e-12)
            # The plate moves far less than the child compresses (15 kg, 370 Hz plate).
            assert d["x_surface_max"] < 0.1 * d["x_child_max"]
            # At dt = 1e-5 s the staggered lag is small against the monolithic solve.
            cd = v["per_test"][t]["models"][m]["coupling_diff"]
            assert abs(cd["peak_plate"]) < 0.5 and abs(cd["peak_child"]) < 0.5


def test_figures_are_png(validated, tmp_path):
    path, _ = validated
    files = rv.figures(path, out_dir=tmp_path / "figs")
    assert [p.name for p in files] == ["fig5_time_histories.png", "fig6_peaks.png",
                                       "fig7_interaction.png", "fig8_displacements.png"]
    for p in files:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000
        from PIL import Image
        import xml.etree.ElementTree as ET

        with Image.open(p) as im:  # issue 13: 150 dpi or more, an SVG beside each PNG
            assert min(im.info["dpi"]) >= 149.5
        assert ET.parse(p.with_suffix(".svg")).getroot().tag.endswith("svg")


def test_reproduction_report_is_generated_from_the_archive(validated):
    path, s = validated
    md = rv.reproduction(path)
    peak = s["per_test"]["T03"]["models"]["linear"]["peak_plate_n"]
    assert f"{peak:.1f}" in md
    for t in s["tests"]:
        assert f"| {t} |" in md
    assert "| T02 | 0.50 | 321.4 |" in md  # the paper's Table 1 beside this session's
    f_id = idm.summary(path, model="linear")["parameters"]["freq_hz"]
    assert f"| linear | freq_hz Hz | 70.00 | {f_id:.2f} |" in md


def test_rerun_is_skipped(validated):
    path, s = validated
    again = vm.run(path, config=ValidateConfig())
    assert again["skipped"] is True and again["ranges"] == s["ranges"]


def test_validate_needs_identify(tmp_path):
    path = tmp_path / "n.h5"
    data.make_archive(path, body=TRUTH, reps=1, tests=("T02",), seed=1)
    with pytest.raises(ArchiveError, match=r"no /identify/<model> \(run `pipeline identify` "
                                           r"first\)"):
        vm.run(path)


def test_cli_json_and_reproduction_file(validated, tmp_path):
    from typer.testing import CliRunner

    from pipeline.cli import app

    path, s = validated
    out = tmp_path / "repro.md"
    res = CliRunner().invoke(app, ["validate", str(path), "--json", "--reproduction", str(out)])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["reproduction"] == str(out) and out.read_text().startswith("# Reproduction")
    assert_allclose(doc["per_test"]["T04"]["models"]["linear"]["peak_plate_n"],
                    s["per_test"]["T04"]["models"]["linear"]["peak_plate_n"], rtol=1e-12)


def test_archive_group_matches_schema(validated):
    import jsonschema

    from pipeline.io import archive as arc
    from pipeline.io.layout import describe

    path, _ = validated
    schema = json.loads((Path(__file__).resolve().parents[1] / "schemas" /
                         "identify_validate.schema.json").read_text())
    with arc.open_read(path) as f:
        doc = describe(f)
    jsonschema.validate(doc, schema)
    del doc["members"]["validate"]["members"]["per_test"]
    with pytest.raises(jsonschema.ValidationError, match="'per_test' is a required property"):
        jsonschema.validate(doc, schema)


def test_validate_uses_the_config_identify_recorded(tmp_path):
    # identify with a non-default g: validate's impact velocities and simulations follow it
    path = tmp_path / "g.h5"
    data.make_archive(path, body=TRUTH, reps=1, tests=("T01", "T02"), seed=6)
    cfg = IdentifyConfig(**{**{f: getattr(CFG, f) for f in ("mass_range_frac",
                                                           "freq_range_hz", "zeta_range")},
                            "g": 9.80, "repetitions": False})
    idm.run(path, config=cfg, model="linear")
    vm.run(path)
    v = vm.load(path)
    assert v["g"] == 9.80 and v["identification_test"] == "T02"
    for t in ("T01", "T02"):
        assert_allclose(v["per_test"][t]["impact_velocity"],
                        math.sqrt(2 * 9.80 * data.HEIGHTS[t]), rtol=1e-15)
    with arc.open_read(path) as f:
        assert ArchiveView(f).identify_config("linear") == cfg


def test_models_identified_with_different_settings_are_refused(validated, tmp_path):
    import shutil

    path, _ = validated
    copy = tmp_path / "mixed.h5"
    shutil.copyfile(path, copy)
    with arc.update(copy) as f:
        g = f["stages/identify_bilinear"]
        rec = json.loads(g.attrs["config"])
        g.attrs["config"] = json.dumps({**rec, "g": 9.7})
    with arc.open_read(copy) as f, pytest.raises(
            ArchiveError, match=r"identify linear and bilinear were run with different g "
                                r"\(9.81 vs 9.7\)"):
        vm.validate_archive(f, config=ValidateConfig())

"""Tests of pipeline.stages.tables (tidy CSV + HDF5 tables with units) and of the units
every derived dataset carries (pipeline.io.archive.label_units).

The archive is a small real session (tests/_small_session.py: T01 and T02, four trials each,
plus two that fail at ingest) through ingest, screen, peaks, represent, identify (reduced
searches) and validate. The diagnosis is expensive, so its group is written by hand in the
stage's layout, with a document that validates against schemas/diagnose.schema.json.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import jsonschema
import numpy as np
import pandas as pd
import pytest
from numpy.testing import assert_allclose

from pipeline import config as cfgmod
from pipeline.config import IdentifyConfig, ValidateConfig
from pipeline.errors import ArchiveError
from pipeline.io import archive as arc
from pipeline.io import layout
from pipeline.io.session import load_schema, schema_errors
from pipeline.model.identification import PAPER
from pipeline.stages import floors, identify, ingest, peaks, represent, screen, tables, validate

from _floors_data import small_config
from _small_session import make_small_session

FAST = IdentifyConfig(mass_range_frac=(0.35, 0.7), freq_range_hz=(60.0, 100.0),
                      zeta_range=(0.01, 0.30), bilinear_restarts=1, bilinear_popsize=5,
                      bilinear_maxiter=8, rep_bilinear_popsize=3, rep_bilinear_maxiter=2,
                      rep_mass_step_frac=0.05, rep_freq_step_hz=5.0, rep_zeta_step=0.05)
#: The suffix a column name must end with for each unit (text and dimensionless: none).
SUFFIX = {"N": "_N", "s": "_s", "m": "_m", "deg": "_deg", "Hz": "_Hz", "%": "_pct",
          "N^2": "_N2", "m/s": "_m_per_s"}


def _candidate(effect, before, after, **kw):
    return {"effect": effect, "status": "fitted", "gap_before": before, "gap_after": after,
            "shrink_pct": 100 * (1 - after / before), "params": {"mass_frac": 0.6},
            "basis": "held_out_gap", "beyond_noise": True, "consistent": True, **kw}


PHASES = {"before_A": 0.0, "compression": 0.6, "restitution": 0.3, "plate_oscillation": 0.1}
DIAGNOSIS = {
    "baseline": "linear",
    "gap": {"metric": "rms_residual_N", "value": 40.0, "noise_floor": 0.25},
    "located": {"phase": PHASES, "band": {"body": 0.7, "plate": 0.2, "rest": 0.1},
                "height": {}, "noise": {}, "whiteness": {},
                "iso18571": {"corridor": 0.5, "phase": 0.9, "magnitude": 0.8, "slope": 0.7,
                             "overall": 0.68}},
    "ranking": [_candidate("plate_parameters", 40.0, 10.0),
                _candidate("two_body", 40.0, 30.0, consistent=False),
                {"effect": "impact_velocity", "status": "not applicable", "gap_before": 40.0,
                 "gap_after": None, "shrink_pct": None, "params": {},
                 "reason": "no head markers"}],
    "verdict": {"effects": ["plate_parameters"], "remaining_gap": 10.0}}
DIAGNOSIS["rounds"] = [
    {"round": 1, "model": [], "gap_before": 40.0, "ranking": DIAGNOSIS["ranking"],
     "selected": "plate_parameters", "reason": "shrinks the held-out gap by 75 %"},
    {"round": 2, "model": ["plate_parameters"], "gap_before": 10.0,
     "ranking": [_candidate("two_body", 10.0, 9.8, beyond_noise=False)], "selected": None,
     "reason": "no candidate shrinks the gap beyond noise"}]


def write_diagnosis(path: Path) -> None:
    """The diagnose stage's layout: /diagnose/linear (summary__json, curves/<height>)."""
    with arc.update(path) as f:
        g = arc.replace_group(f.require_group("diagnose"), "linear")
        g.attrs["summary__json"] = arc.dumps(DIAGNOSIS)
        c = g.create_group("curves").create_group("0.5")
        c.attrs["trial_id"] = "T02_01"
        t = np.arange(-0.002, 0.0101, 0.001)
        for k, v in (("t", t), ("measured", np.sin(t)), ("baseline", t), ("augmented", t)):
            c.create_dataset(k, data=v)
        arc.write_stage_record(f, "diagnose_linear", config={}, input_hash="by hand")


@pytest.fixture(scope="module")
def peaked(tmp_path_factory) -> Path:
    """The small session after ingest, screen, peaks and represent."""
    work = tmp_path_factory.mktemp("tables")
    session = make_small_session(work / "session", per_test=4, bad=True)
    path, c = work / "archive.h5", cfgmod.Config()
    ingest.run(session, out=path, config=c.ingest, command=["pytest"])
    screen.run(path, config=c.screen)
    peaks.run(path, config=c.peaks)
    represent.run(path, config=c.represent)
    return path


@pytest.fixture(scope="module")
def full(peaked, tmp_path_factory) -> tuple[Path, Path, dict]:
    """``peaked`` plus identify (both models), validate, the diagnosis; tables run."""
    path = tmp_path_factory.mktemp("full") / "archive.h5"
    shutil.copyfile(peaked, path)
    identify.run(path, config=FAST, model="linear")
    identify.run(path, config=FAST, model="bilinear")
    validate.run(path, config=ValidateConfig())
    write_diagnosis(path)
    out = path.parent / "tables"
    return path, out, tables.run(path, out=out)


def test_diagnosis_fixture_has_the_stage_layout():
    jsonschema.validate(DIAGNOSIS, load_schema("diagnose.schema.json"))


def test_csvs_open_with_pandas_and_units_are_in_the_column_names(full):
    path, out, s = full
    assert s["skipped"] is False and s["not_written"] == []
    assert sorted(Path(p).name for p in s["csv"]) == sorted(
        [f"{n}.csv" for n in tables.TABLES] + ["columns.csv"])
    info = pd.read_csv(out / "columns.csv", keep_default_na=False)
    for name in tables.TABLES:
        df = pd.read_csv(out / f"{name}.csv")
        _, cols = tables.columns(name)
        assert list(df.columns) == [c for c, _, _ in cols]
        assert len(df) == s["tables"][name]["rows"] > 0
        for col, unit, _ in cols:
            if unit in SUFFIX:
                assert col.endswith(SUFFIX[unit]), (name, col, unit)
            else:  # text, dimensionless, or the per-row unit of the identification table
                assert not any(col.endswith(x) for x in SUFFIX.values()), (name, col, unit)
        sel = info[info.table == name]
        assert list(sel.column) == list(df.columns)
        assert list(sel.unit) == [u for _, u, _ in cols]
    trials = pd.read_csv(out / "trials.csv")
    assert {"F_max_poly_N", "F_max_poly_sigma_N", "angle_deg", "impact_time_s"} <= set(trials)


def test_trials_table_holds_what_screen_and_peaks_stored(full):
    path, out, _ = full
    df = pd.read_csv(out / "trials.csv", keep_default_na=False, na_values=[""])
    df = df.set_index("trial_id")
    with h5py.File(path, "r") as f:
        ids = arc.trial_ids(f, status=None)
        assert list(df.index) == ids
        measured = 0
        for tid in ids:
            g, row = f["trials"][tid], df.loc[tid]
            assert row.ingest_status == g.attrs["status"]
            if g.attrs["status"] == "failed":
                assert g.attrs["reason"] and row.ingest_reason == g.attrs["reason"]
                assert np.isnan(row.F_max_poly_N) and not row.accepted
                continue
            sc = g["screen"].attrs
            assert row.screen_verdict == sc["verdict"] and row.accepted == bool(sc["accepted"])
            assert_allclose(row.impact_time_s, sc["impact_time_s"], rtol=1e-15)
            assert_allclose(row.angle_deg, sc["angle_deg"], rtol=1e-15)
            assert row.screen_reasons == "; ".join(json.loads(sc["reasons__json"])) or (
                np.isnan(row.screen_reasons) and json.loads(sc["reasons__json"]) == [])
            if "peaks" in g:
                measured += 1
                pk = g["peaks"].attrs
                for col, key in (("F_max_poly_N", "F_max_poly"), ("F_B_N", "F_B"),
                                 ("F_max_poly_sigma_N", "F_max_poly_sigma"),
                                 ("F_max_pulse_N", "F_max_pulse"), ("t_B_s", "t_B"),
                                 ("F_max_pulse_sigma_N", "F_max_pulse_sigma")):
                    assert_allclose(row[col], pk[key], rtol=1e-15, err_msg=f"{tid} {col}")
                assert row.F_max_poly_trusted == bool(pk["F_max_poly_trusted"])
                assert row.n_warnings == len(json.loads(pk["warnings__json"]))
            else:
                assert np.isnan(row.F_max_poly_N) and not row.F_max_poly_trusted
        assert measured >= 4
        assert (df.ingest_status == "failed").sum() == 2  # BAD_01, BAD_02
        for t in f["tests"]:
            rep = f["tests"][t]["represent"].attrs
            assert df.loc[rep["representative"], "representative"]
            for tid, d in json.loads(rep["distances__json"]).items():
                assert_allclose(df.loc[tid, "represent_distance_N2"], d, rtol=1e-15)
        assert df.representative.sum() == len(f["tests"])


def test_tests_table_is_the_peaks_table1_beside_the_paper(full):
    path, out, _ = full
    df = pd.read_csv(out / "tests.csv").set_index("test")
    table1 = peaks.summary(path)["table"]
    assert set(df.index) == {"T01", "T02"}
    for test, t1 in table1.items():
        row = df.loc[test]
        for est in ("F_max_poly", "F_max_pulse", "F_B"):
            assert_allclose(row[f"{est}_mean_N"], t1[est]["mean"], rtol=1e-15)
            assert_allclose(row[f"{est}_sd_N"], t1[est]["sd"], rtol=1e-15)
            assert row[f"{est}_n"] == t1[est]["n"]
        assert row.paper_F_max_N == PAPER["table1_n"][test]
        assert_allclose(row.F_max_poly_vs_paper_pct,
                        100 * (t1["F_max_poly"]["mean"] / PAPER["table1_n"][test] - 1),
                        rtol=1e-12)
    trials = pd.read_csv(out / "trials.csv")
    for test, sel in trials[trials.F_max_poly_trusted].groupby("test"):  # from the rows
        assert_allclose(df.loc[test, "F_max_poly_mean_N"], sel.F_max_poly_N.mean(), rtol=1e-12)
        assert_allclose(df.loc[test, "F_max_poly_sd_N"], sel.F_max_poly_N.std(ddof=1),
                        rtol=1e-12)
    assert df.loc["T02", "n_trials"] == (trials.test == "T02").sum()
    assert df.loc["T02", "n_accepted"] == trials[trials.test == "T02"].accepted.sum()


def test_identification_table_has_bounds_and_repetitions(full):
    path, out, _ = full
    df = tables.read(path, "identification")
    for model in ("linear", "bilinear"):
        r = identify.load_result(path, model=model)
        names = list(r["names"])
        rep = df[(df.model == model) & (df.fit == "representative")].set_index("parameter")
        for n in names:
            assert_allclose(rep.loc[n, "value"], r["parameters"][n], rtol=1e-15)
            assert rep.loc[n, "at_bound"] == (n in r["at_bounds"])
            assert_allclose(rep.loc[n, "sd_repetitions"],
                            r["uncertainty"]["parameters"][n]["std"], rtol=1e-15)
        assert_allclose(rep.loc[["mass_frac", "freq_hz", "zeta"], ["lower", "upper"]],
                        [FAST.mass_range_frac, FAST.freq_range_hz, FAST.zeta_range], rtol=0)
        assert rep.loc["freq_hz", "unit"] == "Hz" and rep.loc["zeta", "unit"] == ""
        assert rep.loc["stiffness", "unit"] == "N/m"
        assert_allclose(rep.loc["stiffness", "value"], r["parameters"]["stiffness_si"],
                        rtol=1e-15)
        reps = df[(df.model == model) & (df.fit == "repetition")]
        x = np.asarray(r["repetitions"]["x"])
        assert list(reps.trial.unique()) == list(r["repetitions"]["trials"])
        assert_allclose(reps.value.to_numpy().reshape(x.shape), x, rtol=1e-15)
        assert_allclose(reps.cost_N2.to_numpy()[::len(names)], r["repetitions"]["cost"],
                        rtol=1e-15)
    # the bilinear break points are fractions of the linear x_max, v_max
    bil = df[(df.model == "bilinear") & (df.fit == "representative")].set_index("parameter")
    assert_allclose(bil.loc["x_bl_frac", ["lower", "upper"]], FAST.x_bl_range_frac, rtol=0)


def test_validation_and_diagnosis_tables(full):
    path, out, _ = full
    v = validate.load(path)
    df = pd.read_csv(out / "validation.csv")
    assert len(df) == len(v["tests"]) * 4  # linear, bilinear and the paper's two
    prim = v["primary_coupling"]
    for _, row in df.iterrows():
        d = v["per_test"][row.test]["models"][row.model]
        assert_allclose([row.peak_err_pct, row.nrmse, row.interaction_pct, row.peak_plate_N],
                        [d[prim][k] for k in ("peak_err_pct", "nrmse", "interaction_pct",
                                              "peak_plate")], rtol=1e-15)
        assert row.coupling == prim
    dg = pd.read_csv(out / "diagnosis.csv", keep_default_na=False, na_values=[""])
    assert list(zip(dg["round"], dg["rank"], dg.effect)) == [
        (1, 1, "plate_parameters"), (1, 2, "two_body"), (1, 3, "impact_velocity"),
        (2, 1, "two_body")]
    assert list(dg.established) == [True, False, False, False]
    assert list(dg.selected) == [True, False, False, False]
    assert list(dg.consistent) == [True, False, False, True]
    assert_allclose(dg.gap_after_N[:2], [10.0, 30.0], rtol=0)
    assert np.isnan(dg.gap_after_N[2]) and dg.reason[2] == "no head markers"
    assert_allclose(dg.shrink_pct[0], 75.0, rtol=1e-12)
    assert (dg.noise_floor_N == 0.25).all()


def test_hdf5_tables_read_without_json_and_every_column_has_a_unit(full):
    path, _, s = full
    with h5py.File(path, "r") as f:
        g = f["tables"]
        assert [str(n) for n in g.attrs["tables"]] == list(tables.TABLES)
        for name in tables.TABLES:
            t = g[name]
            assert not [k for k in t.attrs if k.endswith("__json")]
            order = [str(c) for c in t.attrs["columns"]]  # an array of strings, not JSON
            assert order == [c for c, _, _ in tables.columns(name)[1]]
            for c in order:
                d = t[c]
                assert d.ndim == 1 and d.shape[0] == t.attrs["n_rows"]
                assert isinstance(d.attrs["unit"], str) and d.attrs["description"]
                assert not [k for k in d.attrs if k.endswith("__json")]
                assert bool(h5py.check_string_dtype(d.dtype)) == (d.attrs["unit"] == "text")
            df = pd.DataFrame({c: t[c].asstr()[()] if h5py.check_string_dtype(t[c].dtype)
                               else t[c][()] for c in order})
            csv = pd.read_csv(path.parent / "tables" / f"{name}.csv")
            num = [c for c in order if t[c].dtype.kind in "fi"]
            assert_allclose(df[num].to_numpy(float), csv[num].to_numpy(float), rtol=1e-15)
        doc = {"kind": "group", "attrs": {}, "members": {"tables": layout.describe(g)}}
    assert schema_errors(doc, load_schema("tables.schema.json")) == []
    layout.validate_archive(path)


def test_rerun_is_skipped_when_current(full, tmp_path):
    path, _, _ = full
    copy = tmp_path / "a.h5"
    shutil.copyfile(path, copy)
    first = tables.run(copy, out=tmp_path / "t")
    assert first["skipped"] is True and len(first["csv"]) == 6  # new folder: all written
    with h5py.File(copy, "r") as f:
        done = f["stages/tables"].attrs["completed_utc"]
    (tmp_path / "t" / "tests.csv").unlink()
    again = tables.run(copy, out=tmp_path / "t")
    assert again["skipped"] is True and again["csv"] == [str(tmp_path / "t" / "tests.csv")]
    with h5py.File(copy, "r") as f:
        assert f["stages/tables"].attrs["completed_utc"] == done
    assert "(unchanged, skipped)" in tables.text(again)
    # a changed input makes it stale
    with arc.update(copy) as f:
        f["trials/T01_01/screen"].attrs["angle_deg"] = 9.0
    third = tables.run(copy, out=tmp_path / "t")
    assert third["skipped"] is False
    assert tables.read(copy, "trials").set_index("trial_id").loc["T01_01", "angle_deg"] == 9.0


def test_tables_of_stages_not_run_are_not_written(peaked, tmp_path):
    copy = tmp_path / "a.h5"
    shutil.copyfile(peaked, copy)
    out = tmp_path / "t"
    out.mkdir()
    (out / "validation.csv").write_text("stale\n")
    s = tables.run(copy, out=out)
    assert list(s["tables"]) == ["trials", "tests"]
    assert [w.split(":")[0] for w in s["not_written"]] == ["identification", "validation",
                                                           "diagnosis"]
    assert "identify has not run" in tables.text(s)
    assert not (out / "validation.csv").exists()
    with pytest.raises(ArchiveError, match=r"table validation: validate has not run"):
        tables.read(copy, "validation")


def test_missing_stages_are_all_named_in_order(archive_copy, tmp_path):
    with pytest.raises(ArchiveError, match=r"needs screen, peaks \(run `pipeline screen`, "
                                           r"then `pipeline peaks`\)"):
        tables.run(archive_copy, out=tmp_path / "t")
    with pytest.raises(ArchiveError, match=r"tables has not run"):
        tables.summary(archive_copy)


def test_a_current_table_still_needs_its_stages(full, tmp_path):
    path, _, _ = full
    copy = tmp_path / "a.h5"
    shutil.copyfile(path, copy)
    with arc.update(copy) as f:
        del f["stages/peaks"]
    with pytest.raises(ArchiveError, match=r"peaks has not run \(run `pipeline peaks` first\)"):
        tables.run(copy, out=tmp_path / "t")


def test_a_damaged_stage_group_is_named(full, tmp_path):
    path, _, _ = full
    copy = tmp_path / "a.h5"
    shutil.copyfile(path, copy)
    with h5py.File(copy, "r") as f:
        tid = next(t for t in arc.trial_ids(f) if "peaks" in f["trials"][t])
    with arc.update(copy) as f:
        del f[f"trials/{tid}/peaks"].attrs["F_max_poly_sigma"]
    with pytest.raises(ArchiveError, match=rf"/trials/{tid}/peaks lacks 'F_max_poly_sigma' "
                                           r".*re-run `pipeline peaks --force`"):
        tables.run(copy, out=tmp_path / "t")
    shutil.copyfile(path, copy)
    with arc.update(copy) as f:
        del f["validate"]
    with pytest.raises(ArchiveError, match=r"validate recorded a result but /validate is "
                                           r"missing"):
        tables.run(copy, out=tmp_path / "t", force=True)


# --------------------------------------------------------------------------- units everywhere
def datasets_lacking_units(path: Path) -> list[str]:
    """Every dataset without a ``unit`` attr, and every one sampled on a regular time axis
    (a 1-D sibling in s, evenly spaced, as long as one of its axes) without ``rate``."""
    bad = []

    def visit(name: str, d) -> None:
        if not isinstance(d, h5py.Dataset):
            return
        if "unit" not in d.attrs:
            bad.append(f"{name}: no unit")
            return
        for sib in d.parent.values():
            if (isinstance(sib, h5py.Dataset) and sib.ndim == 1 and sib.size > 2
                    and str(sib.attrs.get("unit")) == "s" and sib.size in d.shape):
                dt = np.diff(sib[()])
                if np.all(dt > 0) and np.ptp(dt) < 1e-6 * dt.mean() and "rate" not in d.attrs:
                    bad.append(f"{name}: no rate (sampled on {sib.name})")

    with h5py.File(path, "r") as f:
        f.visititems(visit)
    return bad


def test_every_dataset_of_a_whole_archive_has_a_unit_and_series_a_rate(full):
    path, _, _ = full
    assert datasets_lacking_units(path) == []
    with h5py.File(path, "r") as f:
        tr = f["tests/T02/represent/traces"].attrs
        rate = f[f"trials/{f['tests/T02/represent'].attrs['representative']}/raw/plate/Fz"
                 ].attrs["rate"]
        assert tr["unit"] == "N" and tr["rate"] == rate and tr["time_axis"] == 1
        assert_allclose(tr["starting_time"], f["tests/T02/represent/t"][0], rtol=1e-15)
        assert list(f["identify/linear/repetitions/x"].attrs["unit"]) == ["", "Hz", ""]
        hist = next(iter(f["validate/per_test"].values()))["models/linear"]
        assert hist[f"{validate.load(path)['primary_coupling']}/history/x_child"].attrs[
            "unit"] == "m"


def test_floors_datasets_have_units(tmp_path):
    path = tmp_path / "floors.h5"
    floors.run(path, config=small_config(evidence=True, evidence_couplings=["staggered"],
                                         evidence_dt=[2e-5]))
    assert datasets_lacking_units(path) == []
    with h5py.File(path, "r") as f:
        assert f["floors/raised_mass/values"].attrs["unit"] == "kg"
        assert f["floors/raised_mass/ipe_pct"].attrs["unit"] == "%"


def test_the_walk_finds_an_unlabelled_dataset(tmp_path):
    path = tmp_path / "a.h5"
    with arc.create(path) as f:
        g = f.create_group("somewhere")
        g.create_dataset("new_thing", data=np.ones(3))
        assert arc.label_units(f) == ["/somewhere/new_thing"]
    assert datasets_lacking_units(path) == ["somewhere/new_thing: no unit"]


def test_write_table_refuses_ragged_columns(tmp_path):
    with arc.create(tmp_path / "a.h5") as f:
        with pytest.raises(ArchiveError, match=r"table x: columns must be unique and of equal "
                                               r"length \(lengths \[1, 2\]\)"):
            arc.write_table(f, "x", [("a", "N", "A.", [1.0]), ("b", "N", "B.", [1.0, 2.0])],
                            description="ragged")

"""Stage ``tables``: tidy tables a colleague opens in a spreadsheet, pandas or h5py.

Inputs: ``/session/manifest``, every trial's ingest status, ``screen`` and ``peaks``,
``/tests/<T>/represent`` and, where those stages ran, ``/identify/<model>`` (with the search
ranges of its stage record), ``/validate`` and ``/diagnose/<baseline>``. Outputs:
``/tables/<name>`` (one 1-D dataset per column with attrs ``unit`` and ``description``,
text as UTF-8 strings; group attrs ``columns`` give the order), the stage record
``/stages/tables``, and in ``out`` one CSV per table with the units in the column names
(``F_max_poly_N``, ``angle_deg``) plus ``columns.csv``. The columns, their units and
descriptions are declared once, in ``schemas/tables.schema.json``.

Tables: ``trials`` (one row per manifest trial: ingest, screen verdict and reasons, angle,
impact instant, points A-D, peaks with sigma and trust flags, warnings); ``tests`` (Table 1:
counts, mean +- sd of each estimator, the paper's value); ``identification`` (per model the
representative fit and each repetition, one row per parameter: value, local sigma,
repetition sd, bounds, ``at_bound``, the posterior's interval and ``not_identifiable``;
the unit is in the ``unit`` column); ``validation``
(per test and model: peaks, peak errors, NRMSE, interaction); ``diagnosis`` (per baseline
and round every candidate: held-out gap before/after, shrink, basis, established).

Method: a copy of what the stages stored; Table 1's means and sds are the peaks summary's
(:func:`pipeline.stages.peaks.summary`). Made here are only the difference from the paper
and the repetitions' ``at_bound`` (:func:`pipeline.model.identification.at_bounds` on the
space identify recorded). The CSVs are written from the stored tables.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pandas as pd

from ..errors import ArchiveError, ModelError
from ..io import archive as arc
from ..io.session import load_schema
from ..model import identification as ident
from ..model.effects import BASELINES
from . import _common, peaks
from ._needs import reading

STAGE = "tables"
TABLES = ("trials", "tests", "identification", "validation", "diagnosis")
REQUIRED = ("ingest", "screen", "peaks")
CONFIG = {"tables": list(TABLES)}
#: Column <- key of /trials/<id>/peaks (the first five are required in a peaks result).
PEAKS = {"F_B_N": "F_B", "F_max_poly_N": "F_max_poly", "F_max_poly_sigma_N": "F_max_poly_sigma",
         "F_max_pulse_N": "F_max_pulse", "F_max_pulse_sigma_N": "F_max_pulse_sigma",
         "F_C_N": "F_C", "rate_Hz": "rate_hz", **{f"t_{p}_s": f"t_{p}" for p in "ABCD"}}
SI_UNITS = {"mass": "kg", "stiffness": "N/m", "damping": "N*s/m", "x_bl": "m", "v_bl": "m/s"}
VALIDATION = {"peak_plate_N": "peak_plate", "peak_child_N": "peak_child",
              "peak_child_rigid_N": "peak_child_rigid", "t_peak_plate_s": "t_peak_plate",
              "contact_duration_s": "contact_duration",
              **{k: k for k in ("peak_err_pct", "peak_err_sampled_pct", "peak_err_table1_pct",
                                "nrmse", "interaction_pct")}}


def _num(v: Any) -> float:
    """A stored number as float: None -> NaN, 'inf'/'-inf' (the JSON spelling) -> inf."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _ran(f: h5py.File) -> dict[str, list[str]]:
    """Which optional inputs exist: identified models, validate, diagnosis baselines."""
    return {"identify": [m for m in ident.MODELS
                         if arc.stage_record(f, _common.identify_record(m)) is not None],
            "validate": ["validate"] if arc.stage_record(f, "validate") is not None else [],
            "diagnose": [b for b in BASELINES if arc.stage_record(f, f"diagnose_{b}")]}


def inputs(f: h5py.File, /) -> list[str]:
    """Archive paths this stage reads (for the input hash)."""
    paths = ["session/manifest"]
    for tid in arc.trial_ids(f, status="read"):
        paths += [f"trials/{tid}/screen", f"trials/{tid}/peaks"]
    paths += [f"tests/{t}/represent" for t in (f["tests"] if "tests" in f else [])]
    ran = _ran(f)
    for m in ran["identify"]:
        paths += [f"identify/{m}", f"stages/{_common.identify_record(m)}"]
    return paths + ran["validate"] + [f"diagnose/{b}" for b in ran["diagnose"]]


def _input_hash(f: h5py.File) -> str:
    status = {tid: [str(f["trials"][tid].attrs[k]) for k in ("status", "reason", "source")]
              for tid in arc.trial_ids(f, status=None)}
    return arc.content_hash(_common.hash_groups(f, inputs(f)), status)


# --------------------------------------------------------------------------- the tables
def _trials(f: h5py.File, view: _common.ArchiveView) -> list[dict[str, Any]]:
    reps, dist = set(), {}
    for t in (f["tests"] if "tests" in f else []):
        if "represent" in f["tests"][t]:
            with reading(f, f"tests/{t}/represent", "represent"):
                r = view.represent(t)
                reps.add(str(r["representative"]))
                dist.update(r["distances"])
    rows = []
    for tid in arc.trial_ids(f, status=None):
        g, man = f["trials"][tid], view.manifest(tid)
        row = {"trial_id": tid, "test": str(man.get("test", "")),
               "drop_height_m": _num(man.get("drop_height_m")),
               **{k: str(g.attrs[a]) for k, a in (("source", "source"),
                  ("ingest_status", "status"), ("ingest_reason", "reason"))},
               "screen_verdict": "", "accepted": False, "screen_reasons": "",
               "limb_evidence": "", "angle_deg": math.nan, "impact_time_s": math.nan,
               "representative": tid in reps, "represent_distance_N2": _num(dist.get(tid)),
               **{c: math.nan for c in PEAKS}, "F_max_poly_trusted": False,
               "F_max_pulse_trusted": False, "n_warnings": 0, "warnings": "", "notes": ""}
        if "screen" in g:
            with reading(f, f"trials/{tid}/screen", "screen"):
                s = view.screen(tid)
                row.update(screen_verdict=str(s["verdict"]), accepted=bool(s["accepted"]),
                           screen_reasons="; ".join(s.get("reasons") or []),
                           limb_evidence=", ".join((s.get("limb_evidence") or {}).get(
                               "fired", [])), angle_deg=_num(s.get("angle_deg")),
                           impact_time_s=_num(s["impact_time_s"]))
        if "peaks" in g:
            with reading(f, f"trials/{tid}/peaks", "peaks"):
                p = view.peaks(tid)
                row.update({c: _num(p[k] if i < 5 else p.get(k))
                            for i, (c, k) in enumerate(PEAKS.items())})
                # as the peaks summary: results of before the trust check count as trusted
                row.update({f"{e}_trusted": bool(p.get(f"{e}_trusted", True))
                            for e in ("F_max_poly", "F_max_pulse")})
                w = [str(x) for x in p.get("warnings", [])]
                row.update(n_warnings=len(w), warnings=" | ".join(w),
                           notes=" | ".join(str(x) for x in p.get("notes", [])))
        rows.append(row)
    return rows


def _tests(trials: list[dict[str, Any]], table1: dict[str, Any]) -> list[dict[str, Any]]:
    rows = []
    for test in sorted({r["test"] for r in trials}):
        sel, t1 = [r for r in trials if r["test"] == test], table1.get(test, {})
        hts = {r["drop_height_m"] for r in sel if math.isfinite(r["drop_height_m"])}
        h = hts.pop() if len(hts) == 1 else math.nan
        paper = ident.PAPER["table1_n"].get(test, math.nan)
        if not abs(ident.PAPER["heights_m"].get(test, math.nan) - h) < 1e-9:
            paper = math.nan  # the paper's test of that name was another height
        row = {"test": test, "drop_height_m": h, "n_trials": len(sel),
               "n_read": sum(r["ingest_status"] == "read" for r in sel),
               "n_accepted": sum(r["accepted"] for r in sel),
               "representative": next((r["trial_id"] for r in sel if r["representative"]), ""),
               "paper_F_max_N": paper}
        for est in ("F_B", "F_max_poly", "F_max_pulse"):  # the peaks summary's Table 1
            st = t1.get(est, {})
            row.update({f"{est}_mean_N": _num(st.get("mean")), f"{est}_sd_N": _num(st.get("sd")),
                        f"{est}_n": int(st.get("n", 0)),
                        f"{est}_n_untrusted": int(st.get("n_untrusted", 0))})
        rows.append({**row, "F_max_poly_vs_paper_pct": ident.pct(row["F_max_poly_mean_N"],
                                                                 paper)})
    return rows


def _identification(f: h5py.File, view: _common.ArchiveView, models: list[str]) -> list[dict]:
    rows: list[dict[str, Any]] = []
    for m in models:
        with reading(f, f"identify/{m}", f"identify --model {m}") as g:
            r = arc.read_dict(g)
            names, par = list(r["names"]), r["parameters"]
            try:
                space = ident.space_of(view.identify_config(m), m, dummy_mass=r["dummy_mass_kg"],
                                       x_max=_num(r.get("x_max")), v_max=_num(r.get("v_max")))
            except ModelError as exc:
                raise ArchiveError(f"the search space identify recorded is not valid: "
                                   f"{exc.detail}", file=view.file, field=g.name) from None
            local = (r.get("local") or {}).get("std", [math.nan] * len(names))
            unc = (r.get("uncertainty") or {}).get("parameters", {})
            post = r.get("posterior") or {}
            one = {"model": m, "test": str(r["test"]), "fit": "representative",
                   "trial": str(r["trial"]), "cost_N2": _num(r["cost"]), "lower": math.nan,
                   "upper": math.nan, "sigma_local": math.nan, "sd_repetitions": math.nan,
                   "at_bound": False, **{f"interval_{k}": math.nan for k in
                                         ("lo", "hi", "median", "level")},
                   "not_identifiable": False}
            for i, n in enumerate(names):
                iv = (post.get("intervals") or {}).get(n, {})
                rows.append({**one, "parameter": n, "unit": arc.coordinate_unit(n),
                             "value": _num(par[n]), "sigma_local": _num(local[i]),
                             "sd_repetitions": _num(unc.get(n, {}).get("std")),
                             "lower": float(space.lower[i]), "upper": float(space.upper[i]),
                             "at_bound": n in r["at_bounds"],
                             **{f"interval_{k}": _num(iv.get(k)) for k in
                                ("lo", "hi", "median", "level")},
                             "not_identifiable": not (post.get("identifiable") or {}).get(
                                 n, True)})
            rows += [{**one, "parameter": k, "unit": u, "value": _num(par[f"{k}_si"])}
                     for k, u in SI_UNITS.items() if f"{k}_si" in par]
            reps = r.get("repetitions") or {}
            for tid, x, c in zip(reps.get("trials", []), np.atleast_2d(reps.get("x", [])),
                                 reps.get("cost", [])):
                pinned = ident.at_bounds(space, x)
                rows += [{**one, "fit": "repetition", "trial": str(tid), "parameter": n,
                          "unit": arc.coordinate_unit(n), "value": _num(x[i]),
                          "lower": float(space.lower[i]), "upper": float(space.upper[i]),
                          "at_bound": n in pinned, "cost_N2": _num(c)}
                         for i, n in enumerate(names)]
    return rows


def _validation(f: h5py.File) -> list[dict[str, Any]]:
    rows = []
    with reading(f, "validate", "validate") as g:
        v = arc.read_dict(g)
        prim = str(v["primary_coupling"])
        for t in v["tests"]:
            e = v["per_test"][t]
            for m, d in e["models"].items():
                rows.append({"test": t, "drop_height_m": _num(e["drop_height_m"]),
                             "trial": str(e["trial"]), "model": m, "coupling": prim,
                             "impact_velocity_m_per_s": _num(e["impact_velocity"]),
                             **{f"{k}_N": _num(e[k]) for k in (
                                 "measured_peak_poly", "measured_peak_sampled", "table1_mean")},
                             **{c: _num(d[prim][k]) for c, k in VALIDATION.items()},
                             **{f"coupling_diff_{k}_pct": _num(d["coupling_diff"][k])
                                for k in ("peak_plate", "peak_child")}})
    return rows


def _diagnosis(f: h5py.File, baselines: list[str]) -> list[dict[str, Any]]:
    rows = []
    for b in baselines:
        with reading(f, f"diagnose/{b}", f"diagnose --baseline {b}") as g:
            doc = json.loads(g.attrs["summary__json"])
            known = {e["effect"] if isinstance(e, dict) else e for e in doc["verdict"]["effects"]}
            noise = _num(doc["gap"]["noise_floor"])
            for rd in doc.get("rounds") or [{"round": 1, "ranking": doc["ranking"]}]:
                rows += [{"baseline": b, "round": int(rd["round"]), "rank": rank,
                          "effect": str(c["effect"]), "status": str(c["status"]),
                          "basis": str(c.get("basis", "")),
                          "gap_before_N": _num(c["gap_before"]),
                          "gap_after_N": _num(c["gap_after"]), "shrink_pct": _num(c["shrink_pct"]),
                          **{k: bool(c.get(k, False)) for k in ("beyond_noise", "consistent")},
                          "selected": c["effect"] == rd.get("selected"),
                          "established": c["effect"] in known, "noise_floor_N": noise,
                          "description": str(c.get("description", "")),
                          "reason": str(c.get("reason", ""))}
                         for rank, c in enumerate(rd["ranking"], 1)]
    return rows


# --------------------------------------------------------------------------- the stage
def columns(name: str, /) -> tuple[str, list[tuple[str, str, str]]]:
    """A table's description and its ``(column, unit, description)`` in order, as declared
    in ``schemas/tables.schema.json``.

    Raises
    ------
    KeyError
        For a name not in :data:`TABLES`.
    """
    d = load_schema("tables.schema.json")["$defs"][name]
    props = d["properties"]["members"]["properties"]
    return d["description"], [(c, props[c]["properties"]["attrs"]["properties"]["unit"][
        "const"], props[c]["description"]) for c in d["properties"]["attrs"]["properties"][
        "columns"]["const"]]


def _build(f: h5py.File) -> tuple[dict[str, tuple[str, list]], list[str]]:
    view, ran = _common.ArchiveView(f), _ran(f)
    trials = _trials(f, view)
    rows: dict[str, list[dict[str, Any]]] = {
        "trials": trials, "tests": _tests(trials, peaks.summary(f.filename)["table"])}
    why = []
    for name, stage, make in (
            ("identification", "identify", lambda: _identification(f, view, ran["identify"])),
            ("validation", "validate", lambda: _validation(f)),
            ("diagnosis", "diagnose", lambda: _diagnosis(f, ran["diagnose"]))):
        if ran[stage]:
            rows[name] = make()
        else:
            why.append(f"{name}: {stage} has not run (run `pipeline {stage}`)")
    out = {}
    for name, rs in rows.items():
        desc, cols = columns(name)
        out[name] = (desc, [(c, u, d, [r[c] for r in rs]) for c, u, d in cols])
    return out, why


def run(archive: str | Path, /, *, out: Path, force: bool = False) -> dict[str, Any]:
    """Store the tables in ``/tables`` of the archive and write their CSVs into ``out``.

    Parameters
    ----------
    archive : path
        Archive after at least ``pipeline peaks``; tables of later stages that have not
        run are not written (``not_written`` in the summary says which and why).
    out : Path, keyword-only
        Folder of the CSVs (``<run out>/tables`` under ``pipeline run``), created if needed.
    force : bool, keyword-only
        Rebuild even if the inputs are unchanged.

    Returns
    -------
    dict
        :func:`summary` plus ``out``, ``csv`` (the files written now) and ``skipped``.

    Raises
    ------
    ArchiveError
        If ingest, screen or peaks has not run (every missing one named, in order), or a
        stage's group is missing or lacks a value (the group and the key are named).
    """
    out = Path(out)
    with arc.open_read(archive) as f:
        # peaks and the chain above it (ingest, screen): every missing one named, in order
        _common.require_stage(f, REQUIRED[-1], file=str(archive), first=True)
        h = _input_hash(f)
        current = _common.skip_if_current(f, STAGE, config=CONFIG, input_hash=h, force=force)
        built = None if current else _build(f)
    if built is not None:
        with arc.update(archive) as f:
            g = arc.replace_group(f, STAGE)
            for name, (desc, cols) in built[0].items():
                arc.write_table(g, name, cols, description=desc)
            g.attrs["tables"] = np.array(list(built[0]), dtype=h5py.string_dtype())
            g.attrs["not_written"] = np.array(built[1], dtype=h5py.string_dtype())
            arc.write_stage_record(f, STAGE, config=CONFIG, input_hash=h)
    with arc.open_read(archive) as f:
        # the CSVs are made from the stored tables, so both hold the same values
        csv = arc.tables_to_csv(f[STAGE], out, missing_only=current,
                                remove=sorted(set(TABLES) - set(f[STAGE])))
    return {**summary(archive), "out": str(out), "csv": csv, "skipped": current}


def read(archive: str | Path, name: str, /) -> pd.DataFrame:
    """The stored table ``name`` as a DataFrame (column names carry the units).

    Raises
    ------
    ArchiveError
        If the stage has not run or did not write ``name`` (the message says why).
    """
    with arc.open_read(archive) as f:
        _common.require_stage(f, STAGE, file=str(archive), first=True)
        why = [str(w) for w in f[STAGE].attrs["not_written"] if str(w).startswith(name + ":")]
        if why:
            raise ArchiveError(f"table {why[0]}", file=str(archive), field=f"{STAGE}/{name}")
        with reading(f, f"{STAGE}/{name}", STAGE) as g:
            return pd.DataFrame(arc.read_table(g))


def summary(archive: str | Path, /) -> dict[str, Any]:
    """Rows and columns of every stored table, and the tables not written (why).

    Raises
    ------
    ArchiveError
        If the stage has not run.
    """
    with arc.open_read(archive) as f:
        _common.require_stage(f, STAGE, file=str(archive))
        with reading(f, STAGE, STAGE) as g:
            return {"stage": STAGE, "not_written": [str(x) for x in g.attrs["not_written"]],
                    "tables": {str(n): {"rows": int(g[n].attrs["n_rows"]),
                                        "columns": len(g[n].attrs["columns"])}
                               for n in g.attrs["tables"]}}


def text(s: dict[str, Any]) -> str:
    """Short text for the CLI."""
    lines = ["tables:" + (" (unchanged, skipped)" if s.get("skipped") else ""),
             "  " + ", ".join(f"{n} {t['rows']} rows" for n, t in s["tables"].items())
             + (f" -> {s['out']}" if s.get("out") else "")]
    return "\n".join(lines + [f"  not written: {w}" for w in s.get("not_written", [])])

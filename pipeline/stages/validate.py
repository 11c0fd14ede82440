"""validate: the identified child models on every drop height (paper §4, Figs. 5-8).

For every test height with a representative trial (T01-T05, T02 included as the
identification reference) and every identified model (``/identify/linear``,
``/identify/bilinear``), the single-path engine simulates the drop with that height's own
impact velocity sqrt(2 g h), under **both** coupling schemes (staggered = the paper's ABM,
monolithic = coupled Newmark), at the identification time step:

* plate (total) force against the representative trial: peak error in % against the
  paper's peak estimate (the peaks stage's sixth-order polynomial ``F_max_poly`` of the
  representative trial; Fig. 6), against the sampled maximum (model sampled at the same
  instants: the like-for-like comparison), and against the test's mean ``F_max_poly``
  over all accepted trials (Table 1 style);
* NRMSE over ``window_s`` after impact: ``sqrt(mean((F_meas - F_model)^2)) / (max F_meas -
  min F_meas)`` at the measured samples (model values interpolated linearly from its
  ``dt`` grid: dt = 1e-5 s makes the interpolation error negligible);
* interaction (Fig. 7): the child force (between the child and plate DOFs) against the
  plate force, and the child's peak force with the plate's dynamics against the same child
  on rigid ground (the non-interactive model), as ``(F_nonint - F_int) / F_nonint x 100``;
* displacements of both DOFs (Fig. 8), stored as decimated time histories;
* the two coupling schemes' differences on all of these (the primary scheme -- the one
  used in identification -- through the single-path engine with histories, the other
  through the batched kernel, which the engine's tests hold equal to the single path to
  round-off).

It also runs the engine with the **paper's identified parameters** (m 60 % of the dummy
mass, 70 Hz, zeta 25 %; bilinear x_bl = 0.5 x_max, v_bl = 0.5 v_max, alpha_k 1.1, alpha_c
0.5, x_max/v_max from the paper's linear model at the identification test by the same
definition as ``identify``), for :func:`reproduction`.

Results go to ``/validate``; :func:`figures` draws Figs. 5-8 from them and
:func:`reproduction` writes the reproduction report (generated numbers).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .. import config as cfgmod
from ..config import IdentifyConfig, ValidateConfig
from ..errors import ArchiveError, ConfigError
from ..io import archive as arc
from ..model import identification as ident
from ._common import hash_groups, skip_if_current
from . import identify as idmod

COUPLINGS = ("staggered", "monolithic")
#: The paper's identified values (§4), used only for the side-by-side run and the report.
PAPER = {
    "linear": {"mass_frac": 0.60, "freq_hz": 70.0, "zeta": 0.25},
    "bilinear": {"mass_frac": 0.60, "freq_hz": 70.0, "zeta": 0.25, "x_bl_frac": 0.5,
                 "v_bl_frac": 0.5, "alpha_k": 1.1, "alpha_c": 0.5},
    "table1_n": {"T01": 242.3, "T02": 321.4, "T03": 400.1, "T04": 451.8, "T05": 500.4},
    "heights_m": {"T01": 0.3, "T02": 0.5, "T03": 0.7, "T04": 0.9, "T05": 1.1},
    "peak_error_pct": {"linear": (5.0, 13.0), "bilinear": (2.0, 10.0)},
    "interaction_pct": (3.0, 7.0),
}


# --------------------------------------------------------------------------- inputs
def _tests(f: Any) -> list[str]:
    return sorted(t for t in f["tests"] if "represent" in f["tests"][t]) if "tests" in f else []


def _models(f: Any) -> list[str]:
    return [m for m in idmod.MODELS if "identify" in f and m in f["identify"]]


def inputs(f: Any, /) -> list[str]:
    """Archive paths this stage reads (used for the input hash)."""
    paths = ["session"]
    for t in _tests(f):
        paths.append(f"tests/{t}/represent")
        rep = str(idmod._json_attr(f[f"tests/{t}/represent"], "representative"))
        for sub in ("screen", "peaks", "raw/plate"):
            paths.append(f"trials/{rep}/{sub}")
        for tid in idmod.test_trials(f, t):
            paths.append(f"trials/{tid}/peaks")
    paths += [f"identify/{m}" for m in idmod.MODELS]
    return paths


def _nrmse(meas: np.ndarray, model: np.ndarray) -> float:
    rng = float(np.max(meas) - np.min(meas))
    return float(np.sqrt(np.mean((meas - model) ** 2)) / rng) if rng > 0 else float("nan")


def _pct(model: float, ref: float) -> float:
    return 100.0 * (model - ref) / ref if ref and np.isfinite(ref) else float("nan")


def _peaks_of(f: Any, tid: str) -> dict[str, float]:
    g = f["trials"][tid]
    if "peaks" not in g:
        return {}
    a = g["peaks"].attrs
    return {k: float(a[k]) for k in ("F_max_poly", "F_B", "F_max_pulse") if k in a}


def simulate_case(si: Mapping[str, float], surface: Mapping[str, float], /, *, model: str,
                  impact_velocity: float, dt: float, coupling: str, duration: float,
                  sample_times: np.ndarray, history_step: float) -> dict[str, Any]:
    """One model on the plate and on rigid ground: peaks, samples, decimated histories."""
    from ..model import surfaces
    from ..model.simulate import simulate

    body = idmod.make_body(model, si)
    res = simulate(body, idmod.make_plate(surface), impact_velocity=impact_velocity, dt=dt,
                   duration=duration, coupling=coupling)
    rig = simulate(body, surfaces.Rigid(), impact_velocity=impact_velocity, dt=dt,
                   duration=duration, coupling=coupling)
    t = np.asarray(res.t)
    stride = max(1, int(round(history_step / dt)))
    pf = np.asarray(res.plate_force)
    return {
        "peak_plate": float(res.peak_plate_force), "peak_child": float(res.peak_child_force),
        "peak_child_rigid": float(rig.peak_child_force),
        "t_peak_plate": float(t[int(np.argmax(pf))]),
        "contact_duration": float(res.contact_duration),
        "at_samples": np.interp(sample_times, t, pf),
        "history": {"t": t[::stride], "plate_force": pf[::stride],
                    "child_force": np.asarray(res.child_force)[::stride],
                    "child_force_rigid": np.interp(t[::stride], np.asarray(rig.t),
                                                   np.asarray(rig.child_force)),
                    "x_child": np.asarray(res.x_child)[::stride],
                    "x_surface": np.asarray(res.x_surface)[::stride],
                    "x_child_rigid": np.interp(t[::stride], np.asarray(rig.t),
                                               np.asarray(rig.x_child))},
    }


def kernel_case(si: Mapping[str, float], surface: Mapping[str, float], /, *, model: str,
                impact_velocity: float, dt: float, coupling: str, duration: float,
                sample_times: np.ndarray) -> dict[str, Any]:
    """Peaks and samples of one model from the batched kernel (no histories): the
    secondary coupling scheme, where only the numbers are compared."""
    from ..model import kernel

    p = {k: np.array([v]) for k, v in si.items()}
    p["impact_velocity"] = np.array([impact_velocity])
    res = kernel.simulate_batch({**p, **{k: np.array([v]) for k, v in surface.items()}},
                                body=model, surface="plate", coupling=coupling, dt=dt,
                                duration=duration, sample_times=sample_times,
                                return_samples=True)
    rig = kernel.simulate_batch(p, body=model, surface="rigid", coupling=coupling, dt=dt,
                                duration=duration)
    return {"peak_plate": float(res.peak_plate_force[0]),
            "peak_child": float(res.peak_child_force[0]),
            "peak_child_rigid": float(rig.peak_child_force[0]),
            "t_peak_plate": float(res.t_peak_plate[0]),
            "contact_duration": float(res.contact_duration[0]),
            "at_samples": np.asarray(res.samples[0])}


def _paper_si(dummy: float, surface: Mapping[str, float], *, v_id: float, dt: float,
              coupling: str) -> dict[str, dict[str, float]]:
    """The paper's identified parameters in SI, x_max/v_max by identify's definition."""
    lin = ident.linear_space(dummy_mass=dummy)
    pl = PAPER["linear"]
    xl = np.array([[pl["mass_frac"], pl["freq_hz"], pl["zeta"]]])
    si_lin = {k: float(v[0]) for k, v in lin.to_kernel(xl).items()}
    x_max, v_max, _ = idmod.relative_maxima(idmod.make_body("linear", si_lin),
                                            idmod.make_plate(surface), impact_velocity=v_id,
                                            dt=dt, coupling=coupling)
    bil = ident.bilinear_space(dummy_mass=dummy, x_max=x_max, v_max=v_max)
    pb = PAPER["bilinear"]
    xb = np.array([[pb[n] for n in ident.BILINEAR_NAMES]])
    si_bil = {k: float(v[0]) for k, v in bil.to_kernel(xb).items()}
    return {"linear": si_lin, "bilinear": si_bil, "x_max": x_max, "v_max": v_max}


def validate_archive(f: Any, /, *, config: ValidateConfig) -> dict[str, Any]:
    """Compute the whole validation from an open archive (no writes)."""
    meta = arc.session_meta(f)
    surface = idmod.session_plate(meta, file=f.filename)
    dummy = idmod.dummy_mass(meta, file=f.filename)
    models = _models(f)
    if not models:
        raise ArchiveError("no /identify/<model> (run `pipeline identify` first)",
                           file=f.filename, field="identify")
    tests = _tests(f)
    if not tests:
        raise ArchiveError("no /tests/<T>/represent (run `pipeline represent` first)",
                           file=f.filename, field="tests")
    ids = {m: arc.read_dict(f["identify"][m]) for m in models}
    first = ids[models[0]]
    dt, primary = float(first["dt"]), str(first["coupling"])
    g = IdentifyConfig().g
    guard, base = IdentifyConfig().baseline_guard_s, IdentifyConfig().baseline_s
    si = {m: {k[:-3]: float(v) for k, v in ids[m]["parameters"].items() if k.endswith("_si")}
          for m in models}
    paper = _paper_si(dummy, surface, v_id=float(first["impact_velocity"]), dt=dt,
                      coupling=primary)
    out: dict[str, Any] = {"models": models, "tests": tests, "dt": dt,
                           "surface_mass": surface["surface_mass"],
                           "child_mass": si[models[0]]["mass"],
                           "primary_coupling": primary, "window_s": config.window_s,
                           "paper_x_max": paper["x_max"], "paper_v_max": paper["v_max"],
                           "per_test": {}}
    for t in tests:
        rg = f[f"tests/{t}/represent"]
        rep = str(idmod._json_attr(rg, "representative"))
        t_imp = idmod._impact_time(f, rep)
        mt = idmod.measured_trial(f, rep, impact_time=t_imp, window=config.window_s,
                                  baseline=base, guard=guard)
        tr = arc.read_trial(f, rep)
        tt = np.asarray(tr.plate.time) - t_imp
        sel = (tt >= -0.005) & (tt <= config.duration_s)
        pk = _peaks_of(f, rep)
        polys = [p["F_max_poly"] for p in (_peaks_of(f, x) for x in idmod.test_trials(f, t))
                 if "F_max_poly" in p]
        v = math.sqrt(2 * g * mt.drop_height)
        meas_sampled = float(np.max(mt.measured))
        entry: dict[str, Any] = {
            "trial": rep, "drop_height_m": mt.drop_height, "impact_velocity": v,
            "impact_time_s": t_imp, "measured_peak_poly": pk.get("F_max_poly", float("nan")),
            "measured_peak_sampled": meas_sampled,
            "table1_mean": float(np.mean(polys)) if polys else float("nan"),
            "table1_std": float(np.std(polys, ddof=1)) if len(polys) > 1 else float("nan"),
            "table1_n": len(polys),
            "measured_t": tt[sel], "measured_f": np.asarray(tr.plate["Fz"])[sel] - mt.tare,
            "samples_t": mt.sample_times, "samples_f": mt.measured, "models": {}}
        cases = [(m, si[m]) for m in models] + [(f"paper_{m}", paper[m]) for m in idmod.MODELS]
        for name, params in cases:
            kind = name.replace("paper_", "")
            per: dict[str, Any] = {}
            for coupling in COUPLINGS:
                if coupling == primary:
                    r = simulate_case(params, surface, model=kind, impact_velocity=v, dt=dt,
                                      coupling=coupling, duration=config.duration_s,
                                      sample_times=mt.sample_times,
                                      history_step=config.history_step_s)
                else:
                    r = kernel_case(params, surface, model=kind, impact_velocity=v, dt=dt,
                                    coupling=coupling, duration=config.duration_s,
                                    sample_times=mt.sample_times)
                s = r.pop("at_samples")
                r["peak_err_pct"] = _pct(r["peak_plate"], entry["measured_peak_poly"])
                r["peak_err_table1_pct"] = _pct(r["peak_plate"], entry["table1_mean"])
                r["peak_err_sampled_pct"] = _pct(float(np.max(s)), meas_sampled)
                r["nrmse"] = _nrmse(mt.measured, s)
                r["rss"] = float(np.sum((mt.measured - s) ** 2))
                r["interaction_pct"] = 100.0 * (r["peak_child_rigid"] - r["peak_child"]) / \
                    r["peak_child_rigid"]
                r["child_to_plate_pct"] = 100.0 * (r["peak_child"] - r["peak_plate"]) / \
                    r["peak_plate"]
                if "history" in r:
                    r["x_child_max"] = float(np.max(r["history"]["x_child"]))
                    r["x_surface_max"] = float(np.max(r["history"]["x_surface"]))
                per[coupling] = r
            a, b = per[primary], per[[c for c in COUPLINGS if c != primary][0]]
            per["coupling_diff"] = {
                k: _pct(b[k], a[k]) for k in ("peak_plate", "peak_child", "peak_child_rigid")}
            per["coupling_diff"]["nrmse_abs"] = b["nrmse"] - a["nrmse"]
            per["coupling_diff"]["interaction_pct_abs"] = b["interaction_pct"] - \
                a["interaction_pct"]
            entry["models"][name] = per
        out["per_test"][t] = entry
    out["ranges"] = _ranges(out)
    return out


def _ratio_range(out: Mapping[str, Any], m: str, prim: str) -> list[float]:
    """Min/max over heights of (peak plate displacement) / (peak child displacement)."""
    r = [out["per_test"][t]["models"][m][prim]["x_surface_max"] /
         out["per_test"][t]["models"][m][prim]["x_child_max"] for t in out["tests"]]
    return [float(min(r)), float(max(r))]


def _ranges(out: Mapping[str, Any]) -> dict[str, Any]:
    """Min/max over heights of the headline numbers, per model (primary coupling)."""
    res: dict[str, Any] = {}
    prim = out["primary_coupling"]
    names = list(out["models"]) + [f"paper_{m}" for m in idmod.MODELS]
    for m in names:
        rows = [out["per_test"][t]["models"][m] for t in out["tests"]]
        val = [t for t in out["tests"] if t != IdentifyConfig().identification_test]

        def rng(key: str, sub: str = prim, tests=out["tests"], signed: bool = False
                ) -> list[float]:
            xs = [out["per_test"][t]["models"][m][sub][key] for t in tests]
            xs = xs if signed else [abs(x) for x in xs]
            xs = [x for x in xs if np.isfinite(x)]
            return [float(min(xs)), float(max(xs))] if xs else [float("nan")] * 2

        res[m] = {"abs_peak_err_pct": rng("peak_err_pct"),
                  "abs_peak_err_pct_validation_only": rng("peak_err_pct", tests=val),
                  "abs_peak_err_sampled_pct": rng("peak_err_sampled_pct"),
                  "abs_peak_err_table1_pct": rng("peak_err_table1_pct"),
                  "nrmse": rng("nrmse"), "interaction_pct": rng("interaction_pct", signed=True),
                  "plate_to_child_displacement_pct": [
                      100 * x for x in _ratio_range(out, m, prim)],
                  "coupling_diff_peak_plate_pct": [
                      float(min(abs(r["coupling_diff"]["peak_plate"]) for r in rows)),
                      float(max(abs(r["coupling_diff"]["peak_plate"]) for r in rows))],
                  "coupling_diff_peak_child_pct": [
                      float(min(abs(r["coupling_diff"]["peak_child"]) for r in rows)),
                      float(max(abs(r["coupling_diff"]["peak_child"]) for r in rows))]}
    return res


def run(archive_path: str | Path, /, *, config: ValidateConfig | None = None,
        force: bool = False, reproduction_out: str | Path | None = None,
        figures_out: str | Path | None = None) -> dict[str, Any]:
    """Validate the identified models and store ``/validate``.

    Parameters
    ----------
    archive_path : path
    config : ValidateConfig, keyword-only
    force : bool, keyword-only
    reproduction_out : path, keyword-only
        If given, also write the reproduction report (Markdown) there.
    figures_out : path, keyword-only
        If given, also draw Figs. 5-8 as PNG into this folder.

    Returns
    -------
    dict
        The summary (:func:`summary`).

    Raises
    ------
    ArchiveError
        Missing archive or earlier stages.
    """
    config = config or ValidateConfig()
    if not (config.window_s > 0 and config.duration_s > config.window_s):
        raise ConfigError("need 0 < window_s < duration_s", field="validate.window_s")
    cfg = cfgmod.as_dict(config)
    with arc.open_read(archive_path) as f:
        ih = hash_groups(f, inputs(f))
        skipped = skip_if_current(f, "validate", config=cfg, input_hash=ih, force=force)
        result = None if skipped else validate_archive(f, config=config)
    if result is not None:
        with arc.update(archive_path) as f:
            arc.write_dict(arc.replace_group(f, "validate"), result)
            arc.write_stage_record(f, "validate", config=cfg, input_hash=ih)
    out = {**summary(archive_path), "skipped": skipped}
    if figures_out is not None:
        out["figures"] = [str(p) for p in figures(archive_path, out_dir=figures_out)]
    if reproduction_out is not None:
        arc.write_text_atomic(reproduction_out, reproduction(archive_path))
        out["reproduction"] = str(reproduction_out)
    return out


def load(archive_path: str | Path, /) -> dict[str, Any]:
    """The stored ``/validate`` as a dict. Raises ArchiveError if absent."""
    with arc.open_read(archive_path) as f:
        if "validate" not in f:
            raise ArchiveError("no /validate (run `pipeline validate` first)",
                               file=str(archive_path), field="validate")
        return arc.read_dict(f["validate"])


def summary(archive_path: str | Path, /) -> dict[str, Any]:
    """JSON-ready summary: per test and model the headline numbers, and their ranges."""
    v = load(archive_path)
    prim = v["primary_coupling"]
    per = {}
    for t in v["tests"]:
        e = v["per_test"][t]
        row = {"trial": e["trial"], "drop_height_m": e["drop_height_m"],
               "measured_peak_poly_n": e["measured_peak_poly"],
               "table1_mean_n": e["table1_mean"], "models": {}}
        for m, d in e["models"].items():
            p = d[prim]
            row["models"][m] = {"peak_plate_n": p["peak_plate"], "peak_child_n": p["peak_child"],
                                "peak_child_rigid_n": p["peak_child_rigid"],
                                "peak_err_pct": p["peak_err_pct"],
                                "peak_err_sampled_pct": p["peak_err_sampled_pct"],
                                "nrmse": p["nrmse"], "interaction_pct": p["interaction_pct"],
                                "coupling_diff_pct": d["coupling_diff"]}
        per[t] = row
    return json.loads(arc.dumps({"models": list(v["models"]), "tests": list(v["tests"]),
                                 "primary_coupling": prim, "dt": v["dt"], "per_test": per,
                                 "ranges": v["ranges"]}))


# --------------------------------------------------------------------------- figures
def figures(archive_path: str | Path, /, *, out_dir: str | Path,
            tests: tuple[str, str] = ("T02", "T04")) -> list[Path]:
    """Draw paper Figs. 5-8 as PNG files into ``out_dir`` from ``/validate``.

    Returns the written paths (``fig5_time_histories.png``, ``fig6_peaks.png``,
    ``fig7_interaction.png``, ``fig8_displacements.png``). Forces in N, time in ms,
    displacements in mm (converted for display only).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    v = load(archive_path)
    prim = v["primary_coupling"]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    shown = [t for t in tests if t in v["per_test"]] or list(v["tests"])[:2]
    models = list(v["models"])
    written: list[Path] = []

    def save(fig: Any, name: str) -> None:
        p = out_dir / name
        with arc.atomic_path(p, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=120, format="png")
            tmp.chmod(0o644)
        plt.close(fig)
        written.append(p)

    # Fig. 5: measured vs model plate force.
    fig, axs = plt.subplots(1, len(shown), figsize=(5 * len(shown), 3.6), squeeze=False)
    for ax, t in zip(axs[0], shown):
        e = v["per_test"][t]
        ax.plot(1e3 * e["measured_t"], e["measured_f"], "ko-", ms=3, lw=1, label="measured")
        for m in models:
            h = e["models"][m][prim]["history"]
            ax.plot(1e3 * h["t"], h["plate_force"], label=f"{m} model")
        ax.set(title=f"{t} ({e['drop_height_m']:.1f} m), trial {e['trial']}",
               xlabel="time after impact (ms)", ylabel="plate force (N)", xlim=(-5, 30))
        ax.legend(fontsize=8)
    fig.tight_layout()
    save(fig, "fig5_time_histories.png")

    # Fig. 6: peaks per height.
    fig, ax = plt.subplots(figsize=(6, 4))
    h = [v["per_test"][t]["drop_height_m"] for t in v["tests"]]
    ax.plot(h, [v["per_test"][t]["measured_peak_poly"] for t in v["tests"]], "ks-",
            label="measured (poly)")
    for m in models:
        ax.plot(h, [v["per_test"][t]["models"][m][prim]["peak_plate"] for t in v["tests"]],
                "o-", label=f"{m}: total (plate)")
        ax.plot(h, [v["per_test"][t]["models"][m][prim]["peak_child"] for t in v["tests"]],
                "^--", label=f"{m}: child")
    ax.set(xlabel="drop height (m)", ylabel="peak force (N)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save(fig, "fig6_peaks.png")

    # Fig. 7: child force with and without plate dynamics.
    fig, axs = plt.subplots(1, len(shown), figsize=(5 * len(shown), 3.6), squeeze=False)
    for ax, t in zip(axs[0], shown):
        for m in models:
            hh = v["per_test"][t]["models"][m][prim]["history"]
            ax.plot(1e3 * hh["t"], hh["child_force"], label=f"{m}: interactive")
            ax.plot(1e3 * hh["t"], hh["child_force_rigid"], "--", label=f"{m}: rigid ground")
        ax.set(title=t, xlabel="time after impact (ms)", ylabel="child force (N)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    save(fig, "fig7_interaction.png")

    # Fig. 8: displacements of both DOFs.
    fig, axs = plt.subplots(1, 2, figsize=(10, 3.6))
    for t in shown:
        for m in models:
            hh = v["per_test"][t]["models"][m][prim]["history"]
            axs[0].plot(1e3 * hh["t"], 1e3 * hh["x_child"], label=f"{t} {m}")
            axs[1].plot(1e3 * hh["t"], 1e3 * hh["x_surface"], label=f"{t} {m}")
    axs[0].set(title="child DOF", xlabel="time after impact (ms)",
               ylabel="displacement, down + (mm)")
    axs[1].set(title="force-plate DOF", xlabel="time after impact (ms)",
               ylabel="displacement, down + (mm)")
    for ax in axs:
        ax.legend(fontsize=8)
    fig.tight_layout()
    save(fig, "fig8_displacements.png")
    return written


# --------------------------------------------------------------------------- reproduction report
def _signed_range(v: Mapping[str, Any], m: str, key: str) -> list[float]:
    xs = [float(v["per_test"][t]["models"][m][v["primary_coupling"]][key]) for t in v["tests"]]
    return [min(xs), max(xs)]


def _fmt(x: Any, nd: int = 1) -> str:
    try:
        x = float(x)
    except (TypeError, ValueError):
        return str(x)
    return "n/a" if not np.isfinite(x) else f"{x:.{nd}f}"


def _rng(r: Any, nd: int = 1) -> str:
    sep = " to " if any(np.isfinite(x) and x < 0 for x in map(float, r)) else "–"
    return f"{_fmt(r[0], nd)}{sep}{_fmt(r[1], nd)}"


def reproduction(archive_path: str | Path, /) -> str:
    """The reproduction report (Markdown): this session's numbers beside the paper's.

    Every number of this project is read from the archive (``/identify``, ``/validate``);
    only the paper's values are constants (:data:`PAPER`). Explanations of disagreements
    cite the stored evidence (coupling-scheme differences, sampled vs polynomial peak,
    fitted time offset, repetition spread).
    """
    v = load(archive_path)
    ids = {}
    for m in v["models"]:
        ids[m] = idmod.load_result(archive_path, model=m)
    prim = v["primary_coupling"]
    tests = list(v["tests"])
    L: list[str] = []
    L.append("# Reproduction of Shahabpoor & Pavic (2017), §2–§4, on this session\n")
    L.append(f"Generated by `pipeline.stages.validate.reproduction` from `{Path(archive_path).name}`."
             f" Coupling scheme of identification and validation: **{prim}**, "
             f"dt = {v['dt']:g} s. Nothing here is tuned to the paper.\n")
    # Table 1
    L.append("## Table 1: peak measured impact force\n")
    L.append("| test | height (m) | paper F_max (N) | this session: mean F_max_poly (N) ± sd (n) | "
             "representative trial F_max_poly (N) | diff of mean vs paper (%) |")
    L.append("|---|---|---|---|---|---|")
    for t in tests:
        e = v["per_test"][t]
        p = PAPER["table1_n"].get(t, float("nan"))
        L.append(f"| {t} | {_fmt(e['drop_height_m'], 2)} | {_fmt(p)} | {_fmt(e['table1_mean'])} ± "
                 f"{_fmt(e['table1_std'])} ({int(e['table1_n'])}) | "
                 f"{_fmt(e['measured_peak_poly'])} | {_fmt(_pct(e['table1_mean'], p))} |")
    L.append("")
    # Identified parameters
    L.append("## Identified parameters (identification test "
             f"{ids[v['models'][0]]['test']})\n")
    L.append("| model | parameter | paper | this session (representative) | repetitions mean ± sd (n) |")
    L.append("|---|---|---|---|---|")
    for m in v["models"]:
        r = ids[m]
        u = r.get("uncertainty") or {}
        for n in r["names"]:
            pv = PAPER[m].get(n, float("nan"))
            scale = 100.0 if n in ("mass_frac", "zeta") else 1.0
            unit = {"mass_frac": " % of dummy", "freq_hz": " Hz", "zeta": " %"}.get(n, "")
            if u:
                st = u["parameters"][n]
                rep = f"{_fmt(scale * st['mean'], 2)} ± {_fmt(scale * st['std'], 2)} ({int(u['n'])})"
            else:
                rep = "n/a"
            L.append(f"| {m} | {n}{unit} | {_fmt(scale * pv, 2)} | "
                     f"{_fmt(scale * r['parameters'][n], 2)} | {rep} |")
        L.append(f"| {m} | cost eq. 7 (N²) | n/a | {_fmt(r['cost'], 2)} | |")
    L.append("")
    for m in v["models"]:
        r = ids[m]
        L.append(f"- {m}: impact-time offset fitted: {bool(r['time_offset_fitted'])}; fitting "
                 f"a shift of the impact instant gives {_fmt(1e6 * r['offset_study']['offset_s'])} µs "
                 f"and lowers the cost by {_fmt(r['offset_study']['cost_reduction_pct'])} %.")
        if "global" in r:
            gl = r["global"]
            cs = [x["cost"] for x in gl["restarts"]]
            L.append(f"- bilinear global search: {len(cs)} restarts, best costs "
                     f"{', '.join(_fmt(c, 2) for c in cs)} N² (relative spread "
                     f"{_fmt(100 * gl['cost_spread_rel'], 2)} %), largest parameter "
                     f"disagreement {_fmt(100 * gl['max_param_spread_scaled'])} % of its range.")
            best_c = min(cs)
            near = [x["x"] for x in gl["restarts"] if x["cost"] <= best_c * 1.02]
            spans = {n: (min(x[n] for x in near), max(x[n] for x in near)) for n in r["names"]}
            wide = [n for n in r["names"] if spans[n][1] - spans[n][0] >
                    0.1 * max(abs(spans[n][1]), 1e-12)]
            if len(near) >= 2:
                L.append("  Parameter ranges over the restarts within 2 % of the best cost: "
                         + ", ".join(f"{n} {_fmt(spans[n][0], 3)}–{_fmt(spans[n][1], 3)}"
                                     for n in r["names"]) + ".")
            if len(near) >= 2 and wide:
                L.append(f"  {len(near)} of {len(cs)} restarts end within 2 % of the best cost "
                         f"with different {', '.join(wide)} (> 10 % apart): the optimum's "
                         "*cost* is well established, "
                         "its *location* lies in a flat valley (parameters trade off). The "
                         "repetitions are seeded with the representative's optimum, so their "
                         "spread measures the data's variation around it, not this ambiguity.")
            elif len(near) >= 2:
                L.append(f"  {len(near)} of {len(cs)} restarts agree within 2 % in cost and "
                         "10 % in every parameter: good evidence of a global optimum.")
            else:
                L.append("  No other restart comes within 2 % of the best cost: the global "
                         "optimum is not confirmed; raise bilinear_restarts/maxiter.")
    L.append("")
    # Peak errors
    L.append(f"## Peak total (plate) force errors per height (Fig. 6), {prim} coupling\n")
    hdr = "| test | measured F_max_poly (N) | " + " | ".join(
        f"{m} peak (N) | {m} err (%) | {m} err sampled (%) | {m} NRMSE" for m in v["models"])
    L.append(hdr + " |")
    L.append("|---|---|" + "---|" * (4 * len(v["models"])))
    for t in tests:
        e = v["per_test"][t]
        cells = []
        for m in v["models"]:
            d = e["models"][m][prim]
            cells += [_fmt(d["peak_plate"]), _fmt(d["peak_err_pct"]),
                      _fmt(d["peak_err_sampled_pct"]), _fmt(d["nrmse"], 3)]
        L.append(f"| {t} | {_fmt(e['measured_peak_poly'])} | " + " | ".join(cells) + " |")
    L.append("")
    L.append("| model | paper |peak error| (%) | this session, all heights (%) | "
             "validation heights only (%) | sampled-vs-sampled (%) |")
    L.append("|---|---|---|---|---|")
    for m in v["models"]:
        rr = v["ranges"][m]
        pr = PAPER["peak_error_pct"][m]
        L.append(f"| {m} | {_fmt(pr[0], 0)}–{_fmt(pr[1], 0)} | {_rng(rr['abs_peak_err_pct'])} | "
                 f"{_rng(rr['abs_peak_err_pct_validation_only'])} | "
                 f"{_rng(rr['abs_peak_err_sampled_pct'])} |")
    L.append("")
    # Interaction
    L.append("## Interaction: child force with vs without the plate's dynamics (Fig. 7)\n")
    L.append("`(F_child,rigid − F_child,plate) / F_child,rigid × 100`, same child parameters.\n")
    L.append("| test | " + " | ".join(f"{m} (%)" for m in v["models"]) +
             " | paper parameters, linear (%) | paper parameters, bilinear (%) |")
    L.append("|---|" + "---|" * (len(v["models"]) + 2))
    for t in tests:
        e = v["per_test"][t]["models"]
        L.append(f"| {t} | " + " | ".join(_fmt(e[m][prim]["interaction_pct"], 2)
                                          for m in v["models"]) +
                 f" | {_fmt(e['paper_linear'][prim]['interaction_pct'], 2)} | "
                 f"{_fmt(e['paper_bilinear'][prim]['interaction_pct'], 2)} |")
    L.append(f"\nPaper: {PAPER['interaction_pct'][0]:g}–{PAPER['interaction_pct'][1]:g} %. "
             "This session: " + "; ".join(f"{m} {_rng(v['ranges'][m]['interaction_pct'], 2)} %"
                                          for m in v["models"]) + ".\n")
    L.append("Child force against the plate (total) force (Fig. 6): the peak child force is "
             + "; ".join(f"{m} {_rng(_signed_range(v, m, 'child_to_plate_pct'))} %"
                         for m in list(v["models"]) + ["paper_linear", "paper_bilinear"])
             + " relative to the peak plate force (paper: 'considerably different').\n")
    L.append("Evidence for the size of the interaction (Fig. 8): the plate DOF's peak "
             "displacement is " + "; ".join(
                 f"{m} {_rng(v['ranges'][m]['plate_to_child_displacement_pct'], 2)} %"
                 for m in list(v["models"]) + ["paper_linear"]) +
             " of the child DOF's peak displacement, and the top plate is "
             f"{_fmt(v['surface_mass'] / v['child_mass'], 0)} times heavier than the identified "
             "linear child: the child barely moves the plate during the impact, so its force "
             "can differ from the rigid-ground one only by about that fraction. A 3–7 % "
             "difference would need a plate displacement of that order of the child's.\n")
    # Paper parameters directly
    L.append("## The engine run with the paper's identified parameters\n")
    L.append(f"x_max = {_fmt(1e3 * v['paper_x_max'], 3)} mm and v_max = "
             f"{_fmt(v['paper_v_max'], 3)} m/s from the paper's linear model at the "
             "identification test (same definition as `identify`).\n")
    L.append("| test | paper Table 1 (N) | measured here (N) | linear: plate / child / rigid child (N) "
             "| bilinear: plate / child / rigid child (N) | linear err vs paper Table 1 (%) | "
             "bilinear err vs paper Table 1 (%) |")
    L.append("|---|---|---|---|---|---|---|")
    for t in tests:
        e = v["per_test"][t]
        pl, pb = e["models"]["paper_linear"][prim], e["models"]["paper_bilinear"][prim]
        p = PAPER["table1_n"].get(t, float("nan"))
        L.append(f"| {t} | {_fmt(p)} | {_fmt(e['measured_peak_poly'])} | "
                 f"{_fmt(pl['peak_plate'])} / {_fmt(pl['peak_child'])} / {_fmt(pl['peak_child_rigid'])} | "
                 f"{_fmt(pb['peak_plate'])} / {_fmt(pb['peak_child'])} / {_fmt(pb['peak_child_rigid'])} | "
                 f"{_fmt(_pct(pl['peak_plate'], p))} | {_fmt(_pct(pb['peak_plate'], p))} |")
    L.append("")
    # Coupling schemes
    L.append("## Staggered (paper's ABM) vs monolithic coupling at this time step\n")
    L.append("Relative difference monolithic − staggered, % of the primary scheme.\n")
    L.append("| model | peak plate (%) | peak child (%) |")
    L.append("|---|---|---|")
    for m in list(v["models"]) + ["paper_linear", "paper_bilinear"]:
        rr = v["ranges"][m]
        L.append(f"| {m} | {_rng(rr['coupling_diff_peak_plate_pct'], 3)} | "
                 f"{_rng(rr['coupling_diff_peak_child_pct'], 3)} |")
    L.append("")
    # Adequacy of the fits
    L.append("## How well the identified models fit at all\n")
    L.append("| model | RSS eq. 7 (N²) | RMS residual per sample (N) | pre-impact noise sd (N) | "
             "parameters at a search bound | fitted impact shift (µs) |")
    L.append("|---|---|---|---|---|---|")
    for m in v["models"]:
        r = ids[m]
        ab = ", ".join(r["at_bounds"]) or "none"
        off = r["offset_study"]
        L.append(f"| {m} | {_fmt(r['cost'], 1)} | {_fmt(r['rms_residual_n'], 2)} | "
                 f"{_fmt(r['noise_sd_n'], 3)} | {ab} | {_fmt(1e6 * off['offset_s'], 1)}"
                 + (" (at its bound)" if r["offset_at_bound"] else "") + " |")
    L.append("")
    worst = max(ids[m]["rms_residual_n"] / ids[m]["noise_sd_n"] for m in v["models"])
    if worst > 10:
        L.append(f"The residual is up to {_fmt(worst, 0)} times the measurement noise: the "
                 "misfit is structural (the model cannot represent the measured curve), not "
                 "noise. Parameters pinned at a search bound point the same way: they "
                 "compensate for something the model lacks (for instance plate parameters "
                 "that differ from the datasheet values used here, or a body that is not an "
                 "SDOF), which `pipeline diagnose` is built to locate.\n")
    else:
        L.append("The residuals are within an order of magnitude of the measurement noise.\n")
    # Explanations (conditional on the stored evidence)
    L.append("## Where the numbers disagree, and what the evidence says\n")
    pl = [abs(_pct(v["per_test"][t]["models"]["paper_linear"][prim]["peak_plate"],
                   PAPER["table1_n"][t])) for t in tests if t in PAPER["table1_n"]]
    pb = [abs(_pct(v["per_test"][t]["models"]["paper_bilinear"][prim]["peak_plate"],
                   PAPER["table1_n"][t])) for t in tests if t in PAPER["table1_n"]]
    if pl:
        L.append(f"- **the paper's own parameters against the paper's own Table 1**: this engine "
                 f"gives peak plate forces {_fmt(min(pl))}–{_fmt(max(pl))} % (linear) and "
                 f"{_fmt(min(pb))}–{_fmt(max(pb))} % (bilinear) away from Table 1, against the "
                 "paper's stated 5–13 % and 2–10 %. The coupling scheme cannot account for "
                 "the difference (table above); the paper does not give its time step or say "
                 "whether its plotted 'total force' is sampled, and its bilinear x_max/v_max "
                 "definition is reconstructed here (peak relative displacement/velocity of "
                 "the linear model in contact), so these are the unverifiable links.")
    for m in v["models"]:
        rr = v["ranges"][m]
        gap = max(abs(abs(v["per_test"][t]["models"][m][prim]["peak_err_pct"]) -
                      abs(v["per_test"][t]["models"][m][prim]["peak_err_sampled_pct"]))
                  for t in tests)
        L.append(f"- **{m} peak errors** {_rng(rr['abs_peak_err_pct'])} % against the polynomial "
                 f"peak, {_rng(rr['abs_peak_err_sampled_pct'])} % sampled-vs-sampled (model "
                 "sampled at the measured instants). The two differ by up to "
                 f"{_fmt(gap)} percentage points: that much of the error is the *definition* "
                 "of the measured peak (a polynomial through 1 kHz maxima against the model's "
                 "continuous peak), the rest is the model.")
        cd = max(abs(x) for x in rr["coupling_diff_peak_plate_pct"])
        L.append(f"- **coupling scheme ({m})**: the staggered scheme's one-step lag changes the "
                 f"peak plate force by at most {_fmt(cd, 3)} % at dt = {v['dt']:g} s, so the "
                 "scheme alone " + ("cannot" if cd < 1.0 else "can") +
                 " explain a percent-level disagreement.")
    if "linear" in ids:
        r = ids["linear"]
        pm = r["parameters"]
        u = r.get("uncertainty") or {}
        adequate = r["rms_residual_n"] < 10 * r["noise_sd_n"] and not r["at_bounds"]
        L.append(f"- **identified linear parameters** (m {_fmt(100 * pm['mass_frac'])} %, "
                 f"f {_fmt(pm['freq_hz'])} Hz, ζ {_fmt(100 * pm['zeta'])} %) against the "
                 "paper's 60 %, 70 Hz, 25 % (repetition sd "
                 + (", ".join(f"{n} {_fmt(u['parameters'][n]['std'], 3)}" for n in r['names'])
                    if u else "n/a") + "): "
                 + ("the fit reaches the noise level, so a difference beyond the spread is a "
                    "different body, not a failed fit." if adequate else
                    "the fit does not reach the noise level (previous section), so these are "
                    "the parameters of the best *compromise* of an inadequate model; they should "
                    "not be read as the body's properties."))
    for t in tests:
        if t == ids[v["models"][0]]["test"]:
            e = v["per_test"][t]["models"]
            L.append(f"- **paper parameters on this session's {t}**: RSS over the validation "
                     f"window {_fmt(e['paper_linear'][prim]['rss'], 1)} N² (linear) and "
                     f"{_fmt(e['paper_bilinear'][prim]['rss'], 1)} N² (bilinear), against "
                     + ", ".join(f"{m} {_fmt(e[m][prim]['rss'], 1)} N²" for m in v["models"])
                     + " for the identified ones (same window).")
    L.append("")
    return "\n".join(L) + "\n"

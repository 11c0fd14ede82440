"""Stage ``screen``: impact instant, impact angle and limb contact of every trial (paper §2).

Inputs: ``/session`` and, per ingested trial, ``/trials/<id>/raw`` (plate + markers).
Output: ``/trials/<id>/screen`` for every trial read at ingest (attrs ``accepted``,
``verdict``, ``reasons__json``, ``impact_time_s``, ``angle_deg``, ``limb_evidence__json``
and the onset details used by ``peaks``), see ``schemas/stages_screen_peaks_represent``.

Method
------
1. **Onset** (:func:`pipeline.dsp.find_onset`): the vertical force leaves the
   pre-impact noise band ``level + onset_k_sigma * sigma`` (baseline window
   ``baseline_s`` before the rise, robust sigma). Sub-sample instant: when the impulse has
   a point D (the plate goes into tension, as for a drop on a force plate), the ``t0`` of
   the pulse-model fit (:func:`~pipeline.dsp.fit_pulse`: the whole A-D shape
   pins the contact instant); otherwise, or if that fit is poor (residual RMS above
   ``pulse_max_rms_frac`` of the peak), the rising-edge back-extrapolation.
2. **Angle**: between the vertical and the line mid(LFHD, RFHD) -> mid(LASI, RASI) at the
   impact instant, markers interpolated linearly between the 100 Hz frames. Accepted below
   ``max_angle_deg``.
3. **Limb contact** within ``limb_window_s`` after the impact: markers LFIN/RFIN/LTOE/RTOE
   below the plate surface + ``limb_height_m``; plate evidence: a second force rise after
   D (3 ms moving mean above ``rise_frac`` of the head peak) and a centre-of-pressure jump
   farther than ``cop_jump_m`` from the head's COP. ``limb_plate_rule`` says when the plate
   alone rejects ('both', 'either', 'none').

Verdict: any definite rejection -> 'rejected'; else anything that could not be judged
(missing markers, no onset) -> 'cannot_judge'; else 'accepted'. Trials that failed at
ingest are counted as ``failed_at_ingest``; the counts add up to the archive's total.

Plate-only trials (no motion capture): with ``require_markers`` (the default, the paper's
screen) they are 'cannot_judge' with reason ``missing_markers``. With ``require_markers =
false`` the angle is not judged (NaN) and limb contact is judged from the plate alone (the
second rise and, where the plate has COP channels, the COP jump, under
``limb_plate_rule``): a trial the plate evidence clears is 'accepted' with the reason
:data:`PLATE_ONLY_REASON` recorded.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from .. import config as cfgmod
from ..config import ScreenConfig
from ..errors import ArchiveError, ConfigError, InputError
from ..io import archive as arc
from ..progress import progress
from ..trial import Trial
from . import _common
from .. import dsp as sig

STAGE = "screen"
HEAD = ("LFHD", "RFHD")
PELVIS = ("LASI", "RASI")
LIMBS = ("LFIN", "RFIN", "LTOE", "RTOE")
VERDICTS = ("accepted", "rejected", "cannot_judge")
PLATE_ONLY_REASON = ("angle not judged: no markers; limb contact judged from the plate "
                     "alone")
"""The reason recorded with a plate-only trial accepted under ``require_markers = false``."""


def inputs(f: h5py.File) -> list[str]:
    """Archive paths this stage reads: the session and each read trial's raw data."""
    return ["session"] + [f"trials/{tid}/raw" for tid in arc.trial_ids(f, status="read")]


def _input_hash(f: h5py.File) -> str:
    status = {tid: str(f["trials"][tid].attrs["status"]) for tid in arc.trial_ids(f, status=None)}
    return arc.content_hash(_common.hash_groups(f, inputs(f)), status)


def _check(config: ScreenConfig) -> None:
    if not isinstance(config, ScreenConfig):
        raise ConfigError(f"expected a ScreenConfig, got {type(config).__name__}",
                          field="screen")
    if config.limb_plate_rule not in ("both", "either", "none"):
        raise ConfigError(f"limb_plate_rule must be 'both', 'either' or 'none', got "
                          f"{config.limb_plate_rule!r}", field="screen.limb_plate_rule")
    if (config.onset_k_sigma <= 0 or config.baseline_s <= 0 or config.limb_window_s <= 0
            or config.tare_s <= 0):
        raise ConfigError("onset_k_sigma, baseline_s, limb_window_s and tare_s must be "
                          "positive", field="screen")
    if config.tare_guard_s < 0:
        raise ConfigError(f"tare_guard_s must be >= 0, got {config.tare_guard_s}",
                          field="screen.tare_guard_s")


def surface_z(trial: Trial, session: dict[str, Any]) -> tuple[float, str]:
    """Lab height of the plate's top surface (m) and where it came from."""
    plate = session.get("plate", {})
    if "surface_z_m" in plate:
        return float(plate["surface_z_m"]), "session.toml [plate] surface_z_m"
    for key in ("plates", "plate_geometry"):
        geo = trial.info.get(key)
        if isinstance(geo, list) and geo:
            geo = geo[int(trial.info.get("plate_index", 0))] if len(geo) > int(
                trial.info.get("plate_index", 0)) else geo[0]
        if isinstance(geo, dict) and "centre_m" in geo:
            return float(geo["centre_m"][2]), "FORCE_PLATFORM:CORNERS"
    return 0.0, "default (lab z = 0)"


def judge_trial(trial: Trial, /, *, config: ScreenConfig, plate_hz: float,
                plate_zeta: float, surface: tuple[float, str] = (0.0, "default")
                ) -> dict[str, Any]:
    """Screen one trial; returns the dict stored in ``/trials/<id>/screen``.

    Parameters
    ----------
    trial : Trial
        Plate (N, compression positive) and markers (m, z up).
    config : ScreenConfig
    plate_hz, plate_zeta : float
        Plate natural frequency (Hz) and damping ratio (pulse-model start values).
    surface : (float, str)
        Plate surface height in m and its source.
    """
    t, fz = trial.plate.time, trial.plate["Fz"]
    reasons: list[str] = []
    undecided: list[str] = []
    notes: list[str] = []  # recorded with an accepted verdict (what was not judged)
    out: dict[str, Any] = {"impact_time_s": float("nan"), "angle_deg": float("nan"),
                           "onset_method": "none"}
    try:
        onset = sig.find_onset(t, fz, k_sigma=config.onset_k_sigma,
                               baseline_s=config.baseline_s, edge_order=config.edge_order,
                               edge_samples=config.edge_samples)
    except InputError as exc:
        undecided.append(f"no_onset: {exc.detail}")
        return _verdict(out, reasons, undecided, {"fired": []})
    phases = sig.impact_phases(t, fz, onset=onset)
    impact, method = onset.time, f"edge (order {onset.edge_order})"
    pulse_rms = float("nan")
    if phases.iD > 0:
        pf = sig.fit_pulse(t, fz, phases=phases, level=onset.level, noise_sigma=onset.sigma,
                           plate_hz=plate_hz, plate_zeta=plate_zeta)
        pulse_rms = pf.residual_rms
        if np.isfinite(pf.value) and pf.residual_rms <= config.pulse_max_rms_frac * phases.FB:
            impact, method = pf.params["t0"], "pulse fit t0"
            phases = sig.impact_phases(t, fz, onset=_with_time(onset, impact))
    out.update({"impact_time_s": float(impact), "onset_method": method,
                "onset_index": int(onset.index), "onset_edge_time_s": float(onset.time),
                "baseline_level_N": onset.level, "noise_sigma_N": onset.sigma,
                "threshold_N": onset.threshold, "sigma_floored": onset.sigma_floored,
                "pulse_residual_rms_N": pulse_rms, "peak_sample_N": phases.FB})
    # ---- angle
    mk = trial.markers
    if mk is not None and not mk.data:
        mk = None  # a marker block without a single marker is no motion capture either
    plate_only = mk is None and not config.require_markers
    if mk is None and config.require_markers:
        undecided.append(f"missing_markers: {_common.NO_MOTION_CAPTURE}; angle and limb "
                         "contact cannot be judged from markers (set [screen] "
                         "require_markers = false to accept plate-only trials)")
    elif mk is None:
        pass  # plate-only and accepted as such: the angle is not judged (NaN)
    else:
        missing = [m for m in HEAD + PELVIS if m not in mk.data]
        if missing:
            undecided.append(f"missing_markers: {', '.join(missing)} absent; angle cannot be "
                             "judged")
        else:
            pts = {m: sig.interp_point(mk.time, mk[m], at=impact) for m in HEAD + PELVIS}
            gaps = [m for m, p in pts.items() if not np.all(np.isfinite(p))]
            if gaps:
                undecided.append(f"missing_markers: {', '.join(gaps)} have no data at the "
                                 f"impact ({impact:.4f} s); angle cannot be judged")
            else:
                ang = sig.tilt_deg(0.5 * (pts["LFHD"] + pts["RFHD"]),
                                   0.5 * (pts["LASI"] + pts["RASI"]))
                out["angle_deg"] = ang
                if not ang < config.max_angle_deg:
                    reasons.append(f"tilted: impact angle {ang:.2f} deg >= "
                                   f"{config.max_angle_deg:g} deg")
    # ---- limb contact
    stop = impact + config.limb_window_s
    ev: dict[str, Any] = {"window": {"start_s": impact, "stop_s": stop}, "surface_z_m": surface[0],
                          "surface_from": surface[1], "markers": {}, "fired": []}
    limb_missing: list[str] = []
    marker_fired = False
    for name in LIMBS:
        if mk is None or name not in mk.data:
            limb_missing.append(name)
            continue
        zmin, tmin = sig.min_height_in_window(mk.time, mk[name][:, 2], start=impact, stop=stop)
        if not np.isfinite(zmin):
            limb_missing.append(name)
            continue
        touched = bool(zmin <= surface[0] + config.limb_height_m)
        ev["markers"][name] = {"min_height_m": zmin - surface[0], "time_s": tmin,
                               "touched": touched}
        if touched:
            marker_fired = True
            ev["fired"].append(f"marker {name}")
    ev["markers_missing"] = limb_missing
    rise, t_rise = sig.second_rise(t, fz, phases=phases, level=onset.level,
                                   threshold=max(config.rise_frac * phases.FB,
                                                 config.onset_k_sigma * onset.sigma),
                                   stop=stop)
    ev["plate_second_rise"] = {"fired": rise, "time_s": t_rise}
    if "COPx" in trial.plate.data and "COPy" in trial.plate.data:
        jump, dmax, t_jump = sig.cop_jump(t, trial.plate["COPx"], trial.plate["COPy"], fz,
                                          phases=phases, level=onset.level,
                                          min_force=config.rise_frac * phases.FB,
                                          stop=stop, distance=config.cop_jump_m)
        ev["plate_cop_jump"] = {"fired": jump, "max_distance_m": dmax, "time_s": t_jump}
    else:
        jump = False
        ev["plate_cop_jump"] = {"fired": False, "max_distance_m": float("nan"),
                                "time_s": float("nan"), "note": "no COP channels"}
    if rise:
        ev["fired"].append("plate second force rise")
    if jump:
        ev["fired"].append("plate COP jump")
    rule = config.limb_plate_rule
    has_cop = "note" not in ev["plate_cop_jump"]
    # a plate-only trial on a plate without COP channels: the second rise is the only
    # evidence left, and 'both' cannot require a COP jump that cannot be measured (with
    # markers, the markers judge and 'both' keeps its meaning)
    both = rise and (jump or (plate_only and not has_cop))
    plate_fired = (rule == "both" and both) or (rule == "either" and (rise or jump))
    if marker_fired or plate_fired:
        who = [e for e in ev["fired"]]
        reasons.append(f"limb_contact: within {config.limb_window_s * 1e3:g} ms of the head "
                       f"impact ({'; '.join(who)})")
    elif plate_only and rule != "none":
        notes.append(PLATE_ONLY_REASON)
        ev["judged_by"] = "plate alone"
    elif plate_only:
        undecided.append("missing_markers: the trial has no motion capture and "
                         "limb_plate_rule = 'none' lets only markers judge limb contact")
    elif limb_missing:
        undecided.append(f"missing_markers: limb markers {', '.join(limb_missing)} missing in "
                         "the limb window; limb contact cannot be excluded")
    return _verdict(out, reasons, undecided, ev, notes)


def _tare(trial: Trial, res: dict[str, Any], config: ScreenConfig) -> dict[str, Any]:
    """The tare definition and level stored with the verdict (read by ArchiveView).

    A trial whose tare stretch is unusable cannot be analysed, so an accepted trial
    becomes 'cannot_judge' with the reason.
    """
    out: dict[str, Any] = {"tare_s": config.tare_s, "tare_guard_s": config.tare_guard_s}
    t_imp = float(res.get("impact_time_s", float("nan")))
    if not np.isfinite(t_imp):
        return out
    try:
        ta = sig.tare(trial.plate.time, trial.plate["Fz"], impact_time=t_imp,
                      window_s=config.tare_s, guard_s=config.tare_guard_s)
    except InputError as exc:
        out["tare_error"] = exc.detail
        if res.get("verdict") == "accepted":
            out.update({"accepted": False, "verdict": "cannot_judge",
                        "reasons": list(res.get("reasons", [])) + [f"tare: {exc.detail}"]})
        return out
    out.update({"tare_level_N": ta.level, "tare_noise_N": ta.noise_sd, "tare_n": ta.n})
    return out


def _with_time(onset: sig.Onset, t0: float) -> sig.Onset:
    from dataclasses import replace

    return replace(onset, time=float(t0))


def _verdict(out: dict[str, Any], reasons: list[str], undecided: list[str],
             ev: dict[str, Any], notes: list[str] = ()) -> dict[str, Any]:
    verdict = "rejected" if reasons else ("cannot_judge" if undecided else "accepted")
    # an accepted trial keeps the notes of what was not judged (a plate-only trial); a
    # refused one lists why it was refused first, then those notes
    out.update({"accepted": verdict == "accepted", "verdict": verdict,
                "reasons": reasons + undecided + list(notes), "limb_evidence": ev})
    return out


def run(archive: str | Path, /, *, config: ScreenConfig, force: bool = False) -> dict[str, Any]:
    """Screen every ingested trial and store ``/trials/<id>/screen``.

    Parameters
    ----------
    archive : path
        Session archive written by ``pipeline ingest``.
    config : ScreenConfig
    force : bool
        Re-run even if inputs and config are unchanged.

    Returns
    -------
    dict
        :func:`summary` plus ``skipped`` (bool).

    Raises
    ------
    ArchiveError
        If the archive is missing or has no session/trials.
    ConfigError
        On an invalid config.
    """
    _check(config)
    cfg = cfgmod.as_dict(config)
    with arc.open_read(archive) as f:
        h = _input_hash(f)
        if _common.skip_if_current(f, STAGE, config=cfg, input_hash=h, force=force):
            return {**summary(archive), "skipped": True}
        if not arc.trial_ids(f, status=None):
            raise ArchiveError("archive has no trials (run `pipeline ingest`)",
                               file=str(archive), field="trials")
    with arc.update(archive) as f:
        session = arc.session_meta(f)
        plate = _common.ArchiveView(f).plate
        plate_hz, plate_zeta = plate["natural_frequency_hz"], plate["damping_ratio"]
        ids = arc.trial_ids(f, status="read")
        for tid in progress(ids, label="screen"):
            trial = arc.read_trial(f, tid)
            res = judge_trial(trial, config=config, plate_hz=plate_hz, plate_zeta=plate_zeta,
                              surface=surface_z(trial, session))
            g = arc.replace_group(f["trials"][tid], STAGE)
            res.update(_tare(trial, res, config))
            ev = res.pop("limb_evidence")
            arc.write_dict(g, res)
            g.attrs["limb_evidence__json"] = arc.dumps(ev)  # one attr, as CONTRACTS.md says
        arc.write_stage_record(f, STAGE, config=cfg, input_hash=h)
    return {**summary(archive), "skipped": False}


def summary(archive: str | Path, /) -> dict[str, Any]:
    """Counts and per-trial verdicts stored by :func:`run` (JSON-ready).

    Raises
    ------
    ArchiveError
        If the stage has not run.
    """
    with arc.open_read(archive) as f:
        _common.require_stage(f, STAGE, file=str(archive))
        rows, counts, why = [], {v: 0 for v in VERDICTS}, {}
        failed = 0
        view = _common.ArchiveView(f)
        for tid in arc.trial_ids(f, status=None):
            g = f["trials"][tid]
            test = view.manifest(tid).get("test")
            if g.attrs["status"] != "read":
                failed += 1
                rows.append({"id": tid, "test": test, "verdict": "failed_at_ingest",
                             "accepted": False, "reasons": [str(g.attrs["reason"])],
                             "angle_deg": None, "impact_time_s": None, "onset_method": None,
                             "limb_evidence": {}})
                continue
            if STAGE not in g:
                raise ArchiveError("trial has no screen result; re-run `pipeline screen "
                                   "--force`", file=str(archive), trial=tid, field="screen")
            d = arc.read_dict(g[STAGE])
            counts[d["verdict"]] += 1
            for r in d["reasons"]:
                code = r.split(":", 1)[0]
                why[code] = why.get(code, 0) + 1
            rows.append({"id": tid, "test": test, "verdict": d["verdict"],
                         "accepted": bool(d["accepted"]), "reasons": d["reasons"],
                         "angle_deg": d.get("angle_deg"),
                         "impact_time_s": d.get("impact_time_s"),
                         "onset_method": d.get("onset_method"),
                         "limb_evidence": d.get("limb_evidence", {})})
        total = len(rows)
        assert total == failed + sum(counts.values())
        return {"stage": STAGE, "total": total, "failed_at_ingest": failed, **counts,
                "reasons": why, "trials": rows}


def text(s: dict[str, Any]) -> str:
    """Short human-readable summary for the CLI."""
    lines = [f"screen: {s['total']} trials: {s['accepted']} accepted, {s['rejected']} "
             f"rejected, {s['cannot_judge']} cannot judge, {s['failed_at_ingest']} failed at "
             f"ingest" + (" (unchanged, skipped)" if s.get("skipped") else "")]
    for code, n in sorted(s["reasons"].items()):
        lines.append(f"  {code}: {n}")
    for r in s["trials"]:
        # refused trials, and accepted ones with something recorded (plate-only: the
        # angle not judged)
        if r["verdict"] != "accepted" or r["reasons"]:
            ang = r["angle_deg"]
            lines.append(f"  {r['id']}: {r['verdict']}"
                         + (f" (angle {ang:.1f} deg)" if isinstance(ang, float) and
                            np.isfinite(ang) else "") + f" - {'; '.join(r['reasons'])}")
    return "\n".join(lines)

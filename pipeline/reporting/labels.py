"""Code names -> the labels people read (with units): the one mapping of the report.

The archive, the summaries and the ``--json`` documents use code names such as
``F_max_poly_mean_N``; a table or an axis shown to a person uses :func:`label` instead
(``"F_max, polynomial, mean (N)"``). :data:`LABELS` is the single mapping; a name it does
not list still gets a readable label from its unit suffix (``_N``, ``_m``, ``_s``, ``_pct``,
``_deg``, ``_hz``, ...) and underscores turned into spaces, so no table shows a raw code
name. Figures may import it too.
"""

from __future__ import annotations

import re

#: Code name -> label with its unit in parentheses (dimensionless values have none).
LABELS: dict[str, str] = {
    # trials and sessions
    "trial": "trial", "id": "trial", "trial_id": "trial", "test": "test",
    "height_m": "drop height (m)", "drop_height_m": "drop height (m)",
    "ingest": "ingest", "status": "status", "verdict": "verdict", "reasons": "reasons",
    "reason": "reason", "code": "code", "row": "manifest row", "trials": "trials",
    "angle_deg": "impact angle (deg)", "impact_time_s": "impact instant (s)",
    "onset_method": "impact found by", "rate_hz": "plate rate (Hz)",
    "rows": "manifest rows", "read": "read", "failed": "failed at ingest",
    "failed_at_ingest": "failed at ingest", "accepted": "accepted", "rejected": "rejected",
    "cannot_judge": "cannot judge", "n": "n", "warning": "warning",
    # peaks (paper Fig. 1, Table 1)
    "t_A": "t_A, contact (s)", "t_B": "t_B, max deformation (s)",
    "t_C": "t_C, secondary peak (s)", "t_D": "t_D, plate in tension (s)",
    "F_B": "F at B, sampled max (N)", "F_C": "F at C (N)",
    "F_max_poly": "F_max, polynomial (N)", "F_max_poly_sigma": "F_max, polynomial, sigma (N)",
    "F_max_pulse": "F_max, pulse fit (N)", "F_max_pulse_sigma": "F_max, pulse fit, sigma (N)",
    "F_max_poly_trusted": "polynomial trusted", "F_max_pulse_trusted": "pulse fit trusted",
    "poly_n_fitted": "polynomial samples", "n_untrusted": "not trusted",
    "F_max_poly_mean_N": "F_max, polynomial, mean (N)",
    "F_max_poly_std_N": "F_max, polynomial, sd (N)",
    "F_max_poly_mean_sd_N": "F_max, polynomial, mean ± sd (N)",
    "F_max_pulse_mean_N": "F_max, pulse fit, mean (N)",
    "F_max_pulse_std_N": "F_max, pulse fit, sd (N)",
    "F_max_pulse_mean_sd_N": "F_max, pulse fit, mean ± sd (N)",
    "F_sampled_max_mean_N": "sampled maximum, mean (N)",
    "paper_F_max_N": "paper Table 1, F_max (N)",
    "diff_paper_pct": "difference to the paper (%)",
    # represent
    "representative": "representative trial", "trials_averaged": "trials averaged",
    "rss_to_mean_N2": "squared distance to the mean (N²)",
    # identify (the search coordinates of pipeline.model.identification.space)
    "model": "model", "parameter": "parameter", "value": "value",
    "mass_frac": "child mass / dummy mass (-)", "freq_hz": "child natural frequency (Hz)",
    "zeta": "child damping ratio (-)", "x_bl_frac": "bilinear break, x / x_max (-)",
    "v_bl_frac": "bilinear break, v / v_max (-)", "alpha_k": "stiffness ratio k2/k1 (-)",
    "alpha_c": "damping ratio c2/c1 (-)",
    "mass": "child mass (kg)", "stiffness": "child stiffness (N/m)",
    "damping": "child damping (N·s/m)",
    "rep_mean": "repetitions, mean", "rep_sd": "repetitions, sd",
    "rep_mean_sd": "repetitions, mean ± sd", "paper_value": "paper §4",
    "bound_warning": "warning",
    "cost_n2": "cost, RSS (N²)", "n_samples": "cost samples", "rms_residual_n":
    "RMS residual (N)", "noise_sd_n": "noise sd (N)", "x_max_m": "peak relative "
    "displacement (m)", "v_max_m_s": "peak relative velocity (m/s)",
    "time_offset_s": "time offset (s)", "seconds": "run time (s)",
    # validate (paper Figs. 5-8)
    "measured_peak_poly_n": "measured peak, polynomial (N)",
    "measured_peak_N": "measured peak (N)",
    "peak_err_pct": "peak error (%)", "nrmse": "NRMSE (-)",
    "plate_peak_n": "model plate peak (N)", "child_peak_n": "model child peak (N)",
    "plate_peak_N": "model plate peak (N)", "child_peak_N": "model child peak (N)",
    "error_pct": "error (%)", "peak_plate_n": "model plate peak (N)",
    "peak_child_n": "model child peak (N)", "peak_child_rigid_n": "child peak, rigid ground (N)",
    "peak_err_sampled_pct": "peak error vs sampled max (%)",
    "interaction_pct": "interaction, plate vs rigid (%)", "table1_mean_n": "Table 1 mean (N)",
    "coupling_diff_pct": "staggered vs monolithic (%)",
    # diagnose
    "effect": "effect", "gap_before": "held-out gap before (N)",
    "gap_after": "held-out gap after (N)", "shrink_pct": "gap shrink (%)",
    "effect_params": "fitted effect parameters", "gap_to_noise": "gap / noise floor (-)",
    "step": "step", "gap_N": "held-out gap (N)",
    # floors (paper §5, Fig. 9)
    "sweep": "sweep", "panel": "panel",
    "building_zeta": "building floor, human damping", "raised_zeta": "raised floor, human damping",
    "building_mass": "building floor, floor mass", "raised_mass": "raised floor, floor mass",
    "building_freq": "building floor, floor frequency",
    "raised_freq": "raised floor, floor frequency", "claim": "claim (paper)",
    "ipe_max_pct": "IPE max (%)", "ipe_min_pct": "IPE min (%)",
    "ipe_max_band_pct": "IPE max, 5-20 Hz (%)", "ipe_net_max_pct": "IPE_net max (%)",
    "paper_pct": "paper (%)", "where": "where (swept value, m_h, f_h)",
    "n_peak_not_reached": "peak not reached",
    # provenance and status
    "stage": "stage", "config": "config", "input_hash": "input hash",
    "version": "version", "git_commit": "git commit", "completed_utc": "completed (UTC)",
    "item": "item", "file": "file", "note": "note", "which": "which",
    "search_range": "search range",
}

#: Unit suffixes of code names (lower case) -> the unit shown in parentheses.
UNIT_SUFFIXES: dict[str, str] = {
    "n": "N", "n2": "N²", "m": "m", "mm": "mm", "s": "s", "ms": "ms", "kg": "kg",
    "hz": "Hz", "deg": "deg", "pct": "%", "m_s": "m/s", "n_m": "N/m", "ns_m": "N·s/m",
    "utc": "UTC",
}


def label(name: str, /) -> str:
    """The label of code name ``name``: :data:`LABELS`, else derived from its unit suffix.

    Parameters
    ----------
    name : str
        A code name (``F_max_poly_mean_N``) or any column name.

    Returns
    -------
    str
        E.g. ``"F_max, polynomial, mean (N)"``; an unlisted ``gap_after_N`` becomes
        ``"gap after (N)"``; a name without underscores, or with spaces (already a label),
        is returned as it is.
    """
    if name in LABELS:
        return LABELS[name]
    if "_" not in name or " " in name:
        return name
    parts = name.split("_")
    for k in (2, 1):  # the longest unit suffix first (m_s before s)
        if len(parts) > k:
            suffix = "_".join(parts[-k:]).lower()
            if suffix in UNIT_SUFFIXES:
                stem = " ".join(parts[:-k])
                return f"{stem} ({UNIT_SUFFIXES[suffix]})"
    return re.sub(r"_+", " ", name).strip()


def is_code_name(text: str, /) -> bool:
    """True if ``text`` looks like a raw code name (``word_word``, no spaces): what a
    table header must not show."""
    return bool(re.fullmatch(r"[A-Za-z][A-Za-z0-9]*(_[A-Za-z0-9]+)+", text))


__all__ = ["LABELS", "UNIT_SUFFIXES", "label", "is_code_name"]

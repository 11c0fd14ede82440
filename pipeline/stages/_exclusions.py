"""Why a stage has no trial to work on: the one message every stage gives (issue 12).

Screen decides which trials the later stages see. When it accepted none (of the test a
stage needs), peaks, represent, identify, validate and diagnose all say the same thing:
how many trials were excluded at screen, under which verdict and first reason, how many
failed at ingest, and, for plate-only trials refused for want of motion capture, the
setting that accepts them. Re-exported by :mod:`pipeline.stages._common`.
"""

from __future__ import annotations

import json
from typing import Any

import h5py

from ..errors import ArchiveError
from ..io import archive as arc


def _require_screen(f: h5py.File) -> None:
    if arc.stage_record(f, "screen") is None:
        raise ArchiveError("screen has not run (run `pipeline screen` first)",
                           file=f.filename, field="stages/screen")


def exclusions(f: h5py.File, /, *, test: str | None = None) -> dict[str, Any]:
    """Why trials are not accepted: counts by screen verdict and reason code.

    Parameters
    ----------
    f : h5py.File
        An open archive.
    test : str, optional
        Only the trials of this test (manifest ``test``).

    Returns
    -------
    dict
        ``n_trials`` (in the archive, or of ``test``), ``accepted``, ``failed_at_ingest``,
        ``not_screened`` (read trials without a screen result), and for ``rejected`` and
        ``cannot_judge`` the number of trials (``n``) and of each first reason's code
        (``codes``: the reason that decided). 'cannot_judge' trials refused for want of
        motion capture are also counted as ``no_motion_capture``.

    Raises
    ------
    ArchiveError
        If screen has not run.
    """
    _require_screen(f)
    out: dict[str, Any] = {"n_trials": 0, "accepted": 0, "failed_at_ingest": 0,
                           "not_screened": 0, "no_motion_capture": 0,
                           "rejected": {"n": 0, "codes": {}},
                           "cannot_judge": {"n": 0, "codes": {}}}
    for tid in arc.trial_ids(f, status=None):
        g = f["trials"][tid]
        if test is not None:
            row = json.loads(g.attrs.get("manifest_row", "{}"))
            if str(row.get("test", "")) != test:
                continue
        out["n_trials"] += 1
        if g.attrs.get("status") != "read":
            out["failed_at_ingest"] += 1
            continue
        if "screen" not in g:
            out["not_screened"] += 1
            continue
        verdict = str(g["screen"].attrs.get("verdict", ""))
        if verdict == "accepted":
            out["accepted"] += 1
            continue
        if verdict not in ("rejected", "cannot_judge"):
            out["not_screened"] += 1
            continue
        reasons = json.loads(g["screen"].attrs.get("reasons__json", "[]"))
        out[verdict]["n"] += 1
        # the first reason decides (screen lists definite rejections first)
        code = str(reasons[0]).split(":", 1)[0] if reasons else "no reason recorded"
        out[verdict]["codes"][code] = out[verdict]["codes"].get(code, 0) + 1
        if verdict == "cannot_judge" and any(NO_MOTION_CAPTURE in str(r) for r in reasons):
            out["no_motion_capture"] += 1
    return out


NO_MOTION_CAPTURE = "the trial has no motion capture"
"""The words screen's ``missing_markers`` reason uses for a plate-only trial."""


def no_trials_message(f: h5py.File, /, *, test: str | None = None) -> str:
    """The one message every stage gives when screen left it no trial to work on.

    E.g. ``no trials to work on: 5 excluded at screen (5 cannot_judge: missing_markers)
    and 1 failed at ingest; 5 have no motion capture: set [screen] require_markers =
    false to accept plate-only trials``.

    Parameters
    ----------
    f : h5py.File
        An open archive (screen has run).
    test : str, optional
        The test the stage needed (e.g. identify's identification test).

    Raises
    ------
    ArchiveError
        If screen has not run.
    """
    e = exclusions(f, test=test)
    head = "no trials to work on" if test is None else f"no accepted trial of test {test}"
    if e["n_trials"] == 0:
        return f"{head}: the archive has no trials" + (
            "" if test is None else f" of test {test!r} (check the manifest's test column)")
    if e["accepted"]:
        return f"{head}: {e['accepted']} accepted"  # not expected: the caller found none
    parts = []
    for verdict in ("cannot_judge", "rejected"):
        d = e[verdict]
        if d["n"]:
            codes = ", ".join(c if len(d["codes"]) == 1 else f"{c} x{n}"
                              for c, n in sorted(d["codes"].items(), key=lambda kv: -kv[1]))
            parts.append(f"{d['n']} {verdict}: {codes}")
    n_screen = e["rejected"]["n"] + e["cannot_judge"]["n"]
    msg = f"{head}: {n_screen} excluded at screen"
    if parts:
        msg += f" ({'; '.join(parts)})"
    if e["failed_at_ingest"]:
        msg += f" and {e['failed_at_ingest']} failed at ingest"
    if e["not_screened"]:
        msg += f"; {e['not_screened']} not screened (re-run `pipeline screen --force`)"
    if e["no_motion_capture"]:
        msg += (f"; {e['no_motion_capture']} have no motion capture: set [screen] "
                "require_markers = false to accept plate-only trials")
    return msg


def require_accepted(f: h5py.File, /, *, stage: str, test: str | None = None) -> list[str]:
    """Accepted trial ids (of ``test`` if given), or an error saying why there are none.

    Raises
    ------
    ArchiveError
        If screen has not run, or no trial (of ``test``) is accepted: the message is
        :func:`no_trials_message`, prefixed with the stage.
    """
    _require_screen(f)
    ids = [t for t in arc.trial_ids(f, status="read") if "screen" in f["trials"][t]
           and bool(f["trials"][t]["screen"].attrs.get("accepted", False))]
    if test is not None:
        ids = [t for t in ids
               if str(json.loads(f["trials"][t].attrs.get("manifest_row", "{}")).get(
                   "test", "")) == test]
    if not ids:
        raise ArchiveError(f"{stage}: {no_trials_message(f, test=test)}", file=f.filename,
                           field="trials")
    return ids

"""Plate-only sessions (issue 12): trials without motion capture through screen and on.

With ``[screen] require_markers = true`` (the default, the paper's screen) such trials are
'cannot_judge' for ``missing_markers``, and every later stage says that it has no trial
to work on, how many were excluded and why (one message, from
``pipeline.stages._common.no_trials_message``). With ``require_markers = false`` they are
accepted with the reason recorded, the angle NaN, and limb contact judged from the plate.
"""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.config import (DiagnoseConfig, IdentifyConfig, PeaksConfig, RepresentConfig,
                             ScreenConfig)
from pipeline.errors import ArchiveError
from pipeline.io import archive as arc
from pipeline.stages import diagnose, identify, peaks, represent, screen, validate
from pipeline.stages._common import ArchiveView, exclusions, no_trials_message
from pipeline.trial import TimeSeries, Trial

from trial_factory import make_trial, write_archive

FAST = PeaksConfig(bootstrap_n=4)
PLATE_ONLY = ScreenConfig(require_markers=False)
EXCLUDED = (r"no trials to work on: 4 excluded at screen \(3 cannot_judge: "
            r"missing_markers; 1 rejected: limb_contact\) and 1 failed at ingest; 3 have no "
            r"motion capture: set \[screen\] require_markers = false")


@pytest.fixture(scope="module")
def plate_only(tmp_path_factory):
    """Three clean drops and one limb strike (RTOE at 12 ms), none with markers, and one
    trial that failed at ingest."""
    trials = [make_trial(f"T02_0{i}", seed=60 + i, markers=False)[0] for i in range(3)]
    trials.append(make_trial("T02_03", seed=63, markers=False, limb="RTOE")[0])
    path = tmp_path_factory.mktemp("plate_only") / "a.h5"
    write_archive(path, trials, failed=("T02_99",))
    return path


@pytest.fixture()
def fresh(plate_only, tmp_path):
    dst = tmp_path / "a.h5"
    shutil.copyfile(plate_only, dst)
    return dst


def _rows(s):
    return {r["id"]: r for r in s["trials"]}


def test_default_requires_markers_and_later_stages_say_why(fresh):
    s = screen.run(fresh, config=ScreenConfig())
    rows = _rows(s)
    assert (s["accepted"], s["rejected"], s["cannot_judge"], s["failed_at_ingest"]) == (0, 1, 3, 1)
    for tid in ("T02_00", "T02_01", "T02_02"):
        assert rows[tid]["verdict"] == "cannot_judge"
        assert rows[tid]["reasons"][0].startswith("missing_markers: the trial has no motion "
                                                  "capture")
        assert "require_markers = false" in rows[tid]["reasons"][0]  # the fix is named
    assert rows["T02_03"]["verdict"] == "rejected"  # the plate alone saw the limb
    assert "missing_markers" in screen.text(s)

    p = peaks.run(fresh, config=FAST)
    assert p["n_trials"] == 0
    assert p["message"].startswith("no trials to work on: 4 excluded at screen")
    with arc.open_read(fresh) as f:
        assert p["message"] == no_trials_message(f)
        e = exclusions(f)
    assert e["cannot_judge"] == {"n": 3, "codes": {"missing_markers": 3}}
    assert e["rejected"] == {"n": 1, "codes": {"limb_contact": 1}}
    assert (e["n_trials"], e["failed_at_ingest"], e["no_motion_capture"]) == (5, 1, 3)
    import re
    assert re.match(EXCLUDED, p["message"]), p["message"]
    assert p["message"] in peaks.text(p)

    r = represent.run(fresh, config=RepresentConfig())
    assert r["tests"] == {} and r["message"] == p["message"]
    assert p["message"] in represent.text(r)
    with pytest.raises(ArchiveError, match=r"identify: no accepted trial of test T02: 4 "
                                           r"excluded at screen \(3 cannot_judge"):
        identify.run(fresh, config=IdentifyConfig(repetitions=False))
    with pytest.raises(ArchiveError, match="validate: " + EXCLUDED):
        validate.run(fresh)
    with pytest.raises(ArchiveError, match="diagnose: " + EXCLUDED):
        diagnose.run(fresh, config=DiagnoseConfig())


def test_cli_peaks_prints_why_there_is_nothing(fresh):
    screen.run(fresh, config=ScreenConfig())
    res = CliRunner().invoke(app, ["peaks", str(fresh)])
    assert res.exit_code == 0, res.output
    assert "no trials to work on: 4 excluded at screen" in res.stdout
    res = CliRunner().invoke(app, ["identify", str(fresh), "--model", "linear"])
    assert res.exit_code == 1
    assert "no accepted trial of test T02: 4 excluded at screen" in res.stderr


def test_require_markers_false_accepts_plate_only_trials(fresh):
    s = screen.run(fresh, config=PLATE_ONLY)
    rows = _rows(s)
    assert (s["accepted"], s["rejected"], s["cannot_judge"]) == (3, 1, 0)
    for tid in ("T02_00", "T02_01", "T02_02"):
        r = rows[tid]
        assert r["verdict"] == "accepted"
        assert r["reasons"] == [screen.PLATE_ONLY_REASON]
        assert r["reasons"] == ["angle not judged: no markers; limb contact judged from the "
                                "plate alone"]
        assert math.isnan(r["angle_deg"])
        assert r["limb_evidence"]["judged_by"] == "plate alone"
        assert r["onset_method"] == "pulse fit t0"
    # the limb strike is found by the plate alone: second rise and COP jump ('both')
    assert rows["T02_03"]["verdict"] == "rejected"
    assert rows["T02_03"]["limb_evidence"]["fired"] == ["plate second force rise",
                                                        "plate COP jump"]
    txt = screen.text(s)
    assert "angle not judged: 3" in txt  # the reason code is counted ...
    assert f"T02_00: accepted - {screen.PLATE_ONLY_REASON}" in txt  # ... and listed
    p = peaks.run(fresh, config=FAST)
    assert p["n_trials"] == 3 and "message" not in p
    assert all(r["F_max_pulse_trusted"] for r in p["trials"])
    r = represent.run(fresh, config=RepresentConfig())
    assert r["tests"]["T02"]["n"] == 3 and "message" not in r
    with arc.open_read(fresh) as f:
        assert ArchiveView(f).require_accepted(stage="test") == ["T02_00", "T02_01", "T02_02"]


def _without_cop(tr: Trial) -> Trial:
    data = {k: v for k, v in tr.plate.data.items() if not k.startswith("COP")}
    units = {k: tr.plate.units[k] for k in data}
    return Trial(tr.trial_id, TimeSeries(tr.plate.time, data, units, tr.plate.rate), None,
                 tr.events, tr.info)


def test_plate_without_cop_judges_limb_by_the_second_rise(tmp_path):
    """A plate-only trial on a plate without COP channels: 'both' cannot ask for a COP
    jump, so the second rise alone rejects; a clean drop is still accepted."""
    limb = _without_cop(make_trial("T02_01", seed=70, markers=False, limb="LFIN")[0])
    clean = _without_cop(make_trial("T02_02", seed=71, markers=False)[0])
    write_archive(tmp_path / "a.h5", [limb, clean])
    rows = _rows(screen.run(tmp_path / "a.h5", config=PLATE_ONLY))
    assert rows["T02_01"]["verdict"] == "rejected"
    assert rows["T02_01"]["limb_evidence"]["fired"] == ["plate second force rise"]
    assert rows["T02_01"]["limb_evidence"]["plate_cop_jump"]["note"] == "no COP channels"
    assert rows["T02_02"]["verdict"] == "accepted"
    # markers only ('none'): without markers limb contact cannot be judged at all
    rows = _rows(screen.run(tmp_path / "a.h5", config=ScreenConfig(require_markers=False,
                                                                     limb_plate_rule="none")))
    for r in rows.values():
        assert r["verdict"] == "cannot_judge"
        assert "limb_plate_rule = 'none'" in r["reasons"][0]


def test_partial_markers_are_still_cannot_judge(tmp_path):
    """require_markers = false is about trials without motion capture: a trial whose
    mocap lost the pelvis markers is not silently accepted."""
    tr, _ = make_trial("T02_01", seed=72, drop_markers=("LASI", "RASI"))
    write_archive(tmp_path / "a.h5", [tr])
    r = screen.run(tmp_path / "a.h5", config=PLATE_ONLY)["trials"][0]
    assert r["verdict"] == "cannot_judge"
    assert r["reasons"][0].startswith("missing_markers: LASI, RASI absent")


def test_no_trials_message_per_test_and_empty_archive(fresh):
    screen.run(fresh, config=PLATE_ONLY)
    with arc.open_read(fresh) as f:
        assert no_trials_message(f, test="T05") == (
            "no accepted trial of test T05: the archive has no trials of test 'T05' (check "
            "the manifest's test column)")
        with pytest.raises(ArchiveError, match="represent: no accepted trial of test T05"):
            ArchiveView(f).require_accepted("T05", stage="represent")
    assert np.isfinite(_rows(screen.summary(fresh))["T02_00"]["impact_time_s"])

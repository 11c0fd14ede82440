"""Export stage (pipeline.stages.export): every channel, count and value of the archive."""

from __future__ import annotations

import json

import h5py
import jsonschema
import numpy as np
import pytest
from numpy.testing import assert_allclose

from pipeline.config import ExportConfig
from pipeline.errors import ArchiveError
from pipeline.io import archive as arc
from pipeline.io import mcaplog
from pipeline.stages import export
from pipeline.stages._common import ArchiveView

from _tiny_archive import make_archive


@pytest.fixture()
def tiny(tmp_path):
    return make_archive(tmp_path / "tiny.h5")


def test_every_channel_count_and_value_round_trips(tiny, tmp_path):
    out = tmp_path / "s.mcap"
    res = export.run(tiny, out=out, config=ExportConfig())
    got = mcaplog.read(out)
    assert res["messages"] == {k: len(v) for k, v in got.items()}
    with h5py.File(tiny, "r") as f:
        bases = export.time_bases(f, gap_s=1.0)
        read_ids = arc.trial_ids(f)
        all_ids = arc.trial_ids(f, status=None)
        assert [m["trial_id"] for _, m in got["/trial"]] == all_ids
        failed = [m for _, m in got["/trial"] if m["status"] == "failed"]
        assert [m["trial_id"] for m in failed] == ["T02_03"]
        assert "not a C3D file" in failed[0]["reason"]
        n_plate = n_frames = 0
        for tid in read_ids:
            tr = arc.read_trial(f, tid)
            origin = bases[tid][0]
            plate = [(t, m) for t, m in got["/plate"] if m["trial_id"] == tid]
            assert len(plate) == tr.plate.n
            n_plate += tr.plate.n
            for ch in ("Fx", "Fy", "Fz", "Mx", "My", "Mz", "COPx", "COPy"):
                vals = np.array([np.nan if m[ch] is None else m[ch] for _, m in plate])
                np.testing.assert_array_equal(vals, tr.plate[ch])  # exact, NaN where unloaded
            times = np.array([t for t, _ in plate])
            np.testing.assert_array_equal(times, np.round((origin + tr.plate.time) * 1e9))
            frames = [m for _, m in got["/markers"] if m["trial_id"] == tid]
            assert len(frames) == tr.markers.n
            n_frames += tr.markers.n
            scenes = [(t, m) for t, m in got["/markers/scene"]
                      if m["entities"][0]["metadata"][0]["value"] == tid]
            assert [t for t, _ in scenes] == [t for t, m in got["/markers"]
                                              if m["trial_id"] == tid]
            for (t, sc), fr in zip(scenes, frames):
                ent = sc["entities"][0]
                assert ent["timestamp"]["sec"] * 10**9 + ent["timestamp"]["nsec"] == t
                shown = {tuple(s["pose"]["position"][c] for c in "xyz") for s in ent["spheres"]}
                assert shown == {tuple(p[c] for c in "xyz") for p in fr["markers"].values()
                                 if p is not None}
            for name, arr in tr.markers.data.items():
                vals = np.array([[np.nan] * 3 if fr["markers"][name] is None else
                                 [fr["markers"][name][c] for c in "xyz"] for fr in frames])
                np.testing.assert_array_equal(vals, arr)
            peaks = arc.read_dict(f["trials"][tid]["peaks"]) if "peaks" in f["trials"][tid] \
                else {}
            ev = {m["name"]: m["t"] for _, m in got["/events"] if m["trial_id"] == tid}
            assert ev.get("impact") == arc.read_dict(f["trials"][tid]["screen"])["impact_time_s"]
            for p in "ABCD":
                assert ev.get(p) == peaks.get(f"t_{p}")
        assert len(got["/plate"]) == n_plate and len(got["/markers"]) == n_frames
        assert len(got["/markers/scene"]) == n_frames
        # models of the representative trial T02_02 (from the stored histories)
        rep = "T02_02"
        impact = arc.read_dict(f["trials"][rep]["screen"])["impact_time_s"]
        for model, group in (("linear", "identify/linear"), ("bilinear", "identify/bilinear")):
            h = arc.read_dict(f[group]["history"]["T02"])
            assert {m["trial_id"] for _, m in got[f"/model/{model}"]} == {"T01_01", rep}
            msgs = [(t, m) for t, m in got[f"/model/{model}"] if m["trial_id"] == rep]
            assert len(msgs) == h["t"].size
            np.testing.assert_array_equal([m["plate_force"] for _, m in msgs], h["plate_force"])
            np.testing.assert_array_equal([m["child_force"] for _, m in msgs], h["child_force"])
            assert_allclose([t for t, _ in msgs],
                            (bases[rep][0] + impact + h["t"]) * 1e9, rtol=0, atol=1)
            # residual = tared measured - simulated at the measured samples in the history
            tr = arc.read_trial(f, rep)
            t_rel = tr.plate.time - impact
            keep = (t_rel >= h["t"][0]) & (t_rel <= h["t"][-1])
            res_msgs = [(t, m) for t, m in got[f"/residual/{model}"] if m["trial_id"] == rep]
            assert len(res_msgs) == int(keep.sum())
            meas = np.array([m["measured"] for _, m in res_msgs])
            # the one tare (the fixture's screen recorded tare_s = 0.09 s ending
            # tare_guard_s = 2 ms before impact)
            tare = tr.plate["Fz"][(tr.plate.time <= impact - 0.002)
                                  & (tr.plate.time >= impact - 0.092)].mean()
            assert_allclose(tare, ArchiveView(f).tare(rep).level, rtol=1e-12)
            assert_allclose(meas, tr.plate["Fz"][keep] - tare, rtol=0, atol=1e-12)
            sim = np.interp(t_rel[keep], h["t"], h["plate_force"])
            assert_allclose([m["residual"] for _, m in res_msgs], meas - sim, rtol=0,
                            atol=1e-12)
        # the diagnosis's augmented model, on the trial its curve names
        c = arc.read_dict(f["diagnose/linear/curves/0.5"])
        msgs = got["/model/augmented_linear"]
        np.testing.assert_array_equal([m["plate_force"] for _, m in msgs], c["augmented"])
        assert all(m["child_force"] is None and m["trial_id"] == "T02_02" for _, m in msgs)
        res_msgs = got["/residual/augmented_linear"]
        np.testing.assert_array_equal([m["residual"] for _, m in res_msgs],
                                      c["measured"] - c["augmented"])
        assert_allclose([t for t, _ in res_msgs], (bases[rep][0] + impact + c["t"]) * 1e9,
                        rtol=0, atol=1)
    assert res["models"] == ["augmented_linear", "bilinear", "linear"]


def test_trials_have_distinct_non_overlapping_time_bases(tiny, tmp_path):
    out = tmp_path / "s.mcap"
    export.run(tiny, out=out)
    got = mcaplog.read(out)
    spans = {}
    for topic in ("/plate", "/markers"):
        for t, m in got[topic]:
            lo, hi = spans.get(m["trial_id"], (t, t))
            spans[m["trial_id"]] = (min(lo, t), max(hi, t))
    ordered = sorted(spans.values())
    for (lo1, hi1), (lo2, _hi2) in zip(ordered, ordered[1:]):
        assert lo2 - hi1 >= 1e9  # at least the 1 s gap between trials
    starts = {m["trial_id"]: m["log_offset_s"] for _, m in got["/trial"]}
    for tid, (lo, _hi) in spans.items():
        assert lo == round(starts[tid] * 1e9)


def test_messages_validate_against_their_schemas(tiny, tmp_path):
    from mcap.reader import make_reader

    out = tmp_path / "s.mcap"
    export.run(tiny, out=out)
    seen, validators = set(), {}
    with open(out, "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            msg = json.loads(message.data)
            if schema.name not in validators:
                validators[schema.name] = jsonschema.Draft202012Validator(json.loads(schema.data))
            validators[schema.name].validate(msg)
            ts = msg["entities"][0]["timestamp"] if "entities" in msg else msg["timestamp"]
            assert ts["sec"] * 10**9 + ts["nsec"] == message.log_time
            seen.add(channel.topic)
    assert {"/trial", "/plate", "/markers", "/events", "/model/linear",
            "/residual/linear", "/model/augmented_linear"} <= seen


def test_rerun_is_skipped_when_unchanged_and_redone_when_the_archive_changes(tiny, tmp_path):
    out = tmp_path / "s.mcap"
    first = export.run(tiny, out=out)
    assert first["skipped"] is False
    mtime = out.stat().st_mtime_ns
    again = export.run(tiny, out=out)
    assert again["skipped"] is True and out.stat().st_mtime_ns == mtime
    assert again["messages"] == first["messages"]
    assert export.run(tiny, out=out, config=ExportConfig(markers=False))["skipped"] is False
    assert not {"/markers", "/markers/scene"} & set(mcaplog.read(out))
    with arc.update(tiny) as f:
        del f["diagnose"]
    redo = export.run(tiny, out=out, config=ExportConfig(markers=False))
    assert redo["skipped"] is False and redo["models"] == ["bilinear", "linear"]


def test_archive_without_stage_groups_exports_raw_streams_only(tmp_path):
    p = make_archive(tmp_path / "raw.h5", stages=())
    res = export.run(p, out=tmp_path / "r.mcap")
    assert set(res["messages"]) == {"/trial", "/plate", "/markers", "/markers/scene", "/events"}
    assert res["messages"]["/events"] == 0 and res["models"] == []


def test_a_representative_without_a_tare_stretch_is_an_error_not_a_zero_tare(tmp_path):
    p = make_archive(tmp_path / "t.h5")
    with arc.update(p) as f:  # a tare stretch longer than the recording before the impact
        f["trials"]["T02_02"]["screen"].attrs["tare_guard_s"] = 0.5
    with pytest.raises(ArchiveError, match="T02_02"):
        export.run(p, out=tmp_path / "t.mcap")
    assert not (tmp_path / "t.mcap").exists()


def test_missing_archive_is_a_clear_error(tmp_path):
    with pytest.raises(ArchiveError, match="archive not found"):
        export.run(tmp_path / "none.h5", out=tmp_path / "x.mcap")
    assert not (tmp_path / "x.mcap").exists()

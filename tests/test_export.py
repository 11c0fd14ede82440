"""Export stage (pipeline.stages.export): every channel, count and value of the archive."""

from __future__ import annotations

import json

import h5py
import jsonschema
import numpy as np
import pytest
from foxglove_schemas_protobuf.Log_pb2 import Log
from google.protobuf.unknown_fields import UnknownFieldSet
from numpy.testing import assert_allclose
from scipy.spatial.transform import Rotation

from pipeline.config import ExportConfig
from pipeline.errors import ArchiveError
from pipeline.io import archive as arc
from pipeline.io import mcaplog
from pipeline.stages import _mcap_channels as _mcap
from pipeline.stages import export
from pipeline.stages._common import ArchiveView

from _tiny_archive import make_archive


@pytest.fixture()
def tiny(tmp_path):
    return make_archive(tmp_path / "tiny.h5")


def _meta(entity) -> dict[str, str]:
    return {kv.key: kv.value for kv in entity.metadata}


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
                      if _meta(m.entities[0])["trial_id"] == tid]
            assert [t for t, _ in scenes] == [t for t, m in got["/markers"]
                                              if m["trial_id"] == tid]
            for (t, sc), fr in zip(scenes, frames):
                (ent,) = sc.entities
                assert ent.timestamp.ToNanoseconds() == t and ent.frame_id == "lab"
                shown = [(s.pose.position.x, s.pose.position.y, s.pose.position.z)
                         for s in ent.spheres]
                assert shown == [tuple(p[c] for c in "xyz") for p in fr["markers"].values()
                                 if p is not None]  # exact, gaps left out
            for name, arr in tr.markers.data.items():
                vals = np.array([[np.nan] * 3 if fr["markers"][name] is None else
                                 [fr["markers"][name][c] for c in "xyz"] for fr in frames])
                np.testing.assert_array_equal(vals, arr)
            peaks = arc.read_dict(f["trials"][tid]["peaks"]) if "peaks" in f["trials"][tid] \
                else {}
            # events: foxglove.Log "<trial> <name> at t = ... s" at the event's own instant
            ev = {m.message.split(" ")[1]: t for t, m in got["/events"]
                  if m.message.startswith(f"{tid} ") and " at t = " in m.message}
            impact = arc.read_dict(f["trials"][tid]["screen"])["impact_time_s"]
            assert ev.pop("impact") == round((origin + impact) * 1e9)
            assert ev == {p: round((origin + peaks[f"t_{p}"]) * 1e9) for p in "ABCD"
                          if f"t_{p}" in peaks}
            if peaks:  # /peaks: one flat message at the impact instant, the stored numbers
                ((t_pk, pk),) = [(t, m) for t, m in got["/peaks"] if m["trial_id"] == tid]
                assert t_pk == round((origin + impact) * 1e9)
                assert {k: v for k, v in pk.items() if k[:2] in ("F_", "t_")} == {
                    k: v for k, v in peaks.items() if k[:2] in ("F_", "t_")}
        assert len(got["/plate"]) == n_plate and len(got["/markers"]) == n_frames
        assert len(got["/markers/scene"]) == n_frames
        verdicts = [m for _, m in got["/events"] if m.name == "pipeline.screen"
                    and " at t = " not in m.message]
        assert [(m.message.split(":")[0], m.level) for m in verdicts] == [
            ("T01_01", Log.INFO), ("T02_01", Log.INFO), ("T02_02", Log.WARNING)]
        assert "angle 7.2 deg > 5 deg" in verdicts[2].message
        (failed_log,) = [m for _, m in got["/events"] if m.level == Log.ERROR]
        assert failed_log.message == "T02_03: ingest failed: file bad.c3d: not a C3D file"
        assert len(got["/peaks"]) == 2  # T02_02 was rejected: no peaks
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


def _unknown_fields(msg) -> list[str]:
    """Names of the (sub)messages of ``msg`` that hold bytes their schema does not define."""
    out = [msg.DESCRIPTOR.full_name] if len(UnknownFieldSet(msg)) else []
    for fd, value in msg.ListFields():
        if fd.message_type is not None:
            for sub in (value if fd.is_repeated else [value]):
                out += _unknown_fields(sub)
    return out


def test_every_message_validates_against_its_registered_schema(tiny, tmp_path):
    from mcap.reader import make_reader

    out = tmp_path / "s.mcap"
    export.run(tiny, out=out)
    assert mcaplog.header(out)["profile"] == "foxglove"
    seen, validators, classes = {}, {}, {}
    with open(out, "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            seen[channel.topic] = schema.name
            if schema.encoding == "jsonschema":
                assert channel.message_encoding == "json"
                if schema.id not in validators:
                    validators[schema.id] = jsonschema.Draft202012Validator(
                        json.loads(schema.data))
                msg = json.loads(message.data)
                validators[schema.id].validate(msg)
                ts = msg["timestamp"]["sec"] * 10**9 + msg["timestamp"]["nsec"]
                assert ts == message.log_time
                continue
            # protobuf: the official Foxglove descriptors, every byte a field of the schema
            assert (schema.encoding, channel.message_encoding) == ("protobuf", "protobuf")
            if schema.id not in classes:
                official = mcaplog.foxglove_class(schema.name)
                assert schema.data == mcaplog.descriptor_set(official)
                classes[schema.id] = mcaplog.schema_class(schema.name, schema.data)
            msg = classes[schema.id].FromString(message.data)
            assert _unknown_fields(msg) == [], (channel.topic, message.log_time)
            stamps = [e.timestamp for e in msg.entities] if schema.name == \
                "foxglove.SceneUpdate" else [msg.timestamp]
            assert stamps and all(s.ToNanoseconds() == message.log_time for s in stamps)
    assert seen == {"/trial": "pipeline.TrialInfo", "/plate": "pipeline.PlateSample",
                    "/peaks": "pipeline.TrialPeaks", "/events": "foxglove.Log",
                    "/tf": "foxglove.FrameTransform", "/plate/scene": "foxglove.SceneUpdate",
                    "/markers": "pipeline.MarkerFrame", "/markers/scene": "foxglove.SceneUpdate",
                    **{f"/model/{m}": "pipeline.ModelSample"
                       for m in ("linear", "bilinear", "augmented_linear")},
                    **{f"/residual/{m}": "pipeline.Residual"
                       for m in ("linear", "bilinear", "augmented_linear")}}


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
    assert set(res["messages"]) == {"/trial", "/plate", "/peaks", "/events", "/tf",
                                    "/plate/scene", "/markers", "/markers/scene"}
    assert res["messages"]["/peaks"] == 0 and res["models"] == []
    # no screen, no peaks: the only events are the ingest failure
    assert res["messages"]["/events"] == 1 and res["messages"]["/tf"] == 3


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


# --------------------------------------------------------------------------- the 3D scene
#: The synthetic session's plate (the real Vicon file's plate 2 layout): centre (0.2, 0.3,
#: 0) m, plate x = -lab x, y = lab y, z = -lab z.
PLATE = {"centre_m": [0.2, 0.3, 0.0], "rotation": [[-1, 0, 0], [0, 1, 0], [0, 0, -1]],
         "axes_from": "FORCE_PLATFORM:CORNERS"}
CORNERS = [[0.0, 0.6, 0.0], [0.4, 0.6, 0.0], [0.4, 0.0, 0.0], [0.0, 0.0, 0.0]]


def _set_plate(path, tid, plate):
    with arc.update(path) as f:
        g = f["trials"][tid]
        info = json.loads(g.attrs["info"])
        info.update({"plates": [plate], "plate_index": 0})
        g.attrs["info"] = arc.dumps(info)


def _lab(tf, points):
    """Plate-frame points in the lab through a foxglove.FrameTransform."""
    q = tf.rotation
    r = Rotation.from_quat([q.x, q.y, q.z, q.w])  # scalar-last, as Foxglove's Quaternion
    t = np.array([tf.translation.x, tf.translation.y, tf.translation.z])
    return r.apply(np.asarray(points, float)) + t


@pytest.fixture()
def scene(tmp_path):
    """The tiny archive with plate geometry: T01_01 with corners, T02_01 with centre and
    axes only (outline from the BP400600 model), T02_02 with none (ingest gave none)."""
    p = make_archive(tmp_path / "g.h5")
    _set_plate(p, "T01_01", {**PLATE, "corners_m": CORNERS})
    _set_plate(p, "T02_01", PLATE)
    out = tmp_path / "g.mcap"
    export.run(p, out=out)
    return p, out


def test_a_transform_lab_to_plate_precedes_everything_drawn_in_the_plate_frame(scene):
    from mcap.reader import make_reader

    _p, out = scene
    have_plate_tf, n_plate_frame = False, 0
    with open(out, "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages(log_time_order=True):
            if schema.name == "foxglove.FrameTransform":
                tf = mcaplog.schema_class(schema.name, schema.data).FromString(message.data)
                assert (tf.parent_frame_id, tf.child_frame_id) == ("lab", "plate")
                have_plate_tf = True
            elif schema.name == "foxglove.SceneUpdate":
                sc = mcaplog.schema_class(schema.name, schema.data).FromString(message.data)
                for e in sc.entities:
                    assert e.frame_id in ("lab", "plate")  # lab is the root frame
                    if e.frame_id == "plate":
                        assert have_plate_tf, message.log_time
                        n_plate_frame += 1
    assert n_plate_frame == 3  # one outline per read trial


def test_the_plate_outline_is_the_plate_geometry(scene):
    _p, out = scene
    got = mcaplog.read(out, topics=["/tf", "/plate/scene", "/trial"])
    start = {m["trial_id"]: round(m["log_offset_s"] * 1e9) for _, m in got["/trial"]}
    tfs = {t: m for t, m in got["/tf"]}
    outlines = [(t, m.entities[0]) for t, m in got["/plate/scene"]
                if m.entities[0].id == "plate_outline"]
    sx, sy = 0.4, 0.6  # session.toml [plate] model = "AMTI BP400600"
    expected = {"T01_01": (CORNERS, "FORCE_PLATFORM:CORNERS"),
                "T02_01": ([[0.2 - sx / 2, 0.3 + sy / 2, 0], [0.2 + sx / 2, 0.3 + sy / 2, 0],
                            [0.2 + sx / 2, 0.3 - sy / 2, 0], [0.2 - sx / 2, 0.3 - sy / 2, 0]],
                           "plate model AMTI BP400600"),
                "T02_02": ([[sx / 2, sy / 2, 0], [-sx / 2, sy / 2, 0], [-sx / 2, -sy / 2, 0],
                            [sx / 2, -sy / 2, 0]], "plate model AMTI BP400600")}
    assert [_meta(e)["trial_id"] for _, e in outlines] == list(expected)
    for t, e in outlines:
        tid = _meta(e)["trial_id"]
        assert t == start[tid] and t in tfs  # the trial's own transform, at its start
        (line,) = e.lines
        assert line.type == line.LINE_LOOP and len(line.points) == 4
        pts = _lab(tfs[t], [(p.x, p.y, p.z) for p in line.points])
        corners, size_from = expected[tid]
        assert_allclose(pts, corners, rtol=0, atol=1e-12)
        assert _meta(e)["size_from"] == size_from
        # finite: the outline lives for its trial's recording and then goes
        assert 0 < e.lifetime.ToNanoseconds() <= round(0.399 * 1e9) + 1
    tf_plate = tfs[outlines[1][0]]
    assert_allclose(_lab(tf_plate, [[0, 0, 1]]), [[0.2, 0.3, -1.0]], atol=1e-12)  # z down


def test_the_grf_arrow_sits_at_the_cop_along_the_force_with_the_stated_scale(scene):
    p, out = scene
    got = mcaplog.read(out, topics=["/plate", "/plate/scene"])
    arrows = {t: m.entities[0] for t, m in got["/plate/scene"] if m.entities[0].id == "grf"}
    plate = {t: m for t, m in got["/plate"]}
    loaded = [t for t, m in plate.items() if m["COPx"] is not None]
    assert sorted(arrows) == sorted(loaded) and len(arrows) > 20  # one per loaded sample
    with h5py.File(p, "r") as f:
        surface_z = {tid: (PLATE["centre_m"][2] if tid != "T02_02" else 0.0)
                     for tid in arc.trial_ids(f)}
    for t, e in arrows.items():
        m = plate[t]
        meta = _meta(e)
        scale = float(meta["scale_m_per_N"])
        assert scale == _mcap.GRF_SCALE_M_PER_N and e.frame_id == "lab"
        assert e.lifetime.ToNanoseconds() == 2_000_000  # two 1 kHz samples
        (a,) = e.arrows
        pos = a.pose.position
        assert (pos.x, pos.y, pos.z) == (m["COPx"], m["COPy"], surface_z[meta["trial_id"]])
        force = np.array([m["Fx"], m["Fy"], m["Fz"]])
        o = a.pose.orientation
        direction = Rotation.from_quat([o.x, o.y, o.z, o.w]).apply([1.0, 0.0, 0.0])
        assert_allclose(direction, force / np.linalg.norm(force), rtol=0, atol=1e-12)
        assert_allclose(a.shaft_length + a.head_length, np.linalg.norm(force) * scale,
                        rtol=1e-12)
        assert 0 < a.head_length < a.shaft_length + a.head_length
        assert_allclose(float(meta["force_N"]), np.linalg.norm(force), atol=5e-4)


def test_scene_entities_expire_and_nothing_outlives_its_trial(scene):
    _p, out = scene
    got = mcaplog.read(out, topics=["/trial", "/markers/scene", "/plate/scene"])
    spans = {}  # trial -> (first, last) sample log time, ns
    ends = sorted(round(m["log_offset_s"] * 1e9) for _, m in got["/trial"])
    for topic in ("/markers/scene", "/plate/scene"):
        for t, sc in got[topic]:
            for e in sc.entities:
                life = e.lifetime.ToNanoseconds()
                assert life > 0, (topic, e.id)  # 0 would mean forever
                if e.id == "markers":
                    assert life == 20_000_000  # two 100 Hz frames
                tid = _meta(e)["trial_id"]
                lo, hi = spans.get(tid, (t, t))
                spans[tid] = (min(lo, t), max(hi, t + life))
    for tid, (lo, hi) in spans.items():
        later = [s for s in ends if s > lo]
        assert not later or hi < later[0], tid  # gone before the next trial starts


def test_plate_geometry_errors_and_plate_model_sizes(tmp_path):
    assert _mcap.plate_size_m("AMTI BP600900") == ((0.6, 0.9), "plate model AMTI BP600900")
    size, source = _mcap.plate_size_m("Kistler 9281")
    assert size == _mcap.DEFAULT_PLATE_SIZE_M and source.startswith("default 0.4 x 0.6 m")
    p = make_archive(tmp_path / "bad.h5")
    _set_plate(p, "T01_01", {**PLATE, "rotation": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]})
    with pytest.raises(ArchiveError, match=r"T01_01.*info/plates/0/rotation.*not a rotation"):
        export.run(p, out=tmp_path / "bad.mcap")
    _set_plate(p, "T01_01", {**PLATE, "corners_m": [[0, 0, 0]] * 3})
    with pytest.raises(ArchiveError, match=r"corners_m must be 4 x 3 finite numbers .*\(3, 3\)"):
        export.run(p, out=tmp_path / "bad.mcap")
    assert not (tmp_path / "bad.mcap").exists()


@pytest.mark.parametrize("seed", range(6))
def test_quaternions_are_the_rotations(seed):
    rng = np.random.default_rng(seed)
    rots = [Rotation.random(random_state=seed).as_matrix(), np.diag([-1.0, 1, -1]),
            np.diag([1.0, -1, -1]), np.diag([-1.0, -1, 1])]
    for r in rots:
        q = _mcap.quaternion(r)
        assert_allclose(Rotation.from_quat(q).as_matrix(), r, rtol=0, atol=1e-12)
    d = rng.normal(size=(50, 3))
    d = np.vstack([d / np.linalg.norm(d, axis=1, keepdims=True), [[-1, 0, 0], [1, 0, 0]]])
    turned = Rotation.from_quat(_mcap.arrow_quaternions(d)).apply([1.0, 0, 0])
    assert_allclose(turned, d, rtol=0, atol=1e-12)

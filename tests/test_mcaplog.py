"""MCAP writing/reading (pipeline.io.mcaplog): channels, schemas, times, values round-trip."""

from __future__ import annotations

import json

import jsonschema
import pytest
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf.descriptor_pb2 import FileDescriptorProto, FileDescriptorSet
from mcap.writer import Writer

from pipeline.errors import ConfigError, InputError
from pipeline.io import mcaplog


def _log(t_ns: int, text: str) -> Log:
    msg = Log(level=Log.INFO, message=text, name="test", file="a.c3d", line=0)
    msg.timestamp.FromNanoseconds(t_ns)
    return msg


def test_messages_round_trip_through_the_mcap_reader(tmp_path):
    path = tmp_path / "a.mcap"
    sent = {"/plate": [], "/events": []}
    with mcaplog.open_log(path) as log:
        log.channel("/plate", schema="pipeline.PlateSample")
        log.channel("/events", schema="foxglove.Log")
        for i in range(50):
            t_ns = 1_500_000_000 + i * 1_000_000
            msg = {"trial_id": "X", "t": i / 1000, "Fz": 0.1 * i, "COPx": float("nan")}
            log.write("/plate", log_time_ns=t_ns, message=msg)
            sent["/plate"].append((t_ns, msg))
        log.write("/events", log_time_ns=7, message=_log(7, "X A at t = 7e-9 s"))
        sent["/events"].append((7, _log(7, "X A at t = 7e-9 s")))
        assert log.counts == {"/plate": 50, "/events": 1}
    got = mcaplog.read(path)
    assert set(got) == set(sent)
    for (t_sent, m_sent), (t_got, m_got) in zip(sent["/plate"], got["/plate"]):
        assert t_got == t_sent
        assert m_got["timestamp"] == {"sec": t_sent // 10**9, "nsec": t_sent % 10**9}
        for k, v in m_sent.items():
            if k == "COPx":
                assert m_got[k] is None  # NaN is written as null (JSON has no NaN)
            else:
                assert m_got[k] == v  # JSON floats round-trip exactly (repr)
    ((t_got, m_got),) = got["/events"]
    # decoded with a class built from the file's own schema record, equal field for field
    assert t_got == 7 and type(m_got) is not Log
    assert m_got.SerializeToString() == sent["/events"][0][1].SerializeToString()
    assert (m_got.message, m_got.level, m_got.timestamp.ToNanoseconds()) == (
        "X A at t = 7e-9 s", Log.INFO, 7)


def test_foxglove_channels_carry_the_official_protobuf_descriptors(tmp_path):
    from mcap.reader import make_reader

    path = tmp_path / "f.mcap"
    with mcaplog.open_log(path) as log:
        log.channel("/scene", schema="foxglove.SceneUpdate")
        log.write("/scene", log_time_ns=5, message=SceneUpdate())
    assert mcaplog.header(path) == {"profile": "foxglove", "library": "pipeline"}
    with open(path, "rb") as fh:
        summ = make_reader(fh).get_summary()
    (schema,) = summ.schemas.values()
    (channel,) = summ.channels.values()
    assert (schema.name, schema.encoding) == ("foxglove.SceneUpdate", "protobuf")
    assert channel.message_encoding == "protobuf"
    files = FileDescriptorSet.FromString(schema.data).file
    names = [fd.name for fd in files]
    assert len(set(names)) == len(names) and names[-1] == "foxglove/SceneUpdate.proto"
    assert {"google/protobuf/timestamp.proto", "google/protobuf/duration.proto",
            "foxglove/SceneEntity.proto", "foxglove/ArrowPrimitive.proto"} <= set(names)
    # every file is the official definition, and comes after the files it imports
    official = {}

    def walk(fd):
        official[fd.name] = fd
        for dep in fd.dependencies:
            walk(dep)

    walk(SceneUpdate.DESCRIPTOR.file)
    assert set(official) == set(names)
    for k, fd in enumerate(files):
        ref = FileDescriptorProto()
        official[fd.name].CopyToProto(ref)
        assert fd == ref, fd.name
        assert set(fd.dependency) <= set(names[:k])


def test_channels_use_json_encoding_and_jsonschema_from_schemas_folder(tmp_path):
    from mcap.reader import make_reader

    path = tmp_path / "b.mcap"
    with mcaplog.open_log(path, compression="lz4") as log:
        log.channel("/markers", schema="pipeline.MarkerFrame")
        log.write("/markers", log_time_ns=10, message={"trial_id": "X", "t": 0.0, "markers": {
            "LFHD": {"x": 0.1, "y": 0.2, "z": 0.3}, "RFHD": None}})
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summ = reader.get_summary()
        (schema,) = summ.schemas.values()
        (channel,) = summ.channels.values()
        assert channel.message_encoding == "json" and channel.topic == "/markers"
        assert schema.encoding == "jsonschema" and schema.name == "pipeline.MarkerFrame"
        on_disk = json.loads(mcaplog.schema_path("pipeline.MarkerFrame").read_text())
        assert json.loads(schema.data) == on_disk
        for _s, _c, m in reader.iter_messages():
            jsonschema.validate(json.loads(m.data), on_disk)


def test_every_schema_file_is_an_object_schema_with_a_foxglove_timestamp():
    files = sorted(mcaplog.SCHEMA_DIR.glob("*.json"))
    assert len(files) >= 6
    for p in files:
        # Foxglove's own schemas come from foxglove-schemas-protobuf, never a local copy
        assert p.name.startswith("pipeline."), p.name
        schema = json.loads(p.read_text())
        jsonschema.Draft202012Validator.check_schema(schema)
        assert schema["type"] == "object", p.name
        ts = schema["properties"]["timestamp"]
        assert set(ts["properties"]) == {"sec", "nsec"} and "timestamp" in schema["required"]


def test_unregistered_topic_and_schema_clash_and_bad_compression_are_clear_errors(tmp_path):
    with mcaplog.open_log(tmp_path / "c.mcap") as log:
        with pytest.raises(ConfigError, match="topic not registered"):
            log.write("/nope", log_time_ns=0, message={})
        log.channel("/x", schema="pipeline.TrialInfo")
        with pytest.raises(ConfigError, match="already has schema pipeline.TrialInfo"):
            log.channel("/x", schema="pipeline.PlateSample")
        with pytest.raises(ConfigError, match="takes JSON \\(pipeline.TrialInfo\\), not protobuf"):
            log.write("/x", log_time_ns=0, message=_log(0, "a"))
        # a message said to be JSON-ready skips clean(), but a NaN in it is still refused
        with pytest.raises(ValueError, match="Out of range float values are not JSON"):
            log.write("/x", log_time_ns=0, message={"angle_deg": float("nan")}, ready=True)
        log.channel("/log", schema="foxglove.Log")
        with pytest.raises(ConfigError, match="takes foxglove.Log protobuf messages, not dict"):
            log.write("/log", log_time_ns=0, message={"message": "a"})
        with pytest.raises(ConfigError, match="not SceneUpdate"):
            log.write("/log", log_time_ns=0, message=SceneUpdate())
        with pytest.raises(ConfigError, match=r"'foxglove.Nope' is not a Foxglove schema of "
                                             r"this package \(known: foxglove.FrameTransform, "
                                             r"foxglove.Log, foxglove.SceneUpdate\)"):
            log.channel("/y", schema="foxglove.Nope")
    with pytest.raises(InputError, match="MCAP channel schema not found"):
        mcaplog.load_schema("pipeline.Nope")
    with pytest.raises(ConfigError, match="unknown compression 'gzip'"):
        with mcaplog.open_log(tmp_path / "d.mcap", compression="gzip"):
            pass
    assert not (tmp_path / "d.mcap").exists()


def test_a_failed_write_leaves_the_previous_file(tmp_path):
    path = tmp_path / "e.mcap"
    with mcaplog.open_log(path) as log:
        log.channel("/x", schema="foxglove.Log")
        log.write("/x", log_time_ns=1, message=_log(1, "a"))
    before = path.read_bytes()
    with pytest.raises(RuntimeError, match="boom"):
        with mcaplog.open_log(path) as log:
            log.channel("/x", schema="foxglove.Log")
            raise RuntimeError("boom")
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["e.mcap"]  # no temporary left behind


def test_reading_a_non_mcap_file_names_the_file(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(InputError, match="x.mcap: not a readable MCAP file"):
        mcaplog.read(bad)
    with pytest.raises(InputError, match="MCAP file not found"):
        mcaplog.read(tmp_path / "missing.mcap")


def test_message_counts_from_the_summary_and_their_errors(tmp_path):
    path = tmp_path / "c.mcap"
    with mcaplog.open_log(path) as log:
        log.channel("/x", schema="foxglove.Log")
        for i in range(3):
            log.write("/x", log_time_ns=i, message=_log(i, "a"))
    assert mcaplog.message_counts(path) == {"/x": 3}
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(InputError, match=r"x.mcap: not a readable MCAP file: InvalidMagic"):
        mcaplog.message_counts(bad)
    with pytest.raises(InputError, match=r"missing.mcap: not a readable MCAP file: "
                                         r"FileNotFoundError"):
        mcaplog.message_counts(tmp_path / "missing.mcap")


def test_a_message_that_does_not_parse_with_its_registered_schema_is_an_error(tmp_path):
    path = tmp_path / "g.mcap"
    with open(path, "wb") as fh:  # a protobuf channel whose message is not a foxglove.Log
        w = Writer(fh)
        w.start(profile="foxglove", library="test")
        sid = w.register_schema(name="foxglove.Log", encoding="protobuf",
                                data=mcaplog.descriptor_set(Log))
        cid = w.register_channel(topic="/events", message_encoding="protobuf", schema_id=sid)
        w.add_message(channel_id=cid, log_time=0, publish_time=0, data=b"\x0a\xff\xff")
        w.finish()
    with pytest.raises(InputError, match=r"g.mcap: not a readable MCAP file: DecodeError"):
        mcaplog.read(path)
    with pytest.raises(InputError, match="protobuf schema foxglove.Log: not a "
                                         "FileDescriptorSet defining it"):
        mcaplog.schema_class("foxglove.Log", mcaplog.descriptor_set(SceneUpdate))

"""MCAP writing/reading (pipeline.io.mcaplog): channels, schemas, times, values round-trip."""

from __future__ import annotations

import json

import jsonschema
import pytest

from pipeline.errors import ConfigError, InputError
from pipeline.io import mcaplog


def test_messages_round_trip_through_the_mcap_reader(tmp_path):
    path = tmp_path / "a.mcap"
    sent = {"/plate": [], "/events": []}
    with mcaplog.open_log(path) as log:
        log.channel("/plate", schema="pipeline.PlateSample")
        log.channel("/events", schema="pipeline.Event")
        for i in range(50):
            t_ns = 1_500_000_000 + i * 1_000_000
            msg = {"trial_id": "X", "t": i / 1000, "Fz": 0.1 * i, "COPx": float("nan")}
            log.write("/plate", log_time_ns=t_ns, message=msg)
            sent["/plate"].append((t_ns, msg))
        log.write("/events", log_time_ns=7, message={"trial_id": "X", "name": "A", "t": 7e-9})
        sent["/events"].append((7, {"trial_id": "X", "name": "A", "t": 7e-9}))
        assert log.counts == {"/plate": 50, "/events": 1}
    got = mcaplog.read(path)
    assert set(got) == set(sent)
    for topic, msgs in sent.items():
        assert len(got[topic]) == len(msgs)
        for (t_sent, m_sent), (t_got, m_got) in zip(msgs, got[topic]):
            assert t_got == t_sent
            assert m_got["timestamp"] == {"sec": t_sent // 10**9, "nsec": t_sent % 10**9}
            for k, v in m_sent.items():
                if k == "COPx":
                    assert m_got[k] is None  # NaN is written as null (JSON has no NaN)
                else:
                    assert m_got[k] == v  # JSON floats round-trip exactly (repr)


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
        schema = json.loads(p.read_text())
        jsonschema.Draft202012Validator.check_schema(schema)
        assert schema["type"] == "object", p.name
        if p.name.startswith("foxglove."):  # well-known: timestamps inside the entities
            ts = schema["$defs"]["entity"]["properties"]["timestamp"]
            assert ts == {"$ref": "#/$defs/time"}
            continue
        ts = schema["properties"]["timestamp"]
        assert set(ts["properties"]) == {"sec", "nsec"} and "timestamp" in schema["required"]


def test_unregistered_topic_and_schema_clash_and_bad_compression_are_clear_errors(tmp_path):
    with mcaplog.open_log(tmp_path / "c.mcap") as log:
        with pytest.raises(ConfigError, match="topic not registered"):
            log.write("/nope", log_time_ns=0, message={})
        log.channel("/x", schema="pipeline.Event")
        with pytest.raises(ConfigError, match="already has schema pipeline.Event"):
            log.channel("/x", schema="pipeline.PlateSample")
    with pytest.raises(InputError, match="MCAP channel schema not found"):
        mcaplog.load_schema("pipeline.Nope")
    with pytest.raises(ConfigError, match="unknown compression 'gzip'"):
        with mcaplog.open_log(tmp_path / "d.mcap", compression="gzip"):
            pass
    assert not (tmp_path / "d.mcap").exists()


def test_a_failed_write_leaves_the_previous_file(tmp_path):
    path = tmp_path / "e.mcap"
    with mcaplog.open_log(path) as log:
        log.channel("/x", schema="pipeline.Event")
        log.write("/x", log_time_ns=1, message={"trial_id": "a", "name": "A", "t": 0.0})
    before = path.read_bytes()
    with pytest.raises(RuntimeError, match="boom"):
        with mcaplog.open_log(path) as log:
            log.channel("/x", schema="pipeline.Event")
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
        log.channel("/x", schema="pipeline.Event")
        for i in range(3):
            log.write("/x", log_time_ns=i, message={"trial_id": "a", "name": "A", "t": 0.0})
    assert mcaplog.message_counts(path) == {"/x": 3}
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(InputError, match=r"x.mcap: not a readable MCAP file: InvalidMagic"):
        mcaplog.message_counts(bad)
    with pytest.raises(InputError, match=r"missing.mcap: not a readable MCAP file: "
                                         r"FileNotFoundError"):
        mcaplog.message_counts(tmp_path / "missing.mcap")

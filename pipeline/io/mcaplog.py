"""MCAP logs through the ``mcap`` library: Foxglove's official schemas and JSON channels.

Named ``mcaplog`` so that it never shadows the ``mcap`` package. Two kinds of channel:

* **Foxglove's well-known schemas** (``foxglove.SceneUpdate``, ``foxglove.FrameTransform``,
  ``foxglove.Log``, ...) are the official definitions of the ``foxglove-schemas-protobuf``
  package: schema encoding ``protobuf`` with the message's ``FileDescriptorSet`` (the
  message's file and every file it imports, dependencies first, as Foxglove and
  ``mcap-protobuf-support`` register them), message encoding ``protobuf``. Messages are
  the package's protobuf objects, written as given (they carry their own timestamps).
* **The package's own schemas** (``pipeline.*``) live in ``schemas/mcap/<name>.json`` (one
  file per schema, ``"type": "object"``): schema encoding ``jsonschema``, message encoding
  ``json``; every message carries a Foxglove-style ``timestamp: {sec, nsec}`` equal to its
  log time. Floats that are NaN/inf are written as ``null`` (JSON has no NaN).

Log and publish times are integers in ns. The header's profile is :data:`PROFILE`
(``"foxglove"``: not one of MCAP's well-known ``ros1``/``ros2`` profiles, which the
specification allows; it states that the visual channels use Foxglove's schemas and the
rest JSON Schema, so no ROS tooling is needed to read the file).

The file is written atomically: to a temporary file beside the target, renamed over it
only when the writer has finished (so a killed export leaves the previous file or none).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import struct
import zlib
from pathlib import Path
from typing import Any, Iterator, Mapping

import zstandard
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf import descriptor_pool, message_factory
from google.protobuf.descriptor import FileDescriptor
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from google.protobuf.message import DecodeError, Message
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from ..errors import ConfigError, InputError
from .archive import atomic_path

SCHEMA_DIR = Path(__file__).resolve().parents[2] / "schemas" / "mcap"
#: The MCAP header's profile (see the module docstring).
PROFILE = "foxglove"
#: Prefix of Foxglove's well-known schemas (written as protobuf).
FOXGLOVE = "foxglove."

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}


def schema_path(name: str, /) -> Path:
    """Path of the JSON schema called ``name`` (``schemas/mcap/<name>.json``)."""
    return SCHEMA_DIR / f"{name}.json"


def load_schema(name: str, /) -> dict[str, Any]:
    """The JSON schema ``name`` as a dict.

    Raises
    ------
    InputError
        If the file is missing or its top level is not ``"type": "object"``.
    """
    path = schema_path(name)
    try:
        schema = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError("MCAP channel schema not found", file=str(path)) from None
    if schema.get("type") != "object":
        raise InputError('a channel schema must have "type": "object"', file=str(path),
                         field="type")
    return schema


#: The Foxglove schemas a channel can have (official classes of foxglove-schemas-protobuf).
FOXGLOVE_CLASSES: dict[str, type[Message]] = {
    c.DESCRIPTOR.full_name: c for c in (FrameTransform, Log, SceneUpdate)}


def foxglove_class(name: str, /) -> type[Message]:
    """The official protobuf class of the Foxglove schema ``name`` (``foxglove.Log``, ...).

    Raises
    ------
    ConfigError
        If ``name`` is not one of :data:`FOXGLOVE_CLASSES`.
    """
    if name not in FOXGLOVE_CLASSES:
        raise ConfigError(f"{name!r} is not a Foxglove schema of this package (known: "
                          f"{', '.join(sorted(FOXGLOVE_CLASSES))})", field="schema")
    return FOXGLOVE_CLASSES[name]


def descriptor_set(message_class: type[Message], /) -> bytes:
    """Serialized ``FileDescriptorSet`` of a protobuf message: its file and every file it
    imports (transitively), each once, dependencies before the files that import them."""
    fds = FileDescriptorSet()
    seen: set[str] = set()

    def add(fd: FileDescriptor) -> None:
        for dep in fd.dependencies:
            if dep.name not in seen:
                seen.add(dep.name)
                add(dep)
        fd.CopyToProto(fds.file.add())

    add(message_class.DESCRIPTOR.file)
    return fds.SerializeToString()


def schema_class(name: str, data: bytes, /) -> type[Message]:
    """A protobuf class built from a registered schema record only (its ``name`` and
    ``FileDescriptorSet`` bytes), independent of the installed Foxglove classes.

    Raises
    ------
    InputError
        If the descriptor set is malformed or does not define ``name``.
    """
    pool = descriptor_pool.DescriptorPool()
    try:
        for fd in FileDescriptorSet.FromString(data).file:
            pool.Add(fd)
        return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))
    except (DecodeError, KeyError, TypeError) as exc:
        raise InputError(f"protobuf schema {name}: not a FileDescriptorSet defining it: "
                         f"{exc}", field=name) from None


def stamp(t_ns: int, /) -> dict[str, int]:
    """Foxglove ``timestamp`` of an integer time in ns."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def seconds_to_ns(t_s: float, /) -> int:
    """Seconds to integer ns, rounded to the nearest ns."""
    return int(round(float(t_s) * 1e9))


def clean(value: Any) -> Any:
    """A JSON-ready copy: numpy scalars to Python, NaN/inf to None, tuples to lists."""
    kind = type(value)  # exact built-in types first: this runs for every field written
    if kind is float:
        return value if math.isfinite(value) else None
    if kind is str or kind is int or kind is bool or value is None:
        return value
    if kind is dict:
        return {str(k): clean(v) for k, v in value.items()}
    if kind is list:
        return [clean(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [clean(v) for v in value]
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class McapLog:
    """Writes messages to channels registered by topic and schema name.

    A ``foxglove.*`` schema is registered as protobuf (the official descriptor set) and
    takes protobuf messages of that type; any other schema is a JSON schema of
    ``schemas/mcap/`` and takes mappings. Use :func:`open_log` (a context manager) rather
    than this class directly.
    """

    def __init__(self, writer: Writer) -> None:
        self._writer = writer
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self.counts: dict[str, int] = {}

    def _register_schema(self, schema: str) -> int:
        if schema not in self._schemas:
            if schema.startswith(FOXGLOVE):
                cls = foxglove_class(schema)
                self._schemas[schema] = self._writer.register_schema(
                    name=cls.DESCRIPTOR.full_name, encoding="protobuf",
                    data=descriptor_set(cls))
            else:
                self._schemas[schema] = self._writer.register_schema(
                    name=schema, encoding="jsonschema",
                    data=json.dumps(load_schema(schema)).encode())
        return self._schemas[schema]

    def channel(self, topic: str, /, *, schema: str, metadata: Mapping[str, str] | None = None
                ) -> int:
        """Register ``topic`` with the schema ``schema`` (once); return its channel id.

        Raises
        ------
        ConfigError
            If ``topic`` was registered before with another schema, or ``schema`` is an
            unknown ``foxglove.*`` schema.
        InputError
            If a ``pipeline.*`` schema file is missing or not an object schema.
        """
        if topic in self._channels:
            cid, sname = self._channels[topic]
            if sname != schema:
                raise ConfigError(f"topic {topic} already has schema {sname}, not {schema}",
                                  field=topic)
            return cid
        sid = self._register_schema(schema)
        cid = self._writer.register_channel(
            topic=topic, message_encoding="protobuf" if schema.startswith(FOXGLOVE) else "json",
            schema_id=sid, metadata=dict(metadata or {}))
        self._channels[topic] = (cid, schema)
        self.counts[topic] = 0
        return cid

    def write(self, topic: str, /, *, log_time_ns: int, message: Mapping[str, Any] | Message,
              ready: bool = False) -> None:
        """Write ``message`` on ``topic`` at ``log_time_ns``.

        A protobuf message (``foxglove.*`` channel) is written as given; a mapping (JSON
        channel) gets its ``timestamp`` set to the log time. ``ready=True`` says a mapping
        is already JSON-ready (built-in types only, None for NaN) and skips
        :func:`clean` (a NaN left in it is still refused).

        Raises
        ------
        ConfigError
            If ``topic`` has not been registered with :meth:`channel`, or the message is
            not of the channel's schema.
        ValueError
            If a ``ready`` message holds NaN or inf.
        """
        if topic not in self._channels:
            raise ConfigError("topic not registered (call channel() first)", field=topic)
        cid, schema = self._channels[topic]
        if schema.startswith(FOXGLOVE):
            if not isinstance(message, Message) or message.DESCRIPTOR.full_name != schema:
                raise ConfigError(f"topic {topic} takes {schema} protobuf messages, not "
                                  f"{type(message).__name__}", field=topic)
            data = message.SerializeToString()
        else:
            if isinstance(message, Message):
                raise ConfigError(f"topic {topic} takes JSON ({schema}), not protobuf",
                                  field=topic)
            data = json.dumps({"timestamp": stamp(log_time_ns),
                               **(message if ready else clean(message))},
                              separators=(",", ":"), allow_nan=False).encode()
        self._writer.add_message(channel_id=cid, log_time=int(log_time_ns),
                                 publish_time=int(log_time_ns), data=data,
                                 sequence=self.counts[topic])
        self.counts[topic] += 1

    def metadata(self, name: str, /, data: Mapping[str, Any]) -> None:
        """Add a metadata record (values stored as strings, JSON for non-strings)."""
        self._writer.add_metadata(name, {str(k): v if isinstance(v, str) else json.dumps(clean(v))
                                         for k, v in data.items()})


@contextlib.contextmanager
def open_log(path: str | os.PathLike, /, *, compression: str = "zstd",
             profile: str = PROFILE) -> Iterator[McapLog]:
    """Write an MCAP file atomically; yields a :class:`McapLog`.

    Raises
    ------
    ConfigError
        On an unknown compression name.
    """
    if compression not in _COMPRESSION:
        raise ConfigError(f"unknown compression {compression!r} (known: "
                          f"{', '.join(_COMPRESSION)})", field="export.compression")
    with atomic_path(path, suffix=".mcap") as tmp:
        with open(tmp, "wb") as fh:
            writer = Writer(fh, compression=_COMPRESSION[compression])
            writer.start(profile=profile, library="pipeline")
            log = McapLog(writer)
            yield log
            writer.finish()


def read(path: str | os.PathLike, /, *, topics: list[str] | None = None
         ) -> dict[str, list[tuple[int, Any]]]:
    """Read an MCAP file written by :func:`open_log`: ``{topic: [(log_time_ns, message)]}``.

    In log-time order. JSON messages are decoded to dicts; protobuf messages to protobuf
    objects of a class built from the file's own schema record (:func:`schema_class`), so
    a message that does not parse with the schema it was registered with is an error.

    Raises
    ------
    InputError
        If the file is not a readable MCAP file, or a message does not decode.
    """
    out: dict[str, list[tuple[int, Any]]] = {}
    classes: dict[int, type[Message]] = {}
    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            for schema, channel, message in reader.iter_messages(topics=topics):
                if channel.message_encoding == "protobuf":
                    if schema.id not in classes:
                        classes[schema.id] = schema_class(schema.name, schema.data)
                    msg: Any = classes[schema.id].FromString(message.data)
                else:
                    msg = json.loads(message.data)
                out.setdefault(channel.topic, []).append((message.log_time, msg))
    except FileNotFoundError:
        raise InputError("MCAP file not found", file=str(path)) from None
    except (*_BROKEN, DecodeError) as exc:
        raise InputError(f"not a readable MCAP file: {type(exc).__name__}: {exc}",
                         file=str(path)) from None
    return out


def header(path: str | os.PathLike, /) -> dict[str, str]:
    """The MCAP header: ``{"profile": ..., "library": ...}``.

    Raises
    ------
    InputError
        If the file is missing or not a readable MCAP file.
    """
    h = _with_reader(path, lambda r: r.get_header())
    return {"profile": h.profile, "library": h.library}


#: What the mcap reader raises on a damaged or foreign file (besides OSError).
_BROKEN = (McapError, EOFError, struct.error, ValueError, KeyError, UnicodeDecodeError,
           zlib.error, zstandard.ZstdError)


def _with_reader(path: str | os.PathLike, use: Any, /) -> Any:
    """``use(reader)`` on the file's MCAP reader; InputError if the file is missing or not
    a readable MCAP file."""
    try:
        with open(path, "rb") as fh:
            return use(make_reader(fh))
    except (OSError, *_BROKEN) as exc:
        raise InputError(f"not a readable MCAP file: {type(exc).__name__}: {exc}",
                         file=str(path)) from None


def read_metadata(path: str | os.PathLike, /) -> dict[str, dict[str, str]]:
    """The metadata records of an MCAP file (``{name: {key: value}}``); {} if unreadable."""
    try:
        with open(path, "rb") as fh:
            return {m.name: dict(m.metadata) for m in make_reader(fh).iter_metadata()}
    except (OSError, *_BROKEN):  # a missing or broken file has no metadata (rewritten)
        return {}


def message_counts(path: str | os.PathLike, /) -> dict[str, int]:
    """Messages per topic, from the file's summary section (no message is decoded).

    Raises
    ------
    InputError
        If the file is missing, not a readable MCAP file, or has no summary statistics.
    """
    s = _with_reader(path, lambda r: r.get_summary())
    if s is None or s.statistics is None:
        raise InputError("not a readable MCAP file: it has no summary statistics",
                         file=str(path))
    return {s.channels[cid].topic: n for cid, n in s.statistics.channel_message_counts.items()}


__all__ = ["SCHEMA_DIR", "PROFILE", "FOXGLOVE", "FOXGLOVE_CLASSES", "schema_path", "load_schema", "foxglove_class",
           "descriptor_set", "schema_class", "stamp", "seconds_to_ns", "clean", "McapLog",
           "open_log", "read", "header", "read_metadata", "message_counts"]

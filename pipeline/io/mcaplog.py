"""MCAP logs through the ``mcap`` library: JSON messages on JSON-schema channels.

Named ``mcaplog`` so that it never shadows the ``mcap`` package. The schemas live in
``schemas/mcap/<name>.json`` (one file per schema, ``"type": "object"``); every message of
the package's own schemas (``pipeline.*``) carries a Foxglove-style ``timestamp: {sec,
nsec}`` equal to its log time (Foxglove's well-known ``foxglove.*`` schemas are written as
given; their entities carry their own timestamps). Log and
publish times are integers in ns. Floats that are NaN/inf are written as ``null`` (JSON
has no NaN).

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
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from ..errors import ConfigError, InputError
from .archive import atomic_path

SCHEMA_DIR = Path(__file__).resolve().parents[2] / "schemas" / "mcap"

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


def stamp(t_ns: int, /) -> dict[str, int]:
    """Foxglove ``timestamp`` of an integer time in ns."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def seconds_to_ns(t_s: float, /) -> int:
    """Seconds to integer ns, rounded to the nearest ns."""
    return int(round(float(t_s) * 1e9))


def clean(value: Any) -> Any:
    """A JSON-ready copy: numpy scalars to Python, NaN/inf to None, tuples to lists."""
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
    """Writes JSON messages to channels registered by topic and schema name.

    Use :func:`open_log` (a context manager) rather than this class directly.
    """

    def __init__(self, writer: Writer) -> None:
        self._writer = writer
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self.counts: dict[str, int] = {}

    def channel(self, topic: str, /, *, schema: str, metadata: Mapping[str, str] | None = None
                ) -> int:
        """Register ``topic`` with the schema ``schema`` (once); return its channel id.

        Raises
        ------
        ConfigError
            If ``topic`` was registered before with another schema.
        """
        if topic in self._channels:
            cid, sname = self._channels[topic]
            if sname != schema:
                raise ConfigError(f"topic {topic} already has schema {sname}, not {schema}",
                                  field=topic)
            return cid
        if schema not in self._schemas:
            data = json.dumps(load_schema(schema)).encode()
            self._schemas[schema] = self._writer.register_schema(
                name=schema, encoding="jsonschema", data=data)
        cid = self._writer.register_channel(topic=topic, message_encoding="json",
                                            schema_id=self._schemas[schema],
                                            metadata=dict(metadata or {}))
        self._channels[topic] = (cid, schema)
        self.counts[topic] = 0
        return cid

    def write(self, topic: str, /, *, log_time_ns: int, message: Mapping[str, Any]) -> None:
        """Write ``message`` (its ``timestamp`` set to the log time) on ``topic``.

        Raises
        ------
        ConfigError
            If ``topic`` has not been registered with :meth:`channel`.
        """
        if topic not in self._channels:
            raise ConfigError("topic not registered (call channel() first)", field=topic)
        msg = clean(message) if self._channels[topic][1].startswith("foxglove.") else \
            {"timestamp": stamp(log_time_ns), **clean(message)}  # well-known: as given
        data = json.dumps(msg, separators=(",", ":"), allow_nan=False).encode()
        self._writer.add_message(channel_id=self._channels[topic][0], log_time=int(log_time_ns),
                                 publish_time=int(log_time_ns), data=data,
                                 sequence=self.counts[topic])
        self.counts[topic] += 1

    def metadata(self, name: str, /, data: Mapping[str, Any]) -> None:
        """Add a metadata record (values stored as strings, JSON for non-strings)."""
        self._writer.add_metadata(name, {str(k): v if isinstance(v, str) else json.dumps(clean(v))
                                         for k, v in data.items()})


@contextlib.contextmanager
def open_log(path: str | os.PathLike, /, *, compression: str = "zstd",
             profile: str = "") -> Iterator[McapLog]:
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
         ) -> dict[str, list[tuple[int, dict[str, Any]]]]:
    """Read an MCAP file written by :func:`open_log`: ``{topic: [(log_time_ns, message)]}``.

    Messages are decoded from JSON, in log-time order.

    Raises
    ------
    InputError
        If the file is not a readable MCAP file.
    """
    out: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            for _schema, channel, message in reader.iter_messages(topics=topics):
                out.setdefault(channel.topic, []).append(
                    (message.log_time, json.loads(message.data)))
    except FileNotFoundError:
        raise InputError("MCAP file not found", file=str(path)) from None
    except _BROKEN as exc:
        raise InputError(f"not a readable MCAP file: {type(exc).__name__}: {exc}",
                         file=str(path)) from None
    return out


#: What the mcap reader raises on a damaged or foreign file (besides OSError).
_BROKEN = (McapError, EOFError, struct.error, ValueError, KeyError, UnicodeDecodeError,
           zlib.error, zstandard.ZstdError)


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
    try:
        with open(path, "rb") as fh:
            s = make_reader(fh).get_summary()
    except (OSError, *_BROKEN) as exc:
        raise InputError(f"not a readable MCAP file: {type(exc).__name__}: {exc}",
                         file=str(path)) from None
    if s is None or s.statistics is None:
        raise InputError("not a readable MCAP file: it has no summary statistics",
                         file=str(path))
    return {s.channels[cid].topic: n for cid, n in s.statistics.channel_message_counts.items()}


__all__ = ["SCHEMA_DIR", "schema_path", "load_schema", "stamp", "seconds_to_ns", "clean",
           "McapLog", "open_log", "read", "read_metadata", "message_counts"]

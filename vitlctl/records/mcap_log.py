"""MCAP logging of the message vocabulary, and reading it back as arrays.

Writing goes through Foxglove's SDK (``foxglove-sdk``: a Rust MCAP writer, about
1 us per message, and Foxglove's own schemas where a standard one exists).
Each of our messages is one JSON message with a JSON schema on its topic;
``log_time`` is its arrival on the bus, and its capture stamp is the ``t``
field inside, so delays are in the log.  Chunks are small (64 KiB) so a run
killed mid-flight loses at most its last chunk; ``read_topics(...,
recover=True)`` reads such a file up to the last complete record.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import foxglove
import numpy as np
import orjson
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

CHUNK_BYTES = 64 * 1024
_NS = 1_000_000_000
_JSON_OPTS = orjson.OPT_SERIALIZE_NUMPY


class RecordingError(RuntimeError):
    """The log could not be written: the flight must not go on silently unrecorded."""


def json_schema(cls: type) -> dict:
    """A JSON schema for a message dataclass (arrays are nested number arrays)."""
    props = {}
    for f in dataclasses.fields(cls):
        tp = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
        if tp == "float":
            props[f.name] = {"type": "number"}
        elif tp == "bool":
            props[f.name] = {"type": "boolean"}
        elif tp == "str":
            props[f.name] = {"type": "string"}
        elif tp == "int":
            props[f.name] = {"type": "integer"}
        else:
            props[f.name] = {"type": "array"}
    return {"title": f"vitlctl.{cls.__name__}", "type": "object", "properties": props, "required": list(props)}


class McapRecorder:
    """Bus tap that records every delivered message into ``path``.

    Compression runs on the writing thread (``compression_threads=0``) so the
    flight stays on one core.
    """

    def __init__(self, path: str | Path, topic_types: dict[str, str] | None = None):
        self.path = Path(path)
        self._ctx = foxglove.Context()
        opts = MCAPWriteOptions(
            compression=MCAPCompression.Zstd, chunk_size=CHUNK_BYTES, compression_threads=0, compression_level=1, profile=""
        )
        try:
            self._writer = foxglove.open_mcap(str(self.path), allow_overwrite=True, context=self._ctx, writer_options=opts)
        except Exception as exc:  # noqa: BLE001 - the SDK raises its own types; one line for the user
            raise RecordingError(f"{self.path}: cannot open for writing ({exc})") from None
        self._channels: dict[str, foxglove.Channel] = {}
        self.counts: dict[str, int] = {}
        self._closed = False

    def _channel(self, topic: str, msg: Any) -> foxglove.Channel:
        cls = type(msg)
        schema = foxglove.Schema(
            name=f"vitlctl.{cls.__name__}", encoding="jsonschema", data=orjson.dumps(json_schema(cls))
        )
        ch = foxglove.Channel(f"/{topic}", schema=schema, message_encoding="json", context=self._ctx)
        self._channels[topic] = ch
        self.counts[topic] = 0
        return ch

    def __call__(self, topic: str, msg: Any, t_arrival: float) -> None:
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._channel(topic, msg)
        ch.log(orjson.dumps(msg, option=_JSON_OPTS), log_time=int(t_arrival * _NS))
        self.counts[topic] += 1

    def close(self) -> dict[str, int]:
        """Finish the file (summary, indexes); returns the message count per topic."""
        if not self._closed:
            self._closed = True
            for ch in self._channels.values():
                ch.close()
            self._writer.close()
        return self.counts


def _iter_messages(path: Path, topics: set[str] | None, recover: bool):
    """(channel topic, log_time ns, payload) for every message, in file order."""
    with open(path, "rb") as fh:
        if not recover:
            for _s, channel, message in make_reader(fh).iter_messages(log_time_order=False):
                if topics is None or channel.topic in topics:
                    yield channel.topic, message.log_time, message.data
            return
        # Record by record: a file cut off mid-chunk (killed writer) still yields
        # every message of its complete chunks.
        channels: dict[int, str] = {}
        try:
            for record in StreamReader(fh, skip_magic=False, emit_chunks=False).records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message):
                    topic = channels.get(record.channel_id)
                    if topic is not None and (topics is None or topic in topics):
                        yield topic, record.log_time, record.data
                elif isinstance(record, Schema):
                    continue
        except (McapError, EOFError, ValueError, OSError):
            return


def read_topics(path: str | Path, topics: list[str] | None = None, recover: bool = False) -> dict[str, dict[str, np.ndarray]]:
    """Arrays per topic: ``{topic: {field: array stacked over messages, "t_arrival": ...}}``.

    ``recover=True`` reads a file that was never finished (the flight was
    killed) up to its last complete record.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such MCAP file")
    wanted = None if topics is None else {f"/{t}" for t in topics}
    rows: dict[str, list[dict]] = {}
    arrivals: dict[str, list[int]] = {}
    for topic, log_ns, data in _iter_messages(path, wanted, recover):
        name = topic.lstrip("/")
        rows.setdefault(name, []).append(orjson.loads(data))
        arrivals.setdefault(name, []).append(log_ns)
    out = {}
    for name, items in rows.items():
        cols = {}
        for key in items[0]:
            vals = [it[key] for it in items]
            cols[key] = np.asarray(vals, dtype=object) if isinstance(vals[0], str) else np.asarray(vals)
        cols["t_arrival"] = np.asarray(arrivals[name]) / _NS
        out[name] = cols
    return out

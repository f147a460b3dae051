"""MCAP logging of the message vocabulary (JSON encoding, JSON schemas).

Each message is written when it is delivered: ``publish_time`` is its capture
stamp ``msg.t`` and ``log_time`` its arrival on the bus, so delays are in the
log.  Chunks are small (64 KiB) so that a run killed mid-flight loses at most
the last chunk.

``McapRecorder`` is the bus tap.  It encodes each message (orjson) in the
flight's process and hands batches to a writer process that owns the file
(``McapWriter``), so MCAP's record building and compression run on another
core instead of slowing the 200 Hz loop.  If the flight process dies, the
writer sees the pipe close and finishes the file with what it received.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import struct
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

CHUNK_BYTES = 64 * 1024
BATCH = 512
_NS = 1_000_000_000
_JSON_OPTS = orjson.OPT_SERIALIZE_NUMPY
# A batch is a byte string of frames: header (channel id, log ns, publish ns,
# payload length) + payload.  Channel id 0xFFFF announces a channel instead:
# its payload is JSON [channel id, topic, type name, schema].
_HEADER = struct.Struct("<HqqI")
_ANNOUNCE = 0xFFFF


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


class McapWriter:
    """Synchronous MCAP writer: one channel per topic, one schema per message type."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._fh = open(self.path, "wb")
        self._writer = Writer(self._fh, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="vitlctl")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}

    def add_channel(self, topic: str, type_name: str, schema: bytes) -> None:
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_schema(
                name=f"vitlctl.{type_name}", encoding="jsonschema", data=schema
            )
        self._channels[topic] = self._writer.register_channel(
            topic=f"/{topic}", message_encoding="json", schema_id=self._schemas[type_name]
        )
        self.counts[topic] = 0

    def write(self, topic: str, log_ns: int, pub_ns: int, data: bytes) -> None:
        self._writer.add_message(self._channels[topic], log_time=log_ns, data=data, publish_time=pub_ns)
        self.counts[topic] += 1

    def close(self) -> None:
        self._writer.finish()
        self._fh.close()


def _writer_main(path: str, conn) -> None:
    """The writer process: apply batches until told to stop or the pipe closes."""
    writer = McapWriter(path)
    topics: dict[int, str] = {}
    unpack = _HEADER.unpack_from
    hsize = _HEADER.size
    try:
        while True:
            try:
                buf = conn.recv_bytes()
            except EOFError:
                break
            if not buf:
                break
            off = 0
            end = len(buf)
            while off < end:
                cid, log_ns, pub_ns, n = unpack(buf, off)
                off += hsize
                payload = buf[off : off + n]
                off += n
                if cid == _ANNOUNCE:
                    num, topic, type_name, schema = orjson.loads(payload)
                    topics[num] = topic
                    writer.add_channel(topic, type_name, schema.encode())
                else:
                    writer.write(topics[cid], log_ns, pub_ns, payload)
    finally:
        writer.close()
        try:
            conn.send(writer.counts)
        except (BrokenPipeError, OSError):
            pass


class McapRecorder:
    """Bus tap that records every delivered message into ``path`` (see module doc)."""

    def __init__(self, path: str | Path, topic_types: dict[str, str] | None = None):
        self.path = Path(path)
        ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_writer_main, args=(str(self.path), child), daemon=True, name="mcap-writer")
        self._proc.start()
        child.close()
        self._frames: list[bytes] = []
        self._ids: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self._closed = False

    def __call__(self, topic: str, msg: Any, t_arrival: float) -> None:
        cid = self._ids.get(topic)
        if cid is None:
            cid = self._ids[topic] = len(self._ids)
            cls = type(msg)
            info = orjson.dumps([cid, topic, cls.__name__, orjson.dumps(json_schema(cls)).decode()])
            self._frames += (_HEADER.pack(_ANNOUNCE, 0, 0, len(info)), info)
        data = orjson.dumps(msg, option=_JSON_OPTS)
        frames = self._frames
        frames.append(_HEADER.pack(cid, int(t_arrival * _NS), int(msg.t * _NS), len(data)))
        frames.append(data)
        if len(frames) >= 2 * BATCH:
            self._send()

    def _send(self) -> None:
        try:
            self._conn.send_bytes(b"".join(self._frames))
        except (BrokenPipeError, OSError) as exc:
            raise RecordingError(f"{self.path}: the MCAP writer process died ({exc})") from None
        self._frames = []

    def close(self) -> dict[str, int]:
        """Flush, finish the file and return the message count per topic."""
        if self._closed:
            return self.counts
        self._closed = True
        if self._frames:
            self._send()
        self._conn.send_bytes(b"")
        try:
            self.counts = self._conn.recv()
        except EOFError:
            raise RecordingError(f"{self.path}: the MCAP writer process exited before finishing the file") from None
        self._proc.join(timeout=30)
        self._conn.close()
        return self.counts


def read_topics(path: str | Path, topics: list[str] | None = None) -> dict[str, dict[str, np.ndarray]]:
    """Arrays per topic: ``{topic: {field: array stacked over messages, "t_arrival": ...}}``."""
    rows: dict[str, list[dict]] = {}
    arrivals: dict[str, list[float]] = {}
    wanted = None if topics is None else [f"/{t}" for t in topics]
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for _schema, channel, message in reader.iter_messages(topics=wanted, log_time_order=False):
            name = channel.topic.lstrip("/")
            rows.setdefault(name, []).append(orjson.loads(message.data))
            arrivals.setdefault(name, []).append(message.log_time / _NS)
    out = {}
    for name, items in rows.items():
        cols = {}
        for key in items[0]:
            vals = [it[key] for it in items]
            cols[key] = np.asarray(vals, dtype=object) if isinstance(vals[0], str) else np.asarray(vals)
        cols["t_arrival"] = np.asarray(arrivals[name])
        out[name] = cols
    return out

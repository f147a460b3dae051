"""MCAP logging of the message vocabulary, and reading it back as arrays.

Writing goes through Foxglove's SDK (``foxglove-sdk``: a Rust MCAP writer, and
Foxglove's own schemas where a standard one exists), in a writer process.
Each of our messages is one MCAP message on its topic: in ROS 1's binary
serialisation with a ``ros1msg`` schema where its type has a binary form
(``vitlctl.records.ros1``: the 200 Hz topics, a third of JSON's bytes and
cost), else JSON with a JSON schema; Foxglove decodes both.  ``log_time`` is
its arrival on the bus, and its capture stamp is the ``t`` field inside, so
delays are in the log.  Chunks are small (64 KiB) so a run
killed mid-flight loses at most its last chunk; every ``run.log_fsync_s`` the
writer also finishes its open chunk and fsyncs the file, so a power cut loses
at most that much.  Reading (``vitlctl.records.reader``) checks each chunk's
CRC: a corrupt chunk is skipped and counted, the others read;
``read_topics(..., recover=True)`` reads an unfinished file up to its last
complete chunk.
"""

from __future__ import annotations

import dataclasses
import logging
import multiprocessing as mp
import os
import re
import resource
import signal
import struct
import time
from pathlib import Path
from typing import Any

import foxglove
import numpy as np
import orjson
from foxglove.channels import CompressedImageChannel, FrameTransformsChannel, PoseInFrameChannel
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from foxglove.messages import (
    CompressedImage,
    FrameTransform,
    FrameTransforms,
    Pose,
    PoseInFrame,
    Quaternion,
    Timestamp,
    Vector3,
)

from vitlctl.core import so3
import vitlctl.records.ros1 as ros1
from vitlctl.records.reader import LogHealth, read_log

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


# Topics that also get Foxglove-standard views (poses and transforms) for 3D panels.
_VIZ_FRAMES = {"truth": "body_truth", "estimate": "body_estimate"}


def _fox_time(t: float) -> Timestamp:
    sec = int(np.floor(t))
    return Timestamp(sec=sec, nsec=int(round((t - sec) * 1e9)) % 1_000_000_000)


class _WriteFailure(logging.Handler):
    """Catches the SDK's report that a write failed: the Rust writer logs it (through Python's ``logging``,
    logger ``foxglove``) and drops every later message, so this is how the recorder learns its disk is full."""

    def __init__(self):
        super().__init__(logging.WARNING)
        self.detail: str | None = None

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage()
        if self.detail is None and "McapError" in text:
            m = re.search(r'message: "([^"]*)"', text)
            self.detail = m.group(1) if m else text.removeprefix("error logging message: ")


class McapWriter:
    """Writes encoded messages into an MCAP file (runs in the recorder's writer process).

    Besides our JSON topics, ``truth`` and ``estimate`` are also written as
    Foxglove ``PoseInFrame`` (``/viz/<topic>_pose``) and ``FrameTransforms``
    (``/tf``: ship -> body_truth / body_estimate) at ``viz_rate_hz``, so
    Foxglove's 3D panel shows the flight with no extension.

    ``fsync_s`` > 0: ``tick()`` pushes the log to the disk that often (its open
    chunk finished, the file fsynced; ``fsyncs`` counts them, and the one at close).

    When writing fails (a full disk, a file-size limit) ``failed`` says why;
    from then on messages are counted in ``unrecorded`` instead of written,
    and the file ends at its last complete chunk (``read_topics(...,
    recover=True)`` reads it).
    """

    def __init__(self, path: str | Path, viz_rate_hz: float = 50.0, fsync_s: float = 0.0):
        self.path = Path(path)
        self.fsync_s = float(fsync_s)
        self.fsyncs = 0  # times the log was pushed to the disk (periodic ones and the one at close)
        self._next_sync = time.monotonic() + self.fsync_s
        self._failure = _WriteFailure()
        self._sdk_log = logging.getLogger("foxglove")
        self._sdk_log.addHandler(self._failure)
        self._sdk_log.propagate = False  # one failure is one line of ours, not a warning per dropped message
        self.unrecorded = 0
        self._viz_period = 1.0 / viz_rate_hz if viz_rate_hz > 0 else None
        self._viz_next: dict[str, float] = {}
        self._ctx = foxglove.Context()
        opts = MCAPWriteOptions(
            compression=MCAPCompression.Zstd, chunk_size=CHUNK_BYTES, compression_threads=0, compression_level=1, profile=""
        )
        self._writer = foxglove.open_mcap(str(self.path), allow_overwrite=True, context=self._ctx, writer_options=opts)
        self._channels: dict[str, foxglove.Channel] = {}
        self._log: dict[str, Any] = {}
        self._topic: dict[str, str] = {}  # channel key -> topic
        self._decode: dict[str, Any] = {}  # channel key -> ros1 decoder (the viz views decode what they show)
        self.counts: dict[str, int] = {}
        self._pose_ch: dict[str, PoseInFrameChannel] = {}
        self._tf_ch = FrameTransformsChannel("/tf", context=self._ctx) if self._viz_period else None
        self._img_ch = None

    def add_channel(self, topic: str, type_name: str, schema: bytes, encoding: str = "json") -> str:
        """A channel for ``topic``: ``encoding`` ``json`` (``schema``: a JSON schema) or ``ros1`` (``schema``: the
        ``ros1msg`` text of ``vitlctl.records.ros1``).  Returns the key its messages are written under: the topic,
        or for a topic's second channel (its JSON twin, for a message that did not fit the binary schema)
        ``topic|encoding``."""
        key = topic if topic not in self._channels else f"{topic}|{encoding}"
        if encoding == "ros1":
            sch = foxglove.Schema(name=f"{ros1.SCHEMA_PREFIX}{type_name}", encoding="ros1msg", data=schema)
            self._decode[key] = ros1.make_decoder(ros1.parse_schema(schema.decode()))
        else:
            sch = foxglove.Schema(name=f"vitlctl.{type_name}", encoding="jsonschema", data=schema)
        ch = foxglove.Channel(f"/{topic}", schema=sch, message_encoding=encoding, context=self._ctx)
        self._channels[key] = ch
        self._log[key] = ch.base.log  # the SDK's native log(bytes, log_time): no Python wrapper per message
        self._topic[key] = topic
        self.counts.setdefault(topic, 0)
        return key

    @property
    def failed(self) -> str | None:
        """Why writing failed (``None``: it has not)."""
        d = self._failure.detail
        return None if d is None else f"{self.path}: writing failed at {self.size_bytes()} bytes ({d})"

    def size_bytes(self) -> int:
        try:
            return self.path.stat().st_size
        except OSError:
            return 0

    def limit_size(self) -> int:
        """The ``disk_full`` fault: a file-size limit (``RLIMIT_FSIZE``) at the file's present size, so the
        next chunk the writer flushes fails as on a full disk.  Returns the limit in bytes."""
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # the write fails with EFBIG instead of killing the process
        size = self.size_bytes()
        _soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
        resource.setrlimit(resource.RLIMIT_FSIZE, (size, hard))
        return size

    def write(self, key: str, log_ns: int, data: bytes, obj: dict | None = None) -> None:
        """One encoded message on the channel ``key`` (``add_channel``'s; ``obj``: the message decoded, where the
        caller has it)."""
        if self._failure.detail is not None:
            self.unrecorded += 1
            return
        self._log[key](data, log_ns)
        topic = self._topic[key]
        self.counts[topic] += 1
        if self._viz_period is not None and topic in _VIZ_FRAMES:
            self._viz(key, topic, log_ns, data, obj)

    def _viz(self, key: str, topic: str, log_ns: int, data: bytes, obj: dict | None) -> None:
        if log_ns < self._viz_next.get(topic, -1):
            return
        decode = self._decode.get(key, orjson.loads)
        msg = obj if obj is not None else decode(data)
        t = float(msg["t"])
        self._viz_next[topic] = log_ns + int((self._viz_period - 1e-6) * _NS)
        q = so3.to_quat(np.ascontiguousarray(msg["R"], dtype=float))  # w, x, y, z
        stamp = _fox_time(t)
        pos = Vector3(x=float(msg["x"][0]), y=float(msg["x"][1]), z=float(msg["x"][2]))
        rot = Quaternion(x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0]))
        ch = self._pose_ch.get(topic)
        if ch is None:
            ch = self._pose_ch[topic] = PoseInFrameChannel(f"/viz/{topic}_pose", context=self._ctx)
        ch.log(PoseInFrame(timestamp=stamp, frame_id="ship", pose=Pose(position=pos, orientation=rot)), log_time=log_ns)
        tf = FrameTransform(timestamp=stamp, parent_frame_id="ship", child_frame_id=_VIZ_FRAMES[topic],
                            translation=pos, rotation=rot)
        self._tf_ch.log(FrameTransforms(transforms=[tf]), log_time=log_ns)

    def write_image(self, log_ns: int, t: float, jpeg: bytes) -> None:
        """A rendered frame as Foxglove ``CompressedImage`` on ``/camera/compressed``."""
        if self._failure.detail is not None:
            self.unrecorded += 1
            return
        if self._img_ch is None:
            self._img_ch = CompressedImageChannel("/camera/compressed", context=self._ctx)
        self._img_ch.log(CompressedImage(timestamp=_fox_time(t), frame_id="camera", data=jpeg, format="jpeg"),
                         log_time=log_ns)
        self.counts["camera/compressed"] = self.counts.get("camera/compressed", 0) + 1

    def tick(self, now: float | None = None) -> bool:
        """Push the log to the disk if ``fsync_s`` has passed since the last time (``now``: ``time.monotonic()``);
        whether it did.  Called from the writer's loop, as often as it likes."""
        if self.fsync_s <= 0:
            return False
        now = time.monotonic() if now is None else now
        if now < self._next_sync:
            return False
        self._next_sync = now + self.fsync_s
        self.sync()
        return True

    @property
    def next_sync_s(self) -> float | None:
        """When (``time.monotonic()``) the next periodic sync is due; ``None``: only at close."""
        return self._next_sync if self.fsync_s > 0 else None

    def sync(self) -> None:
        """Finish the open chunk (the SDK's ``flush``: it reaches the file as a complete, CRC-checked chunk) and
        fsync the file: what was logged until now survives a power cut."""
        if self._failure.detail is None:
            try:
                self._writer.flush()
            except RuntimeError as exc:  # the SDK's error on a failed write
                if self._failure.detail is None:
                    self._failure.detail = str(exc)
        fsync(self.path)
        self.fsyncs += 1

    def close(self) -> None:
        extra = [self._tf_ch] if self._tf_ch else []
        if self._img_ch is not None:
            extra.append(self._img_ch)
        try:
            for ch in [*self._channels.values(), *self._pose_ch.values(), *extra]:
                ch.close()
            self._writer.close()
        except RuntimeError as exc:  # the SDK's error on finishing a file whose write failed
            if self._failure.detail is None:
                self._failure.detail = str(exc)
        finally:
            self._sdk_log.removeHandler(self._failure)
        fsync(self.path)
        self.fsyncs += 1


def fsync(path: Path) -> None:
    """Push what the writer wrote to ``path`` to the disk (survives a power cut once this returns)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


# What a generated ros1 encoder raises for a message that does not fit its topic's schema (a None where a float
# was, a string array): that message goes as JSON on the topic's JSON twin instead.
ENCODE_ERRORS = (TypeError, ValueError, AttributeError, OverflowError, struct.error, UnicodeEncodeError)


def image_schema() -> dict:
    """The JSON schema of an ``Image``'s metadata (its pixels go as JPEG on ``/camera/compressed``)."""
    from vitlctl.messages import Image

    schema = json_schema(Image)
    schema["properties"].pop("pixels")
    schema["required"].remove("pixels")
    return schema


def channel_spec(msg: Any) -> tuple[str, str, bytes, Any]:
    """How a topic whose first message is ``msg`` is logged: ``(type name, message encoding, schema, encoder)``.
    ``ros1`` with its generated encoder where the type has a binary form (``vitlctl.records.ros1``), else ``json``
    (encoder ``None``).  Images' metadata is JSON."""
    cls = type(msg)
    name = cls.__name__
    if name == "Image":
        return name, "json", orjson.dumps(image_schema()), None
    fields = ros1.fields_of(cls, msg)
    if fields is not None:
        encode = ros1.make_encoder(fields, msg)
        try:
            encode(msg)
        except ENCODE_ERRORS:
            pass
        else:
            return name, "ros1", ros1.schema_text(fields).encode(), encode
    return name, "json", orjson.dumps(json_schema(cls)), None


def image_meta(msg: Any) -> bytes:
    return orjson.dumps({f.name: getattr(msg, f.name) for f in dataclasses.fields(msg) if f.name != "pixels"},
                        option=_JSON_OPTS)


def jpeg(msg: Any) -> bytes | None:
    """An ``Image``'s pixels as JPEG (quality 85), ``None`` if OpenCV cannot encode them."""
    import cv2

    ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(msg.pixels, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
    return jpg.tobytes() if ok else None


class McapWriterTap:
    """In-process bus tap over ``McapWriter`` (the real-time recorder process uses it).

    Topics are logged as ``channel_spec`` says (``ros1`` where the type has a
    binary form, else JSON).  Images are logged as JPEG ``CompressedImage``
    every ``image_every``-th frame, with their metadata (capture time, frame,
    instance, render pose) as JSON on their own topic.
    """

    def __init__(self, path: str | Path, viz_rate_hz: float = 50.0, image_every: int = 5, fsync_s: float = 0.0):
        self.writer = McapWriter(path, viz_rate_hz, fsync_s)
        self.image_every = max(1, int(image_every))
        self._enc: dict[str, Any] = {}  # topic -> its ros1 encoder, or None (JSON)
        self._twin: dict[str, str] = {}  # topic -> the key of its JSON twin, once one message needed it
        self._images = 0

    def __call__(self, topic: str, msg: Any, t_arrival: float) -> None:
        if topic not in self._enc:
            name, encoding, schema, self._enc[topic] = channel_spec(msg)
            self.writer.add_channel(topic, name, schema, encoding)
        log_ns = max(0, int(t_arrival * _NS))  # MCAP times are unsigned: anything before t = 0 is logged at 0
        encode = self._enc[topic]
        if encode is not None:
            try:
                data = encode(msg)
            except ENCODE_ERRORS:
                key = self._twin.get(topic)
                if key is None:
                    key = self._twin[topic] = self.writer.add_channel(topic, type(msg).__name__,
                                                                      orjson.dumps(json_schema(type(msg))))
                self.writer.write(key, log_ns, orjson.dumps(msg, option=_JSON_OPTS))
                return
            self.writer.write(topic, log_ns, data)
            return
        if type(msg).__name__ == "Image":
            self.writer.write(topic, log_ns, image_meta(msg))
            if self._images % self.image_every == 0:
                jpg = jpeg(msg)
                if jpg is not None:
                    self.writer.write_image(log_ns, float(msg.t), jpg)
            self._images += 1
            return
        self.writer.write(topic, log_ns, orjson.dumps(msg, option=_JSON_OPTS))

    def close(self) -> dict[str, int]:
        self.writer.close()
        return self.writer.counts


# A batch is a byte string of frames: header (channel id, log ns, payload
# length) + payload.  Channel id 0xFFFF announces a channel; its payload is
# JSON [channel id, topic, type name, schema, message encoding].  Channel id
# 0xFFFD carries many messages at once: n (uint32), n channel ids (uint16), n
# log times (int64 ns), n payload lengths (uint32), then the n payloads, each
# already encoded as its channel logs it (ros1 or JSON): the writer hands them
# to the MCAP writer as they are.
_HEADER = struct.Struct("<HqI")
_ANNOUNCE = 0xFFFF
_JPEG = 0xFFFE  # payload: float64 capture time + JPEG bytes (a rendered frame for /camera/compressed)
_MANY = 0xFFFD
_LIMIT = 0xFFFC  # the disk_full fault: limit the file's size to what it is now (no payload)
_T = struct.Struct("<d")
_N = struct.Struct("<I")
_FLUSH_FRAMES = 256  # header + payload frames per batch: small batches stay in cache
_MANY_AT = 256  # 200 Hz messages encoded together, one frame to the writer


def _json(msg: Any) -> bytes:
    return orjson.dumps(msg, option=_JSON_OPTS)


def _writer_main(path: str, viz_rate_hz: float, conn, flight_end, fsync_s: float = 0.0) -> None:
    """The writer process: apply batches until told to stop or until the flight's end of the pipe closes; every
    ``fsync_s`` the log is pushed to the disk, batches or none."""
    if flight_end is not None:
        flight_end.close()  # a forked child holds a copy: without closing it, EOF would never come
    try:
        writer = McapWriter(path, viz_rate_hz, fsync_s)
    except Exception as exc:  # noqa: BLE001 - reported to the flight as one line
        conn.send(("error", f"{path}: cannot open for writing ({exc})"))
        return
    conn.send(("ok", ""))
    keys: dict[int, str] = {}  # channel id -> the writer's channel key
    unpack = _HEADER.unpack_from
    hsize = _HEADER.size
    told = False
    try:
        while True:
            if not told and writer.failed is not None:  # once: the flight lands (the failsafe's `recording`)
                told = True
                conn.send(("failed", writer.failed, writer.size_bytes()))
            writer.tick()
            due = writer.next_sync_s
            try:
                if due is not None and not conn.poll(max(0.0, due - time.monotonic())):
                    continue  # nothing came before the next sync is due
                buf = conn.recv_bytes()
            except (EOFError, OSError):
                break  # the flight died: finish the file with what arrived
            if not buf:
                break
            off, end = 0, len(buf)
            while off < end:
                cid, log_ns, n = unpack(buf, off)
                off += hsize
                payload = buf[off : off + n]
                off += n
                if cid == _MANY:
                    (n,) = _N.unpack_from(payload)
                    o = _N.size
                    cids = np.frombuffer(payload, dtype="<u2", count=n, offset=o).tolist()
                    stamps = np.frombuffer(payload, dtype="<i8", count=n, offset=o + 2 * n).tolist()
                    start = o + 14 * n  # the first payload
                    ends = (np.cumsum(np.frombuffer(payload, dtype="<u4", count=n, offset=o + 10 * n), dtype=np.int64)
                            + start).tolist()
                    for c, ns, e in zip(cids, stamps, ends):
                        writer.write(keys[c], ns, payload[start:e])
                        start = e
                elif cid == _ANNOUNCE:
                    num, topic, type_name, schema, encoding = orjson.loads(payload)
                    keys[num] = writer.add_channel(topic, type_name, schema.encode(), encoding)
                elif cid == _JPEG:
                    writer.write_image(log_ns, _T.unpack_from(payload)[0], payload[_T.size :])
                elif cid == _LIMIT:
                    writer.limit_size()
                else:
                    writer.write(keys[cid], log_ns, payload)
    finally:
        writer.close()
        try:
            if not told and writer.failed is not None:
                conn.send(("failed", writer.failed, writer.size_bytes()))
            conn.send(("stats", {"fsyncs": writer.fsyncs}))
            conn.send(("counts", writer.counts, writer.unrecorded))
        except (BrokenPipeError, OSError):
            pass


class McapRecorder:
    """Bus tap that records every delivered message into ``path``.

    The flight's thread only encodes each message (``channel_spec``: ros1's
    binary form, ~1 us, where the type has one, else orjson) and batches it; a
    writer process owns the file (``McapWriter``), so record building
    and zstd compression run beside the 200 Hz loop instead of inside it.  If
    the flight process dies, the writer sees its pipe close and finishes the
    file with every batch it received; if the writer dies, the flight stops
    with ``RecordingError`` rather than fly on unrecorded.  If writing fails
    (a full disk), the writer says so and ``failure`` holds ``(detail,
    size_bytes)``: the flight's ``recorder`` node reports it on ``/recording``
    and the failsafe lands.
    """

    def __init__(self, path: str | Path, topic_types: dict[str, str] | None = None, viz_rate_hz: float = 50.0,
                 image_every: int = 5, fsync_s: float = 0.0):
        self.path = Path(path)
        self.image_every = max(1, int(image_every))
        self._images = 0
        ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        forked = ctx.get_start_method() == "fork"
        self._proc = ctx.Process(target=_writer_main, args=(str(self.path), viz_rate_hz, child,
                                                            self._conn if forked else None, fsync_s),
                                 daemon=True, name="vitlctl-mcap-writer")
        self._proc.start()
        child.close()
        status, detail = self._conn.recv()
        if status != "ok":
            self._proc.join(timeout=5)
            raise RecordingError(detail)
        self._frames: list[bytes] = []
        self._many: list[tuple[int, float, Any]] = []  # 200 Hz messages waiting to be encoded together
        self._ids: dict[str, int] = {}
        self._topics: list[str] = []  # channel id -> topic
        self._plain: dict[str, int] = {}  # topics whose messages are batched (all but images)
        self._enc: dict[int, Any] = {}  # channel id -> its encoder (ros1, or JSON)
        self._twin: dict[int, int] = {}  # channel id -> its topic's JSON twin, once a message needed one
        self.counts: dict[str, int] = {}
        self.failure: tuple[str, int] | None = None
        self.unrecorded = 0  # messages the writer could not write (a full disk), known once closed
        self.fsyncs = 0  # how often the writer pushed the log to the disk, known once closed
        self._closed = False

    def poll(self) -> tuple[str, int] | None:
        """What the writer said about a failed write (``(detail, size_bytes)``), once it has said it."""
        if self.failure is None and not self._closed:
            try:
                while self._conn.poll():
                    msg = self._conn.recv()
                    if msg[0] == "failed":
                        self.failure = (msg[1], int(msg[2]))
            except (EOFError, OSError):
                pass
        return self.failure

    def limit_size(self) -> None:
        """The ``disk_full`` fault: the writer limits the file to its size once it has written what came before."""
        self._pack_many()
        self._frames.append(_HEADER.pack(_LIMIT, 0, 0))
        self._send()

    def __call__(self, topic: str, msg: Any, t_arrival: float) -> None:
        # The 200 Hz path: one dict lookup and one append; _MANY_AT messages are encoded and sent together.
        cid = self._plain.get(topic)
        if cid is not None:
            many = self._many
            many.append((cid, t_arrival, msg))
            if len(many) >= _MANY_AT:
                self._pack_many()
                self._send()
            return
        self._slow(topic, msg, t_arrival)

    def _pack_many(self) -> None:
        """The waiting messages as one frame (ids, stamps, lengths, payloads), each encoded as its channel logs it."""
        many = self._many
        if not many:
            return
        n = len(many)
        enc = self._enc
        cids, times, msgs = zip(*many)
        try:
            datas = [enc[c](m) for c, m in zip(cids, msgs)]
            ids = np.array(cids, dtype="<u2")
        except ENCODE_ERRORS:  # a message that does not fit its binary schema: it goes to the topic's JSON twin
            pairs = [self._encode_one(c, m) for c, m in zip(cids, msgs)]
            ids = np.array([p[0] for p in pairs], dtype="<u2")
            datas = [p[1] for p in pairs]
        stamps = (np.array(times, dtype=np.float64) * _NS).astype("<i8")
        np.maximum(stamps, 0, out=stamps)
        lens = np.fromiter(map(len, datas), dtype="<u4", count=n)
        payload = b"".join((_N.pack(n), ids.tobytes(), stamps.tobytes(), lens.tobytes(), *datas))
        self._frames += (_HEADER.pack(_MANY, 0, len(payload)), payload)
        self._many = []

    def _encode_one(self, cid: int, msg: Any) -> tuple[int, bytes]:
        """``(channel id, payload)`` of one message: its topic's encoding, or JSON on the topic's JSON twin (announced
        the first time) when it does not fit that."""
        try:
            return cid, self._enc[cid](msg)
        except ENCODE_ERRORS:
            twin = self._twin.get(cid)
            if twin is None:
                twin = self._twin[cid] = self._announce(self._topics[cid], type(msg).__name__,
                                                        orjson.dumps(json_schema(type(msg))), "json")
                self._enc[twin] = _json
            return twin, _json(msg)

    def _announce(self, topic: str, type_name: str, schema: bytes, encoding: str) -> int:
        cid = len(self._topics)
        self._topics.append(topic)
        info = orjson.dumps([cid, topic, type_name, schema.decode(), encoding])
        self._frames += (_HEADER.pack(_ANNOUNCE, 0, len(info)), info)
        return cid

    def _slow(self, topic: str, msg: Any, t_arrival: float) -> None:
        """First message of a topic (announce its channel), and images."""
        self._pack_many()  # what came before goes first
        cid = self._ids.get(topic)
        if cid is None:
            name, encoding, schema, encode = channel_spec(msg)
            cid = self._ids[topic] = self._announce(topic, name, schema, encoding)
            if name != "Image":
                self._plain[topic] = cid
                self._enc[cid] = encode or _json
                self._many.append((cid, t_arrival, msg))
                return
        log_ns = max(0, int(t_arrival * _NS))
        frames = self._frames
        if self._images % self.image_every == 0:
            jpg = jpeg(msg)
            if jpg is not None:
                payload = _T.pack(float(msg.t)) + jpg
                frames += (_HEADER.pack(_JPEG, log_ns, len(payload)), payload)
        self._images += 1
        data = image_meta(msg)
        frames.append(_HEADER.pack(cid, log_ns, len(data)))
        frames.append(data)
        if len(frames) >= _FLUSH_FRAMES:
            self._send()

    def _send(self) -> None:
        try:
            self._conn.send_bytes(b"".join(self._frames))
        except (BrokenPipeError, OSError) as exc:
            raise RecordingError(f"{self.path}: the MCAP writer process died ({exc})") from None
        self._frames = []

    def close(self) -> dict[str, int]:
        """Flush, finish the file (summary, indexes) and return the message count per topic."""
        if self._closed:
            return self.counts
        self._closed = True
        self._pack_many()
        if self._frames:
            self._send()
        self._conn.send_bytes(b"")
        try:
            while True:
                msg = self._conn.recv()
                if msg[0] == "failed":
                    self.failure = (msg[1], int(msg[2]))
                    continue
                if msg[0] == "stats":
                    self.fsyncs = int(msg[1]["fsyncs"])
                    continue
                counts, self.unrecorded = msg[1], int(msg[2])
                break
        except EOFError:
            raise RecordingError(f"{self.path}: the MCAP writer process exited before finishing the file") from None
        self._proc.join(timeout=30)
        self._conn.close()
        self.counts = counts
        return counts


def read_topics(path: str | Path, topics: list[str] | None = None, recover: bool = False) -> dict[str, dict[str, np.ndarray]]:
    """Arrays per topic: ``{topic: {field: array stacked over messages, "t_arrival": ...}}``.

    Every chunk's CRC is checked: a corrupt chunk is skipped and counted, the
    others read (``read_log_arrays`` returns the counts too; damage is logged
    as one warning).  ``recover=True`` reads a file that was never finished (the
    flight was killed) up to its last complete chunk.
    """
    return read_log_arrays(path, topics, recover)[0]


def read_log_arrays(path: str | Path, topics: list[str] | None = None, recover: bool = False
                    ) -> tuple[dict[str, dict[str, np.ndarray]], LogHealth]:
    """``read_topics``'s arrays and the log's ``LogHealth`` (chunks read and skipped, messages skipped, bytes
    salvaged)."""
    log = read_log(path, topics, recover, packed=True)
    if log.health.damaged:
        logging.getLogger(__name__).warning(log.health.line())
    out = {name: _columns(items, log.log_ns[name]) for name, items in log.rows.items()}
    for name, cols in log.columns.items():
        out[name] = {**cols, "t_arrival": np.asarray(log.log_ns[name]) / _NS}
    return out, log.health


def _columns(items: list[dict], log_ns: list[int]) -> dict[str, np.ndarray]:
    cols = {}
    for key in items[0]:
        vals = [it[key] for it in items]
        if isinstance(vals[0], str):
            cols[key] = np.asarray(vals, dtype=object)
        elif any(v is None for v in vals):  # JSON has no NaN: orjson writes null
            cols[key] = np.asarray([np.nan if v is None else v for v in vals], dtype=float)
        else:
            cols[key] = np.asarray(vals)
    cols["t_arrival"] = np.asarray(log_ns) / _NS
    return cols

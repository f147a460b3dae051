"""Reading a log back chunk by chunk, each one checked: what survives damage is read, what does not is counted.

The file is walked record by record, so a file that was never finished (its
writer was killed, or lost power) is read as far as it goes.  Each chunk is
decompressed and its CRC (``uncompressed_crc``) checked before any of its
records is used; a chunk that fails (a flipped bit on the disk, a torn write)
is skipped whole and counted, and the walk goes on with the next record.
Where the framing itself is broken (a record length that runs past the file)
the walk picks up at the next chunk: from the summary's chunk index when the
file has a summary, else by the shape of a chunk's header.  A killed writer's
file ends in a chunk whose length was never filled in: everything before it
is read, the rest is the file's unfinished tail.  A message whose JSON does not
decode, or whose fields are not its topic's, is skipped and counted.  Every
error is one line naming the file; ``LogHealth`` says what was read and what
was lost.
"""

from __future__ import annotations

import bisect
import mmap
import os
import struct
import zlib
from dataclasses import asdict, dataclass, field
from io import BytesIO
from pathlib import Path

import orjson
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Schema, Statistics

from vitlctl.records.ros1 import SCHEMA_PREFIX, SchemaError, columns, make_decoder, parse_schema

MAGIC = b"\x89MCAP0\r\n"
MAX_CHUNK_BYTES = 1 << 30  # an uncompressed size beyond this is a damaged header, not a chunk to allocate
_REC = struct.Struct("<BQ")  # opcode, record length
_CHUNK_HEAD = struct.Struct("<QQQII")  # message start, message end, uncompressed size, uncompressed CRC, codec length
_U64 = struct.Struct("<Q")
_U32 = struct.Struct("<I")
_MSG_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_FOOTER = struct.Struct("<QQI")  # summary start, summary offset start, summary CRC
_FOOTER_BYTES = _REC.size + _FOOTER.size
_OPCODES = frozenset(int(o) for o in Opcode)
# A chunk record's compression string starts 37 bytes into it (opcode, length, 3 x u64, u32 CRC): its length
# prefix and name are what a search for the next chunk looks for where the framing is broken.
_CODEC_AT = _REC.size + _CHUNK_HEAD.size - 4
_CODEC_KEYS = (b"\x04\x00\x00\x00zstd", b"\x03\x00\x00\x00lz4")


class LogReadError(ValueError):
    """A log that cannot be read at all (not an MCAP file; unfinished where a finished one is required)."""


class _Bad(Exception):
    """A chunk that cannot be used (the reason, in words)."""


@dataclass(frozen=True)
class LogHealth:
    """What reading one log found: how much of it was read, and what was skipped or lost."""

    path: str
    size_bytes: int
    finished: bool  # the file has its footer: its writer closed it
    chunks: int  # chunks read, their CRC checked
    chunks_corrupt: int  # chunks skipped whole: CRC mismatch, undecodable compression, records that do not parse
    corrupt_bytes: int  # bytes of the skipped chunks and of anything else skipped between records
    tail_bytes: int  # bytes after the last complete record of an unfinished file (a killed writer's last chunk)
    bytes_salvaged: int  # the rest: bytes of the records that were read
    messages: int  # messages read, of the topics asked for
    messages_skipped: int  # messages of those topics skipped: JSON that does not decode, fields not the topic's
    messages_no_channel: int  # messages on a channel whose record was in a corrupt chunk (topic unknown)
    messages_lost: int | None  # messages of those topics the summary counts that were not read (None: no summary)
    first_damage: str | None  # the first damage found, with its byte offset

    @property
    def damaged(self) -> bool:
        """Something inside the file was skipped (an unfinished tail alone is not damage)."""
        return bool(self.chunks_corrupt or self.corrupt_bytes or self.messages_skipped or self.messages_no_channel)

    def line(self) -> str | None:
        """One line about what was skipped or lost, or ``None`` for an intact, finished log."""
        if self.damaged:
            parts = []
            if self.chunks_corrupt:
                parts.append(f"{self.chunks_corrupt} of {self.chunks + self.chunks_corrupt} chunks corrupt and skipped")
            if self.corrupt_bytes:
                parts.append(f"{self.corrupt_bytes} bytes skipped")
            if self.messages_lost:
                parts.append(f"{self.messages_lost} messages lost with them")
            if self.messages_skipped:
                parts.append(f"{self.messages_skipped} messages that do not decode skipped")
            if self.messages_no_channel:
                parts.append(f"{self.messages_no_channel} messages on a lost channel skipped")
            tail = f"; unfinished, {self.tail_bytes} bytes of tail lost" if not self.finished else ""
            return (f"{self.path}: {', '.join(parts)}{tail}; {self.bytes_salvaged} of {self.size_bytes} bytes read "
                    f"(first: {self.first_damage})")
        if not self.finished:
            return (f"{self.path}: unfinished log (its writer did not close it): read up to its last complete chunk, "
                    f"{self.bytes_salvaged} of {self.size_bytes} bytes; {self.tail_bytes} bytes of tail lost")
        return None

    def as_json(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class LogContents:
    """The decoded messages per topic (``{topic: [dict, ...]}``, with their log times) and the log's health;
    ``columns``: topics decoded at once into arrays instead of rows (``read_log(..., packed=True)``)."""

    rows: dict[str, list[dict]]
    log_ns: dict[str, list[int]]
    health: LogHealth
    columns: dict[str, dict] = field(default_factory=dict)


@dataclass
class _Summary:
    channels: dict[int, tuple[str, str]]
    chunk_starts: list[int]
    counts: dict[int, int] | None  # messages per channel (Statistics)
    data_end: int  # where the data section ends (the summary's start)


def _read_channel(body: bytes) -> Channel:
    return Channel.read(ReadDataStream(BytesIO(body)))


def _read_schema(body: bytes) -> Schema:
    return Schema.read(ReadDataStream(BytesIO(body)))


def _undecodable(why: str):
    def decode(_data):
        raise ValueError(why)

    return decode


class _Decoders:
    """Each channel's decoder, from its message encoding and schema: JSON, or the ros1 form of our schemas
    (``vitlctl.records.ros1``, decoded from the schema text the log carries); ``None`` for a channel that is not
    one of our topics (Foxglove's own views: poses, transforms, images)."""

    def __init__(self):
        self.schemas: dict[int, tuple[str, str, bytes]] = {}  # schema id -> name, encoding, data
        self._ros1: dict[int, object] = {}

    def for_channel(self, encoding: str, schema_id: int):
        if encoding == "json":
            return orjson.loads
        if encoding != "ros1":
            return None
        dec = self._ros1.get(schema_id)
        if dec is None:
            if schema_id not in self.schemas:  # its schema record was in a corrupt chunk: counted, not ignored
                return _undecodable(f"its schema (id {schema_id}) was lost")
            name, sch_encoding, data = self.schemas[schema_id]
            if not name.startswith(SCHEMA_PREFIX):
                return None  # not one of ours
            try:
                if sch_encoding != "ros1msg":
                    raise SchemaError(f"schema encoding {sch_encoding!r}")
                dec = make_decoder(parse_schema(bytes(data).decode()))
            except (SchemaError, UnicodeDecodeError) as exc:
                dec = _undecodable(f"schema {name}: {exc}")
            self._ros1[schema_id] = dec
        return dec


def _decompress(codec: str, data: bytes, size: int) -> bytes:
    if codec == "":
        return data
    if codec == "zstd":
        import zstandard

        try:
            declared = zstandard.frame_content_size(data)
            if declared > size:  # -1: not declared
                raise _Bad(f"its zstd frame declares {declared} bytes, its header {size}")
            return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        except zstandard.ZstdError as exc:
            raise _Bad(f"zstd cannot decompress it ({exc})") from None
    if codec == "lz4":
        try:
            import lz4.frame
        except ImportError:
            raise _Bad("lz4-compressed, and the lz4 package is not installed") from None
        try:
            return lz4.frame.decompress(data)
        except RuntimeError as exc:
            raise _Bad(f"lz4 cannot decompress it ({exc})") from None
    raise _Bad(f"unknown compression {codec!r}")


class _Walk:
    """One pass over a log (an ``mmap``): chunks checked, messages of the wanted topics decoded."""

    def __init__(self, path: Path, mm, size: int, wanted: set[str] | None, packed: bool = False):
        self.path, self.mm, self.size, self.wanted = path, mm, size, wanted
        self.packed = packed  # ros1 payloads kept as they are, each topic decoded at once by finish_packed
        self.columns: dict[str, dict] = {}
        self.channels: dict[int, tuple[str, object]] = {}  # channel id -> topic, its decoder (None: not ours)
        self.decoders = _Decoders()
        self.seen: dict[int, int] = {}  # messages per channel in the chunks that were read
        self.rows: dict[str, list[dict]] = {}
        self.log_ns: dict[str, list[int]] = {}
        self.keys: dict[str, object] = {}
        self.chunks = self.chunks_corrupt = self.corrupt_bytes = self.tail_bytes = 0
        self.messages = self.messages_skipped = self.messages_no_channel = 0
        self.first_damage: str | None = None
        self.summary: _Summary | None = None
        self.finished = False

    # ----------------------------------------------------------------- the summary of a finished file

    def read_footer(self) -> None:
        mm, size = self.mm, self.size
        f = size - len(MAGIC) - _FOOTER_BYTES
        if f < len(MAGIC) or mm[size - len(MAGIC):] != MAGIC:
            return
        op, ln = _REC.unpack_from(mm, f)
        if op != Opcode.FOOTER or ln != _FOOTER.size:
            return
        self.finished = True
        start, _offsets, crc = _FOOTER.unpack_from(mm, f + _REC.size)
        self.summary = _Summary({}, [], None, f)
        if not len(MAGIC) <= start < f:
            return  # no summary (0), or a footer that points outside the file: the walk finds the data's end
        if crc != 0 and zlib.crc32(mm[start:f + _REC.size + 16]) != crc:
            self._note(f"the summary at byte {start}: CRC mismatch (not used)")
            return
        summary = _Summary({}, [], None, start)
        try:
            off = start
            while off < f:
                op, ln = _REC.unpack_from(mm, off)
                body = mm[off + _REC.size:off + _REC.size + ln]
                if op == Opcode.SCHEMA:
                    sch = _read_schema(body)
                    self.decoders.schemas[sch.id] = (sch.name, sch.encoding, sch.data)
                elif op == Opcode.CHANNEL:
                    ch = _read_channel(body)
                    summary.channels[ch.id] = (ch.topic, self.decoders.for_channel(ch.message_encoding, ch.schema_id))
                elif op == Opcode.CHUNK_INDEX:
                    summary.chunk_starts.append(_U64.unpack_from(body, 16)[0])
                elif op == Opcode.STATISTICS:
                    summary.counts = Statistics.read(ReadDataStream(BytesIO(body))).channel_message_counts
                off += _REC.size + ln
        except (McapError, struct.error, ValueError) as exc:
            self._note(f"the summary at byte {start} does not parse ({exc}; not used)")
            return
        summary.chunk_starts.sort()
        self.summary = summary
        self.channels.update(summary.channels)  # a channel whose own record is in a corrupt chunk is still known

    # ----------------------------------------------------------------- the data section

    def walk(self, start: int) -> None:
        mm = self.mm
        end = self.summary.data_end if self.summary is not None else self.size
        off = start
        while off < end:
            if end - off < _REC.size:
                self._lost_rest(off, end, "a record cut off")
                return
            op, ln = _REC.unpack_from(mm, off)
            rec_end = off + _REC.size + ln
            if op not in _OPCODES or rec_end > end:
                nxt = self._next_chunk(off + 1, end)
                why = f"unknown record opcode {op:#04x}" if op not in _OPCODES else f"a record of {ln} bytes"
                if nxt is None:
                    self._lost_rest(off, end, why, op)
                    return
                self.chunks_corrupt += self._chunks_in(off, nxt, op)
                self._skip(off, nxt, f"record framing broken at byte {off} ({why}); picked up at byte {nxt}")
                off = nxt
                continue
            if op == Opcode.CHUNK:
                self._chunk(off, rec_end)
            elif op in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):  # outside chunks: an unchunked file
                try:
                    self._apply(self._records(mm[off:rec_end]))
                except _Bad as exc:
                    self._skip(off, rec_end, f"record at byte {off}: {exc}")
            elif op in (Opcode.DATA_END, Opcode.FOOTER):
                return
            off = rec_end

    def _lost_rest(self, off: int, end: int, why: str, op: int = -1) -> None:
        """Nothing readable from ``off`` to the end: an unfinished file's tail, or damage in a finished one."""
        if self.finished:
            self.chunks_corrupt += self._chunks_in(off, end, op)
            self._skip(off, end, f"byte {off}: {why}, nothing readable after it")
        else:
            self.tail_bytes += end - off

    def _chunks_in(self, start: int, end: int, op: int) -> int:
        """How many chunks a skipped stretch held: those the summary's index puts there, else the one it began
        with (if it began with a chunk's opcode)."""
        if self.summary is not None and self.summary.chunk_starts:
            starts = self.summary.chunk_starts
            return bisect.bisect_left(starts, end) - bisect.bisect_left(starts, start)
        return int(op == Opcode.CHUNK)

    def _next_chunk(self, start: int, end: int) -> int | None:
        """Where the next whole chunk record starts at or after ``start`` (before ``end``), or None."""
        if self.summary is not None and self.summary.chunk_starts:
            starts = self.summary.chunk_starts
            i = bisect.bisect_left(starts, start)
            while i < len(starts) and starts[i] < end:
                if self._is_chunk(starts[i], end):
                    return starts[i]
                i += 1
        best = None
        for key in _CODEC_KEYS:
            at = start + _CODEC_AT
            while True:
                k = self.mm.find(key, at, end)
                if k < 0 or (best is not None and k - _CODEC_AT >= best):
                    break
                if self._is_chunk(k - _CODEC_AT, end):
                    best = k - _CODEC_AT
                    break
                at = k + 1
        return best

    def _is_chunk(self, c: int, end: int) -> bool:
        """Whether a consistent chunk record (its lengths agreeing with each other) starts at ``c``."""
        mm = self.mm
        try:
            op, ln = _REC.unpack_from(mm, c)
            if op != Opcode.CHUNK or c + _REC.size + ln > end:
                return False
            (clen,) = _U32.unpack_from(mm, c + _CODEC_AT)
            (dlen,) = _U64.unpack_from(mm, c + _CODEC_AT + 4 + clen)
        except struct.error:
            return False
        return ln == _CHUNK_HEAD.size + clen + 8 + dlen

    def _chunk(self, off: int, rec_end: int) -> None:
        mm = self.mm
        body = off + _REC.size
        try:
            if rec_end - body < _CHUNK_HEAD.size + 8:
                raise _Bad(f"a chunk record of {rec_end - body} bytes")
            _t0, _t1, usize, crc, clen = _CHUNK_HEAD.unpack_from(mm, body)
            d0 = body + _CHUNK_HEAD.size + clen + 8
            if d0 > rec_end:
                raise _Bad("its header runs past its record")
            try:
                codec = mm[body + _CHUNK_HEAD.size:body + _CHUNK_HEAD.size + clen].decode()
            except UnicodeDecodeError:
                raise _Bad("its compression name is not text") from None
            (dlen,) = _U64.unpack_from(mm, d0 - 8)
            if d0 + dlen > rec_end:
                raise _Bad(f"its data ({dlen} bytes) runs past its record")
            if usize > MAX_CHUNK_BYTES:
                raise _Bad(f"an uncompressed size of {usize} bytes")
            raw = _decompress(codec, mm[d0:d0 + dlen], usize)
            if len(raw) != usize:
                raise _Bad(f"{len(raw)} bytes decompressed, {usize} in its header")
            if crc != 0:
                got = zlib.crc32(raw)
                if got != crc:
                    raise _Bad(f"CRC mismatch (stored {crc:08x}, computed {got:08x})")
            records = self._records(raw)
        except _Bad as exc:
            self.chunks_corrupt += 1
            self._skip(off, rec_end, f"chunk at byte {off}: {exc}")
            return
        self.chunks += 1
        self._apply(records)

    @staticmethod
    def _records(raw: bytes) -> list[tuple]:
        """A chunk's (or a run of top-level) records: ``("s", schema)``, ``("c", id, topic, encoding, schema id)``
        and ``("m", channel id, log ns, payload)``; ``_Bad`` if any does not parse (the chunk's CRC passed, so that
        is a writer's bug)."""
        out = []
        view = memoryview(raw)
        off, end = 0, len(raw)
        unpack_rec, unpack_msg = _REC.unpack_from, _MSG_HEAD.unpack_from
        try:
            while off < end:
                op, ln = unpack_rec(raw, off)
                body = off + _REC.size
                nxt = body + ln
                if nxt > end:
                    raise _Bad(f"a record runs past the chunk's end at byte {off} of it")
                if op == Opcode.MESSAGE:
                    cid, _seq, log_ns, _pub = unpack_msg(raw, body)
                    out.append(("m", cid, log_ns, view[body + _MSG_HEAD.size:nxt]))
                elif op == Opcode.CHANNEL:
                    ch = _read_channel(bytes(view[body:nxt]))
                    out.append(("c", ch.id, ch.topic, ch.message_encoding, ch.schema_id))
                elif op == Opcode.SCHEMA:
                    out.append(("s", _read_schema(bytes(view[body:nxt]))))
                off = nxt
        except (struct.error, McapError, ValueError) as exc:
            raise _Bad(f"its records do not parse ({exc})") from None
        return out

    def _apply(self, records: list[tuple]) -> None:
        channels, wanted, seen, decoders = self.channels, self.wanted, self.seen, self.decoders
        for rec in records:
            if rec[0] == "c":
                channels[rec[1]] = (rec[2], decoders.for_channel(rec[3], rec[4]))
                continue
            if rec[0] == "s":
                sch = rec[1]
                decoders.schemas[sch.id] = (sch.name, sch.encoding, sch.data)
                continue
            _m, cid, log_ns, data = rec
            ch = channels.get(cid)
            if ch is None:
                self.messages_no_channel += 1
                continue
            seen[cid] = seen.get(cid, 0) + 1
            topic, decode = ch
            if decode is None or (wanted is not None and topic not in wanted):
                continue
            if self.packed and hasattr(decode, "fields"):
                name = topic.lstrip("/")
                if name not in self.rows:
                    self.rows[name], self.log_ns[name] = [], []
                self.rows[name].append((decode, data))  # decoded in finish_packed
                self.log_ns[name].append(log_ns)
                self.messages += 1
                continue
            try:
                obj = decode(data)
            except ValueError as exc:  # JSON that does not decode (orjson's error is one), ros1 not fitting its schema
                self.messages_skipped += 1
                self._note(f"a message on {topic} that does not decode: {exc}")
                continue
            name = topic.lstrip("/")
            keys = self.keys.get(name)
            if keys is None:
                if type(obj) is not dict or not obj:
                    self.messages_skipped += 1
                    continue
                keys = self.keys[name] = obj.keys()
                if name not in self.rows:  # (packed: the topic's ros1 messages may have come first)
                    self.rows[name], self.log_ns[name] = [], []
            elif type(obj) is not dict or obj.keys() != keys:  # not this topic's fields: its columns would not stack
                self.messages_skipped += 1
                continue
            self.rows[name].append(obj)
            self.log_ns[name].append(log_ns)
            self.messages += 1

    def finish_packed(self) -> None:
        """Decode what ``packed`` kept: a topic of one ros1 schema whose messages all have one size at once
        (``ros1.columns``: one structured view, into ``self.columns``), any other one message at a time, as the walk
        would have (what does not decode is skipped and counted)."""
        for name in list(self.rows):
            items = self.rows[name]
            raw = [it for it in items if type(it) is tuple]
            if not raw:
                continue
            if len(raw) == len(items) and all(it[0] is raw[0][0] for it in raw):
                try:
                    cols = columns(raw[0][0].fields, [it[1] for it in raw])
                except ValueError:
                    cols = None
                if cols is not None:
                    self.columns[name] = cols
                    del self.rows[name]
                    continue
            rows, stamps, keys = [], [], None
            for it, ns in zip(items, self.log_ns[name]):
                if type(it) is tuple:
                    try:
                        it = it[0](it[1])
                    except ValueError as exc:
                        self.messages -= 1
                        self.messages_skipped += 1
                        self._note(f"a message on /{name} that does not decode: {exc}")
                        continue
                if keys is None:
                    keys = it.keys()
                elif it.keys() != keys:  # not this topic's fields: its columns would not stack
                    self.messages -= 1
                    self.messages_skipped += 1
                    continue
                rows.append(it)
                stamps.append(ns)
            self.rows[name], self.log_ns[name] = rows, stamps

    # ----------------------------------------------------------------- bookkeeping

    def _note(self, what: str) -> None:
        if self.first_damage is None:
            self.first_damage = what

    def _skip(self, start: int, end: int, what: str) -> None:
        self.corrupt_bytes += end - start
        self._note(what)

    def health(self) -> LogHealth:
        lost = None
        counts = self.summary.counts if self.summary is not None else None
        if counts is not None:
            lost = 0
            for cid, n in counts.items():
                topic, decode = self.channels.get(cid, ("", None))
                if decode is not None and (self.wanted is None or topic in self.wanted):
                    lost += max(0, n - self.seen.get(cid, 0))
        return LogHealth(
            path=str(self.path), size_bytes=self.size, finished=self.finished, chunks=self.chunks,
            chunks_corrupt=self.chunks_corrupt, corrupt_bytes=self.corrupt_bytes, tail_bytes=self.tail_bytes,
            bytes_salvaged=self.size - self.corrupt_bytes - self.tail_bytes, messages=self.messages,
            messages_skipped=self.messages_skipped, messages_no_channel=self.messages_no_channel, messages_lost=lost,
            first_damage=self.first_damage)


def read_log(path: str | Path, topics: list[str] | None = None, recover: bool = False,
             packed: bool = False) -> LogContents:
    """Every message of ``topics`` (all our topics if ``None``: JSON, and ros1 with our schemas), decoded, and the
    log's ``LogHealth``.  ``packed=True``: a topic whose messages share one ros1 schema and size comes back in
    ``columns``, decoded at once (ten times faster), instead of in ``rows``.

    Corrupt chunks and undecodable messages are skipped and counted in either
    mode.  ``recover=False`` requires a finished file (``LogReadError`` for one
    whose writer never closed it); ``recover=True`` reads such a file up to its
    last complete chunk, and a file whose start is damaged from its first whole
    chunk on.  ``FileNotFoundError`` / ``LogReadError``: one line naming the file.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such MCAP file")
    wanted = None if topics is None else {f"/{t}" for t in topics}
    with open(path, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        if size == 0:
            raise LogReadError(f"{path}: an empty file, not an MCAP log")
        with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            walk = _Walk(path, mm, size, wanted, packed)
            walk.read_footer()
            if not walk.finished and not recover:
                magic = mm[:len(MAGIC)] == MAGIC
                raise LogReadError(f"{path}: " + ("an unfinished log (no footer: its writer was killed or lost power); "
                                                  "read it with recovery" if magic else "not an MCAP file (no MCAP "
                                                  "magic at its start or end)"))
            start = len(MAGIC)
            if mm[:len(MAGIC)] != MAGIC:
                first = walk._next_chunk(0, walk.summary.data_end if walk.summary is not None else size)
                if first is None:
                    raise LogReadError(f"{path}: not an MCAP file (no MCAP magic at its start, and no chunk in its "
                                       f"{size} bytes)")
                walk._skip(0, first, f"no MCAP magic at byte 0; the first chunk found at byte {first}")
                start = first
            walk.walk(start)
    if packed:
        walk.finish_packed()
    return LogContents(walk.rows, walk.log_ns, walk.health(), walk.columns)


def run_folder_problem(run_dir: str | Path) -> str | None:
    """Why ``run_dir`` is no run folder with a log (one line), or ``None``: cheap, before anything is read."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        return f"{run_dir}: not a run folder"
    if not (run_dir / "flight.mcap").is_file():
        return f"{run_dir}: no flight.mcap in the run folder"
    return None

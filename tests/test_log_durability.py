"""Log durability: every chunk's CRC checked on read (a corrupt one skipped and counted, the rest read), messages
that do not decode counted, unfinished files salvaged, one-line errors naming the file; fsync every few seconds;
a recorder killed at the stop still gives metrics; queue limits that count what they drop."""

import json
import multiprocessing as mp
import os
import signal
import struct
import time
import zlib
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import zmq
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader, breakup_chunk

from vitlctl import messages
from vitlctl.config import compose, validate
from vitlctl.pipeline import run_flight
from vitlctl.records import LogReadError, McapRecorder, read_log, read_log_arrays, read_topics
from vitlctl.records.mcap_log import McapWriter, json_schema
from vitlctl.records.ros1 import SCHEMA_PREFIX

EVALUATED = ["truth", "estimate", "desired", "command"]


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """A short simulated flight, recorded (a real log: ~4.5 MB, ~200 chunks)."""
    out = tmp_path_factory.mktemp("flight")
    run_flight(compose(["perception=oracle", "+mission=hover", "mission.hover_s=0.5", "run.print_table=false"]), out)
    return out


@pytest.fixture(scope="module")
def chunks(flight):
    return chunk_table(flight / "flight.mcap")


def chunk_table(path: Path) -> list[tuple[int, int, Counter]]:
    """Each chunk of a finished log, from the ``mcap`` library (its summary's index, its own chunk parser): (start
    offset, record length, the (topic, log time) of its messages on our topics: JSON, and ros1 with our schemas)."""
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
        ours = {sid for sid, s in summary.schemas.items() if s.name.startswith(SCHEMA_PREFIX)}
        json_topics = {c.id: c.topic.lstrip("/") for c in summary.channels.values()
                       if c.message_encoding == "json" or (c.message_encoding == "ros1" and c.schema_id in ours)}
        out = []
        for ix in summary.chunk_indexes:
            fh.seek(ix.chunk_start_offset)
            chunk = next(iter(StreamReader(fh, skip_magic=True, emit_chunks=True).records))
            msgs = Counter((json_topics[r.channel_id], r.log_time) for r in breakup_chunk(chunk, validate_crc=True)
                           if isinstance(r, Message) and r.channel_id in json_topics)
            out.append((ix.chunk_start_offset, ix.chunk_length, msgs))
    return out


def read_keys(path: Path, recover: bool = False) -> tuple[Counter, object]:
    """(topic, log time) of every message our reader reads, and the log's health."""
    log = read_log(path, recover=recover)
    return Counter((topic, ns) for topic, stamps in log.log_ns.items() for ns in stamps), log.health


def flip(src: Path, dst: Path, offset: int) -> None:
    data = bytearray(src.read_bytes())
    data[offset] ^= 0x20
    dst.write_bytes(bytes(data))


def test_a_flipped_byte_in_a_chunk_skips_that_chunk_and_every_other_message_is_read(flight, chunks, tmp_path):
    log = flight / "flight.mcap"
    every, health = read_keys(log)
    assert health.chunks == len(chunks) > 50 and health.chunks_corrupt == 0 and health.line() is None
    assert every == sum((msgs for _s, _l, msgs in chunks), Counter())  # what the mcap library reads, one by one
    # the fullest of the middle chunks (a periodic fsync finishes a chunk early: on a loaded machine, a small one)
    start, length, lost = max(chunks[len(chunks) // 3 : 2 * len(chunks) // 3], key=lambda c: sum(c[2].values()))
    (clen,) = struct.unpack_from("<I", log.read_bytes(), start + 9 + 28)
    data_at = start + 9 + 32 + clen + 8  # the chunk's compressed bytes
    bad = tmp_path / "flight.mcap"
    flip(log, bad, data_at + (start + length - data_at) // 2)
    got, health = read_keys(bad)  # a finished file: no recovery needed, and no exception
    assert health.chunks == len(chunks) - 1 and health.chunks_corrupt == 1
    assert health.corrupt_bytes == length and health.bytes_salvaged == log.stat().st_size - length
    assert got == every - lost and sum(lost.values()) > 100  # every message of every other chunk
    assert health.messages_lost == sum(lost.values())  # as the summary's statistics count them
    assert f"chunk at byte {start}:" in health.first_damage
    assert ("CRC mismatch" in health.first_damage) or ("zstd" in health.first_damage)
    line = health.line()
    assert line.startswith(f"{bad}: 1 of {len(chunks)} chunks corrupt and skipped") and "\n" not in line
    arrays, _ = read_log_arrays(bad)  # the arrays: the lost chunk's samples are a gap in time
    lost_truth = sum(n for (topic, _t), n in lost.items() if topic == "truth")
    assert len(arrays["truth"]["t"]) == every_of(every, "truth") - lost_truth and lost_truth > 10


def every_of(keys: Counter, topic: str) -> int:
    return sum(n for (name, _t), n in keys.items() if name == topic)


def test_a_flipped_byte_in_a_chunks_length_or_codec_skips_only_that_chunk(flight, chunks, tmp_path):
    log = flight / "flight.mcap"
    every, _ = read_keys(log)
    start, length, lost = chunks[10]
    bad = tmp_path / "len.mcap"
    flip(log, bad, start + 1 + 7)  # the record length's top byte: the record runs past the file
    got, health = read_keys(bad)
    assert got == every - lost and health.chunks == len(chunks) - 1 and health.chunks_corrupt == 1
    assert health.corrupt_bytes == chunks[11][0] - start  # the chunk and its message indexes, to the next chunk
    assert health.first_damage.startswith(f"record framing broken at byte {start}")
    bad = tmp_path / "codec.mcap"
    flip(log, bad, start + 9 + 32)  # "zstd" -> "Zstd"
    got, health = read_keys(bad)
    assert got == every - lost and health.chunks_corrupt == 1 and "unknown compression 'Zstd'" in health.first_damage


def test_json_that_does_not_decode_is_skipped_and_counted(tmp_path):
    """Damage the CRC cannot see (it was done before the checksum: in memory, or by a writer's bug): a byte flipped
    in an uncompressed chunk with its CRC made to match, and messages written undecodable."""
    import foxglove
    from foxglove.mcap import MCAPWriteOptions

    path = tmp_path / "plain.mcap"
    ctx = foxglove.Context()
    writer = foxglove.open_mcap(str(path), allow_overwrite=True, context=ctx,
                                writer_options=MCAPWriteOptions(compression=None, chunk_size=4096))
    schema = foxglove.Schema(name="vitlctl.Event", encoding="jsonschema",
                             data=json.dumps(json_schema(messages.Event)).encode())
    ch = foxglove.Channel("/events", schema=schema, message_encoding="json", context=ctx)
    for i in range(200):
        ch.log(json.dumps({"t": i * 0.1, "kind": "tick", "detail": f"n{i:04d}"}).encode(), log_time=i * 100_000_000)
    ch.log(b'{"t": 20.0, "kind": "cut', log_time=20_000_000_000)  # cut short
    ch.log(b'{"t": 20.1, "kind": "\xff\xfe", "detail": ""}', log_time=20_100_000_000)  # not UTF-8
    ch.log(b'{"a": 1}', log_time=20_200_000_000)  # not this topic's fields
    ch.close()
    writer.close()
    data = bytearray(path.read_bytes())
    at = data.index(b'"detail": "n0100"')  # message 100, in some chunk: break its JSON
    data[at - 2] = ord("}")  # ... "kind": "tick"} "detail" ...: orjson refuses it
    off = 8  # find its chunk and make the CRC match the damaged bytes
    while True:
        op, ln = struct.unpack_from("<BQ", data, off)
        if op == 0x06 and off < at < off + 9 + ln:
            _t0, _t1, usize, _crc, clen = struct.unpack_from("<QQQII", data, off + 9)
            d0 = off + 9 + 32 + clen + 8
            struct.pack_into("<I", data, off + 9 + 24, zlib.crc32(bytes(data[d0:d0 + usize])))
            break
        off += 9 + ln
    path.write_bytes(bytes(data))
    arrays, health = read_log_arrays(path)
    assert health.chunks_corrupt == 0 and health.messages_skipped == 4 and health.messages == 199
    assert list(arrays["events"]["detail"]) == [f"n{i:04d}" for i in range(200) if i != 100]
    assert "4 messages that do not decode skipped" in health.line()
    assert read_topics(path)["events"]["t"].shape == (199,)


def test_a_truncated_log_is_salvaged_up_to_its_last_complete_chunk(flight, chunks, tmp_path):
    log = flight / "flight.mcap"
    k = 2 * len(chunks) // 3
    start, length, _ = chunks[k]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(log.read_bytes()[:start + length // 2])  # mid-chunk, as a killed writer leaves it
    with pytest.raises(LogReadError) as info:
        read_log(cut)
    assert str(info.value) == (f"{cut}: an unfinished log (no footer: its writer was killed or lost power); read it "
                               f"with recovery")
    got, health = read_keys(cut, recover=True)
    assert got == sum((msgs for _s, _l, msgs in chunks[:k]), Counter())  # every message of the whole chunks
    assert health.chunks == k and health.chunks_corrupt == 0 and not health.finished
    assert health.bytes_salvaged == start and health.tail_bytes == length // 2 and not health.damaged
    assert health.line() == (f"{cut}: unfinished log (its writer did not close it): read up to its last complete "
                             f"chunk, {start} of {start + length // 2} bytes; {length // 2} bytes of tail lost")


def test_any_single_flipped_bit_costs_at_most_one_chunk_and_never_an_exception(tmp_path):
    """60 random bit flips and 15 cuts of a small log (5 chunks of 64 KiB): every read either succeeds, losing at
    most one chunk's messages (a cut: exactly those after its last whole chunk), or is one line naming the file."""
    import random

    path = tmp_path / "small.mcap"
    w = McapWriter(path, viz_rate_hz=0)
    w.add_channel("imu", "ImuSample", json.dumps(json_schema(messages.ImuSample)).encode())
    for k in range(3000):
        w.write("imu", k * 5_000_000, json.dumps({"t": k * 0.005, "gyro": [0.1 * k, 0, 0], "accel": [0, 0, 9.81]}
                                                 ).encode())
    w.close()
    data = path.read_bytes()
    table = chunk_table(path)
    per_chunk = max(sum(m.values()) for _s, _l, m in table)
    assert len(table) == 5 and read_log(path).health.messages == 3000
    rng = random.Random(16)
    bad = tmp_path / "bad.mcap"
    for i in range(75):
        d = bytearray(data)
        if i < 60:
            d[rng.randrange(len(d))] ^= 1 << rng.randrange(8)
        else:
            d = d[:rng.randrange(len(d))]
        bad.write_bytes(bytes(d))
        try:
            got = read_log(bad, recover=True)
        except LogReadError as exc:  # a cut before the first chunk ends
            assert i >= 60 and str(exc).startswith(f"{bad}: ") and "\n" not in str(exc)
            continue
        t = got.rows.get("imu", [])
        if i < 60:
            assert 3000 - per_chunk <= len(t) <= 3000, i
        else:
            whole = sum(sum(m.values()) for s, ln, m in table if s + ln <= len(d))
            assert len(t) == whole and [r["t"] for r in t] == [k * 0.005 for k in range(whole)], i
        try:
            read_log(bad)  # strict: a finished file reads, an unfinished one is one line
        except LogReadError as exc:
            assert "\n" not in str(exc) and str(exc).startswith(f"{bad}: ")


@pytest.mark.parametrize("content", [b"", b"\x89MCAP", os.urandom(100_000), b"PK\x03\x04" + bytes(5000)])
def test_a_file_that_is_not_a_log_is_one_line_naming_it(tmp_path, content):
    path = tmp_path / "flight.mcap"
    path.write_bytes(content)
    for recover in (False, True):
        with pytest.raises(LogReadError) as info:
            read_topics(path, recover=recover)
        msg = str(info.value)
        assert msg.startswith(f"{path}: ") and "\n" not in msg
        assert ("empty file" in msg) if not content else ("not an MCAP file" in msg)


def test_vitlctl_report_says_which_chunks_it_skipped(cli, flight, chunks, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_bytes((flight / "config.yaml").read_bytes())
    data = bytearray((flight / "flight.mcap").read_bytes())
    for k in (40, 80):  # two chunks' compressed bytes (the last field of a chunk record), a flipped bit each
        start, length, _ = chunks[k]
        data[start + length - 100] ^= 0x20
    (run / "flight.mcap").write_bytes(bytes(data))
    r = cli("report", str(run), cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("log: ")]
    assert len(lines) == 1 and f"2 of {len(chunks)} chunks corrupt and skipped" in lines[0], r.stdout
    assert "Traceback" not in r.stderr
    from vitlctl.report import make_report

    (run / "flight.mcap").write_bytes(os.urandom(50_000))  # the ValueError the command prints as its one line
    with pytest.raises(ValueError) as info:
        make_report(run)
    assert str(info.value) == (f"{run / 'flight.mcap'}: not an MCAP file (no MCAP magic at its start, and no chunk "
                               f"in its 50000 bytes)")


# --------------------------------------------------------------------------- fsync


def test_the_writer_pushes_the_log_to_disk_every_period_and_at_close(tmp_path, monkeypatch):
    synced: list[str] = []
    real = os.fsync

    def counting(fd):
        synced.append(os.readlink(f"/proc/self/fd/{fd}"))
        real(fd)

    monkeypatch.setattr(os, "fsync", counting)
    path = tmp_path / "f.mcap"
    w = McapWriter(path, viz_rate_hz=0, fsync_s=0.045)
    w.add_channel("imu", "ImuSample", json.dumps(json_schema(messages.ImuSample)).encode())
    base = w.next_sync_s
    on_disk = []
    for k in range(100):  # 1 s at 100 Hz, on a clock we give it: every 5th tick is due (0.05 s >= 0.045 s)
        w.write("imu", k * 10_000_000, json.dumps({"t": k * 0.01, "a": [0, 0, 9.8], "w": [0, 0, 0]}).encode())
        if w.tick(now=base + k * 0.01):
            on_disk.append((k + 1, read_log(path, recover=True).health.messages))  # the file as a power cut leaves it
    assert w.fsyncs == 20 and len(synced) == 20 and set(synced) == {str(path)}
    assert all(n == written for written, n in on_disk)  # each sync finished the open chunk: nothing was pending
    w.close()
    assert w.fsyncs == 21 and len(synced) == 21
    w0 = McapWriter(tmp_path / "g.mcap", viz_rate_hz=0, fsync_s=0.0)  # 0: only at close
    assert not any(w0.tick(now=time.monotonic() + s) for s in (1.0, 10.0, 100.0))
    w0.close()
    assert w0.fsyncs == 1 and synced[-1] == str(tmp_path / "g.mcap")


def test_the_writer_process_syncs_while_the_flight_sends_nothing(tmp_path):
    t0 = time.monotonic()
    rec = McapRecorder(tmp_path / "r.mcap", viz_rate_hz=0, fsync_s=0.05)
    for k in range(300):  # one batch of 256 (the channel announced before it) goes to the writer process; 44 wait
        rec("imu", messages.ImuSample(k * 0.005, np.zeros(3), np.zeros(3)), k * 0.005)
    time.sleep(0.4)  # the flight is quiet; the writer wakes up to sync anyway
    assert read_log(tmp_path / "r.mcap", recover=True).health.messages == 256  # on the disk, the file still open
    rec.close()
    elapsed = time.monotonic() - t0
    assert 4 <= rec.fsyncs <= elapsed / 0.05 + 1  # every 0.05 s (less on a loaded machine), and once at close
    assert read_log(tmp_path / "r.mcap").health.messages == 300


# --------------------------------------------------------------------------- a recorder killed at the stop


def test_a_recorder_killed_at_the_stop_still_gives_metrics_from_what_it_logged(flight, tmp_path):
    from vitlctl.pipeline import realtime_metrics
    from vitlctl.runtime.supervisor import SupervisorResult

    src = read_log(flight / "flight.mcap", EVALUATED)
    types = {"truth": messages.State, "estimate": messages.Estimate, "desired": messages.Desired,
             "command": messages.Command}
    flown = sorted((ns, k, topic) for topic in EVALUATED for k, ns in enumerate(src.log_ns[topic]))
    rec = McapRecorder(tmp_path / "flight.mcap", viz_rate_hz=0)  # the flight's messages, logged again, as they came
    for ns, k, topic in flown:
        rec(topic, messages.from_dict(types[topic], src.rows[topic][k]), ns / 1e9)
    deadline = time.monotonic() + 10
    while (tmp_path / "flight.mcap").stat().st_size < 1_000_000 and time.monotonic() < deadline:
        time.sleep(0.01)
    os.kill(rec._proc.pid, signal.SIGKILL)  # the supervisor's SIGKILL after RECORDER_STOP_TIMEOUT_S
    rec._proc.join()
    detail = "recorder had not closed its log 30 s after the stop: killed (SIGKILL); its log is read up to ..."
    last_status = {"recorder": {"ok": True, "failed_at_s": None, "size_bytes": 0, "detail": None,
                                "limited_at_s": None}, "queue_dropped": 7, "queue_dropped_by_topic": {"imu": 7},
                   "fsyncs": 9, "final": False, "messages": 1000}
    info = SupervisorResult("mission_complete", {}, [(19.9, "recorder_killed", detail)],
                            {"recorder": last_status, "ground": {"rendered": 10}},
                            {"plant": "nodes", "fc": "nodes", "ground": "ground", "recorder": "recorder"},
                            recorder_killed=True)
    cfg = validate(compose(["perception=oracle", "+mission=hover", "runtime=realtime", "runtime.show_status=false"]))
    m = realtime_metrics(cfg, tmp_path, info, wall_s=20.0)
    json.dumps(m)  # metrics.json can be written
    r = m["recording"]
    assert r["ok"] is False and r["killed"] is True and r["detail"].startswith(detail)
    assert r["dropped"] == 7 and r["dropped_by_topic"] == {"imu": 7} and m["queues"]["dropped"] == 7
    log, = m["log"]
    assert not log["finished"] and log["chunks"] > 10 and log["chunks_corrupt"] == 0 and log["tail_bytes"] > 0
    salvaged = read_topics(tmp_path / "flight.mcap", ["truth"], recover=True)["truth"]["t"]
    truth = np.asarray([row["t"] for row in src.rows["truth"]])
    assert 500 < len(salvaged) < len(truth) and np.array_equal(salvaged, truth[:len(salvaged)])  # a prefix, intact
    assert m["logged_s"] == salvaged[-1] and m["estimation"]["position"]["mae"] < 0.05  # evaluated from the log


def test_the_supervisor_kills_a_recorder_that_does_not_stop_and_says_so(monkeypatch):
    from vitlctl.graph import Process, Role
    from vitlctl.runtime import supervisor as sv
    from vitlctl.runtime.wall import _Clock

    monkeypatch.setattr(sv, "RECORDER_STOP_TIMEOUT_S", 0.3)
    sup = sv.Supervisor.__new__(sv.Supervisor)
    sup.procs = [Process("recorder", Role("recorder", "", "recorder", "recorder"))]
    stuck = mp.get_context("fork").Process(target=time.sleep, args=(60,), daemon=True)
    stuck.start()
    sup.children = {"recorder": sv.Supervised("recorder", "run_recorder", None, proc=stuck)}
    sup.events, sup.console = [], None
    sent = []

    class Ctl:
        @staticmethod
        def send(topic, msg):
            sent.append(msg.kind)

    t0 = time.monotonic()
    assert sup._shutdown(Ctl, _Clock(time.monotonic())) is True
    assert stuck.exitcode == -signal.SIGKILL and 0.3 <= time.monotonic() - t0 < 3.0
    assert sent and set(sent) == {"stop_recorder"}
    (_t, kind, detail), = sup.events
    assert kind == "recorder_killed" and detail.startswith("recorder had not closed its log 0.3 s after the stop")


# --------------------------------------------------------------------------- queue limits


def test_a_flooded_subscriber_counts_exactly_what_the_queue_limits_dropped(tmp_path):
    from vitlctl.transport import Publisher, Subscriber, Subscribers, decode, encode, seq_frame, split_seq

    m = messages.ImuSample(1.0, np.ones(3), np.zeros(3))
    framed = encode("imu", m, seq_frame(b"12345678", 41))
    (topic, back), (_, old) = decode(framed), decode(encode("imu", m))  # with the sequence frame, and without
    assert split_seq(framed)[0] == (b"12345678", 41) and split_seq(encode("imu", m))[0] is None
    assert topic == "imu" and back.t == old.t == 1.0 and np.array_equal(back.gyro, old.gyro)
    ctx = zmq.Context()
    ep, other = f"ipc://{tmp_path}/flood.sock", f"ipc://{tmp_path}/other.sock"
    pub = Publisher(ctx, ep, hwm=8)
    calm = Publisher(ctx, other)
    sub = Subscribers([Subscriber(ctx, [ep], [""], hwm=8), Subscriber(ctx, [other], [""])])
    time.sleep(0.3)  # PUB/SUB join
    pixels = np.random.default_rng(0).integers(0, 255, size=(64, 64, 3), dtype=np.uint8)  # 12 KB frames
    n = 2000
    for i in range(n):  # nobody reads meanwhile: the queues fill and ZeroMQ drops
        pub.send("image.0", messages.Image(float(i), i, 0, pixels, np.zeros(3), np.eye(3)))
        if i % 500 == 0:
            calm.send("events", messages.Event(float(i), "tick", ""))
    time.sleep(0.3)
    got, events = [], 0
    while (msg := sub.recv(timeout_ms=300)) is not None:
        if msg[0] == "events":
            events += 1
        else:
            got.append(msg[1].frame)
    pub.send("image.0", messages.Image(float(n), n, 0, pixels, np.zeros(3), np.eye(3)))  # the queue is empty again
    got.append(sub.recv(timeout_ms=2000)[1].frame)
    frames = np.asarray(got)
    gaps = int(np.sum(np.diff(frames) - 1))
    assert frames[0] == 0 and frames[-1] == n and np.all(np.diff(frames) > 0)
    assert sub.dropped == gaps == n + 1 - len(frames) and gaps > n // 2  # exact, and most of the flood
    assert sub.dropped_by_topic == {"image.0": gaps} and events == 4  # the other publisher lost nothing
    ctx.destroy(linger=0)

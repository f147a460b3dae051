"""The log's binary topics: our messages in ROS 1's serialisation, read back by us and by an independent decoder."""

from __future__ import annotations

import dataclasses
import math
import struct

import foxglove
import numpy as np
import orjson
import pytest
from mcap.reader import make_reader
from mcap_ros1.decoder import DecoderFactory

from vitlctl import messages
from vitlctl.records import McapRecorder, read_log, read_log_arrays, read_topics
from vitlctl.records.mcap_log import McapWriterTap, channel_spec
from vitlctl.records.ros1 import SchemaError, fields_of, make_decoder, make_encoder, parse_schema, schema_text

SHAPES = {"R": (3, 3), "R_c": (3, 3), "R_SC": (3, 3), "cov": (6, 6), "P": (15, 15), "rotor_speed": (4,),
          "rotor_speed_cmd": (4,), "cov_diag": (15,)}


def sample(cls: type, k: int):
    """A message of ``cls`` with values that tell fields apart: arrays with a NaN, an infinity and a negative zero,
    strings with non-ASCII letters, ints past 32 bits."""
    rng = np.random.default_rng(k)
    vals = {}
    for f in dataclasses.fields(cls):
        tp = f.type if isinstance(f.type, str) else f.type.__name__
        if tp == "float":
            vals[f.name] = float(rng.normal()) + k
        elif tp == "int":
            vals[f.name] = 2**40 + k
        elif tp == "bool":
            vals[f.name] = bool(k % 2)
        elif tp == "str":
            vals[f.name] = f"phase-{k} é°"
        elif tp == "dict":
            vals[f.name] = {"k": k}
        else:
            a = rng.normal(size=SHAPES.get(f.name, (3,)))
            a.flat[0], a.flat[1], a.flat[-1] = math.nan, -math.inf, -0.0
            vals[f.name] = a
    return cls(**vals)


BINARY = [c for c in messages.MESSAGE_TYPES.values() if channel_spec(sample(c, 0))[1] == "ros1"]


def same(got, want) -> bool:
    if isinstance(want, np.ndarray):
        got = np.asarray(got, float).reshape(want.shape)
        return bool(np.array_equal(got, want, equal_nan=True) and np.array_equal(np.signbit(got), np.signbit(want)))
    return got == want


def test_the_binary_types_are_every_message_but_status_and_image():
    assert sorted(c.__name__ for c in BINARY) == sorted(n for n in messages.MESSAGE_TYPES if n not in ("Status", "Image"))
    assert fields_of(messages.Status, sample(messages.Status, 0)) is None  # a dict has no binary form
    assert channel_spec(sample(messages.Image, 0))[1] == "json"  # its metadata; the pixels go as JPEG


@pytest.mark.parametrize("cls", BINARY, ids=lambda c: c.__name__)
def test_each_message_round_trips_bit_for_bit_in_its_shape(cls):
    msg = sample(cls, 3)
    fields = fields_of(cls, msg)
    assert parse_schema(schema_text(fields)) == fields
    data = make_encoder(fields)(msg)
    back = make_decoder(parse_schema(schema_text(fields)))(data)
    assert list(back) == [f.name for f in dataclasses.fields(cls)]
    for f in dataclasses.fields(cls):
        want = getattr(msg, f.name)
        assert same(back[f.name], want), f.name
        if isinstance(want, np.ndarray):
            assert back[f.name].shape == want.shape, f.name


def test_the_200hz_state_is_under_half_its_json_and_keeps_what_json_loses():
    rng = np.random.default_rng(0)
    msg = messages.State(0.125, rng.normal(size=3), rng.normal(size=3), rng.normal(size=(3, 3)), rng.normal(size=3),
                         rng.normal(size=4) * 900, rng.normal(size=3), False)
    _name, encoding, _schema, encode = channel_spec(msg)
    assert encoding == "ros1"
    assert len(encode(msg)) == 8 + 6 * 4 + 8 * (3 + 3 + 9 + 3 + 4 + 3) + 1  # t, six counts, 25 values, on_ground
    assert len(encode(msg)) < len(orjson.dumps(msg, option=orjson.OPT_SERIALIZE_NUMPY)) / 2
    odd = sample(messages.State, 1)  # NaN and -inf: JSON writes both as null
    assert b"null" in orjson.dumps(odd, option=orjson.OPT_SERIALIZE_NUMPY)
    back = make_decoder(fields_of(messages.State, odd))(encode(odd))
    assert math.isnan(back["x"][0]) and back["x"][1] == -math.inf


def test_a_log_reads_the_same_through_our_reader_and_the_mcap_ros1_decoder(tmp_path):
    path = tmp_path / "t.mcap"
    tap = McapWriterTap(path, viz_rate_hz=0)
    sent = {}
    for k in range(5):
        for cls in BINARY:
            topic = cls.__name__.lower()
            msg = sample(cls, k)
            sent.setdefault(topic, []).append(msg)
            tap(topic, msg, 0.01 * k)
    tap.close()
    ours = read_log(path)
    assert ours.health.line() is None and ours.health.messages == 5 * len(BINARY)
    independent: dict[str, list] = {}
    with open(path, "rb") as fh:
        for sch, ch, _m, dec in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            assert ch.message_encoding == "ros1" and sch.encoding == "ros1msg" and sch.name.startswith("vitlctl/")
            independent.setdefault(ch.topic.lstrip("/"), []).append(dec)
    packed, health = read_log_arrays(path)  # each topic decoded at once: the same values as the rows
    assert health.messages == 5 * len(BINARY) and health.line() is None
    for topic, msgs in sent.items():
        assert len(ours.rows[topic]) == len(independent[topic]) == 5
        for f in dataclasses.fields(msgs[0]):
            want = [getattr(m, f.name) for m in msgs]
            got = packed[topic][f.name]
            if isinstance(want[0], np.ndarray):
                assert got.shape == (5, *want[0].shape) and all(same(g, w) for g, w in zip(got, want)), (topic, f.name)
            else:
                assert list(got) == want, (topic, f.name)
        for want, row, dec in zip(msgs, ours.rows[topic], independent[topic]):
            for f in dataclasses.fields(want):
                assert same(row[f.name], getattr(want, f.name)), (topic, f.name)
                assert same(getattr(dec, f.name), getattr(want, f.name)), (topic, f.name)


def test_a_message_that_does_not_fit_its_binary_schema_goes_as_json_on_the_same_topic_in_its_place(tmp_path):
    path = tmp_path / "r.mcap"
    rec = McapRecorder(path, viz_rate_hz=0)
    for k in range(300):
        t = None if k == 100 else k * 0.005  # a None where a float was: no float64 for it
        gyro = ["x", "y", "z"] if k == 200 else np.full(3, float(k))
        rec("imu", messages.ImuSample(t, gyro, np.zeros(3)), k * 0.005)
    counts = rec.close()
    assert counts["imu"] == 300
    log = read_log(path)
    assert log.health.messages == 300 and log.health.messages_skipped == 0
    rows = log.rows["imu"]
    assert [r["t"] for r in rows[99:102]] == [99 * 0.005, None, 101 * 0.005]  # in its place, JSON's null
    assert rows[200]["gyro"] == ["x", "y", "z"] and rows[201]["gyro"].tolist() == [201.0] * 3
    with open(path, "rb") as fh:
        encodings = sorted(c.message_encoding for c in make_reader(fh).get_summary().channels.values()
                           if c.topic == "/imu")
    assert encodings == ["json", "ros1"]
    cols = read_topics(path, ["imu"])["imu"]
    assert cols["t"].shape == (300,) and math.isnan(cols["t"][100])


def test_ros1_data_that_does_not_fit_its_schema_is_skipped_and_counted(tmp_path):
    fields = fields_of(messages.ImuSample, sample(messages.ImuSample, 0))
    good = make_encoder(fields)(sample(messages.ImuSample, 0))
    decode = make_decoder(fields)
    with pytest.raises(ValueError, match="does not fit"):
        decode(good[:-3])
    with pytest.raises(ValueError, match="1 bytes past"):
        decode(good + b"\0")
    path = tmp_path / "bad.mcap"
    ctx = foxglove.Context()
    writer = foxglove.open_mcap(str(path), context=ctx)
    sch = foxglove.Schema(name="vitlctl/ImuSample", encoding="ros1msg", data=schema_text(fields).encode())
    ch = foxglove.Channel("/imu", schema=sch, message_encoding="ros1", context=ctx)
    for k, data in enumerate([good, good[:20], good, good + b"xyz"]):
        ch.log(data, log_time=k)
    writer.close()
    for health in (read_log(path).health, read_log(path, packed=True).health, read_log_arrays(path)[1]):
        assert health.messages == 2 and health.messages_skipped == 2
        assert "2 messages that do not decode skipped" in health.line()
        assert "(first: a message on /imu that does not decode: does not fit its schema" in health.line()
    cols = read_topics(path)["imu"]  # the two that fit, one at a time
    t0 = sample(messages.ImuSample, 0).t
    assert cols["t"].tolist() == [t0, t0] and cols["gyro"].shape == (2, 3)


def test_a_schema_line_we_do_not_write_is_refused_by_name():
    with pytest.raises(SchemaError, match="uint8\\[\\] data"):
        parse_schema("float64 t\nuint8[] data\n")
    with pytest.raises(SchemaError, match="empty"):
        parse_schema("\n")


def test_the_fast_path_writes_the_bytes_of_the_plain_one_whatever_the_arrays_are():
    rng = np.random.default_rng(2)
    first = sample(messages.State, 0)
    fields = fields_of(messages.State, first)
    plain, fast = make_encoder(fields), make_encoder(fields, first)
    odd = [
        sample(messages.State, 1),  # the fast path itself
        dataclasses.replace(first, x=[1, 2, 3]),  # a list
        dataclasses.replace(first, v=np.arange(3)),  # integers
        dataclasses.replace(first, R=rng.normal(size=(3, 3)).astype(np.float32)),  # float32
        dataclasses.replace(first, omega=rng.normal(size=6)[::2]),  # not contiguous
        dataclasses.replace(first, specific_force=rng.normal(size=5)),  # another length than the first message's
        dataclasses.replace(first, rotor_speed=rng.normal(size=4).astype(">f8")),  # big-endian
    ]
    for msg in odd:
        assert fast(msg) == plain(msg)
    back = make_decoder(fields)(fast(odd[5]))
    assert back["specific_force"].shape == (5,)
    for bad in (dataclasses.replace(first, t=None), dataclasses.replace(first, x=["a", "b", "c"])):
        with pytest.raises((TypeError, ValueError, struct.error)):
            fast(bad)


def test_a_ros1_channel_whose_schema_was_lost_is_counted_not_ignored(tmp_path):
    from mcap.writer import Writer

    fields = fields_of(messages.ImuSample, sample(messages.ImuSample, 0))
    good = make_encoder(fields)(sample(messages.ImuSample, 0))
    path = tmp_path / "lost.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema("vitlctl/ImuSample", "ros1msg", schema_text(fields).encode())
        ours = w.register_channel("/imu", "ros1", sid)
        lost = w.register_channel("/mocap", "ros1", sid + 7)  # a schema id with no schema record
        for k in range(3):
            w.add_message(ours, k, good, k)
            w.add_message(lost, k, good, k)
        w.finish()
    log = read_log(path)
    assert len(log.rows["imu"]) == 3 and "mocap" not in log.rows
    assert log.health.messages == 3 and log.health.messages_skipped == 3
    assert "(first: a message on /mocap that does not decode: its schema (id 8) was lost)" in log.health.line()

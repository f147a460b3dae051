"""The lab's VN-100 driver: the binary protocol codec, the streaming parser's resync counts, the clock mapping,
and the driver + node against an emulated VN-100 on a pseudo-terminal (the real bytes through pyserial)."""

from __future__ import annotations

import struct
import sys
import time
from functools import reduce
from pathlib import Path

import numpy as np
import pytest

_PLUGINS = str(Path(__file__).resolve().parents[1] / "plugins")
if _PLUGINS not in sys.path:  # vitlctl_lab is not in pyproject's package list yet
    sys.path.append(_PLUGINS)

from vitlctl.config import ConfigError  # noqa: E402
from vitlctl_lab import vn100  # noqa: E402
from vitlctl_lab.config_imu import Vn100Config  # noqa: E402
from vitlctl_lab.imu_vn100 import SensorClock, Vn100Error, Vn100Node, rotation_sensor_to_body  # noqa: E402
from vitlctl_lab.vn100_emulator import IMU_TICK_NS, Vn100Emulator, at_rest  # noqa: E402

DT = 0.005
G = 9.81


def crc16_bitwise(data: bytes) -> int:
    """The textbook MSB-first CRC-16-CCITT (init 0, poly 0x1021), bit by bit: an independent check of the
    byte-wise form VectorNav publishes."""
    crc = 0
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def imu_frame(ts_ns: int, gyro=(0.0, 0.0, 0.0), accel=(0.0, 0.0, -G)) -> bytes:
    return vn100.encode_frame(vn100.IMU_FIELDS, {vn100.TIME_STARTUP: ts_ns, vn100.ANGULAR_RATE: gyro,
                                                 vn100.ACCEL: accel})


def flipped(frame: bytes, k: int) -> bytes:
    b = bytearray(frame)
    b[k] ^= 0xFF
    return bytes(b)


# -- codec ------------------------------------------------------------------------------------------------------

def test_crc16_is_vectornavs_ccitt_with_zero_residue():
    assert vn100.crc16(b"123456789") == 0x31C3  # CRC-16/XMODEM's catalogue check value
    rng = np.random.default_rng(1)
    for n in (1, 5, 37, 200):
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        assert vn100.crc16(data) == crc16_bitwise(data)
        assert vn100.crc16(data + struct.pack(">H", vn100.crc16(data))) == 0  # MSB first: residue 0


def test_frame_built_by_hand_round_trips():
    ts, gyro, accel = 1_005_000_000, (0.5, -0.25, 1.0), (0.0, 0.125, -9.75)  # exact in float32
    body = b"\x01" + b"\x21\x01" + struct.pack("<Q3f3f", ts, *gyro, *accel)
    assert len(body) == 3 + 8 + 12 + 12
    crc = crc16_bitwise(body)
    by_hand = b"\xfa" + body + bytes([crc >> 8, crc & 0xFF])
    assert by_hand.hex() == ("fa012101" "4015e73b00000000" "0000003f000080be0000803f" "000000000000003e00001cc1"
                             f"{crc:04x}")
    assert crc == 0x3065
    assert imu_frame(ts, gyro, accel) == by_hand
    f = vn100.decode_frame(by_hand)
    assert (f.fields, f.time_startup_ns, f.length) == (0x0121, ts, 38)
    assert f.angular_rate.tolist() == list(gyro) and f.accel.tolist() == list(accel)
    with pytest.raises(ValueError, match="CRC mismatch"):
        vn100.decode_frame(flipped(by_hand, 20))


def test_field_size_table_skips_the_fields_not_wanted():
    sizes = [8, 8, 8, 12, 16, 12, 24, 12, 12, 24, 20, 28, 2, 4, 8]  # VectorNav's group-1 table, bits 0..14
    for bit, size in enumerate(sizes):
        assert vn100.frame_length(1 << bit) == 6 + size
    assert vn100.frame_length(0x7FFF) == vn100.MAX_FRAME_BYTES == 6 + 198
    with pytest.raises(ValueError, match="bit 15"):
        vn100.frame_length(0x8001)
    # TimeStartup, YawPitchRoll, Quaternion, AngularRate, Position, Accel, MagPres, InsStatus: every field that
    # is not wanted carries values, so reading the wrong offset reads numbers, not zeros
    fields = 0x0001 | 0x0008 | 0x0010 | 0x0020 | 0x0040 | 0x0100 | 0x0400 | 0x1000
    gyro, accel = (0.01, -0.02, 0.03), (0.5, -1.5, -9.5)
    frame = vn100.encode_frame(fields, {0: 42_000_000_000, 3: (10.0, 20.0, 30.0), 4: (0.1, 0.2, 0.3, 0.9),
                                        5: gyro, 6: (37.4, -122.1, 15.0), 8: accel,
                                        10: (0.2, 0.3, 0.4, 25.0, 101.3), 12: 0x0203})
    assert len(frame) == 6 + 8 + 12 + 16 + 12 + 24 + 12 + 20 + 2
    assert frame[4 + 8 + 12 + 16:][:12] == struct.pack("<3f", *gyro)  # AngularRate after TimeStartup, YPR, quat
    assert frame[4 + 8 + 12 + 16 + 12 + 24:][:12] == struct.pack("<3f", *accel)  # Accel after Position
    f = vn100.decode_frame(frame)
    assert f.time_startup_ns == 42_000_000_000
    np.testing.assert_allclose(f.angular_rate, gyro, rtol=1e-7)
    np.testing.assert_allclose(f.accel, accel, rtol=1e-7)
    p = vn100.Parser()
    (g,) = p.feed(frame)
    assert g.time_startup_ns == 42_000_000_000 and g.length == len(frame) and p.bytes_skipped == 0


def test_configuration_commands_and_their_checksums():
    body = vn100.binary_output_body(200.0)
    assert body == "VNWRG,75,1,4,1,121"
    xor = reduce(lambda a, b: a ^ b, body.encode())
    assert xor == 0x72
    assert vn100.command(body) == b"$VNWRG,75,1,4,1,121*72\r\n"
    assert vn100.command(vn100.ASYNC_OUTPUT_OFF_BODY) == b"$VNWRG,06,0*6C\r\n"
    assert vn100.binary_output_body(400.0, async_mode=2) == "VNWRG,75,2,2,1,121"
    assert vn100.binary_output_body(50.0, fields=0x0139) == "VNWRG,75,1,16,1,139"
    assert vn100.parse_binary_output("VNWRG,75,1,4,01,0121".split(",")) == (1, 4, 1, (0x0121,))
    with pytest.raises(ValueError, match="300 Hz is not 800 Hz divided by a whole number"):
        vn100.binary_output_body(300.0)


# -- streaming parser -------------------------------------------------------------------------------------------

def test_parser_resyncs_after_corrupted_frames_and_garbage_with_exact_counts():
    frames = [imu_frame(3_000_000_000 + k * 5_000_000, gyro=(0.001 * k, 0, 0)) for k in range(8)]
    garbage = b"\x00\x11\x7fnoise\x0d\x0a\x80\xff"  # neither 0xFA nor '$'
    stream = (frames[0][10:] + frames[1] + frames[2] + flipped(frames[3], 17) + frames[4] + garbage + frames[5]
              + flipped(frames[6], 36) + frames[7])  # starts mid-frame; byte 36 is the CRC's
    for chunk in (len(stream), 1, 7):  # all at once, byte by byte, in odd chunks: the same outcome
        p = vn100.Parser()
        got = []
        for i in range(0, len(stream), chunk):
            got += p.feed(stream[i:i + chunk])
        assert [f.time_startup_ns for f in got] == [3_000_000_000 + k * 5_000_000 for k in (1, 2, 4, 5, 7)]
        assert got[3].angular_rate[0] == pytest.approx(0.005)
        assert (p.frames, p.crc_errors, p.resyncs, p.headers_rejected) == (5, 2, 3, 0)
        assert p.bytes_skipped == 28 + 38 + len(garbage) + 38  # the partial first frame is skipped, not a resync
        assert p.pending == b""


def test_parser_false_sync_in_garbage_costs_a_crc_error_or_a_header_but_no_frame():
    frames = [imu_frame(1_000_000_000 + k * 5_000_000) for k in range(6)]
    fake = b"\xfa\x01\x21\x01junk"  # looks like the start of an IMU frame: only its CRC can tell
    p = vn100.Parser()
    got = p.feed(frames[0] + fake + b"".join(frames[1:]))
    assert len(got) == 6 and (p.crc_errors, p.resyncs, p.bytes_skipped) == (1, 1, len(fake))
    other = b"\xfa\x01\x09\x00junk"  # a layout other than the expected one: rejected on its header
    p = vn100.Parser(expect=(1, vn100.IMU_FIELDS))
    got = p.feed(frames[0] + other + b"".join(frames[1:]))
    assert len(got) == 6 and (p.crc_errors, p.headers_rejected, p.resyncs) == (0, 1, 1)
    p = vn100.Parser()
    got = p.feed(frames[0] + b"\xfa\x04\x00\x02" + frames[1])  # group 3: not a layout this codec decodes
    assert len(got) == 2 and (p.headers_rejected, p.crc_errors, p.bytes_skipped) == (1, 0, 4)


def test_parser_reads_ascii_replies_between_frames():
    f0, f1 = imu_frame(10), imu_frame(5_000_010)
    reply = vn100.command("VNWRG,75,1,4,01,0121")
    bad = b"$VNWRG,75,1,4,01,0121*00\r\n"
    p = vn100.Parser()
    got = p.feed(f0 + reply + f1 + bad + f0)
    assert [type(m).__name__ for m in got] == ["Frame", "AsciiMessage", "Frame", "Frame"]
    assert got[1].words == ["VNWRG", "75", "1", "4", "01", "0121"]
    assert (p.ascii_messages, p.ascii_errors, p.resyncs, p.bytes_skipped) == (1, 1, 1, len(bad))


# -- mounting and clocks ----------------------------------------------------------------------------------------

def test_sensor_to_body_rotation_and_the_accel_sign():
    upright = rotation_sensor_to_body([180.0, 0.0, 0.0])  # the default: case z down, body z up
    np.testing.assert_allclose(upright @ [0.0, 0.0, -G], [0.0, 0.0, G], atol=1e-12)
    np.testing.assert_allclose(upright @ [0.1, 0.2, 0.3], [0.1, -0.2, -0.3], atol=1e-12)
    yawed = rotation_sensor_to_body([180.0, 0.0, 90.0])  # upright, its x along the body's left (y_B)
    np.testing.assert_allclose(yawed, [[0, 1, 0], [1, 0, 0], [0, 0, -1]], atol=1e-12)
    assert Vn100Config().sensor_to_body_rpy_deg == [180.0, 0.0, 0.0]


def test_config_checks_rate_and_baud_as_the_codec_counts_them():
    from vitlctl_lab import config_imu

    assert config_imu.IMU_RATE_HZ == vn100.IMU_RATE_HZ and config_imu.FRAME_BYTES == vn100.frame_length(0x0121)
    assert list(Vn100Config().check()) == []
    assert list(Vn100Config(rate_hz=800.0).check()) == [] and list(Vn100Config(rate_hz=25.0, baud=9600).check()) == []
    assert list(Vn100Config(rate_hz=300.0).check()) == [
        "rate_hz: 300 Hz is not 800 Hz divided by a whole number (e.g. 800, 400, 200, 100, 50)"]
    assert list(Vn100Config(baud=1000000).check()) == [
        "baud: must be one of 9600, 19200, 38400, 57600, 115200, 128000, 230400, 460800, 921600 (the VN-100's "
        "rates); got 1000000"]
    assert list(Vn100Config(sensor_serial_port=3).check()) == [
        "sensor_serial_port: must be 1 or 2 (the VN-100 has two); got 3"]
    assert list(Vn100Config(rate_hz=400.0, baud=115200).check()) == [
        "baud: 115200 bit/s cannot carry 400 Hz of 38-byte frames (152000 bit/s with start and stop bits)"]


def test_sensor_clock_aligns_on_the_first_sample_and_converges_on_the_least_delay():
    rng = np.random.default_rng(3)
    n = 200 * 60
    ts = 3_000_000_000 + np.arange(n, dtype=np.int64) * 5_000_000

    def run(ppm: float, window_s: float):
        host_true = 1000.0 + ts * 1e-9 * (1 + ppm * 1e-6)  # the sensor crystal off by ppm
        delay = 0.5e-3 + rng.exponential(1e-3, n)
        delay[0] = 4e-3
        arrival = host_true + delay
        c = SensorClock(window_s)
        stamps = np.array([c.stamp(int(a), b) for a, b in zip(ts, arrival)])
        assert np.all(stamps <= arrival + 1e-12)  # never later than it arrived
        return stamps - host_true - 0.5e-3  # the error beyond the least delay, which no host can see

    err = run(0.0, 10.0)
    assert err[0] == pytest.approx(3.5e-3, abs=1e-9)  # first-sample alignment: its whole excess delay
    assert 0.0 <= err[200:].min() and err[200:].max() < 0.05e-3  # after 1 s: within 50 us of the least delay
    for ppm in (100.0, -100.0):
        err = run(ppm, 10.0)
        assert np.abs(err[200:]).max() < 1.1e-3  # drift over the window: 10 s * 100 ppm
    err = run(100.0, 1e9)  # no window: the least offset cannot follow a host clock faster than the sensor's
    assert err[-1] < -5e-3  # its stamps fall 6 ms early in a minute


# -- the driver and node against the emulator on a pty ----------------------------------------------------------

class ListBus:
    def __init__(self):
        self.got: list[tuple[float, object]] = []

    def publish(self, topic, msg, delay_s=0.0):
        assert topic == "imu" and delay_s == 0.0
        self.got.append((self.now, msg))


def fly(node: Vn100Node, duration_s: float, during=None, done=None, max_s: float = 5.0) -> ListBus:
    """Tick ``node`` on a 5 ms grid of the wall clock, as the real-time runtime does, for ``duration_s`` and then
    until ``done(bus)`` (at most ``max_s``: a stalled test process catches up on its ticks at once, as the runtime
    does, and the samples it waits for may still be on their way)."""
    bus = ListBus()
    t0, k = time.monotonic(), 0
    while True:
        t = k * DT
        while time.monotonic() - t0 < t:
            time.sleep(0.0005)
        bus.now = t
        node.tick(t, bus)
        if during is not None:
            during(t)
        k += 1
        if t >= duration_s - 1e-9 and (done is None or done(bus)) or t >= max_s:
            return bus


def test_driver_configures_a_factory_sensor_and_publishes_body_frame_samples():
    # sensor upright, yawed 90 deg: its x along the body's left, its y along the body's front, its z down.
    # The body turns at (0.1, -0.2, 0.3) rad/s, level, at rest otherwise: the sensor reads its pitch rate on its
    # x, its roll rate on its y, minus its yaw rate on its z, and -g on z.
    gyro_S, accel_S = (-0.2, 0.1, -0.3), (0.0, 0.0, -G)
    emu = Vn100Emulator(at_rest(accel_S, gyro_S), binary_on=False, ascii_async_hz=40.0, gyro_noise=1e-3,
                        accel_noise=0.02, rng=np.random.default_rng(7))
    with emu:
        node = Vn100Node(Vn100Config(port=emu.port, sensor_to_body_rpy_deg=[180.0, 0.0, 90.0], timeout_s=2.0), DT)
        try:
            node.warm_up()
            time.sleep(0.2)  # as a runtime waits for its start: the clock offset settles on the least delay
            bus = fly(node, 0.5, done=lambda b: b.got and b.got[-1][1].t >= 0.5)
        finally:
            node.close()
    assert node.driver.commands == ["$VNWRG,06,0*6C\r\n", "$VNWRG,75,1,4,1,121*72\r\n"]
    assert emu.commands == ["$VNWRG,06,0*6C", "$VNWRG,75,1,4,1,121*72"] and emu.ascii_async_hz == 0.0
    s = node.summary()
    assert s["error"] == "", s
    t = np.array([m.t for _, m in bus.got])
    assert 97 <= np.count_nonzero(t < 0.5) <= 103  # 0.5 s at 200 Hz
    assert s["samples"] + s["before_start"] + len(node.driver.queue) == s["frames"]  # none lost on the way
    assert (s["crc_errors"], s["resyncs"], s["dropouts"], s["bytes_skipped"], s["stamps_clamped"]) == (0, 0, 0, 0, 0)
    assert s["rate_hz"] == pytest.approx(200.0, abs=1e-6)  # on the sensor's clock
    ticks = np.array([tick for tick, _ in bus.got])
    gyro = np.array([m.gyro for _, m in bus.got])
    accel = np.array([m.accel for _, m in bus.got])
    assert np.all(t <= ticks) and np.all(t >= 0.0) and np.all(np.diff(t) > 0)  # never a future stamp, in order
    assert t[-1] - t[0] == pytest.approx((len(t) - 1) * DT, abs=2e-3)
    norm = np.linalg.norm(accel, axis=1)
    assert abs(norm.mean() - G) < 0.05 and np.abs(norm - G).max() < 0.12
    np.testing.assert_allclose(accel.mean(axis=0), [0.0, 0.0, G], atol=0.01)  # body z up: +g at rest
    np.testing.assert_allclose(gyro.mean(axis=0), [0.1, -0.2, 0.3], atol=1e-3)


def test_driver_counts_corrupted_frames_garbage_and_dropouts_and_keeps_going():
    # the gyro's x reads the sensor's own clock (TimeStartup - 3 s): each published sample says which frame it was
    emu = Vn100Emulator(lambda t: (np.array([t - 3.0, 0.0, 0.0]), np.array([0.0, 0.0, -G])), accel_noise=0.02,
                        rng=np.random.default_rng(11))  # already streaming: configure=False
    marks = {}
    with emu:
        node = Vn100Node(Vn100Config(port=emu.port, configure=False, timeout_s=2.0), DT)

        junk = b"\x00\x01\x02 line noise!\x7f\x80\x81"  # 18 bytes, neither 0xFA nor '$'

        def faults(t):
            if "before" not in marks and t >= 0.05:
                marks["before"] = node.summary()
                emu.garbage(junk)
            elif "before" in marks and "plan" not in marks and emu.pending_faults == 0:
                marks["plan"] = t
                emu.corrupt(5, every=8)  # 5 single corrupted frames, 8 apart
                emu.drop(2, every=8)  # 2 single dropped frames
                emu.drop(1, every=8, run=3)  # and 3 in a row
            elif "plan" in marks and "done" not in marks and emu.pending_faults == 0:
                marks["done"] = node.summary()["frames"]

        try:
            node.warm_up()
            time.sleep(0.2)
            bus = fly(node, 0.3, faults,
                      done=lambda b: "done" in marks and node.driver.parser.frames >= marks["done"] + 20)
        finally:
            node.close()
    before, after = marks["before"], node.summary()
    delta = {k: after[k] - before[k] for k in ("crc_errors", "resyncs", "bytes_skipped", "dropouts", "samples_missed",
                                               "headers_rejected", "time_resets", "stamps_clamped")}
    assert (emu.frames_corrupted, emu.frames_dropped, emu.garbage_bytes) == (5, 5, len(junk)) == (5, 5, 18)
    assert delta == {"crc_errors": 5, "resyncs": 6, "bytes_skipped": 18 + 5 * 38, "dropouts": 5 + 2 + 1,
                     "samples_missed": 5 + 2 + 3, "headers_rejected": 0, "time_resets": 0, "stamps_clamped": 0}
    assert after["frames"] - marks["done"] >= 20  # the samples go on after the last fault
    assert after["samples"] + after["before_start"] + len(node.driver.queue) == after["frames"]
    # every intact frame sent while the port was open was published, in order, and no corrupted one
    got = [round((m.gyro[0] + 3.0) * 1e9 / IMU_TICK_NS) * IMU_TICK_NS for _, m in bus.got]
    sent = emu.sent_ts_ns
    j = sent.index(got[0])
    assert got == sent[j:j + len(got)] and len(got) == after["samples"]
    t = np.array([m.t for _, m in bus.got])
    assert np.all(np.diff(t) > 0) and np.diff(t).max() == pytest.approx(4 * DT, abs=1e-3)  # the run of 3 dropped


def test_start_failures_are_one_line_errors():
    with Vn100Emulator(refuse=7) as emu:
        with pytest.raises(Vn100Error, match=r"refused \$VNWRG,75,1,4,1,121: error 7 \(invalid parameter\)") as e:
            Vn100Node(Vn100Config(port=emu.port, timeout_s=1.0), DT).warm_up()
        assert "\n" not in str(e.value) and emu.port in str(e.value)
    mute = Vn100Emulator()  # a pty nobody answers on
    try:
        with pytest.raises(Vn100Error, match=rf"no reply from {mute.port} to \$VNWRG,06,0 within 0.2 s"):
            Vn100Node(Vn100Config(port=mute.port, timeout_s=0.2), DT).warm_up()
    finally:
        mute.stop()
    with Vn100Emulator(fields=0x0021) as emu:  # TimeStartup and AngularRate, no Accel
        with pytest.raises(Vn100Error, match="frames with fields 0x0021, which lack some"):
            Vn100Node(Vn100Config(port=emu.port, configure=False, timeout_s=0.3), DT).warm_up()
    with Vn100Emulator() as emu:  # a second reader of a line would take half its bytes: the port is exclusive
        first = Vn100Node(Vn100Config(port=emu.port, timeout_s=1.0), DT)
        first.warm_up()
        try:
            with pytest.raises(Vn100Error, match=rf"hardware.imu.port: cannot open {emu.port} .*exclusively lock"):
                Vn100Node(Vn100Config(port=emu.port), DT).warm_up()
        finally:
            first.close()
    with pytest.raises(Vn100Error, match="hardware.imu.port: cannot open /nonexistent/ttyVN"):
        Vn100Node(Vn100Config(port="/nonexistent/ttyVN"), DT).warm_up()
    with pytest.raises(ConfigError, match="hardware.imu.rate_hz: 300 Hz is not 800 Hz divided by a whole number"):
        Vn100Node(Vn100Config(rate_hz=300.0), DT)
    with pytest.raises(ConfigError, match=r"hardware.imu.baud: 9600 bit/s cannot carry 200 Hz of 38-byte frames "
                                          r"\(76000 bit/s"):
        Vn100Node(Vn100Config(baud=9600), DT)

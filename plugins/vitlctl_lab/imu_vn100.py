"""The lab's VN-100 over a serial line (pyserial) and the ``imu`` node that publishes it.

What the node publishes
-----------------------
``ImuSample(t, gyro, accel)`` like ``hardware=mock``'s IMU: body frame (FLU), SI units, ``accel`` the specific
force.  The VN-100's ``Accel`` output already is the specific force (gravity's reaction, compensated by its
factory calibration) in the sensor's case axes, whose z points down when it sits upright: level and at rest it
reads about ``(0, 0, -9.81)``.  So no sign changes, one rotation: ``gyro_B = R_BS gyro_S``, ``accel_B = R_BS
accel_S`` with ``R_BS`` from ``sensor_to_body_rpy_deg`` (default ``[180, 0, 0]``: upright, x forward, which
gives ``(0, 0, +9.81)`` in B at rest).

Timestamps
----------
Each sample carries the sensor's ``TimeStartup`` (ns since it powered up, on its own crystal); ``t`` is that
instant on the run's clock, in two steps:

1. sensor to host: ``t_host = TimeStartup + offset`` where ``offset`` is the least ``arrival - TimeStartup``
   over the last ``offset_window_s`` of sensor time (:class:`SensorClock`).  ``arrival`` is the host's
   ``time.monotonic()`` when the bytes were read, less the serial transmission time of the frame and of the
   frames read after it in the same chunk (10 bits a byte at ``baud``).  The first sample aligns the two
   clocks; each later one that came through quicker lowers the offset, so it converges on the least
   transport delay, and the window lets it follow the crystals' drift.  What it cannot see is that least
   delay itself (the sensor's output latency, under a millisecond on a VN-100, and the least USB/UART
   latency): stamps are late by about that, early by no more than the crystals' drift over the window
   (50 ppm over 10 s: 0.5 ms), and never later than their frame's arrival.
2. host to run: the run's clock is ``monotonic() - t0``; the node measures ``t0`` as the least
   ``monotonic() - t`` over its ticks (a tick never runs before its time ``t``), so it needs nothing from the
   runtime.  A tick publishes the samples stamped at or before its ``t``, in order (the others wait for the
   next tick: never a future stamp).

Counted, logged, in ``summary()``: the parser's ``crc_errors``, ``resyncs``, ``bytes_skipped``,
``headers_rejected`` (with ``configure: false``, the layout of the first frame that has the three fields is
the only one accepted after it: a header that differs is more likely a false sync than a new layout);
``dropouts`` (gaps in TimeStartup over 1.5 periods of ``rate_hz``) and the
``samples_missed`` in them; ``time_resets`` (TimeStartup went back: the sensor restarted; the clock mapping
starts again); ``stamps_clamped`` (a mapped stamp not after the previous one, put 1 us after it);
``before_start`` (samples from before the run's t = 0, not published); ``queue_drops`` (nobody ticked the node
for two seconds' worth); ``sensor_errors`` (``$VNERR`` messages in flight); ``rate_hz`` measured on the sensor's
clock.  A failure to start (port, no reply, a refusal, no frame) is one line (:class:`Vn100Error`).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from vitlctl.config import ConfigError
from vitlctl.messages import ImuSample
from vitlctl_lab import vn100
from vitlctl_lab.config_imu import Vn100Config
from vitlctl_lab.driver_node import DriverNode

log = logging.getLogger(__name__)


class Vn100Error(ConfigError):
    """The VN-100 could not be started (port, reply, refusal, no frames): one line naming the port."""


class SensorClock:
    """Maps the sensor's TimeStartup onto the host's clock: ``t_host = ts + min(arrival - ts)`` over the last
    ``window_s`` of sensor time (a monotonic deque: O(1) a sample).  Pure: the caller passes the times in."""

    def __init__(self, window_s: float):
        self.window_ns = int(window_s * 1e9)
        self._q: deque[tuple[int, float]] = deque()  # (ts_ns, arrival - ts) with increasing offsets
        self.offset_s = math.nan

    def reset(self) -> None:
        self._q.clear()

    def stamp(self, ts_ns: int, arrival_s: float) -> float:
        d = arrival_s - ts_ns * 1e-9
        q = self._q
        while q and q[-1][1] >= d:
            q.pop()
        q.append((ts_ns, d))
        while q[0][0] < ts_ns - self.window_ns:
            q.popleft()
        self.offset_s = q[0][1]
        return ts_ns * 1e-9 + self.offset_s


@dataclass(frozen=True, slots=True)
class BodySample:
    """One sample in the body frame, stamped on the host's monotonic clock."""

    t_host: float
    time_startup_ns: int
    gyro: np.ndarray  # [rad/s] in B
    accel: np.ndarray  # specific force [m/s^2] in B


def _decade(n: int) -> bool:
    """1, 10, 100, ...: when a counter is worth a log line (the first of a kind and then ever fewer)."""
    while n >= 10 and n % 10 == 0:
        n //= 10
    return n == 1


def _num(x: float) -> float | None:
    """A figure for the summary's JSON: None where there is none yet (nan)."""
    return None if math.isnan(x) else float(x)


def rotation_sensor_to_body(rpy_deg) -> np.ndarray:
    """``R_BS`` from the config's roll, pitch, yaw [deg] (Z-Y-X, as ``vitlctl.core.so3.from_rpy``)."""
    from vitlctl.core import so3

    roll, pitch, yaw = np.deg2rad(np.asarray(rpy_deg, dtype=float))
    return so3.from_rpy(float(roll), float(pitch), float(yaw))


class Vn100Driver:
    """The serial side: opens the port, configures the output, reads and decodes in a background thread.

    ``start()`` does the I/O (open, configure, wait for the first frame); construction only checks the config,
    so a dry build of the flight opens nothing.  Samples wait in ``queue`` (time order) for the node.
    """

    def __init__(self, cfg: Vn100Config, *, clock=time.monotonic):
        for msg in cfg.check():  # as the validator does for hardware.imu; here too for a driver built by hand
            raise ConfigError(f"hardware.imu.{msg}")
        self.divisor = vn100.rate_divisor(cfg.rate_hz)
        self.cfg = cfg
        self.clock = clock
        self.R_BS = rotation_sensor_to_body(cfg.sensor_to_body_rpy_deg)
        self.period_ns = round(1e9 / cfg.rate_hz)
        self.byte_s = 10.0 / cfg.baud
        self.sensor_clock = SensorClock(cfg.offset_window_s)
        self.queue: deque[BodySample] = deque()
        self.max_queue = int(2 * cfg.rate_hz) + 16
        self.parser = vn100.Parser()
        self.commands: list[str] = []  # the configuration commands sent, as sent
        self.error = ""  # why the reader stopped, if it did
        self.frames_incomplete = self.dropouts = self.samples_missed = self.time_resets = 0
        self.stamps_clamped = self.queue_drops = self.sensor_errors = 0
        self.max_gap_s = 0.0
        self._incomplete_fields = 0
        self._first_ts = self._last_ts = None
        self._ts_samples = 0  # samples since the first (or the last reset) of TimeStartup
        self._last_host = -math.inf
        self._ser = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    @property
    def started(self) -> bool:
        return self._ser is not None

    @property
    def rate_hz(self) -> float:
        """Samples per second of the sensor's clock since the first (nan before two)."""
        if self._ts_samples < 2 or self._last_ts == self._first_ts:
            return math.nan
        return (self._ts_samples - 1) / ((self._last_ts - self._first_ts) * 1e-9)

    # -- start and stop -------------------------------------------------------------------------------------

    def start(self) -> None:
        """Open the port, configure the sensor (``configure``) and wait for its first sample."""
        if self._ser is not None:
            return
        import serial

        cfg = self.cfg
        try:
            # exclusive: a second reader of the same line would take half its bytes
            ser = serial.Serial(cfg.port, cfg.baud, timeout=min(0.05, cfg.timeout_s), write_timeout=cfg.timeout_s,
                                exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise Vn100Error(f"hardware.imu.port: cannot open {cfg.port} at {cfg.baud} baud: {exc}") from None
        self._ser = ser
        try:
            pending = self._configure() if cfg.configure else b""
            self.parser = vn100.Parser(expect=(vn100.GROUP_COMMON, vn100.IMU_FIELDS) if cfg.configure else None)
            if pending:
                self._handle(pending, self.clock())
            self._thread = threading.Thread(target=self._read_loop, name=f"vn100 {cfg.port}", daemon=True)
            self._thread.start()
            self._await_first_sample()
        except BaseException as exc:
            self.error = self.error or str(exc) or type(exc).__name__  # the summary says why nothing came
            self.close()
            raise

    def close(self) -> None:
        """Stop the reader and close the port (idempotent)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        if self._ser is not None:
            try:
                self._ser.close()
            except OSError:
                pass

    def _configure(self) -> bytes:
        """ASCII output off, then binary output 1; each reply awaited and checked.  Returns the bytes after the
        last reply (the start of the new stream) for the flight's parser."""
        cfg = self.cfg
        parser = vn100.Parser()
        self._transact(parser, vn100.ASYNC_OUTPUT_OFF_BODY)
        body = vn100.binary_output_body(cfg.rate_hz, vn100.IMU_FIELDS, cfg.sensor_serial_port)
        words = self._transact(parser, body)
        want = (cfg.sensor_serial_port, self.divisor, vn100.GROUP_COMMON, (vn100.IMU_FIELDS,))
        try:
            got = vn100.parse_binary_output(words)
        except ValueError:
            got = None
        if got != want:
            raise Vn100Error(f"hardware.imu: the VN-100 on {cfg.port} answered ${body} with "
                             f"${','.join(words)}, not the values written")
        return parser.pending

    def _transact(self, parser: vn100.Parser, body: str) -> list[str]:
        """Send ``body`` as a command; the words of its reply (the echoed register write)."""
        cfg = self.cfg
        msg = vn100.command(body)
        self._ser.write(msg)
        self.commands.append(msg.decode("ascii"))
        register = int(body.split(",")[1])
        deadline = self.clock() + cfg.timeout_s
        while self.clock() < deadline:
            data = self._ser.read(self._ser.in_waiting or 1)
            for m in parser.feed(data):
                if not isinstance(m, vn100.AsciiMessage):
                    continue
                w = m.words
                if w[0] == "VNERR":
                    code = int(w[1], 16) if len(w) > 1 and w[1].strip() else -1
                    raise Vn100Error(f"hardware.imu: the VN-100 on {cfg.port} refused ${body}: error {code} "
                                     f"({vn100.ERROR_CODES.get(code, 'unknown')})")
                if w[0] == "VNWRG" and len(w) > 1 and w[1].isdigit() and int(w[1]) == register:
                    return w
        raise Vn100Error(f"hardware.imu: no reply from {cfg.port} to ${body} within {cfg.timeout_s:g} s (is a "
                         f"VN-100 on this port at {cfg.baud} baud?)")

    def _await_first_sample(self) -> None:
        cfg = self.cfg
        deadline = self.clock() + cfg.timeout_s
        while self.clock() < deadline:
            if self._ts_samples or self.error:
                break
            time.sleep(0.002)
        if self.error:
            raise Vn100Error(f"hardware.imu: {self.error}")
        if not self._ts_samples:
            p = self.parser
            if self.frames_incomplete:
                why = (f"{self.frames_incomplete} frames with fields 0x{self._incomplete_fields:04X}, which lack some "
                       f"(configure: true sets them)")
            elif p.syncs_rejected:
                why = f"{p.syncs_rejected} frame headers it does not decode (configure: true sets the layout)"
            else:
                why = f"{p.bytes_skipped} bytes that were no frame" if p.bytes_skipped else "no bytes at all"
            raise Vn100Error(f"hardware.imu: no IMU frame (TimeStartup, AngularRate, Accel) from {cfg.port} within "
                             f"{cfg.timeout_s:g} s: {why}")

    # -- the reader -----------------------------------------------------------------------------------------

    def _read_loop(self) -> None:
        import serial

        ser = self._ser
        while not self._stop.is_set():
            try:
                data = ser.read(ser.in_waiting or 1)
            except (serial.SerialException, OSError, TypeError) as exc:  # TypeError: closed under our feet
                if not self._stop.is_set():
                    self.error = f"reading {self.cfg.port} failed: {exc}"
                    log.error("imu (VN-100): %s; no more samples", self.error)
                return
            if data:
                self._handle(data, self.clock())

    def _handle(self, data: bytes, now: float) -> None:
        """Decode ``data`` (read at host time ``now``) and queue its samples."""
        p = self.parser
        before = (p.crc_errors, p.resyncs)
        msgs = p.feed(data)
        if p.crc_errors != before[0] and _decade(p.crc_errors):
            log.warning("imu (VN-100 on %s): frames that failed their CRC so far: %d", self.cfg.port, p.crc_errors)
        if p.resyncs != before[1] and _decade(p.resyncs):
            log.warning("imu (VN-100 on %s): resyncs (frame boundary lost) so far: %d, %d bytes skipped",
                        self.cfg.port, p.resyncs, p.bytes_skipped)
        after = 0  # bytes of the messages read after this one in the same chunk
        arrivals = []
        for m in reversed(msgs):
            after += m.length if isinstance(m, vn100.Frame) else len(m.body) + 6
            arrivals.append(now - after * self.byte_s)
        for m, arrival in zip(msgs, reversed(arrivals)):
            if isinstance(m, vn100.Frame):
                self._sample(m, arrival)
            elif m.words[0] == "VNERR":
                self.sensor_errors += 1
                log.warning("imu (VN-100 on %s): the sensor reports $%s", self.cfg.port, m.body)

    def _sample(self, f: vn100.Frame, arrival: float) -> None:
        if f.time_startup_ns is None or f.angular_rate is None or f.accel is None:
            self.frames_incomplete += 1
            self._incomplete_fields = f.fields
            if _decade(self.frames_incomplete):
                log.warning("imu (VN-100 on %s): frames without TimeStartup, AngularRate and Accel so far: %d "
                            "(fields 0x%04X)", self.cfg.port, self.frames_incomplete, f.fields)
            return
        if self.parser.expect is None:  # configure: false: the layout of the first whole frame is the one from now on
            self.parser.expect = (vn100.GROUP_COMMON, f.fields)
        ts = f.time_startup_ns
        if self._last_ts is not None:
            gap = ts - self._last_ts
            if gap <= 0:
                self.time_resets += 1
                log.warning("imu (VN-100 on %s): TimeStartup went back %.3f s (sensor restart?)", self.cfg.port,
                            -gap * 1e-9)
                self.sensor_clock.reset()
                self._first_ts, self._ts_samples = ts, 0
            else:
                self.max_gap_s = max(self.max_gap_s, gap * 1e-9)
                if gap > 1.5 * self.period_ns:
                    self.dropouts += 1
                    self.samples_missed += round(gap / self.period_ns) - 1
                    if _decade(self.dropouts):
                        log.warning("imu (VN-100 on %s): gaps in the samples so far: %d (the last %.1f ms)",
                                    self.cfg.port, self.dropouts, gap * 1e-6)
        if self._first_ts is None:
            self._first_ts = ts
        self._last_ts = ts
        self._ts_samples += 1
        t_host = self.sensor_clock.stamp(ts, arrival)
        if t_host <= self._last_host:
            self.stamps_clamped += 1
            t_host = self._last_host + 1e-6
        self._last_host = t_host
        R = self.R_BS
        if len(self.queue) >= self.max_queue:
            self.queue.popleft()
            self.queue_drops += 1
        self.queue.append(BodySample(t_host, ts, R @ f.angular_rate, R @ f.accel))

    def counts(self) -> dict:
        p = self.parser
        return {
            "frames": p.frames, "crc_errors": p.crc_errors, "resyncs": p.resyncs, "bytes_skipped": p.bytes_skipped,
            "headers_rejected": p.headers_rejected, "ascii_messages": p.ascii_messages,
            "frames_incomplete": self.frames_incomplete, "dropouts": self.dropouts,
            "samples_missed": self.samples_missed, "max_gap_s": self.max_gap_s, "time_resets": self.time_resets,
            "stamps_clamped": self.stamps_clamped, "queue_drops": self.queue_drops,
            "sensor_errors": self.sensor_errors, "rate_hz": _num(self.rate_hz),
            "offset_s": _num(self.sensor_clock.offset_s), "error": self.error,
        }


class Vn100Node(DriverNode):
    """The ``imu`` node of ``hardware=lab``: the VN-100's samples in the body frame on the run's clock, from a
    ``Vn100Driver`` (``vitlctl_lab.driver_node``)."""

    name = "imu"
    topic = "imu"
    what = "imu (VN-100)"
    publishes = ("imu",)

    def __init__(self, cfg: Vn100Config, dt_s: float, *, clock=time.monotonic):
        super().__init__(Vn100Driver(cfg, clock=clock), dt_s, lambda s, t_run: ImuSample(t_run, s.gyro, s.accel),
                         clock=clock)
        self.cfg = cfg

    def summary(self) -> dict:
        """What ``metrics.json`` reports under ``nodes.imu`` (``samples``: those published)."""
        out = {"samples": self.published, "before_start": self.before_start}
        out.update(self.driver.counts())
        return out

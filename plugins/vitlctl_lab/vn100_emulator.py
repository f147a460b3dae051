"""A VN-100 on a pseudo-terminal: the real byte protocol (``vitlctl_lab.vn100``) from a given motion.

``Vn100Emulator(motion)`` opens a pty (``os.openpty``); ``port`` is the slave's device name, which pyserial
opens like any serial port.  A thread plays the sensor on the master side:

* streams binary output 1 (group 1, ``fields``) at ``rate_hz`` (800 Hz / a whole number), each frame's
  TimeStartup on the sensor's own grid of 1.25 ms IMU ticks, its AngularRate and Accel from
  ``motion(t_sensor) -> (gyro_S, accel_S)`` (sensor frame, SI; plus white noise of the given sigmas), every
  other selected field zero (a quaternion ``(0, 0, 0, 1)``);
* optionally the factory ASCII async output (``$VNYMR`` at ``ascii_async_hz``) until register 6 is written 0;
* answers ``$VNWRG,06,<type>``, ``$VNWRG,75,...`` (applies rate and fields at once; group 1 only) and
  ``$VNRRG,75`` by echoing the register (groups and fields zero-padded, ``01`` and ``0121``, so a host must
  compare numbers, not text), a bad checksum with ``$VNERR,03``, anything else with ``$VNERR,04`` or ``08``;
  ``refuse=<code>`` answers every ``$VNWRG,75`` with ``$VNERR,<code>``;
* injects faults into the frames to come: ``corrupt(n, every)`` flips one payload byte (bit-inverts it) of
  every ``every``-th of the next frames, ``n`` times; ``drop(n, every)`` leaves them out (their TimeStartup
  slots stay empty; ``run`` of them in a row); ``garbage(data)`` writes bytes between two frames.

Like a UART nobody reads, it loses what the pty cannot take (``bytes_lost``).  Not a model of the sensor's
filters or errors: the numbers are what ``motion`` says.
"""

from __future__ import annotations

import os
import select
import threading
import time
import tty
from collections import deque
from collections.abc import Callable

import numpy as np

from vitlctl_lab import vn100

IMU_TICK_NS = 1_250_000  # 800 Hz


def at_rest(accel_S=(0.0, 0.0, -9.81), gyro_S=(0.0, 0.0, 0.0)) -> Callable[[float], tuple[np.ndarray, np.ndarray]]:
    """A constant reading: by default an upright, level sensor at rest (z down: specific force -g on z)."""
    g, a = np.asarray(gyro_S, dtype=float), np.asarray(accel_S, dtype=float)
    return lambda t: (g, a)


class Vn100Emulator:
    def __init__(self, motion: Callable[[float], tuple[np.ndarray, np.ndarray]] | None = None, *,
                 rate_hz: float = 200.0, fields: int = vn100.IMU_FIELDS, binary_on: bool = True,
                 ascii_async_hz: float = 0.0, gyro_noise: float = 0.0, accel_noise: float = 0.0,
                 rng: np.random.Generator | None = None, time_startup_s: float = 3.0, serial_port: int = 1,
                 refuse: int | None = None):
        self.motion = motion or at_rest()
        self.divisor = vn100.rate_divisor(rate_hz)
        vn100.payload_length(fields)
        self.fields = fields
        self.async_mode = serial_port if binary_on else 0
        self.serial_port = serial_port
        self.ascii_async_hz = ascii_async_hz
        self.gyro_noise, self.accel_noise = gyro_noise, accel_noise
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.refuse = refuse
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no line discipline between the bytes and the reader, before pyserial opens it
        os.set_blocking(self.master, False)
        self.port = os.ttyname(self._slave)
        self._boot_ns = int(time_startup_s * 1e9)
        self._host0 = 0.0
        self._next_ts = 0
        self._next_ascii = 0.0
        self._plan: deque[str] = deque()
        self._garbage: deque[bytes] = deque()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._rx = bytearray()
        self.commands: list[str] = []  # the command lines received (without \r\n)
        self.frames_sent = self.frames_corrupted = self.frames_dropped = self.garbage_bytes = 0
        self.ascii_sent = self.bytes_lost = 0
        self.sent_ts_ns: list[int] = []  # TimeStartup of every frame sent intact

    # -- control --------------------------------------------------------------------------------------------

    def start(self) -> "Vn100Emulator":
        self._host0 = time.monotonic()
        self._next_ts = self._grid_after(self._boot_ns)
        self._next_ascii = self._host0
        self._thread = threading.Thread(target=self._run, name="vn100 emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> "Vn100Emulator":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def corrupt(self, n: int = 1, every: int = 1) -> None:
        """Flip a payload byte of every ``every``-th of the frames to come, ``n`` times."""
        self._schedule("corrupt", n, every)

    def drop(self, n: int = 1, every: int = 1, run: int = 1) -> None:
        """Leave out ``run`` frames in a row at the end of each block of ``every`` of the frames to come, ``n``
        times (``drop(1, 8, 3)``: five frames sent, three left out)."""
        self._schedule("drop", n, every, run)

    def garbage(self, data: bytes) -> None:
        """Write ``data`` between the next two frames."""
        with self._lock:
            self._garbage.append(bytes(data))

    def _schedule(self, what: str, n: int, every: int, run: int = 1) -> None:
        if not 1 <= run <= every:
            raise ValueError(f"a run of {run} faults does not fit in blocks of {every} frames")
        with self._lock:
            self._plan.extend((["ok"] * (every - run) + [what] * run) * n)

    @property
    def pending_faults(self) -> int:
        """Faults scheduled and not yet applied."""
        with self._lock:
            return sum(1 for p in self._plan if p != "ok") + len(self._garbage)

    @property
    def rate_hz(self) -> float:
        return vn100.IMU_RATE_HZ / self.divisor

    # -- the sensor -----------------------------------------------------------------------------------------

    def _sensor_ns(self, host: float) -> int:
        return self._boot_ns + int((host - self._host0) * 1e9)

    def _host(self, ts_ns: int) -> float:
        return self._host0 + (ts_ns - self._boot_ns) * 1e-9

    def _grid_after(self, ts_ns: int) -> int:
        step = IMU_TICK_NS * self.divisor
        return (ts_ns // step + 1) * step

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            due = [self._host(self._next_ts)] if self.async_mode in (self.serial_port, 3) else []
            if self.ascii_async_hz > 0:
                due.append(self._next_ascii)
            wait = max(0.0, min(due) - now) if due else 0.02
            try:
                ready, _, _ = select.select([self.master], [], [], min(wait, 0.02))
            except (OSError, ValueError):
                return
            if ready:
                self._receive()
            now = time.monotonic()
            while self.async_mode in (self.serial_port, 3) and self._host(self._next_ts) <= now:
                self._emit_frame(self._next_ts)
                self._next_ts += IMU_TICK_NS * self.divisor
            if self.ascii_async_hz > 0 and self._next_ascii <= now:
                self._write(vn100.command("VNYMR,+000.000,+000.000,+000.000,+0.0000,+0.0000,+0.0000,"
                                          "+00.000,+00.000,-09.810,+0.000000,+0.000000,+0.000000"))
                self.ascii_sent += 1
                self._next_ascii += 1.0 / self.ascii_async_hz

    def _emit_frame(self, ts_ns: int) -> None:
        with self._lock:
            action = self._plan.popleft() if self._plan else "ok"
            junk = self._garbage.popleft() if self._garbage else b""
        if junk:
            self._write(junk)
            self.garbage_bytes += len(junk)
        if action == "drop":
            self.frames_dropped += 1
            return
        gyro, accel = self.motion(ts_ns * 1e-9)
        if self.gyro_noise:
            gyro = gyro + self.gyro_noise * self.rng.standard_normal(3)
        if self.accel_noise:
            accel = accel + self.accel_noise * self.rng.standard_normal(3)
        values = {vn100.TIME_STARTUP: ts_ns, vn100.ANGULAR_RATE: gyro, vn100.ACCEL: accel,
                  vn100.QUATERNION: (0.0, 0.0, 0.0, 1.0)}
        frame = vn100.encode_frame(self.fields, {b: v for b, v in values.items() if self.fields >> b & 1})
        if action == "corrupt":
            buf = bytearray(frame)
            k = 4 + int(self.rng.integers(len(frame) - 6))  # a payload byte
            buf[k] ^= 0xFF
            frame = bytes(buf)
            self.frames_corrupted += 1
        else:
            self.sent_ts_ns.append(ts_ns)
        self._write(frame)
        self.frames_sent += 1

    def _write(self, data: bytes) -> None:
        try:
            n = os.write(self.master, data)
        except BlockingIOError:
            n = 0
        except OSError:
            self._stop.set()
            return
        self.bytes_lost += len(data) - n

    # -- commands -------------------------------------------------------------------------------------------

    def _receive(self) -> None:
        try:
            self._rx += os.read(self.master, 4096)
        except BlockingIOError:
            return
        except OSError:  # the slave side hung up: nothing to answer
            return
        while b"\n" in self._rx:
            line, _, rest = bytes(self._rx).partition(b"\n")
            self._rx = bytearray(rest)
            text = line.decode("ascii", "replace").strip()
            if text.startswith("$"):
                self.commands.append(text)
                try:
                    self._answer(text)
                except ValueError:  # a number that is none
                    self._reply("VNERR,07")

    def _answer(self, text: str) -> None:
        body, star, given = text[1:].partition("*")
        if not star or (given != "XX" and given.upper() != f"{vn100.checksum8(body):02X}"):
            self._reply("VNERR,03")
            return
        w = body.split(",")
        if w[0] == "VNWRG" and len(w) >= 3 and w[1] in ("06", "6"):
            self.ascii_async_hz = 0.0 if int(w[2]) == 0 else (self.ascii_async_hz or 40.0)
            self._reply(f"VNWRG,06,{int(w[2])}")
        elif w[0] == "VNWRG" and len(w) >= 2 and w[1] == "75":
            if self.refuse is not None:
                self._reply(f"VNERR,{self.refuse:02X}")
                return
            try:
                mode, div, groups, group_fields = vn100.parse_binary_output(w)
                if groups != vn100.GROUP_COMMON or len(group_fields) != 1 or div < 1 or mode not in (0, 1, 2, 3):
                    raise ValueError
                vn100.payload_length(group_fields[0])
            except ValueError:
                self._reply("VNERR,07")
                return
            self.async_mode, self.divisor, self.fields = mode, div, group_fields[0]
            self._next_ts = self._grid_after(self._sensor_ns(time.monotonic()))
            self._reply(self._register_75("VNWRG"))
        elif w[0] == "VNRRG" and len(w) >= 2 and w[1] == "75":
            self._reply(self._register_75("VNRRG"))
        elif w[0] in ("VNWRG", "VNRRG"):
            self._reply("VNERR,08")
        else:
            self._reply("VNERR,04")

    def _register_75(self, verb: str) -> str:
        return f"{verb},75,{self.async_mode},{self.divisor},{vn100.GROUP_COMMON:02X},{self.fields:04X}"

    def _reply(self, body: str) -> None:
        self._write(vn100.command(body))

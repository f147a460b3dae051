"""A loopback PX4-like autopilot on UDP 127.0.0.1, written with pymavlink, for testing the MAVLink motor output.

It does, on one thread, what the motor output relies on PX4 for:

* heartbeats at ``heartbeat_hz`` (``MAV_TYPE_QUADROTOR``, ``MAV_AUTOPILOT_PX4``; base_mode with
  ``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED`` and ``MAV_MODE_FLAG_SAFETY_ARMED`` while armed; custom_mode PX4's main
  mode in bits 16-23 and sub mode in bits 24-31), sent to whoever has sent it something (a ``udpin`` link);
* ``COMMAND_LONG`` ``MAV_CMD_DO_SET_MODE`` (custom main mode; OFFBOARD = 6 is ``TEMPORARILY_REJECTED``
  unless setpoints are streaming: one within ``stream_timeout_s`` and the stream ``stream_min_s`` old) and
  ``MAV_CMD_COMPONENT_ARM_DISARM`` (arm: ``DENIED`` while its own prearm check fails or in OFFBOARD without a
  stream; disarm: ``DENIED`` while not ``landed``; param2 = 21196 forces the disarm, landed or not, and is
  counted), each answered by ``COMMAND_ACK`` (anything else: ``UNSUPPORTED``);
* leaves OFFBOARD for AUTO.LOITER (hold) when the stream stops for ``stream_timeout_s`` (PX4's
  ``COM_OF_LOSS_T`` failsafe), counted in ``offboard_losses``;
* records every ``SET_ATTITUDE_TARGET`` / ``SET_ACTUATOR_CONTROL_TARGET`` (arrival time, stamp, values), every
  command and the peer's heartbeats, for tests;
* can be told to drop ACKs (``drop_acks(n)``: the next n; ``None``: all until ``drop_acks(0)``), to arm as
  a safety pilot's radio would (``arm_by_radio()``) and to disarm by itself (``disarm_by_itself()``).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

from vitlctl_lab.mavlink_out import (FORCE_DISARM_MAGIC, PX4_MAIN_MODE_OFFBOARD, mavutil_v2, px4_custom_mode,
                                     px4_mode_name)

PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO, PX4_AUTO_LOITER = 4, 3


@dataclass(frozen=True)
class AttitudeSetpoint:
    t_rx: float  # arrival, time.monotonic()
    time_boot_ms: int
    q: np.ndarray  # (w, x, y, z)
    thrust: float
    type_mask: int


@dataclass(frozen=True)
class ActuatorSetpoint:
    t_rx: float
    time_usec: int
    group: int
    controls: np.ndarray  # (8,)


@dataclass(frozen=True)
class CommandSeen:
    t_rx: float
    command: int
    params: tuple[float, ...]  # param1..param7
    confirmation: int
    result: int
    acked: bool  # False: its ACK was dropped


class AutopilotEmulator:
    """The loopback autopilot (see the module doc); ``start()`` binds ``host:port`` (0: a free port) and runs."""

    def __init__(self, port: int = 0, host: str = "127.0.0.1", system: int = 1, component: int = 1,
                 heartbeat_hz: float = 10.0, stream_timeout_s: float = 0.5, stream_min_s: float = 1.0):
        if host not in ("127.0.0.1", "localhost"):
            raise ValueError(f"autopilot emulator: loopback only, got host {host!r}")
        self.host, self._port_req = host, port
        self.system, self.component = system, component
        self.heartbeat_hz = heartbeat_hz
        self.stream_timeout_s = stream_timeout_s
        self.stream_min_s = stream_min_s
        self.prearm_ok = True  # its own prearm check (a test sets it False)
        self.landed = True  # False: in the air, where PX4 denies an ordinary disarm (a forced one still works)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._conn = None
        self._m = None
        self.port = 0
        self.armed = False
        self.main_mode, self.sub_mode = PX4_MAIN_POSCTL, 0
        self._attitude: list[AttitudeSetpoint] = []
        self._actuators: list[ActuatorSetpoint] = []
        self._commands: list[CommandSeen] = []
        self._peer_heartbeats: list[tuple[float, int]] = []  # (arrival, MAV_TYPE)
        self._drop: int | None = 0
        self.acks_sent = 0
        self.acks_dropped = 0
        self.force_disarms = 0
        self.offboard_losses = 0
        self.t_disarmed = float("nan")  # time.monotonic() of the latest disarm
        self._last_sp = float("-inf")
        self._stream_start = float("nan")

    # -- life ------------------------------------------------------------------------------------------------
    def start(self) -> "AutopilotEmulator":
        mavutil = mavutil_v2()
        self._m = mavutil.mavlink
        self._conn = mavutil.mavlink_connection(f"udpin:{self.host}:{self._port_req}", source_system=self.system,
                                                source_component=self.component)
        self.port = self._conn.port.getsockname()[1]
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="autopilot-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def address(self) -> str:
        """The connection string the motor output uses to reach it."""
        return f"udpout:{self.host}:{self.port}"

    # -- what tests steer and read ---------------------------------------------------------------------------
    def drop_acks(self, n: int | None) -> None:
        """Drop the next ``n`` COMMAND_ACKs (``None``: every one until ``drop_acks(0)``)."""
        with self._lock:
            self._drop = n

    def arm_by_radio(self) -> None:
        """Arm as the safety pilot's radio would (no command, no ACK)."""
        with self._lock:
            self.armed = True

    def disarm_by_itself(self) -> None:
        """Disarm as its own failsafe or the RC kill switch would (no command, no ACK)."""
        with self._lock:
            self.armed = False
            self.t_disarmed = time.monotonic()

    @property
    def mode(self) -> str:
        return px4_mode_name(1, px4_custom_mode(self.main_mode, self.sub_mode))

    def attitude_setpoints(self) -> list[AttitudeSetpoint]:
        with self._lock:
            return list(self._attitude)

    def actuator_setpoints(self) -> list[ActuatorSetpoint]:
        with self._lock:
            return list(self._actuators)

    def commands(self, command: int | None = None) -> list[CommandSeen]:
        with self._lock:
            return [c for c in self._commands if command is None or c.command == command]

    def peer_heartbeats(self) -> list[tuple[float, int]]:
        with self._lock:
            return list(self._peer_heartbeats)

    # -- the loop --------------------------------------------------------------------------------------------
    def _stream_ok(self, now: float) -> bool:
        return now - self._last_sp <= self.stream_timeout_s and now - self._stream_start >= self.stream_min_s

    def _run(self) -> None:
        period = 1.0 / self.heartbeat_hz
        next_hb = time.monotonic()
        while not self._stop.is_set():
            try:
                msg = self._conn.recv_match(blocking=True, timeout=0.005)
            except OSError:
                if self._stop.is_set():
                    return
                raise
            now = time.monotonic()
            if msg is not None:
                with self._lock:
                    self._handle(msg, now)
            with self._lock:
                if self.main_mode == PX4_MAIN_MODE_OFFBOARD and now - self._last_sp > self.stream_timeout_s:
                    self.main_mode, self.sub_mode = PX4_MAIN_AUTO, PX4_AUTO_LOITER
                    self.offboard_losses += 1
                if now >= next_hb:
                    self._heartbeat()
                    next_hb = max(next_hb + period, now)

    def _heartbeat(self) -> None:
        m = self._m
        base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        self._conn.mav.heartbeat_send(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, base,
                                      px4_custom_mode(self.main_mode, self.sub_mode),
                                      m.MAV_STATE_ACTIVE if self.armed else m.MAV_STATE_STANDBY)

    def _for_us(self, msg) -> bool:
        return msg.target_system in (0, self.system) and msg.target_component in (0, self.component)

    def _setpoint_arrived(self, now: float) -> None:
        if now - self._last_sp > self.stream_timeout_s:
            self._stream_start = now
        self._last_sp = now

    def _handle(self, msg, now: float) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self._peer_heartbeats.append((now, msg.type))
        elif kind == "SET_ATTITUDE_TARGET" and self._for_us(msg):
            self._attitude.append(AttitudeSetpoint(now, msg.time_boot_ms, np.array(msg.q, dtype=float),
                                                   float(msg.thrust), msg.type_mask))
            self._setpoint_arrived(now)
        elif kind == "SET_ACTUATOR_CONTROL_TARGET" and self._for_us(msg):
            self._actuators.append(ActuatorSetpoint(now, msg.time_usec, msg.group_mlx,
                                                    np.array(msg.controls, dtype=float)))
            self._setpoint_arrived(now)
        elif kind == "COMMAND_LONG" and self._for_us(msg):
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            result = self._execute(msg.command, params, now)
            drop = self._drop is None or self._drop > 0
            if drop:
                self.acks_dropped += 1
                if self._drop is not None:
                    self._drop -= 1
            else:
                self._conn.mav.command_ack_send(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                msg.get_srcComponent())
                self.acks_sent += 1
            self._commands.append(CommandSeen(now, msg.command, params, msg.confirmation, result, not drop))

    def _execute(self, command: int, params: tuple, now: float) -> int:
        m = self._m
        if command == m.MAV_CMD_COMPONENT_ARM_DISARM:
            if round(params[0]) == 1:
                if not self.prearm_ok:
                    return m.MAV_RESULT_DENIED
                if self.main_mode == PX4_MAIN_MODE_OFFBOARD and not self._stream_ok(now):
                    return m.MAV_RESULT_DENIED
                self.armed = True
                return m.MAV_RESULT_ACCEPTED
            if round(params[1]) == FORCE_DISARM_MAGIC:
                self.force_disarms += 1
            elif not self.landed:
                return m.MAV_RESULT_DENIED
            if self.armed:
                self.t_disarmed = now
            self.armed = False
            return m.MAV_RESULT_ACCEPTED
        if command == m.MAV_CMD_DO_SET_MODE:
            if not int(params[0]) & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return m.MAV_RESULT_UNSUPPORTED
            main, sub = int(params[1]), int(params[2])
            if main == PX4_MAIN_MODE_OFFBOARD and not self._stream_ok(now):
                return m.MAV_RESULT_TEMPORARILY_REJECTED
            self.main_mode, self.sub_mode = main, sub
            return m.MAV_RESULT_ACCEPTED
        return m.MAV_RESULT_UNSUPPORTED

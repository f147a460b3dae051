"""Motor output to a PX4 autopilot over MAVLink (pymavlink): offboard setpoints, heartbeats, arming and kill.

The flight computer is a MAVLink component of the vehicle (default: system 1, component 191,
``MAV_COMP_ID_ONBOARD_COMPUTER``, heartbeat type ``MAV_TYPE_ONBOARD_CONTROLLER``) talking to the autopilot
(system 1, component 1).  What it does:

* **heartbeats** at ``heartbeat_hz`` (2 Hz), and ``start()`` waits for the autopilot's heartbeat
  (``heartbeat_timeout_s``; none: ``MotorOutputError`` with one line naming the link);
* **setpoints**, one per ``Command`` at the controller's rate: ``SET_ATTITUDE_TARGET`` (``setpoint=attitude``:
  the commanded attitude ``R_c`` as a NED/FRD quaternion and the collective thrust normalised by
  ``max_thrust_n``; body rates ignored, type_mask 7) or ``SET_ACTUATOR_CONTROL_TARGET``
  (``setpoint=actuators``: rotor speed / ``max_rotor_speed_rad_s`` per motor, in the autopilot's motor order).
  While the command is not armed, until the autopilot has accepted our arm (and after an accepted disarm, or once
  its heartbeat goes from armed to disarmed), or after a kill, the thrust (all motors) is sent as 0;
* **offboard and arm**: ``arm()`` is refused unless the preflight check passes (``MotorOutput``'s gate) and the
  setpoint stream has run for ``offboard_stream_min_s`` (PX4 enables offboard only after more than a second
  of it) without a gap over ``stream_timeout_s``; then ``MAV_CMD_DO_SET_MODE`` (param1 = 1,
  ``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED``; param2 = 6, PX4's custom main mode OFFBOARD) unless the autopilot's
  heartbeat already says OFFBOARD, then ``MAV_CMD_COMPONENT_ARM_DISARM`` (param1 = 1).  Each command waits
  ``ack_timeout_s`` for its ``COMMAND_ACK`` and goes out again (``confirmation`` counting up) up to
  ``command_retries`` times; a refusal (any result but ACCEPTED / IN_PROGRESS) is final.  Timeouts, retries,
  refusals and ACKs are counted in ``status().counters``;
* **kill**: ``MAV_CMD_COMPONENT_ARM_DISARM`` with param1 = 0, param2 = 21196 (MAVLink's magic number for a
  forced disarm, which PX4 honours in flight) sent at once from the caller's thread and then every
  ``kill_resend_s`` from a thread of its own until an ACCEPTED ``COMMAND_ACK`` arrives.  It waits on nothing
  else: not the command worker (an arm that is retrying is abandoned at its next step), not the heartbeat,
  and it sends even if the transmit lock is held.  A heartbeat that reports the vehicle armed after the kill
  was acknowledged sends the kill again (``rekills``).

Frames (``vitlctl.frames``: S and B are x forward, y left, z up; PX4: local NED, body FRD).
``D = diag(1, -1, -1)`` maps both: ``v_FRD = D v_FLU`` and ``v_NED = D v_L`` where L is the autopilot's local
frame written x forward / y left / z up, the ship frame turned by ``ship_yaw_in_local_deg`` about z
(``R_LS = Rz(yaw)``; 0 when the autopilot's estimator is fed the pose in S).  So the attitude PX4 gets is
``R_NF = D R_LS R_SB D``: roll keeps its sign, pitch and yaw change theirs (a 30 deg turn to the left, +30 deg
about z_S, is yaw -30 deg in NED); thrust along +b3 is along -z_FRD, which is what PX4's normalised thrust
means for a multicopter.  Quaternions are scalar-first (w, x, y, z) in both vitlctl and MAVLink.

Thrust: ``thrust_norm = clip(thrust_n / max_thrust_n, 0, 1)`` with ``max_thrust_n`` the vehicle's
``4 k_f w_max^2`` unless configured (fdcl_quad: 4 * 1.48e-5 * 920^2 = 50.1 N; hover 19.1 N -> 0.382).
PX4 maps normalised thrust to motor commands through its own thrust curve (``THR_MDL_FAC``): that curve must
be set for the vehicle's rotors for the newtons here to be the newtons there.

Actuator setpoints: ``SET_ACTUATOR_CONTROL_TARGET`` drives motors directly only on firmware that maps it to
motor outputs (PX4 before v1.14 with a pass-through mixer, a lab's own bridge); PX4 v1.14 and later ignore it
for motors (direct motor control there is ROS 2 only), so ``setpoint=attitude`` is the PX4 default.
Motor order: output channel i is our rotor ``motor_order[i]``; [3, 1, 0, 2] is PX4's for both our layouts
(plus: right, left, front, back; x: front-right, back-left, front-left, back-right; spins match).

The config schema is `vitlctl_lab.config_motors` (light); pymavlink and numba load when a link opens or a frame is
converted.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections import defaultdict
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from vitlctl.messages import Command
from vitlctl_lab.config_motors import MavlinkOutputConfig
from vitlctl_lab.motor_output import (MotorOutput, MotorOutputError, MotorOutputNode, MotorOutputStatus, Outcome,
                                      finished)

FLU_FRD = np.diag([1.0, -1.0, -1.0])  # FLU <-> FRD for the body, local x-fwd/y-left/z-up <-> NED (its own inverse)
FORCE_DISARM_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: force (disarm in flight)
PX4_MAIN_MODE_OFFBOARD = 6
PX4_MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
                  8: "RATTITUDE"}
PX4_AUTO_SUB_MODES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW_TARGET",
                      9: "PRECLAND"}
ATTITUDE_TYPE_MASK = 1 | 2 | 4  # ignore the body rates: attitude + thrust


# -- frames and scaling (pure) ------------------------------------------------------------------------------------
def rz(yaw_rad: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def attitude_ned_frd(r_sb: np.ndarray, ship_yaw_in_local_rad: float = 0.0) -> np.ndarray:
    """``R_NF = D Rz(yaw) R_SB D``: our attitude (FLU body in the ship frame) as PX4's (FRD body in local NED)."""
    return FLU_FRD @ rz(ship_yaw_in_local_rad) @ np.asarray(r_sb, dtype=float) @ FLU_FRD


def attitude_quaternion(r_sb: np.ndarray, ship_yaw_in_local_rad: float = 0.0) -> np.ndarray:
    """The ``SET_ATTITUDE_TARGET.q`` (w, x, y, z; w >= 0) of our attitude ``R_SB``."""
    from vitlctl.core import so3

    return so3.to_quat(np.ascontiguousarray(attitude_ned_frd(r_sb, ship_yaw_in_local_rad)))


def normalised_thrust(thrust_n: float, max_thrust_n: float) -> float:
    """Collective thrust [N] as PX4's 0..1 (clipped)."""
    return float(min(max(thrust_n / max_thrust_n, 0.0), 1.0))


def normalised_rotor_speeds(rotor_speed: np.ndarray, max_rotor_speed: float, motor_order) -> np.ndarray:
    """Rotor speeds [rad/s] as 0..1 per autopilot output (output i: our rotor ``motor_order[i]``), clipped."""
    w = np.asarray(rotor_speed, dtype=float)[list(motor_order)]
    return np.clip(w / max_rotor_speed, 0.0, 1.0)


def px4_mode_name(base_mode: int, custom_mode: int) -> str:
    """PX4's mode from a heartbeat (custom_mode: main mode in bits 16-23, sub mode in bits 24-31)."""
    if not base_mode & 1:  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        return ""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    name = PX4_MAIN_MODES.get(main, f"MODE{main}")
    if main == 4 and sub:
        name += "." + PX4_AUTO_SUB_MODES.get(sub, str(sub))
    return name


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


def _tries(n: int) -> str:
    return f"{n} try" if n == 1 else f"{n} tries"


def mavutil_v2():
    """pymavlink's ``mavutil`` set to MAVLink 2 and the common dialect (PX4's); for every connection made after."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    if mavutil.current_dialect != "common" or mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":
        mavutil.set_dialect("common")
    return mavutil


# -- the driver ---------------------------------------------------------------------------------------------------
class MavlinkOutput(MotorOutput):
    """``MotorOutput`` to a PX4 autopilot (see the module doc); ``start()`` opens the link."""

    def __init__(self, cfg: MavlinkOutputConfig, max_thrust_n: float, max_rotor_speed_rad_s: float,
                 preflight_ok=None):
        super().__init__(preflight_ok)
        if not (max_thrust_n > 0 and max_rotor_speed_rad_s > 0):
            raise MotorOutputError(f"mavlink: max thrust {max_thrust_n} N and max rotor speed "
                                   f"{max_rotor_speed_rad_s} rad/s must be positive")
        self.cfg = cfg
        self.max_thrust_n = float(max_thrust_n)
        self.max_rotor_speed = float(max_rotor_speed_rad_s)
        self._yaw = math.radians(cfg.ship_yaw_in_local_deg)
        self._order = list(cfg.motor_order)
        self._conn = None
        self._m = None  # pymavlink's mavlink module (constants)
        self._tx = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._worker: ThreadPoolExecutor | None = None
        self._cv = threading.Condition()  # guards the ACKs, the heartbeat state and the counters
        self._acks: dict[int, list[tuple[float, int]]] = defaultdict(list)  # command -> [(arrival, result)]
        self._hb_t = float("-inf")
        self._hb_base_mode = 0
        self._hb_custom_mode = 0
        self._counters: dict[str, int] = defaultdict(int)
        self._stream_start = float("nan")
        self._last_sent = float("-inf")
        self._kill_from = 0  # index into the ARM_DISARM ACKs from which one answers the current kill
        self._kill_acked = threading.Event()
        self._kill_acked_t = float("inf")
        self._kill_active = False  # a kill is waiting for its ACK
        self._kill_next = 0.0  # when the kill loop sends it again
        self._kill_thread: threading.Thread | None = None
        self._kill_lock = threading.Lock()
        self._armed_ok = threading.Event()  # our arm was accepted (and no disarm or kill since): thrust goes out
        self._hb_armed = False  # the latest heartbeat said armed

    # -- link ------------------------------------------------------------------------------------------------
    def start(self) -> None:
        if self._conn is not None:
            return
        attitude_quaternion(np.eye(3))  # load the compiled conversion now, not in the stream's first send
        mavutil = mavutil_v2()
        self._m = mavutil.mavlink
        cfg = self.cfg
        try:
            kw = {} if cfg.connection.split(":")[0] in ("udpout", "udpin", "tcp", "tcpin") else {"baud": cfg.baud}
            self._conn = mavutil.mavlink_connection(cfg.connection, source_system=cfg.source_system,
                                                    source_component=cfg.source_component, **kw)
        except Exception as exc:  # noqa: BLE001 - a bad device or address: one line naming it
            raise MotorOutputError(f"mavlink: cannot open {cfg.connection}: {str(exc).splitlines()[0]}") from None
        self._stop.clear()
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mavlink-cmd")
        for fn, name in ((self._receive_loop, "mavlink-rx"), (self._heartbeat_loop, "mavlink-hb")):
            th = threading.Thread(target=fn, name=name, daemon=True)
            th.start()
            self._threads.append(th)
        deadline = time.monotonic() + cfg.heartbeat_timeout_s
        with self._cv:
            while self._hb_t == float("-inf") and time.monotonic() < deadline:
                self._cv.wait(deadline - time.monotonic())
            heard = self._hb_t > float("-inf")
        if not heard:
            self.close()
            raise MotorOutputError(f"mavlink: no heartbeat from autopilot {cfg.target_system}/{cfg.target_component} "
                                   f"on {cfg.connection} within {cfg.heartbeat_timeout_s:g} s")

    def close(self) -> None:
        if self._conn is None:
            return
        self._stop.set()
        for th in self._threads + ([self._kill_thread] if self._kill_thread else []):
            th.join(timeout=1.0)
        self._threads.clear()
        if self._worker is not None:
            self._worker.shutdown(wait=False, cancel_futures=True)
        self._conn.close()
        self._conn = None

    def _count(self, key: str, n: int = 1) -> None:
        with self._cv:
            self._counters[key] += n

    def _transmit(self, msg, urgent: bool = False) -> None:
        """Send one message; ``urgent`` (the kill) sends even when the lock is not free within 20 ms."""
        got = self._tx.acquire(timeout=0.02) if urgent else self._tx.acquire()
        try:
            self._conn.mav.send(msg)
        finally:
            if got:
                self._tx.release()

    def _heartbeat_loop(self) -> None:
        m = self._m
        mav_type = m.MAV_TYPE_ONBOARD_CONTROLLER if self.cfg.heartbeat_type == "onboard_controller" else m.MAV_TYPE_GCS
        period = 1.0 / self.cfg.heartbeat_hz
        while not self._stop.is_set():
            try:
                self._transmit(self._conn.mav.heartbeat_encode(mav_type, m.MAV_AUTOPILOT_INVALID, 0, 0,
                                                               m.MAV_STATE_ACTIVE))
                self._count("heartbeats_sent")
            except Exception:  # noqa: BLE001 - counted; the next beat tries again
                self._count("tx_errors")
            self._stop.wait(period)

    def _receive_loop(self) -> None:
        cfg, m = self.cfg, self._m
        while not self._stop.is_set():
            try:
                msg = self._conn.recv_match(type=["HEARTBEAT", "COMMAND_ACK"], blocking=True, timeout=0.05)
            except Exception:  # noqa: BLE001 - a bad packet or a closed socket must not end the receiver
                self._count("rx_errors")
                self._stop.wait(0.01)
                continue
            if msg is None or msg.get_srcSystem() != cfg.target_system \
                    or msg.get_srcComponent() != cfg.target_component:
                continue
            now = time.monotonic()
            if msg.get_type() == "HEARTBEAT":
                if msg.autopilot == m.MAV_AUTOPILOT_INVALID:
                    continue
                with self._cv:
                    self._hb_t, self._hb_base_mode, self._hb_custom_mode = now, msg.base_mode, msg.custom_mode
                    self._counters["heartbeats_received"] += 1
                    self._cv.notify_all()
                armed = bool(msg.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED)
                if self._hb_armed and not armed and self._armed_ok.is_set():
                    # the autopilot disarmed by itself (its failsafe, the RC switch): thrust waits for our next
                    # accepted arm, even where the safety pilot re-arms by radio (a heartbeat that still says
                    # disarmed just after our arm is no transition: it was never seen armed)
                    self._armed_ok.clear()
                    self._count("disarmed_by_autopilot")
                self._hb_armed = armed
                if armed and self.killed and self._kill_acked.is_set() and now > self._kill_acked_t:
                    self._count("rekills")
                    self._start_kill()
            else:
                with self._cv:
                    self._acks[msg.command].append((now, msg.result))
                    self._counters["acks_received"] += 1
                    self._cv.notify_all()

    # -- setpoints -------------------------------------------------------------------------------------------
    def send(self, command: Command, t: float) -> None:
        if self._conn is None:
            self._count("setpoints_unsent")
            return
        live = bool(command.armed) and self._armed_ok.is_set() and not self.killed
        mav = self._conn.mav
        ts, tc = self.cfg.target_system, self.cfg.target_component
        if self.cfg.setpoint == "attitude":
            q = attitude_quaternion(command.R_c, self._yaw)
            thrust = normalised_thrust(command.thrust, self.max_thrust_n) if live else 0.0
            if live and thrust != command.thrust / self.max_thrust_n:
                self._count("thrust_clipped")
            msg = mav.set_attitude_target_encode(int(round(t * 1e3)) & 0xFFFFFFFF, ts, tc, ATTITUDE_TYPE_MASK,
                                                 [float(v) for v in q], 0.0, 0.0, 0.0, thrust)
        else:
            u = normalised_rotor_speeds(command.rotor_speed_cmd, self.max_rotor_speed, self._order) if live \
                else np.zeros(4)
            controls = [float(v) for v in u] + [0.0] * 4
            msg = mav.set_actuator_control_target_encode(int(round(t * 1e6)), self.cfg.actuator_group, ts, tc,
                                                         controls)
        try:
            self._transmit(msg)
        except Exception:  # noqa: BLE001 - counted; the stream goes on with the next command
            self._count("tx_errors")
            return
        now = time.monotonic()
        with self._cv:
            if now - self._last_sent > self.cfg.stream_timeout_s:
                self._stream_start = now
                if self._last_sent > float("-inf"):
                    self._counters["stream_gaps"] += 1
            self._last_sent = now
            self._counters["setpoints_sent"] += 1

    def stream_problem(self) -> str | None:
        """Why PX4 would not take offboard now (the setpoint stream), else ``None``."""
        now = time.monotonic()
        with self._cv:
            last, start = self._last_sent, self._stream_start
        if now - last > self.cfg.stream_timeout_s:
            return (f"no setpoint sent in the last {self.cfg.stream_timeout_s:g} s (PX4 takes offboard only while "
                    "setpoints stream)")
        if now - start < self.cfg.offboard_stream_min_s:
            return (f"setpoints have streamed for {now - start:.2f} s; PX4 takes offboard after "
                    f"{self.cfg.offboard_stream_min_s:g} s")
        return None

    # -- commands --------------------------------------------------------------------------------------------
    def _command(self, action: str, command: int, params: tuple, abort_if_killed: bool) -> Outcome:
        """One COMMAND_LONG with ACK wait and retries (on the worker thread)."""
        cfg, m = self.cfg, self._m
        name = m.enums["MAV_CMD"][command].name
        tries = 0
        for attempt in range(1 + cfg.command_retries):
            with self._cv:
                n0 = len(self._acks[command])
            with self._tx:  # the kill check and the send as one step: nothing of ours follows a kill on the wire
                if abort_if_killed and self.killed:
                    return Outcome(action, "refused", f"{action}: abandoned, the motors were killed", tries)
                self._conn.mav.command_long_send(cfg.target_system, cfg.target_component, command, attempt, *params)
            tries += 1
            self._count("commands_sent")
            if attempt:
                self._count("retries")
            result = self._wait_ack(command, n0, abort_if_killed)
            if result == "killed":
                return Outcome(action, "refused", f"{action}: abandoned, the motors were killed", tries)
            if result is None:
                self._count("ack_timeouts")
                continue
            if result == m.MAV_RESULT_ACCEPTED:
                return Outcome(action, "accepted", f"{action}: accepted after {_tries(tries)}", tries)
            self._count("commands_denied")
            res_name = m.enums["MAV_RESULT"][result].name if result in m.enums["MAV_RESULT"] else str(result)
            return Outcome(action, "denied", f"{action}: the autopilot answered {res_name} to {name}", tries)
        self._count("commands_unacked")
        return Outcome(action, "no_ack", f"{action}: no COMMAND_ACK for {name} after {_tries(tries)} "
                                         f"({cfg.ack_timeout_s:g} s each)", tries)

    def _wait_ack(self, command: int, n0: int, abort_if_killed: bool):
        """The result of the first ACK of ``command`` after index ``n0`` (IN_PROGRESS restarts the wait)."""
        in_progress = self._m.MAV_RESULT_IN_PROGRESS
        deadline = time.monotonic() + self.cfg.ack_timeout_s
        with self._cv:
            while True:
                if abort_if_killed and self.killed:
                    return "killed"
                acks = self._acks[command]
                for _t, result in acks[n0:]:
                    if result != in_progress:
                        self._counters["acks_" + ("accepted" if result == 0 else "other")] += 1
                        return result
                if len(acks) > n0:  # only IN_PROGRESS so far: the autopilot is working on it
                    n0, deadline = len(acks), time.monotonic() + self.cfg.ack_timeout_s
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cv.wait(min(left, 0.02))

    def ping(self) -> float | None:
        """One command round trip [s]: MAV_CMD_REQUEST_MESSAGE for AUTOPILOT_VERSION, harmless in any state; any
        COMMAND_ACK answers it (an autopilot that does not serve the message still acknowledges).  None: no ACK
        within ``ack_timeout_s`` or the link is not open.  For ``vitlctl hw check``; never during a flight."""
        if self._conn is None:
            return None
        m, cfg = self._m, self.cfg
        command = m.MAV_CMD_REQUEST_MESSAGE
        with self._cv:
            n0 = len(self._acks[command])
        with self._tx:
            t0 = time.monotonic()
            self._conn.mav.command_long_send(cfg.target_system, cfg.target_component, command, 0,
                                             m.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        self._count("commands_sent")
        deadline = t0 + cfg.ack_timeout_s
        with self._cv:
            while len(self._acks[command]) <= n0:
                left = deadline - time.monotonic()
                if left <= 0:
                    self._counters["ack_timeouts"] += 1
                    return None
                self._cv.wait(min(left, 0.02))
            return self._acks[command][n0][0] - t0

    def _submit(self, fn) -> Future:
        if self._conn is None or self._worker is None:
            return finished(Outcome(fn.__name__.strip("_"), "refused", "mavlink: the link is not open (start())"))
        return self._worker.submit(fn)

    def autopilot_mode(self) -> str:
        with self._cv:
            return px4_mode_name(self._hb_base_mode, self._hb_custom_mode)

    def set_offboard(self) -> Future:
        """Ask for PX4's OFFBOARD mode (``MAV_CMD_DO_SET_MODE`` 1, 6, 0), without the arm gate's checks."""
        return self._submit(self._offboard)

    def _offboard(self) -> Outcome:
        return self._command("offboard", self._m.MAV_CMD_DO_SET_MODE,
                             (self._m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_MODE_OFFBOARD, 0, 0, 0, 0, 0), True)

    def _arm(self) -> Future:
        if self._conn is None:
            return finished(self._refused("not_connected", "arm refused: the MAVLink link is not open"))
        return self._worker.submit(self._arm_sequence)

    def _arm_sequence(self) -> Outcome:
        refusal = self.arm_refusal()  # again: the check may have changed while this waited for the worker
        if refusal is not None:
            return self._refused(*refusal)
        problem = self.stream_problem()
        if problem is not None:
            return self._refused("stream", f"arm refused: {problem}")
        offboard = None
        if self.autopilot_mode() != "OFFBOARD":
            offboard = self._offboard()
            if not offboard.ok:
                return Outcome("arm", offboard.result, f"arm: switching to OFFBOARD failed: {offboard.detail}",
                               offboard.tries)
        out = self._command("arm", self._m.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0), True)
        if out.ok and not self.killed:
            self._armed_ok.set()
        if offboard is None:
            return out
        return Outcome("arm", out.result, f"{offboard.detail}; {out.detail}", out.tries + offboard.tries)

    def disarm(self) -> Future:
        return self._submit(self._disarm)

    def _disarm(self) -> Outcome:
        out = self._command("disarm", self._m.MAV_CMD_COMPONENT_ARM_DISARM, (0, 0, 0, 0, 0, 0, 0), False)
        if out.ok:
            self._armed_ok.clear()
        return out

    # -- kill ------------------------------------------------------------------------------------------------
    def _kill(self) -> None:
        self._armed_ok.clear()
        if self._conn is None:
            self._count("kills_unsent")
            return
        self._count("kills")
        self._start_kill()

    def _start_kill(self) -> None:
        with self._cv:
            self._kill_from = len(self._acks[self._m.MAV_CMD_COMPONENT_ARM_DISARM])
            self._kill_acked.clear()
            self._kill_acked_t = float("inf")
            self._kill_active = True
            self._kill_next = time.monotonic() + self.cfg.kill_resend_s
            self._cv.notify_all()
        self._send_kill()  # the first one from the caller's thread: out even if no thread can start
        with self._kill_lock:
            if self._kill_thread is None or not self._kill_thread.is_alive():
                self._kill_thread = threading.Thread(target=self._kill_loop, name="mavlink-kill", daemon=True)
                self._kill_thread.start()

    def _send_kill(self) -> None:
        try:
            msg = self._conn.mav.command_long_encode(self.cfg.target_system, self.cfg.target_component,
                                                     self._m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, FORCE_DISARM_MAGIC,
                                                     0, 0, 0, 0, 0)
            self._transmit(msg, urgent=True)
            self._count("kill_sends")
        except Exception:  # noqa: BLE001 - counted; the kill loop sends again
            self._count("tx_errors")

    def _kill_loop(self) -> None:
        """Resends the active kill until an ACCEPTED ACK of ARM_DISARM arrives after it; idles in between kills
        (one thread for the link's life: a new kill never waits for an old one's thread to end)."""
        cmd, accepted = self._m.MAV_CMD_COMPONENT_ARM_DISARM, self._m.MAV_RESULT_ACCEPTED
        while not self._stop.is_set():
            with self._cv:
                if not self._kill_active:
                    self._cv.wait(0.05)
                    continue
                if any(r == accepted for _t, r in self._acks[cmd][self._kill_from:]):
                    self._kill_active = False
                    self._kill_acked_t = time.monotonic()
                    self._kill_acked.set()
                    self._counters["kills_acked"] += 1
                    continue
                wait = self._kill_next - time.monotonic()
                if wait > 0:
                    self._cv.wait(min(wait, 0.02))
                    continue
                self._kill_next = time.monotonic() + self.cfg.kill_resend_s
            self._send_kill()

    def wait_kill_acked(self, timeout_s: float) -> bool:
        """Whether the autopilot acknowledged the latest kill within ``timeout_s``."""
        return self._kill_acked.wait(timeout_s)

    # -- status ----------------------------------------------------------------------------------------------
    def status(self) -> MotorOutputStatus:
        with self._cv:
            counters = dict(self._counters)
            hb_t, base, custom = self._hb_t, self._hb_base_mode, self._hb_custom_mode
        with self._refusal_lock:
            counters.update({"arm_refused_" + key: n for key, n in self.refusals.items()})
        return MotorOutputStatus(
            connected=self._conn is not None and hb_t > float("-inf"),
            armed=bool(base & 128),  # MAV_MODE_FLAG_SAFETY_ARMED
            mode=px4_mode_name(base, custom),
            killed=self.killed,
            kill_acked=self._kill_acked.is_set(),
            link_age_s=time.monotonic() - hb_t,
            counters=counters,
        )


def mavlink_motor_output(cfg: MavlinkOutputConfig, vehicle=None, **_context) -> MotorOutputNode:
    """The graph node (``built_from: nodes.<key>``): a ``MotorOutputNode`` over a ``MavlinkOutput``.

    Arming stays refused until a preflight check is wired (``node.output.set_preflight(check)``).
    """
    from vitlctl.config import ConfigError

    if vehicle is None and not (cfg.max_thrust_n > 0 and cfg.max_rotor_speed_rad_s > 0):
        raise ConfigError("mavlink output: max_thrust_n and max_rotor_speed_rad_s need a vehicle when 0")
    max_thrust = cfg.max_thrust_n or 4.0 * vehicle.kf * vehicle.w_max**2
    max_w = cfg.max_rotor_speed_rad_s or vehicle.w_max
    return MotorOutputNode(MavlinkOutput(cfg, max_thrust, max_w))

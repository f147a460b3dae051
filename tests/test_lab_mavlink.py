"""Motor output over MAVLink (``vitlctl_lab.mavlink_out``) against the loopback autopilot emulator.

Frames and scaling by known answers and invariants; then loopback sessions on 127.0.0.1 (the emulator binds
a free port itself): heartbeats, the setpoint stream, offboard and arming behind the preflight gate, ACK loss
and retries, the kill, and the graph node.
"""

from __future__ import annotations

import math
import socket
import sys
import threading
import time
from concurrent.futures import Future
from pathlib import Path

import numpy as np
import pytest

try:
    import vitlctl_lab  # noqa: F401  (installed with the project once pyproject lists vitlctl_lab*)
except ImportError:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "plugins"))

from vitlctl.config.vehicle import VehicleConfig  # noqa: E402
from vitlctl.core import so3  # noqa: E402
from vitlctl.messages import Command  # noqa: E402
from vitlctl.vehicle import Quadrotor  # noqa: E402
from vitlctl_lab.autopilot_emulator import AutopilotEmulator  # noqa: E402
from vitlctl_lab.mavlink_out import (  # noqa: E402
    FLU_FRD, MavlinkOutput, MavlinkOutputConfig, attitude_ned_frd, attitude_quaternion, mavlink_motor_output,
    mavutil_v2, normalised_rotor_speeds, normalised_thrust,
)
from vitlctl_lab.motor_output import (  # noqa: E402
    MotorOutput, MotorOutputError, MotorOutputNode, MotorOutputStatus, Outcome, finished,
)

ARM_DISARM, DO_SET_MODE = 400, 176  # MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE
MAX_THRUST = 4 * 1.48e-5 * 920.0**2  # fdcl_quad: 50.10688 N
FAST = dict(ack_timeout_s=0.1, offboard_stream_min_s=0.3, heartbeat_timeout_s=2.0)


def deg(x):
    return math.radians(x)


def cmd(t, thrust=19.13, r=None, w=None, armed=True) -> Command:
    return Command(t, thrust, np.zeros(3), np.full(4, 570.0) if w is None else np.asarray(w, float),
                   np.eye(3) if r is None else r, armed)


class Streamer:
    """Sends a command every ``period_s`` from a thread, as the controller would; keeps what it sent."""

    def __init__(self, out: MotorOutput, period_s: float = 0.01, make=None):
        self.out, self.period_s = out, period_s
        self.make = make or (lambda k, t: cmd(t))
        self.sent: list[Command] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        t0 = time.monotonic()
        k = 0
        while not self._stop.is_set():
            c = self.make(k, k * self.period_s)
            self.out.send(c, c.t)
            self.sent.append(c)
            k += 1
            self._stop.wait(max(0.0, t0 + k * self.period_s - time.monotonic()))

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


def wait_for(pred, timeout_s: float) -> float:
    """Seconds until ``pred()`` held (polled every ms); ``inf`` if it did not within ``timeout_s``."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if pred():
            return time.monotonic() - t0
        time.sleep(0.001)
    return float("inf")


@pytest.fixture
def session():
    """``make(preflight, **cfg) -> (emulator, output)``, both started; closed after the test."""
    opened = []

    def make(preflight=lambda: True, **overrides):
        emu = AutopilotEmulator(stream_min_s=0.3).start()
        opened.append(emu)
        cfg = MavlinkOutputConfig(connection=emu.address, **{**FAST, **overrides})
        out = MavlinkOutput(cfg, MAX_THRUST, 920.0, preflight_ok=preflight)
        out.start()
        opened.append(out)
        return emu, out

    yield make
    for obj in reversed(opened):
        if isinstance(obj, MavlinkOutput):
            obj.close()
        else:
            obj.stop()


# -- frames and scaling --------------------------------------------------------------------------------------------
def test_attitude_known_answers():
    # identity in FLU/ship frame is identity in FRD/NED
    np.testing.assert_allclose(attitude_quaternion(np.eye(3)), [1.0, 0.0, 0.0, 0.0], atol=1e-15)
    # 30 deg yaw to the left (about +z up) is yaw -30 deg in NED: q = (cos 15, 0, 0, -sin 15)
    q = attitude_quaternion(so3.from_rpy(0.0, 0.0, deg(30)))
    np.testing.assert_allclose(q, [math.cos(deg(15)), 0.0, 0.0, -math.sin(deg(15))], atol=1e-12)
    np.testing.assert_allclose(so3.to_rpy(attitude_ned_frd(so3.from_rpy(0.0, 0.0, deg(30)))), [0, 0, deg(-30)],
                               atol=1e-12)
    # roll keeps its sign; pitch changes it (+10 deg about y-left is nose down: -10 deg pitch in FRD)
    np.testing.assert_allclose(so3.to_rpy(attitude_ned_frd(so3.from_rpy(deg(20), 0.0, 0.0))), [deg(20), 0, 0],
                               atol=1e-12)
    np.testing.assert_allclose(so3.to_rpy(attitude_ned_frd(so3.from_rpy(0.0, deg(10), 0.0))), [0, deg(-10), 0],
                               atol=1e-12)
    # the ship turned 90 deg left in the autopilot's local frame: level in S is heading -90 deg in NED
    np.testing.assert_allclose(so3.to_rpy(attitude_ned_frd(np.eye(3), deg(90))), [0, 0, deg(-90)], atol=1e-12)


def test_attitude_conversion_keeps_the_physical_axes():
    rng = np.random.default_rng(18)
    e1, e3 = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    for _ in range(200):
        r_sb = so3.exp(rng.normal(size=3))
        yaw = rng.uniform(-np.pi, np.pi)
        r_nf = attitude_ned_frd(r_sb, yaw)
        r_ls = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        # the nose (x_B = x_F) and the thrust axis (+z_B = -z_F) point the same way, written in NED
        np.testing.assert_allclose(r_nf @ e1, FLU_FRD @ r_ls @ r_sb @ e1, atol=1e-12)
        np.testing.assert_allclose(r_nf @ -e3, FLU_FRD @ r_ls @ r_sb @ e3, atol=1e-12)
        np.testing.assert_allclose(r_nf.T @ r_nf, np.eye(3), atol=1e-12)
        assert np.linalg.det(r_nf) == pytest.approx(1.0, abs=1e-12)
        q = attitude_quaternion(r_sb, yaw)
        assert q[0] >= 0.0 and np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(so3.from_quat(q), r_nf, atol=1e-12)


def test_thrust_and_rotor_normalisation():
    veh = Quadrotor(VehicleConfig())  # the fdcl_quad figures: k_f 1.48e-5, w_max 920 rad/s
    node = mavlink_motor_output(MavlinkOutputConfig(), vehicle=veh)
    assert node.output.max_thrust_n == pytest.approx(50.10688, rel=1e-12)
    assert node.output.max_rotor_speed == 920.0
    assert normalised_thrust(1.95 * 9.81, MAX_THRUST) == pytest.approx(19.1295 / 50.10688, rel=1e-12)  # 0.3818
    assert normalised_thrust(25.05344, MAX_THRUST) == pytest.approx(0.5, rel=1e-12)
    assert normalised_thrust(60.0, MAX_THRUST) == 1.0 and normalised_thrust(-3.0, MAX_THRUST) == 0.0
    assert normalised_thrust(19.1295, 40.0) == pytest.approx(0.4782375, rel=1e-12)  # a configured max_thrust_n
    configured = mavlink_motor_output(MavlinkOutputConfig(max_thrust_n=40.0, max_rotor_speed_rad_s=1000.0), vehicle=veh)
    assert (configured.output.max_thrust_n, configured.output.max_rotor_speed) == (40.0, 1000.0)
    # rotors (front, left, back, right) = (460, 920, 0, 1000) rad/s -> PX4 outputs (right, left, front, back)
    np.testing.assert_allclose(normalised_rotor_speeds([460.0, 920.0, 0.0, 1000.0], 920.0, [3, 1, 0, 2]),
                               [1.0, 1.0, 0.5, 0.0], atol=1e-15)


def test_config_checks_are_one_line_each():
    errs = MavlinkOutputConfig(motor_order=[0, 0, 1, 2], connection="bogus").check()
    assert errs == ["motor_order: must name each rotor 0..3 once, got [0, 0, 1, 2]",
                    "connection: 'bogus' is no udpout:/udpin:/tcp:/tcpin: address or serial device"]
    assert MavlinkOutputConfig().check() == []


# -- the interface's safety rules, for any driver -----------------------------------------------------------------
class RecordingBoard(MotorOutput):
    """A lab's own ESC board as far as the interface goes: it answers at once and records what it was asked."""

    def __init__(self, preflight_ok=None):
        super().__init__(preflight_ok)
        self.calls: list[str] = []

    def send(self, command, t):
        self.calls.append("send")

    def _arm(self) -> Future:
        self.calls.append("arm")
        return finished(Outcome("arm", "accepted", "arm: accepted", 1))

    def disarm(self) -> Future:
        self.calls.append("disarm")
        return finished(Outcome("disarm", "accepted", "disarm: accepted", 1))

    def _kill(self):
        self.calls.append("kill")

    def status(self):
        return MotorOutputStatus(True, "arm" in self.calls, "", self.killed, self.killed, 0.0, dict(self.refusals))


def test_arming_gate_and_kill_latch_hold_for_any_driver():
    board = RecordingBoard()
    assert board.arm().result().detail == "arm refused: preflight: no preflight check is wired to the motor output"
    board.set_preflight(lambda: (False, "vicon: no pose for 2.0 s"))
    assert board.arm().result().detail == "arm refused: preflight: vicon: no pose for 2.0 s"

    def broken():
        raise RuntimeError("imu port closed")

    board.set_preflight(broken)
    assert board.arm().result().detail == "arm refused: preflight: the preflight check raised RuntimeError: " \
                                          "imu port closed"
    assert board.calls == [] and board.refusals == {"preflight": 3}
    board.set_preflight(lambda: True)
    board.kill()
    out = board.arm().result()
    assert (out.result, out.detail) == ("refused", "arm refused: the motors were killed (clear_kill() before "
                                                   "arming again)")
    board.clear_kill()
    assert board.arm().result().ok
    assert board.calls == ["kill", "arm"] and board.refusals == {"preflight": 3, "killed": 1}


# -- loopback sessions -------------------------------------------------------------------------------------------
def test_no_autopilot_heartbeat_is_a_one_line_error():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:  # a port that takes packets, never answers
        silent.bind(("127.0.0.1", 0))
        port = silent.getsockname()[1]
        out = MavlinkOutput(MavlinkOutputConfig(connection=f"udpout:127.0.0.1:{port}", heartbeat_timeout_s=0.3),
                            MAX_THRUST, 920.0, preflight_ok=lambda: True)
        attitude_quaternion(np.eye(3)), mavutil_v2()  # what start() loads first: not part of the wait timed here
        t0 = time.monotonic()
        with pytest.raises(MotorOutputError) as err:
            out.start()
        waited = time.monotonic() - t0
    assert str(err.value) == f"mavlink: no heartbeat from autopilot 1/1 on udpout:127.0.0.1:{port} within 0.3 s"
    assert 0.3 <= waited < 1.0
    assert out.arm().result().detail == "arm refused: the MAVLink link is not open"


def test_heartbeats_both_ways(session):
    emu, out = session()
    time.sleep(0.8)
    beats = emu.peer_heartbeats()
    assert 2 <= len(beats) <= 3  # ours: 2 Hz from t = 0
    assert {kind for _t, kind in beats} == {18}  # MAV_TYPE_ONBOARD_CONTROLLER
    np.testing.assert_allclose(np.diff([t for t, _k in beats]), 0.5, atol=0.1)
    st = out.status()
    assert st.connected and not st.armed and st.mode == "POSCTL" and st.link_age_s < 0.3
    assert 6 <= st.counters["heartbeats_received"] <= 11  # the emulator's 10 Hz over ~0.8 s


def test_setpoints_stream_at_the_command_rate_with_converted_values(session):
    emu, out = session()
    stop_arming = threading.Event()

    def make(k, t):  # yaw ramp and roll, thrust ramp; armed until told
        return cmd(t, thrust=10.0 + 0.4 * k, r=so3.from_rpy(deg(5), 0.0, deg(2 * k)), armed=not stop_arming.is_set())

    with Streamer(out, 0.01, make) as s:
        time.sleep(0.35)  # the stream the autopilot wants before OFFBOARD (0.3 s here)
        assert out.arm().result(3.0).ok
        t_armed = time.monotonic()
        time.sleep(0.3)
        stop_arming.set()
        time.sleep(0.1)
    wait_for(lambda: len(emu.attitude_setpoints()) >= len(s.sent), 0.2)
    got = emu.attitude_setpoints()
    assert 65 <= len(s.sent) <= 100  # 100 Hz for 0.75 s and the arm's round trips, on a shared CPU
    assert len(got) == len(s.sent) == out.status().counters["setpoints_sent"]
    rate = (len(got) - 1) / (got[-1].t_rx - got[0].t_rx)
    assert 80.0 < rate < 120.0
    t_arm_rx = emu.commands(ARM_DISARM)[0].t_rx
    sent = {int(round(c.t * 1e3)): c for c in s.sent}
    live = 0
    for sp in got:
        c = sent[sp.time_boot_ms]
        np.testing.assert_allclose(sp.q, attitude_quaternion(c.R_c), atol=1e-6)  # float32 on the wire
        assert sp.type_mask == 7
        if sp.t_rx < t_arm_rx or not c.armed:  # thrust 0 until the autopilot accepted our arm, and once not armed
            assert sp.thrust == 0.0
        elif sp.t_rx > t_armed + 0.02:  # sent after the accepted arm (20 ms for the loopback on a loaded CPU)
            assert sp.thrust == pytest.approx(normalised_thrust(c.thrust, MAX_THRUST), abs=1e-6)
            live += 1
    assert live >= 20 and got[-1].thrust == 0.0
    # thrust 10 + 0.4 k N reaches 50.1 N at k = 100: none clipped here
    assert out.status().counters.get("thrust_clipped", 0) == 0


def test_offboard_and_arm_only_after_preflight(session):
    ready = {"ok": False, "why": "vicon: 3 markers of 5 visible"}
    emu, out = session(preflight=lambda: (ready["ok"], ready["why"]))
    # the emulator itself refuses offboard without a stream (TEMPORARILY_REJECTED: final, not retried)
    off = out.set_offboard().result(2.0)
    assert (off.result, off.tries) == ("denied", 1)
    assert off.detail == "offboard: the autopilot answered MAV_RESULT_TEMPORARILY_REJECTED to MAV_CMD_DO_SET_MODE"
    with Streamer(out):
        time.sleep(0.05)
        early = out.arm().result(2.0)  # preflight fails: refused before anything goes out
        assert (early.result, early.detail) == ("refused", "arm refused: preflight: vicon: 3 markers of 5 visible")
        ready["ok"] = True
        young = out.arm().result(2.0)  # passes now, but the stream is younger than PX4 wants
        assert young.result == "refused" and young.detail.startswith("arm refused: setpoints have streamed for 0.")
        assert young.detail.endswith("s; PX4 takes offboard after 0.3 s")
        assert not emu.armed and len(emu.commands(ARM_DISARM)) == 0 and len(emu.commands(DO_SET_MODE)) == 1
        time.sleep(0.3)
        done = out.arm().result(2.0)
        assert done.ok and done.tries == 2
        assert done.detail == "offboard: accepted after 1 try; arm: accepted after 1 try"
        assert emu.armed and emu.mode == "OFFBOARD"
        assert [c.params[:3] for c in emu.commands(DO_SET_MODE)][-1] == (1.0, 6.0, 0.0)
        assert [c.params[:2] for c in emu.commands(ARM_DISARM)] == [(1.0, 0.0)]
        assert wait_for(lambda: out.status().armed and out.status().mode == "OFFBOARD", 0.5) < 0.5
    assert out.refusals == {"preflight": 1, "stream": 1}
    # the stream stopped: the emulator leaves offboard for hold within its 0.5 s timeout, as PX4 would
    assert wait_for(lambda: emu.mode == "AUTO.LOITER", 1.0) < 1.0 and emu.offboard_losses == 1


def test_arming_refused_by_preflight_leaves_the_autopilot_disarmed(session):
    emu, out = session(preflight=lambda: False)
    with Streamer(out):
        time.sleep(0.35)
        refused = [out.arm().result(2.0) for _ in range(3)]
        time.sleep(0.1)
    assert {(o.result, o.detail) for o in refused} == {("refused", "arm refused: preflight: the preflight check "
                                                                   "has not passed")}
    assert "\n" not in refused[0].detail
    assert not emu.armed and emu.mode == "POSCTL" and emu.commands() == []
    assert out.status().counters["arm_refused_preflight"] == 3 and "commands_sent" not in out.status().counters


def test_dropped_acks_are_retried_then_counted(session):
    emu, out = session()
    with Streamer(out):
        time.sleep(0.35)
        emu.drop_acks(2)  # the first two ACKs (both DO_SET_MODE) are lost
        done = out.arm().result(3.0)
        assert done.ok and done.tries == 4  # offboard 3 tries, arm 1
        assert done.detail == "offboard: accepted after 3 tries; arm: accepted after 1 try"
        modes = emu.commands(DO_SET_MODE)
        assert [c.confirmation for c in modes] == [0, 1, 2] and [c.acked for c in modes] == [False, False, True]
        c = out.status().counters
        assert (c["commands_sent"], c["ack_timeouts"], c["retries"], c["acks_accepted"]) == (4, 2, 2, 2)
        assert emu.acks_dropped == 2 and emu.armed
        emu.drop_acks(None)  # every ACK lost: the disarm goes out 1 + 3 times, then gives up
        t0 = time.monotonic()
        lost = out.disarm().result(3.0)
        took = time.monotonic() - t0
    assert (lost.result, lost.tries) == ("no_ack", 4)
    assert lost.detail == "disarm: no COMMAND_ACK for MAV_CMD_COMPONENT_ARM_DISARM after 4 tries (0.1 s each)"
    assert 0.4 <= took < 0.8
    c = out.status().counters
    assert (c["commands_sent"], c["ack_timeouts"], c["commands_unacked"]) == (8, 6, 1)
    assert len(emu.commands(ARM_DISARM)) == 5 and not emu.armed  # the autopilot did disarm; only its ACKs were lost


def test_kill_disarms_within_0_2_s_while_acks_are_dropped_and_the_worker_is_busy(session):
    emu, out = session(ack_timeout_s=0.15)
    with Streamer(out):
        time.sleep(0.35)
        assert out.arm().result(3.0).ok and emu.armed
        time.sleep(0.05)
        assert emu.attitude_setpoints()[-1].thrust == pytest.approx(19.13 / MAX_THRUST, abs=1e-6)  # 0.3818
        emu.landed = False  # in the air: an ordinary disarm is denied
        emu.drop_acks(None)  # and every ACK is lost
        busy = out.disarm()  # the command worker retries it for 4 x 0.15 s
        queued = out.set_offboard()  # waits behind it
        time.sleep(0.05)
        t_kill = time.monotonic()
        out.kill()
        assert wait_for(lambda: not emu.armed, 0.2) < 0.2
        assert emu.t_disarmed - t_kill < 0.2 and emu.force_disarms >= 1
        kills = [c for c in emu.commands(ARM_DISARM) if c.params[1] == 21196.0]
        assert kills and all(c.params[0] == 0.0 for c in kills)
        time.sleep(0.3)  # unacknowledged: sent again every 0.05 s
        st = out.status()
        assert st.killed and not st.kill_acked and st.counters["kill_sends"] >= 5
        assert emu.attitude_setpoints()[-1].thrust == 0.0  # killed: the stream goes on at zero thrust
        assert busy.result(1.0).result == "no_ack"  # the kill never waited for it
        abandoned = queued.result(1.0)
        assert (abandoned.result, abandoned.detail) == ("refused", "offboard: abandoned, the motors were killed")
        assert all(c.t_rx < t_kill for c in emu.commands(DO_SET_MODE)) and not emu.armed
        emu.drop_acks(0)
        assert out.wait_kill_acked(0.5)
        sends = out.status().counters["kill_sends"]
        time.sleep(0.15)
        assert out.status().counters["kill_sends"] == sends  # acknowledged: no more
        assert out.arm().result(1.0).detail == "arm refused: the motors were killed (clear_kill() before arming again)"
        # armed behind its back (the safety pilot's radio) after the acknowledged kill: killed again
        emu.arm_by_radio()
        assert wait_for(lambda: not emu.armed, 0.5) < 0.5 and out.status().counters["rekills"] >= 1
        assert out.wait_kill_acked(0.5)
        out.clear_kill()
        assert out.arm().result(3.0).ok and emu.armed


def test_an_autopilot_that_disarms_by_itself_gets_no_thrust_until_our_next_arm(session):
    emu, out = session()
    with Streamer(out):
        time.sleep(0.35)
        assert out.arm().result(3.0).ok and emu.armed
        assert wait_for(lambda: emu.attitude_setpoints()[-1].thrust > 0.3, 0.3) < 0.3  # 19.13 N: 0.3818
        assert wait_for(lambda: out.status().armed, 0.5) < 0.5  # its heartbeat says armed (10 Hz here, PX4: 1 Hz)
        emu.disarm_by_itself()  # its own failsafe (or the RC switch); then the safety pilot re-arms by radio
        assert wait_for(lambda: out.status().counters.get("disarmed_by_autopilot", 0) == 1, 0.5) < 0.5
        emu.arm_by_radio()
        time.sleep(0.3)
        assert emu.armed and emu.attitude_setpoints()[-1].thrust == 0.0  # armed, but not by us: no thrust
        assert out.arm().result(3.0).ok
        assert wait_for(lambda: emu.attitude_setpoints()[-1].thrust > 0.3, 0.3) < 0.3


class ListBus:
    def __init__(self):
        self.events = []

    def publish(self, topic, msg, delay_s=0.0):
        self.events.append(msg)


def test_node_arms_and_disarms_with_command_armed(session):
    emu, out = session()
    node = MotorOutputNode(out)
    bus = ListBus()
    armed_seen = []
    t0 = time.monotonic()
    for k in range(100):  # 100 Hz: 0.4 s disarmed, 0.4 s armed, 0.2 s disarmed
        t = k * 0.01
        node.on_message("command", cmd(t, armed=40 <= k < 80), t)
        node.tick(t, bus)
        armed_seen.append(emu.armed)
        time.sleep(max(0.0, t0 + t + 0.01 - time.monotonic()))
    wait_for(lambda: node.tick(1.0, bus) or len(bus.events) >= 2, 1.0)  # the disarm's outcome, ticked out
    assert [(e.kind, e.detail) for e in bus.events] == [
        ("motor_arm_accepted", "offboard: accepted after 1 try; arm: accepted after 1 try"),
        ("motor_disarm_accepted", "disarm: accepted after 1 try")]
    assert any(armed_seen[40:80]) and not any(armed_seen[:40]) and not emu.armed
    s = node.summary()
    assert (s.commands, s.arm_requests, s.disarm_requests) == (100, 1, 1)
    assert s.outcomes == {"arm_accepted": 1, "disarm_accepted": 1} and s.details == []
    assert s.driver["setpoints_sent"] == 100 and s.as_dict()["driver"]["killed"] is False
    # preflight failing: the rising edge is refused, published and counted; the autopilot never armed
    out.set_preflight(lambda: (False, "battery 13.9 V < 14.4 V"))
    node.on_message("command", cmd(1.01, armed=True), 1.01)
    node.tick(1.01, bus)
    assert (bus.events[-1].kind, bus.events[-1].detail) == ("motor_arm_refused",
                                                             "arm refused: preflight: battery 13.9 V < 14.4 V")
    assert node.summary().outcomes["arm_refused"] == 1 and not emu.armed


def test_actuator_setpoints_carry_normalised_rotor_speeds_in_px4_order(session):
    emu, out = session(setpoint="actuators")
    w = [460.0, 920.0, 0.0, 1000.0]  # front, left, back, right
    with Streamer(out, 0.01, lambda k, t: cmd(t, w=w)):  # the stream before OFFBOARD: motors at 0, not yet armed
        time.sleep(0.35)
        assert out.arm().result(3.0).ok
    before = emu.actuator_setpoints()
    assert len(before) > 30 and not before[0].controls.any()
    for k in range(5):
        out.send(cmd(1.0 + k * 0.01, w=w, armed=k < 4), 1.0 + k * 0.01)
    assert wait_for(lambda: len(emu.actuator_setpoints()) == len(before) + 5, 0.5) < 0.5
    got = emu.actuator_setpoints()[len(before):]
    assert [sp.time_usec for sp in got] == [1000000, 1010000, 1020000, 1030000, 1040000] and {sp.group for sp in got} == {0}
    for sp in got[:4]:
        np.testing.assert_allclose(sp.controls, [1.0, 1.0, 0.5, 0.0, 0, 0, 0, 0], atol=1e-7)
    np.testing.assert_allclose(got[4].controls, np.zeros(8))  # not armed: motors at 0

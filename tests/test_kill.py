"""The operator's kill: the motors cut at once and for good, from the GUI (both runtimes) and from any console
(``vitlctl kill``, straight to the flight's processes)."""

from __future__ import annotations

import threading
import time

import numpy as np
from conftest import RecordingBus, free_base_port

from vitlctl.config import compose, validate
from vitlctl.messages import Desired, Estimate

HOVER = ["perception=oracle", "+mission=hover", "mission.hover_s=30", "mission.idle_s=2", "mission.climb_speed_mps=0.6"]


def test_a_killed_controller_stops_the_rotors_and_nothing_rearms_it():
    from vitlctl.pipeline import build_flight

    flight = build_flight(validate(compose(["+mission=hover"])))
    ctl = next(n for n in flight.nodes if n.name == "controller")
    z = np.zeros(3)
    ctl.on_message("estimate", Estimate(1.0, np.array([0.0, 0.0, 1.0]), z, np.eye(3), z, z, np.ones(15)), 1.0)
    ctl.on_message("desired", Desired(1.0, np.array([0.0, 0.0, 1.0]), z, z, z, z, np.array([1.0, 0.0, 0.0]), "hover"),
                   1.0)
    bus = RecordingBus()
    ctl.tick(1.0, bus)
    assert bus.sent[-1][1].armed and bus.sent[-1][1].rotor_speed_cmd.min() > 100.0  # hovering
    ctl.kill(1.005, "test")
    for k in range(5):  # the same hover asked for: the rotors stay stopped
        ctl.tick(1.01 + 0.01 * k, bus)
        cmd = bus.sent[-1][1]
        assert not cmd.armed and not cmd.rotor_speed_cmd.any() and cmd.thrust == 0.0
    assert ctl.killed_at == 1.005


def test_the_guis_kill_in_simulated_time_cuts_the_motors_and_ends_the_flight(tmp_path):
    from vitlctl.pipeline import KILL_LOG_S, FlightControl, run_flight
    from vitlctl.records import read_topics

    control = FlightControl()

    def operator(topic, msg, t):
        if topic == "truth" and msg.t >= 8.0 and not control.kill_requested:
            control.kill()

    m = run_flight(compose(HOVER), tmp_path, extra_taps=(operator,), control=control).metrics
    assert m["stop_reason"] == "killed" and 8.0 <= control.killed_at < 8.01
    log = read_topics(tmp_path / "flight.mcap", ["command", "truth"])
    t, armed, w = log["command"]["t"], log["command"]["armed"], np.asarray(log["command"]["rotor_speed_cmd"])
    assert armed[t < control.killed_at][-1] and not armed[t > control.killed_at].any()
    assert not w[t > control.killed_at].any() and t[-1] >= control.killed_at + KILL_LOG_S - 0.01
    assert not log["truth"]["on_ground"][-1]  # cut in the air, where it was


def test_vitlctl_kill_reaches_a_realtime_flight_whatever_its_supervisor_does(tmp_path, monkeypatch, cli):
    """The console's kill goes to the flight's processes on its own endpoint (not through the supervisor): the
    flight computer cuts the motors within a tick and the flight ends as killed."""
    from test_realtime import vitlctl_children

    from vitlctl.pipeline import run_flight_realtime
    from vitlctl.records import read_topics

    monkeypatch.setenv("VITLCTL_TEST_MARK", "realtime")
    base = free_base_port() + 2  # the kill endpoint is base_port - 2: inside the free range
    typed = validate(compose([*HOVER, "runtime=realtime", "runtime.show_status=false", "perception.inference_s=0.2",
                              f"runtime.base_port={base}", "run.preflight=true"]))
    in_air = threading.Event()

    def watch(topic, msg, t):
        if topic == "truth" and msg.x[2] > 0.6:
            in_air.set()

    out = {}

    def operator():  # another terminal: `vitlctl kill` with the flight's port
        if in_air.wait(90):
            out["t_kill"] = time.monotonic()
            out["kill"] = cli("kill", "runtime=realtime", f"runtime.base_port={base}", "--for", "1")

    console = threading.Thread(target=operator)
    console.start()
    try:
        m = run_flight_realtime(typed, tmp_path, taps=(watch,)).metrics
    finally:
        in_air.set()
        console.join(60)
    r = out["kill"]
    assert r.returncode == 0 and "kill sent" in r.stdout and f":{base - 2}" in r.stdout, r.stdout + r.stderr
    t_kill = out["t_kill"]
    assert m["stop_reason"] == "killed", m["stop_reason"]
    assert [(d["device"], d["ok"]) for d in m["preflight"]] == [("imu", True), ("mocap", True), ("camera", True)]
    log = read_topics(tmp_path / "flight.mcap", ["command", "events"])
    ev = [(t, k, d) for t, k, d in zip(log["events"]["t"], log["events"]["kind"], log["events"]["detail"]) if k == "killed"]
    assert len(ev) == 1 and ev[0][2] == "motors cut (console): controller", ev
    t_cut = ev[0][0]
    c_t, armed = log["command"]["t"], log["command"]["armed"]
    assert armed[c_t < t_cut - 0.05].any() and not armed[c_t > t_cut + 0.01].any()  # cut within two ticks
    assert not np.asarray(log["command"]["rotor_speed_cmd"])[c_t > t_cut + 0.01].any()
    assert m["duration_s"] - t_cut < 1.5 and time.monotonic() - t_kill < 30  # the flight ended there
    assert vitlctl_children() == []

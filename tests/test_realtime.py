"""Real time: scheduling, transport, link emulation, and a flight of separate processes."""

import json
import math
import re
import subprocess

import numpy as np
import pytest
import zmq

from conftest import free_base_port
from vitlctl import messages
from vitlctl.config import compose, validate
from vitlctl.core.scheduling import GridScheduler
from vitlctl.transport import (
    LinkEmulator,
    LinkModel,
    Publisher,
    Subscriber,
    TransportError,
    decode,
    encode,
    is_loopback,
    secure,
)


# the hover mission, quicker on and off the deck than the default (2 s idle, 0.6 m/s climb: 6 s less a flight); the
# real-time flights here fly the mission's phases on the wall clock, so its length is the suite's time
HOVER = ["+mission=hover", "mission.idle_s=2", "mission.climb_speed_mps=0.6"]


def test_grid_keeps_the_commanded_rate_with_jittery_service():
    """Two hours at 8.5 Hz from 3 instances whose service time wanders 0.27 +- 0.015 s and sags: no drift, few drops."""
    rng = np.random.default_rng(0)
    sched = GridScheduler(8.5, 3)
    results = []
    t = 0.0
    while t < 7200.0:
        t += 0.005
        for j, k, tg in sched.due(t):
            service = 0.27 + 0.015 * rng.standard_normal() + 0.02 * math.sin(t / 600.0)  # slow thermal sag
            done = sched.offer(k, tg + 0.075, service)
            if done is not None:
                results.append((tg, done))
    tg = np.array([r[0] for r in results])
    done = np.array([r[1] for r in results])
    # rate over each 10-minute block stays at the commanded rate less the drops, with no trend
    blocks = [np.sum((tg >= a) & (tg < a + 600)) / 600.0 for a in range(0, 7200, 600)]
    assert all(abs(b - 8.5) < 0.05 for b in blocks), blocks
    assert abs(np.polyfit(np.arange(len(blocks)), blocks, 1)[0]) < 1e-3
    # delay does not grow: last hour vs first hour
    delay = done - tg
    assert abs(delay[tg > 3600].mean() - delay[tg < 3600].mean()) < 0.01
    assert sched.dropped / (sched.taken + sched.dropped) < 0.01


def test_busy_instance_drops_and_counts():
    sched = GridScheduler(10.0, 2)
    frames = sched.due(0.35)  # frames at 0.0 .. 0.3
    assert [(j, k) for j, k, _ in frames] == [(0, 0), (1, 1), (2, 0), (3, 1)]
    assert sched.offer(0, 0.0, 0.25) == pytest.approx(0.25)
    assert sched.offer(1, 0.1, 0.05) == pytest.approx(0.15)
    assert sched.offer(0, 0.2, 0.25) is None  # instance 0 is busy until 0.25
    assert sched.offer(1, 0.3, 0.05) == pytest.approx(0.35)
    assert (sched.taken, sched.dropped, sched.dropped_by_instance) == (3, 1, [1, 0])


def all_messages():
    rng = np.random.default_rng(1)
    r = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    v = lambda: rng.normal(size=3)  # noqa: E731
    return [
        messages.State(0.5, v(), v(), r, v(), rng.normal(size=4), v(), True),
        messages.ImuSample(0.5, v(), v()),
        messages.MocapPose(0.5, v(), r),
        messages.PoseMeasurement(0.1, v(), r, np.eye(6), "oracle", 1),
        messages.Image(0.2, 7, 1, rng.integers(0, 255, size=(48, 64, 3), dtype=np.uint8), v(), r),
        messages.Status(0.5, "fc", {"fixes": 3, "phase": "leg1"}),
        messages.Desired(0.5, v(), v(), v(), v(), v(), v(), "hover"),
        messages.Estimate(0.5, v(), v(), r, v(), v(), rng.normal(size=15)),
        messages.Covariance(0.5, np.eye(15)),
        messages.FixOutcome(0.1, 0.6, "rejected", "gate", float("nan"), 0),
        messages.Command(0.5, 19.0, v(), rng.normal(size=4), r, True),
        messages.Event(0.5, "restart", "instance-1"),
        messages.Failsafe(0.5, "geofence", "land_at", v(), "mocap", "motion capture left the box"),
        messages.Recording(0.5, False, "/r/flight.mcap", 123456, "/r/flight.mcap: writing failed (File too large)"),
    ]


def same(a, b):
    for f in messages.field_names(type(a)):
        x, y = getattr(a, f), getattr(b, f)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and np.array_equal(x, y), f
        elif isinstance(x, float) and math.isnan(x):
            assert math.isnan(y), f
        else:
            assert x == y, f


def test_codec_round_trips_every_message_type():
    msgs = all_messages()
    assert {type(m).__name__ for m in msgs} == set(messages.MESSAGE_TYPES)
    for m in msgs:
        topic, back = decode(encode("x", m))
        assert topic == "x" and type(back) is type(m)
        same(m, back)


@pytest.mark.parametrize(
    "frames,needle",
    [
        ([b"t", b"Nope\0{}"], "unknown message type"),
        ([b"t", b"ImuSample\0{not json"], "malformed message"),
        ([b"t", b"ImuSample\0{\"t\": 1.0}"], "malformed message"),
        ([b"t", b'{"_type": "Image", "shape": [4, 4, 3]}', b"\0" * 10], "image payload has 10 bytes"),
    ],
)
def test_malformed_messages_are_one_line_errors(frames, needle):
    with pytest.raises(TransportError) as info:
        decode(frames)
    assert needle in str(info.value) and "\n" not in str(info.value)


def test_transport_round_trip_over_zeromq(tmp_path):
    ctx = zmq.Context()
    ep = f"ipc://{tmp_path}/rt.sock"
    pub = Publisher(ctx, ep)
    sub = Subscriber(ctx, [ep], [""])
    import time

    time.sleep(0.2)  # PUB/SUB join
    msgs = all_messages()
    for m in msgs:
        pub.send(type(m).__name__, m)
    pub.sock.send_multipart([b"junk", b"\xff\xfe"])
    got = []
    for _ in range(len(msgs) + 1):
        m = sub.recv(timeout_ms=1000)
        if m is not None:
            got.append(m)
    assert [t for t, _ in got] == [type(m).__name__ for m in msgs]
    for (_, b), a in zip(got, msgs):
        same(a, b)
    assert sub.malformed == 1
    ctx.destroy(linger=0)


def test_link_emulator_has_the_configured_statistics():
    model = LinkModel(latency_s=0.075, jitter_s=0.01, loss=0.05)
    link = LinkEmulator(model, np.random.default_rng(2))
    n = 20000
    for i in range(n):
        link.push(i * 0.01, "image.0", i)
    out = []
    t = 0.0
    while link.depth:
        t += 0.001
        out += [(t, m) for _, m in link.due(t)]
    delays = np.array([t - m * 0.01 for t, m in out])
    assert abs(link.lost / n - 0.05) < 0.006
    assert abs(delays.mean() - 0.075) < 0.001 and abs(delays.std() - 0.01) < 0.001
    assert link.sent + link.lost == n


def test_non_loopback_needs_curve_keys():
    assert is_loopback("tcp://127.0.0.1:5600") and is_loopback("ipc:///tmp/x") and not is_loopback("tcp://10.0.0.2:1")
    ctx = zmq.Context()
    s = ctx.socket(zmq.PUB)
    with pytest.raises(TransportError, match="not loopback, so CURVE keys are required"):
        secure(s, "tcp://10.0.0.2:5600", None, server=True)
    s.close()
    ctx.term()


def vitlctl_children(mark: str = "realtime"):
    out = subprocess.run(["pgrep", "-f", "multiprocessing.spawn"], capture_output=True, text=True).stdout.split()
    mine = []
    for pid in out:
        try:
            cmd = open(f"/proc/{pid}/environ", "rb").read()
        except OSError:
            continue
        if f"VITLCTL_TEST_MARK={mark}\0".encode() in cmd + b"\0":
            mine.append(pid)
    return mine


def test_realtime_flight_survives_a_killed_instance_and_recorder_and_leaves_nothing_behind(tmp_path, monkeypatch,
                                                                                             capsys):
    """An estimator instance SIGKILLed at 6 s is restarted; the recorder SIGKILLed at 8 s (``faults=recorder_kill``)
    too, and a new one logs the rest into flight.1.mcap: the flight flies on to its end.  Its output not a terminal
    (pytest captures it), it prints a progress line every ``run.progress_log_s`` and the processes' table once at
    the end."""
    from vitlctl.pipeline import read_segments, run_flight_realtime

    monkeypatch.setenv("VITLCTL_TEST_MARK", "realtime")
    # inference 0.2 s of each instance's 0.4 s slot: frames are not dropped because 6 processes share 2 cores
    # (at the paper's 0.36 s an instance is left 0.04 s of slack, which a loaded machine overruns now and then)
    cfg = compose(["perception=oracle", *HOVER, "mission.hover_s=4", "runtime=realtime", "runtime.show_status=true",
                   "run.progress_log_s=2", "perception.inference_s=0.2", f"runtime.base_port={free_base_port()}",
                   "faults=recorder_kill", "faults.at_s=8"])
    typed = validate(cfg)
    result = run_flight_realtime(typed, tmp_path, kill_instance_at=(1, 6.0))
    m = result.metrics
    out = capsys.readouterr().out
    assert "\x1b" not in out  # no cursor codes in a log
    lines = [re.match(r"^t = (\d+\.\d)/(\d+\.\d) s  (\w+)(?:  fixes (\d+))?(?:  delay p50 (\d+) ms)?(?:  restarts (\d))?$", x)
             for x in out.splitlines() if x.startswith("t = ") and "/" in x.split(" s ")[0]]
    assert all(lines), out
    # one line per 2 s of the supervisor's loop (its flight lasts duration_s plus the start), the first after 2 s
    assert m["duration_s"] / 2 - 2 <= len(lines) <= m["duration_s"] / 2 + 2, (len(lines), m["duration_s"])
    t = [float(x.group(1)) for x in lines]
    assert t == sorted(t) and 1.0 <= t[0] <= 3.5 and t[-1] <= m["duration_s"] + 0.5, out
    fixes = [int(x.group(4)) for x in lines if x.group(4)]
    assert len(fixes) >= len(lines) - 2 and fixes == sorted(fixes) and fixes[-1] > 10
    assert lines[-1].group(6) == "2"  # instance 1, killed at 6 s, and the recorder, at 8 s, restarted once each
    assert out.count("vitlctl realtime  t = ") == 1  # the table, once, at the end
    assert m["stop_reason"] == "mission_complete"
    assert m["restarts"] == {"instance-1": 1, "recorder": 1}
    assert any(e[1] == "restart" for e in m["events"]) and [e[1] for e in m["events"]].count("fault_injected") == 1
    # the new recorder logged the rest: the two segments reach the stop, with what the dead one lost between them
    assert (tmp_path / "flight.1.mcap").is_file() and not m["failsafe"]["fired"]
    truth = read_segments(tmp_path, ["truth"])["truth"]
    assert truth["on_ground"][-1] and truth["t"][-1] >= m["duration_s"] - 0.5
    assert 0.1 < float(np.max(np.diff(truth["t"]))) < 8.0
    tm = m["timing"]
    # 5 Hz commanded from two instances at 2.5 Hz each; one was down for a while (a loaded CI machine gave 3.99 Hz),
    # so the rate lies between the survivor's alone and the grid's
    assert 2.5 < tm["vision_rate_hz"] < 5.2
    assert 0.27 < tm["delay_mean_s"] < 0.8 and tm["delay_p95_s"] < 1.0  # 0.075 s link + 0.2 s inference + render
    # the ground renders each 5 Hz grid slot at most once; slots it was too busy for are counted, not rendered late
    # (the ground, niced, sees the supervisor's stop a little after the plant, whose last sample ends duration_s)
    assert tm["frames_rendered"] + tm["frames_skipped"] == tm["grid_slots"] <= 5.0 * (m["duration_s"] + 1.0)
    assert tm["frames_rendered"] > 0.8 * 5.0 * m["duration_s"] - 10
    assert m["control"]["position"]["mae"] < 0.6  # robustness, not accuracy: the accuracy figures come from fly and bench
    assert json.loads((tmp_path / "metrics.json").read_text())["timing"] == tm
    assert vitlctl_children() == []


def test_realtime_flight_feeds_taps_and_obeys_the_operators_land(tmp_path, monkeypatch):
    """What the GUI needs from a real-time flight: every published message through a tap, and Land."""
    from collections import Counter

    from vitlctl.gui.tap import MessageBuffer
    from vitlctl.pipeline import FlightControl, run_flight_realtime

    monkeypatch.setenv("VITLCTL_TEST_MARK", "realtime")
    # inference 0.2 s: at the paper's 0.36 s the wall-clock chain (render, link, busy instance, a loaded flight
    # computer) hands the filter fixes 0.64-0.72 s old, past tau_max_s: stale, and the failsafe lands
    cfg = compose(["perception=oracle", *HOVER, "mission.hover_s=120", "runtime=realtime",
                   "runtime.show_status=false", "perception.inference_s=0.2", f"runtime.base_port={free_base_port()}"])
    typed = validate(cfg)
    control = FlightControl()
    buffer = MessageBuffer(100000)
    seen: Counter = Counter()
    land_at = 8.0

    def operator(topic, msg, t_arrival):
        seen[topic] += 1
        if topic == "truth" and msg.t >= land_at and seen["land"] == 0:
            seen["land"] += 1
            control.land()

    result = run_flight_realtime(typed, tmp_path, taps=(buffer, operator), control=control)
    m = result.metrics
    assert m["stop_reason"] == "mission_complete"
    # not the 120 s hover: it finished the climb, hovered and came down when asked (the sim lands in the same time)
    assert land_at < m["duration_s"] < land_at + 15.0
    events = [msg for topic, msg, _ in buffer.drain() if topic == "events"]
    assert any(e.kind == "land_requested" for e in events)
    # the tap saw the stream the recorder logged: 200 Hz truth, 5 Hz fixes, rendered frames
    assert seen["truth"] > 0.9 * 200 * m["duration_s"]
    # a fix per rendered frame at most; the grid runs on while the stop reaches every process, as in the test above
    tm = m["timing"]
    assert 0.8 * 5 * m["duration_s"] - 5 < seen["fix"] <= tm["frames_rendered"] <= tm["grid_slots"] <= 5 * (m["duration_s"] + 1)
    assert buffer.latest_image is not None and buffer.latest_image[0].pixels.shape == (480, 640, 3)
    assert vitlctl_children() == []


def test_realtime_flight_abort_stops_it_as_aborted(tmp_path, monkeypatch):
    from vitlctl.pipeline import FlightControl, run_flight_realtime

    monkeypatch.setenv("VITLCTL_TEST_MARK", "realtime")
    cfg = compose(["perception=oracle", *HOVER, "mission.hover_s=120", "runtime=realtime",
                   "runtime.show_status=false", "perception.inference_s=0.2", f"runtime.base_port={free_base_port()}"])
    control = FlightControl()

    def operator(topic, msg, t_arrival):
        if topic == "truth" and msg.t >= 6.0:
            control.abort()

    m = run_flight_realtime(validate(cfg), tmp_path, taps=(operator,), control=control).metrics
    assert m["stop_reason"] == "aborted" and m["duration_s"] < 10.0
    assert (tmp_path / "flight.mcap").stat().st_size > 100_000  # the log holds what was flown
    assert vitlctl_children() == []


def test_sigkill_of_the_supervisor_takes_its_processes_down_and_the_log_is_finished(tmp_path):
    """The supervisor killed outright (no Ctrl-C, no cleanup): every child still exits and the recorder closes
    the MCAP properly, so it reads without recovery."""
    import os
    import signal
    import sys
    import time

    from conftest import REPO
    from vitlctl.records import read_topics

    env = dict(os.environ, VITLCTL_TEST_MARK="realtime-orphans", PYTHONWARNINGS="ignore")
    run = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "vitlctl.cli", "fly", "perception=oracle", *HOVER, "mission.hover_s=60",
         "runtime=realtime", "runtime.show_status=false", f"runtime.base_port={free_base_port()}",
         f"hydra.run.dir={run}"], cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    log = run / "flight.mcap"
    t0 = time.monotonic()
    while not (log.is_file() and log.stat().st_size > 300_000):
        assert proc.poll() is None and time.monotonic() - t0 < 120, "the flight did not start logging"
        time.sleep(0.2)
    assert len(vitlctl_children("realtime-orphans")) >= 5  # plant, ground, 2 instances, fc, recorder
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    t0 = time.monotonic()
    while vitlctl_children("realtime-orphans") and time.monotonic() - t0 < 20:
        time.sleep(0.2)
    assert vitlctl_children("realtime-orphans") == []
    truth = read_topics(log, ["truth"])["truth"]  # a finished file: no recover=True needed
    assert truth["t"][-1] - truth["t"][0] > 1.0


def test_soak_reports_windows_and_trends_and_keeps_them_on_ctrl_c(tmp_path, monkeypatch):
    from vitlctl.runtime.bench import soak

    monkeypatch.setenv("VITLCTL_TEST_MARK", "realtime")
    cfg = compose(["perception=oracle", *HOVER, "mission.hover_s=60", "runtime=realtime",
                   "runtime.show_status=false", f"runtime.base_port={free_base_port()}", "scheduling.rate_hz=5",
                   "perception.inference_s=0.2"])  # slack in each slot, as in the killed-instance test
    seen = []

    def progress(frac, window):
        seen.append(window)
        if len(seen) == 4:
            raise KeyboardInterrupt  # what Ctrl-C raises in the measuring loop

    r = soak(validate(cfg), 60.0, 2.0, tmp_path, progress=progress)
    assert r["interrupted"] and len(r["windows"]) == 4
    assert [w["t_end_s"] for w in r["windows"]] == sorted(w["t_end_s"] for w in r["windows"])
    later = r["windows"][1:]  # the first window holds the start-up
    assert all(4.0 <= w["frequency_hz"] <= 6.0 for w in later), later
    assert all(0.0 < w["delay_mean_s"] < 1.0 for w in later)
    assert all(np.isfinite(v) for v in r["trend_per_hour"].values())
    assert sum(r["windows"][-1]["rss_mb"].values()) > 100  # every process's memory is read
    assert vitlctl_children() == []


def test_the_tap_feed_hands_every_message_to_each_tap_and_survives_a_failing_one():
    import time

    from vitlctl.runtime.supervisor import _TapFeed
    from vitlctl.runtime.wall import _Clock

    ctx = zmq.Context()
    ep = f"tcp://127.0.0.1:{free_base_port()}"
    pub = Publisher(ctx, ep)
    got = []

    def broken(topic, msg, t):
        raise RuntimeError("a viewer bug")

    feed = _TapFeed(ctx, [ep], None, _Clock(time.monotonic()), (broken, lambda topic, msg, t: got.append((topic, msg.t))))
    try:
        time.sleep(0.5)  # the subscription reaches the publisher (PUB/SUB drops what is sent before)
        for k in range(50):
            pub.send("events", messages.Event(0.01 * k, "phase", f"step {k}"))
            pub.send("status.fc", messages.Status(0.01 * k, "fc", {}))  # status is the supervisor's, not a tap's
        t0 = time.monotonic()
        while len(got) < 50 and time.monotonic() - t0 < 5.0:
            time.sleep(0.05)
    finally:
        feed.stop()
        pub.close()
        ctx.destroy(linger=0)
    assert got == [("events", 0.01 * k) for k in range(50)]
    assert feed.delivered == 50 and feed.tap_errors == 50


def test_realtime_vision_loss_is_a_failsafe_landing_not_a_flight_on_blind(tmp_path, monkeypatch):
    """One estimator instance, no restarts, killed at 6 s: the flight computer's failsafe (the same node as in
    simulated time) sees no fresh accepted fix for 2 s, stops and lands; the run ends landed_failsafe_vision."""
    from vitlctl.pipeline import run_flight_realtime
    from vitlctl.records import read_topics

    monkeypatch.setenv("VITLCTL_TEST_MARK", "realtime")
    # the safety pilot is off: this is about the failsafe.  Its landing is flown on dead reckoning (~9 s from
    # the stop to touchdown), and 8 s of hover fixes leave the accelerometer bias loose enough that one run here
    # drifted 3.01 m from the desired path before touchdown, which the 3 m safety check then ended as tracking_lost
    cfg = compose(["perception=oracle", *HOVER, "mission.hover_s=12", "runtime=realtime",
                   "runtime.show_status=false", "scheduling.instances=1", "scheduling.rate_hz=2.5",
                   "perception.inference_s=0.2", "runtime.max_restarts=0", f"runtime.base_port={free_base_port()}",
                   "run.abort_tracking_error_m=0"])
    result = run_flight_realtime(validate(cfg), tmp_path, kill_instance_at=(0, 8.0))
    m = result.metrics
    assert m["stop_reason"] == "landed_failsafe_vision", m["stop_reason"]
    assert m["failsafe"]["fired"] and m["failsafe"]["reason"] == "vision_timeout"
    # 2 s after the capture of the freshest fix accepted: a frame (0.4 s at 2.5 Hz) or two (the one the instance held
    # when it was killed) before the kill
    assert 8.0 - 0.8 + 2.0 < m["failsafe"]["t_s"] < 8.0 + 2.0 + 0.05
    assert m["duration_s"] < 25.0  # landed mid-hover: the planned flight ends at 31 s
    truth = read_topics(tmp_path / "flight.mcap", ["truth", "events"])
    assert truth["truth"]["on_ground"][-1]
    assert "failsafe_vision_timeout" in set(truth["events"]["kind"])


def test_realtime_safety_stops_a_vehicle_blown_away_as_simulated_time_does(tmp_path):
    """The safety node runs on the flight computer in real time too: the same blown-away vehicle as in
    ``test_flight`` stops as ``tracking_lost``, with the node's detail in metrics.json."""
    from vitlctl.pipeline import run_flight

    cfg = compose(["perception=oracle", *HOVER, "mission.hover_s=30", "estimator=truth",
                   "hardware.plant.disturbance_force_n=[0.0,0.0,500.0]", "runtime=realtime",
                   "runtime.show_status=false", f"runtime.base_port={free_base_port()}"])
    m = run_flight(cfg, tmp_path).metrics
    assert m["stop_reason"] == "tracking_lost" and m["duration_s"] < 5.0
    assert m["safety"]["reason"] == "tracking_lost" and "from the desired position" in m["safety"]["detail"]
    assert m["estimation"] is None  # stopped on the deck: nothing was flown to evaluate


def test_the_graph_decides_which_process_runs_a_node(tmp_path):
    """Move the safety node to the plant role in a copy of the graph: the plant process now runs it (it reads
    the desired position the flight computer writes, routed because it crosses roles) and still stops the
    blown-away vehicle; no runtime code changes."""
    from pathlib import Path

    import yaml

    from vitlctl.pipeline import run_flight

    raw = yaml.safe_load((Path(__file__).resolve().parents[1] / "pipelines" / "vitl.yaml").read_text())
    for n in raw["nodes"]:
        if n["name"] == "safety":
            n["role"] = "plant"
    graph = tmp_path / "safety_on_the_plant.yaml"
    graph.write_text(yaml.safe_dump(raw))
    cfg = compose(["perception=oracle", *HOVER, "mission.hover_s=30", "estimator=truth",
                   "hardware.plant.disturbance_force_n=[0.0,0.0,500.0]", f"run.pipeline={graph}", "runtime=realtime",
                   "runtime.show_status=false", f"runtime.base_port={free_base_port()}"])
    result = run_flight(cfg, tmp_path / "run")
    m = result.metrics
    assert m["stop_reason"] == "tracking_lost" and m["safety"]["reason"] == "tracking_lost"
    status = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert status["safety"]["stopped"]


def test_both_runtimes_fly_the_same_hover_alike_with_a_plugins_node_in_a_role_of_its_own(tmp_path):
    """The same configuration in simulated time and as processes: the same stop reason, estimation and control
    MAE within 20 % or 1 cm, and the same number of fixes within what real time dropped.  Its graph adds a role
    (``monitor``) running the mock plugin's ``imu_watch`` node (``+nodes=imu_watch``, from its entry point): real
    time starts a process for it and both runtimes run the node, with no runtime code changed."""
    from pathlib import Path

    import yaml

    from vitlctl.pipeline import run_flight

    raw = yaml.safe_load((Path(__file__).resolve().parents[1] / "pipelines" / "vitl.yaml").read_text())
    raw["roles"]["monitor"] = {"about": "a plugin's watch", "process": "monitor", "runs": "nodes",
                               "ticked_by": "clock", "machine": "ground"}
    raw["nodes"].append({"name": "imu_watch", "role": "monitor", "built_from": "nodes.imu_watch", "writes": ["events"]})
    graph = tmp_path / "with_a_monitor.yaml"
    graph.write_text(yaml.safe_dump(raw))
    common = ["perception=oracle", "+mission=hover", "mission.hover_s=4", "perception.inference_s=0.2",
              f"run.pipeline={graph}", "+nodes=imu_watch"]
    sim = run_flight(compose(common + ["run.record=false"]), tmp_path / "sim").metrics
    rt = run_flight(compose(common + ["runtime=realtime", "runtime.show_status=false",
                                      f"runtime.base_port={free_base_port()}"]), tmp_path / "rt").metrics
    assert sim["stop_reason"] == rt["stop_reason"] == "mission_complete"
    w_sim, w_rt = sim["nodes"]["imu_watch"], rt["nodes"]["imu_watch"]
    # every 200 Hz sample the plant sent reaches the node in both runtimes: in real time the only samples missing are
    # those the plant counted as not sent (ticks caught up after the OS held it past 4 periods: CI saw one 25 ms gap
    # on a loaded machine) or a queue limit dropped (counted)
    lost_rt = rt["timing"]["caught_up_ticks"] + rt["queues"]["by_process"].get("monitor", 0)
    for w, m, lost in ((w_sim, sim, 0), (w_rt, rt, lost_rt)):
        assert abs(w["samples"] - 200 * m["duration_s"]) <= 0.02 * 200 * m["duration_s"], w
        assert w["gaps"] <= lost and w["max_gap_s"] <= 0.005 * (lost + 1) + 1e-6, (w, lost)
    assert "monitor" in json.loads((tmp_path / "rt" / "metrics.json").read_text())["processes"]
    for part in ("estimation", "control"):
        for q in ("position", "velocity"):
            a, b = sim[part][q]["mae"], rt[part][q]["mae"]
            assert abs(a - b) <= max(0.2 * a, 0.01), (part, q, a, b)
    n_sim = sim["consistency"]["fixes_applied"]
    n_rt = rt["consistency"]["fixes_applied"]
    lost = rt["timing"]["dropped"] + rt["consistency"]["rejected"]["stale"] + 3  # + frames in flight at the ends
    assert n_rt <= n_sim + 3 and n_sim - n_rt <= lost, (n_sim, n_rt, rt["timing"], rt["consistency"]["rejected"])


@pytest.mark.parametrize("fault, stop", [("ground_kill", "landed_failsafe_vision"),
                                         ("plant_stall", "landed_failsafe_imu"),
                                         ("disk_full", "landed_failsafe_log")])
def test_process_faults_land_or_fly_on_and_the_log_reaches_the_stop(tmp_path, fault, stop):
    """The supervisor injects a process's fault (``faults``): SIGKILL the ground renderer (vision lost: the flight
    computer's failsafe lands, nothing else stops), SIGSTOP the plant for 1 s (the flight computer ticks on the
    wall clock, its IMU watchdog lands), fill the recorder's disk (a file-size limit at 6 s: the recorder says so,
    the failsafe lands, the metrics come from what was logged).  SIGKILL of the recorder: the killed-instance test
    above."""
    from vitlctl.pipeline import read_segments, run_flight

    at = 6.0  # in the hover (from about 4.5 s)
    cfg = compose(["perception=oracle", *HOVER, "mission.hover_s=5", "runtime=realtime",
                   "runtime.show_status=false", f"runtime.base_port={free_base_port()}", f"faults={fault}",
                   f"faults.at_s={at}", "run.abort_tracking_error_m=0"])
    m = run_flight(cfg, tmp_path).metrics
    assert m["stop_reason"] == stop, (m["stop_reason"], m["events"])
    log = read_segments(tmp_path, ["truth", "events", "estimate"])
    kinds = set(log["events"]["kind"])
    end = m["duration_s"]
    if fault == "disk_full":  # the recorder's own fault: its events are in the log up to the limit, not after
        rec = m["recording"]
        assert not rec["ok"] and "File too large" in rec["detail"] and at <= rec["limited_at_s"] < at + 0.2
        assert m["failsafe"]["reason"] == "recording" and at < m["failsafe"]["t_s"] <= at + 1.0
        assert at - 0.5 <= m["logged_s"] <= at + 0.5 < end and rec["unrecorded"] > 1000  # the rest was counted, not written
        assert m["estimation"]["position"]["mae"] < 0.1  # evaluated over what was logged
        return
    assert [e[1] for e in m["events"]].count("fault_injected") == 1
    assert log["truth"]["on_ground"][-1] and log["truth"]["t"][-1] >= end - 0.5  # logged up to the stop
    if fault == "ground_kill":
        assert m["failsafe"]["reason"] == "vision_timeout" and at + 1.6 <= m["failsafe"]["t_s"] <= at + 2.2
        assert "process_lost" in kinds and "failsafe_vision_timeout" in kinds and end < 25.0
    else:
        assert m["failsafe"]["reason"] == "imu" and at + 0.2 <= m["failsafe"]["t_s"] <= at + 0.5
        assert m["failsafe"]["imu_gaps"] >= 1 and "fault_cleared" in [e[1] for e in m["events"]]

"""Fault injection and the failsafes that answer it: the plan's rules, the watchdogs, the start checks, and the
simulated-time fault campaign (every scenario flown once), judged with numbers."""

from pathlib import Path

import numpy as np
import pytest

from vitlctl.campaign import EXPECTED, fault_time, run_campaign, summarise
from vitlctl.config import ConfigError, build, compose, validate
from vitlctl.faults import FaultedNode, FaultPlan, wrap
from vitlctl.frames import Pose
from vitlctl.messages import Desired, Estimate, FixOutcome, ImuSample, MocapPose, PoseMeasurement
from vitlctl.pipeline import build_flight

BASE = ["+mission=outback", "perception=oracle"]


def _plan(**kw) -> FaultPlan:
    cfg = validate(compose([f"faults.{k}={v}" for k, v in kw.items()])).faults
    return FaultPlan(cfg, emulate_processes=True, inference_s=0.2)


def _fix(t, instance=0):
    return PoseMeasurement(t, np.array([1.0, 2.0, 3.0]), np.eye(3), np.eye(6) * 1e-4, "test", instance)


# ---------------------------------------------------------------- the plan's rules


def test_blackouts_and_kills_drop_the_fixes_they_cover_and_only_those():
    p = _plan(kind="vision_blackout", at_s=10, duration_s=2)
    kept = [f.t for t in np.arange(9.0, 13.0, 0.2) for f, _ in p.fixes(_fix(round(t, 1)), t + 0.5, 0.5)]
    assert kept == [9.0, 9.2, 9.4, 9.6, 9.8, 12.0, 12.2, 12.4, 12.6, 12.8] and p.affected == 10

    p = _plan(kind="instance_kill", at_s=10, instance=1)
    out = [(f.t, f.instance) for k, t in enumerate((9.6, 9.8, 10.0, 10.2, 10.4, 10.6))
           for f, _ in p.fixes(_fix(t, k % 2), t, 0.5)]
    assert out == [(9.6, 0), (9.8, 1), (10.0, 0), (10.4, 0)]  # instance 1 is gone from 10 s on

    p = _plan(kind="ground_kill", at_s=10)
    assert p.fixes(_fix(9.9), 10.0, 0.5) and not p.fixes(_fix(10.0), 10.0, 0.5)


def test_a_link_blackout_delivers_late_what_was_sent_during_it():
    p = _plan(kind="link_blackout", at_s=10, duration_s=2)
    assert p.fixes(_fix(9.8), 9.8, 0.5)[0][1] == 0.5
    (f, d), = p.fixes(_fix(10.4), 10.4, 0.5)
    assert 10.4 + d == pytest.approx(12.0 + 0.2)  # when the link returns, plus the inference it still needs


def test_bursts_offset_or_reverse_exactly_count_fixes():
    p = _plan(kind="outlier_burst", at_s=10, count=3, offset_m="[0,-2,0]")
    ys = [f.p[1] for t in (9.8, 10.0, 10.2, 10.4, 10.6) for f, _ in p.fixes(_fix(t), t, 0.5)]
    assert ys == [2.0, 0.0, 0.0, 0.0, 2.0]

    p = _plan(kind="out_of_order_burst", at_s=10, count=3)
    assert p.fixes(_fix(10.0), 10.0, 0.5) == [] and p.fixes(_fix(10.2), 10.2, 0.5) == []
    released = p.fixes(_fix(10.4), 10.4, 0.5)
    arrivals = sorted((10.4 + d, f.t) for f, d in released)
    assert [t for _, t in arrivals] == [10.4, 10.2, 10.0]  # all at once, newest first
    assert p.fixes(_fix(10.6), 10.6, 0.5)[0][0].t == 10.6


def test_first_fix_faults_touch_the_first_fix_only_and_a_clock_jump_every_later_one():
    p = _plan(kind="nan_first_fix", at_s=0)
    assert np.isnan(p.fixes(_fix(0.0), 0.5, 0.5)[0][0].cov).all()
    assert np.isfinite(p.fixes(_fix(0.2), 0.7, 0.5)[0][0].cov).all()
    p = _plan(kind="clock_jump", at_s=10, jump_s=1.0)
    assert [f.t for t in (9.8, 10.0) for f, _ in p.fixes(_fix(t), t, 0.5)] == [9.8, 11.0]


def test_imu_faults_and_a_stall_and_which_nodes_get_wrapped():
    p = _plan(kind="imu_nan", at_s=1.0, count=2)
    out = [p.imu(ImuSample(t, np.zeros(3), np.array([0, 0, 9.81]))) for t in (0.995, 1.0, 1.005, 1.01)]
    assert [bool(np.isnan(s.accel).any()) for s in out] == [False, True, True, False]
    p = _plan(kind="imu_gap", at_s=1.0, duration_s=0.5)
    assert [p.imu(ImuSample(t, np.zeros(3), np.zeros(3))) is None for t in (0.995, 1.0, 1.495, 1.5)] == \
        [False, True, True, False]
    p = _plan(kind="plant_stall", at_s=1.0, duration_s=0.5)
    assert [p.stalled(t) for t in (0.99, 1.0, 1.49, 1.5)] == [False, True, True, False]
    cfg = validate(compose([*BASE, "faults=plant_stall"]))
    flight = build_flight(cfg)
    wrapped = sorted(n.name for n in flight.nodes if isinstance(n, FaultedNode))
    assert wrapped == ["imu", "plant", "vicon"]  # the plant's outputs; the flight computer's nodes are its own
    rt = FaultPlan(cfg.faults, emulate_processes=False)  # real time: the supervisor stops the process instead
    assert rt.topics == () and all(not isinstance(n, FaultedNode) for n in wrap({"x": flight.nodes[0].inner}, rt).values())


# ---------------------------------------------------------------- the failsafe node's watchdogs


class _Bus:
    def __init__(self):
        self.sent = []

    def publish(self, topic, msg, delay_s=0.0):
        self.sent.append((topic, msg))


def _failsafe(*overrides, ship=None):
    cfg = validate(compose([f"failsafe.{o}" for o in overrides]))
    return build(cfg.failsafe, period_s=0.005, ship=ship, marker_offset=np.zeros(3),
                 landing_xyz=np.array([0.0, 0.0, 0.1]), instances=2)


def _flying(node, t=5.0):
    z = np.zeros(3)
    node.on_message("desired", Desired(t, z, z, z, z, z, np.array([1.0, 0, 0]), "leg1"), t)


def test_the_imu_watchdog_counts_gaps_and_bad_samples_and_lands_past_its_bounds():
    node, bus = _failsafe(), _Bus()
    _flying(node)
    good = np.array([0.0, 0.0, 9.81])
    for k in range(200):  # 1 s of samples, with one 30 ms gap and one NaN
        t = 5.0 + 0.005 * k
        if 5.5 <= t < 5.53:
            continue
        acc = np.full(3, np.nan) if k == 150 else good
        node.on_message("imu", ImuSample(t, np.zeros(3), acc), t)
        node.tick(t, bus)
    s = node.summary()
    assert (s.imu_gaps, s.imu_bad, s.fired) == (1, 1, False) and s.imu_longest_gap_s == pytest.approx(0.035)
    node.tick(5.995 + 0.25, bus)
    assert bus.sent == []  # 0.25 s without a sample: at the limit, not past it
    node.tick(5.995 + 0.255, bus)
    assert bus.sent[0][1].reason == "imu" and bus.sent[0][1].action == "land_here"

    node, bus = _failsafe("imu_max_bad_per_s=20"), _Bus()
    _flying(node)
    for k in range(21):  # 21 samples out of range (20 g) within a second
        t = 5.0 + 0.005 * k
        node.on_message("imu", ImuSample(t, np.zeros(3), np.array([0, 0, 196.0])), t)
        node.tick(t, bus)
    assert bus.sent and bus.sent[0][1].reason == "imu" and "21 bad IMU samples" in bus.sent[0][1].detail


def test_the_geofence_sees_motion_capture_leave_and_lands_a_margin_inside_on_the_backup():
    ship = Pose(np.eye(3), np.array([10.0, 0.0, 0.0]))
    node, bus = _failsafe("geofence_max_m=[3.5,1.5,3.5]", "backup=mocap", ship=ship), _Bus()
    assert "mocap" in node.subscribes
    _flying(node)
    z = np.zeros(3)
    node.on_message("estimate", Estimate(5.0, np.array([-3.0, 0.2, 1.0]), z, np.eye(3), z, z, np.zeros(15)), 5.0)
    node.on_message("mocap", MocapPose(5.0, np.array([10.0 - 3.0, 1.4, 1.0]), np.eye(3)), 5.0)
    node.tick(5.0, bus)
    assert bus.sent == [] and node.summary().geofence_breaches == 0
    node.on_message("mocap", MocapPose(5.1, np.array([10.0 - 3.0, 1.6, 1.0]), np.eye(3)), 5.1)  # y 1.6 > 1.5
    node.tick(5.1, bus)
    fs = bus.sent[0][1]
    assert fs.reason == "geofence" and fs.action == "land_at" and fs.backup == "mocap"
    np.testing.assert_allclose(fs.target, [-3.0, 1.0, 1.0])  # back 0.5 m (the margin) inside the box
    assert node.summary().geofence_breaches == 1


def test_too_few_instances_and_the_vision_backup_land_at_the_landing_spot():
    node, bus = _failsafe("min_instances=2", "backup=mocap"), _Bus()
    _flying(node, 9.0)
    for k, t in enumerate((9.0, 9.2, 9.4, 9.6, 9.8)):
        node.on_message("dkf", FixOutcome(t - 0.5, t, "applied", "", 1.0, k % 2), t)
    node.tick(10.0, bus)
    assert bus.sent == []
    for t in (10.0, 10.4, 10.8):  # instance 1 stops; 0 goes on
        node.on_message("dkf", FixOutcome(t - 0.5, t, "applied", "", 1.0, 0), t)
        node.tick(t, bus)
    node.tick(11.09, bus)
    assert bus.sent == []  # instance 1's last fix came at 9.6 s: 1.5 s later it counts as lost
    node.tick(11.11, bus)
    fs = bus.sent[0][1]
    assert fs.reason == "instances" and fs.action == "land_at" and fs.backup == "mocap"
    np.testing.assert_allclose(fs.target, [0.0, 0.0, 0.1])


# ---------------------------------------------------------------- refused at start


@pytest.mark.parametrize("overrides, says", [
    (["mission.start_xy_m=[1e9,0]"], "failsafe.geofence_max_m: the mission leaves the flight volume"),
    (["mission.leg_length_m=40"], "failsafe.geofence_min_m: the mission leaves the flight volume"),  # 40 m aft
    (["runtime.max_duration_s=60"], "runtime.max_duration_s: the mission takes 102.0 s"),
    (["failsafe.min_instances=3"], "failsafe.min_instances: 3 is more than the scheduling.instances (2)"),
    (["failsafe.min_instances=2", "failsafe.instance_timeout_s=0.5"], "failsafe.instance_timeout_s: 0.5 s is under"),
    (["failsafe.geofence_max_m=[5,1,10]", "failsafe.geofence_min_m=[-30,0.5,-0.5]"], "failsafe.geofence_max_m: y 1"),
    (["faults.kind=meteor"], "faults.kind"),
])
def test_missions_that_cannot_be_flown_safely_are_refused_with_one_line(overrides, says):
    with pytest.raises(ConfigError) as exc:
        build_flight(validate(compose([*BASE, *overrides])))
    msg = str(exc.value)
    assert says in msg and "\n" not in msg


def _full_disk_writer(path, queue):
    """In a child process (the file-size limit is the process's): write, fill the disk, write on, close."""
    from vitlctl.records.mcap_log import McapWriter

    w = McapWriter(path, viz_rate_hz=0)
    w.add_channel("a", "A", b"{}")
    payload = b'{"t": 0.0, "pad": "' + b"x" * 200 + b'"}'
    for k in range(2000):
        w.write("a", k, payload)
    limit = w.limit_size()
    before = w.failed
    for k in range(2000, 4000):
        w.write("a", k, payload)
    w.close()  # finishes what it can: no exception
    queue.put((limit, before, w.failed, w.unrecorded, w.size_bytes()))


def test_a_full_disk_is_reported_once_the_rest_counted_and_the_file_salvaged_up_to_the_limit(tmp_path):
    import multiprocessing as mp

    from vitlctl.records import read_topics

    ctx = mp.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_full_disk_writer, args=(str(tmp_path / "f.mcap"), q))
    p.start()
    limit, before, failed, unrecorded, size = q.get(timeout=60)
    p.join(timeout=10)
    assert p.exitcode == 0 and before is None  # the limit itself is no failure: the next write is
    assert failed.startswith(f"{tmp_path / 'f.mcap'}: writing failed at") and "File too large" in failed
    assert size == limit and 0 < limit  # not one byte past the limit
    got = read_topics(tmp_path / "f.mcap", recover=True)["a"]
    written = 2000 + (2000 - unrecorded)  # before the failure, the SDK buffered these
    assert 0 < len(got["t"]) <= written and 2000 - len(got["t"]) < 400  # at most a 64 KiB chunk of 2000 is lost
    assert np.all(np.diff(got["t_arrival"]) > 0)  # in order, none twice


def test_the_log_failing_lands_where_it_is_still_on_vision_unless_configured_not_to():
    from vitlctl.messages import Recording

    for land, expect in ((True, "recording"), (False, None)):
        node, bus = _failsafe(f"land_on_log_failure={str(land).lower()}"), _Bus()
        _flying(node)
        node.tick(5.0, bus)
        node.on_message("recording", Recording(5.1, False, "/x/flight.mcap", 123, "/x/flight.mcap: writing failed"), 5.1)
        node.tick(5.105, bus)
        fired = [m for t, m in bus.sent if t == "failsafe"]
        assert [f.reason for f in fired] == ([expect] if expect else [])
        if expect:
            assert fired[0].action == "land_here" and "still on vision" in fired[0].detail


# ---------------------------------------------------------------- the campaign, every scenario once


SHORT = [*BASE, "mission.leg_length_m=3", "mission.hover_s=1"]  # a 41 s outback: the campaign's flights in 30 s


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("campaign")
    rows = run_campaign(list(EXPECTED), [0], SHORT, out, workers=2)
    for r in rows:  # shown on a failure
        print(r["scenario"], r["failsafe"], r["detect_s"], r["stop_reason"], r["est_err_max_m"], r["track_err_max_m"],
              r["landed_xy_m"], r["why"])
    return {r["scenario"]: r for r in rows}


def test_every_scenario_ends_in_its_controlled_landing_with_the_log_complete_and_nothing_left(campaign):
    assert set(campaign) == set(EXPECTED) - {"recorder_kill"}
    bad = {n: r["why"] for n, r in campaign.items() if not r["ok"]}
    assert bad == {}
    for n, r in campaign.items():
        assert r["landed"] and r["log_complete"] and r["left_running"] == 0, n
    summary = summarise(list(campaign.values()))
    assert all(v["ok"] == v["flights"] for v in summary.values())


def test_vision_faults_are_detected_within_the_timeout_and_land_where_they_are(campaign):
    at = fault_time([*SHORT, "faults=vision_blackout"], "vision_blackout")
    for n in ("vision_blackout", "ground_kill", "instances_kill_all", "clock_jump"):
        r = campaign[n]
        assert r["failsafe"] == "vision_timeout" and r["stop_reason"] == "landed_failsafe_vision", n
        # the freshest fix was captured at most a frame (0.2 s) before the fault: detection 1.8-2.0 s after it
        assert 1.8 - 1e-6 <= r["detect_s"] <= 2.0 + 1e-6, (n, r["detect_s"])
        # dead reckoning over the stop, hover and descent (about 11 s; the blackout's fixes come back after 3 s)
        assert r["est_err_max_m"] < 1.0, n
    # the fault comes mid-leg (1.5 m aft); 2 s on it stops near the leg's end (3 m aft) and lands there, not back
    # at the landing spot
    assert -3.5 < campaign["vision_blackout"]["landed_xy_m"][0] < -2.0 and at > 10
    assert campaign["instance_kill"]["failsafe"] == "instances" and campaign["instance_kill"]["detect_s"] <= 2.2
    # a link blackout longer than the timeout: the fixes it held arrive stale, then the timeout
    assert campaign["link_blackout"]["failsafe"] == "vision_timeout" and campaign["link_blackout"]["detect_s"] <= 2.2


def test_with_motion_capture_as_backup_it_lands_on_the_spot(campaign):
    r = campaign["vision_blackout_backup"]
    assert r["stop_reason"] == "landed_failsafe_vision" and r["in_deck_circle"]
    assert np.hypot(*r["landed_xy_m"]) < 0.2 and r["est_err_max_m"] < 0.1
    g = campaign["geofence"]
    assert g["failsafe"] == "geofence" and g["stop_reason"] == "landed_failsafe_geofence"
    assert g["landed_xy_m"][1] < 1.5  # back inside the box (y <= 1.5 m) before touching down


def test_a_full_disk_lands_the_flight_and_its_metrics_come_from_what_was_logged(campaign):
    import json

    r = campaign["disk_full"]
    assert r["failsafe"] == "recording" and r["stop_reason"] == "landed_failsafe_log" and r["landed"]
    assert 0.0 < r["detect_s"] <= 1.0  # the writer's next chunk fails; the recorder node asks it at 10 Hz
    m = json.loads((Path(r["run_dir"]) / "metrics.json").read_text())
    rec = m["recording"]
    assert not rec["ok"] and "File too large" in rec["detail"] and rec["unrecorded"] > 1000
    assert rec["limited_at_s"] == pytest.approx(fault_time([*SHORT, "faults=disk_full"], "disk_full"), abs=0.1)
    assert m["estimation"]["position"]["mae"] < 0.1  # the whole flight evaluated (simulated time keeps it)


def test_imu_faults_land_on_the_model_bridged_estimate_and_gated_faults_fly_on(campaign):
    for n in ("imu_gap", "plant_stall"):
        r = campaign[n]
        assert r["failsafe"] == "imu" and r["detect_s"] == pytest.approx(0.25, abs=0.006), n
        # bounded (a stalled plant also freezes the truth the frames are rendered from: 1 s of stale fixes)
        assert r["est_err_max_m"] < 1.0 and r["track_err_max_m"] < 1.0, n
    for n in ("imu_nan", "outlier_burst", "out_of_order_burst", "nan_first_fix", "bad_first_fix", "none"):
        r = campaign[n]
        assert r["stop_reason"] == "mission_complete" and r["failsafe"] == "none" and r["in_deck_circle"], n
    for n in ("imu_nan", "outlier_burst", "out_of_order_burst"):
        assert campaign[n]["est_err_max_m"] < 0.1, n  # rejected or gated: the estimate never saw them


def test_the_gui_live_panel_says_what_the_failsafe_did():
    from vitlctl.gui.telemetry import failsafe_state

    events = [(1.5, "armed", "first fix"), (31.8, "failsafe_vision_timeout",
                                            "the freshest accepted fix was captured 2.00 s ago (at 29.80 s; limit 2 s): "
                                            "stopping and landing where it is, on dead reckoning"),
              (31.81, "failsafe_landing", "vision_timeout: stopping during leg1, landing there")]
    assert failsafe_state(events[:1]) == "watching"
    assert failsafe_state(events) == "vision_timeout at 31.8 s: stopping and landing where it is, on dead reckoning"
    backup = [*events, (31.82, "backup_source", "the filter fuses motion capture from now on")]
    assert failsafe_state(backup).endswith("(on motion capture)")


def test_the_campaign_command_prints_its_table_writes_json_and_refuses_bad_input(tmp_path, cli):
    import json

    out = cli("campaign", "faults", "--seeds", "1", "--scenarios", "none,imu_nan", "--json", str(tmp_path / "c.json"),
              "--out", str(tmp_path / "runs"), "mission.leg_length_m=2", "mission.hover_s=0.5")
    assert out.returncode == 0, out.stderr
    assert "2/2 flights ended as their scenario must" in out.stdout
    got = json.loads((tmp_path / "c.json").read_text())
    assert [r["scenario"] for r in got["rows"]] == ["none", "imu_nan"] and all(r["ok"] for r in got["rows"])
    assert got["summary"]["imu_nan/sim"]["stop_reasons"] == ["mission_complete"]
    bad = cli("campaign", "faults", "--scenarios", "meteor")
    assert bad.returncode == 2 and "--scenarios: unknown meteor" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1

import numpy as np
import pytest

from vitlctl.config import compose, validate
from vitlctl.core.trajectory import Leg, move_duration, plan_mission, stop_and_land
from vitlctl.nodes.mission import plan


@pytest.fixture(scope="module")
def outback():
    cfg = validate(compose(["perception=oracle", "+mission=outback"]))
    return cfg, plan(cfg.mission, cfg.vehicle.gear_height_m)


def test_outback_geometry(outback):
    cfg, traj = outback
    phases = [s.phase for s in traj.segments]
    assert phases == ["idle", "takeoff", "hover", "leg1", "hover", "leg2", "hover", "land"]
    s = traj.sample(np.linspace(0, traj.duration_s, 20001))
    assert np.isclose(s.pos[:, 2].max(), 1.0)
    assert np.isclose(s.pos[:, 0].min(), -7.5)  # 7.5 m aft and back
    assert np.allclose(s.pos[-1], [0, 0, cfg.vehicle.gear_height_m - cfg.mission.land_push_m])
    assert abs(s.pos[:, 1]).max() < 1e-12
    legs = [seg for seg in traj.segments if seg.phase.startswith("leg")]
    assert all(abs(seg.start[2] - 1.0) < 1e-12 and abs(seg.end[2] - 1.0) < 1e-12 for seg in legs)
    assert traj.peak_speed_mps() <= 0.5 + 1e-9
    assert traj.peak_accel_mps2() <= 1.0 + 1e-9


def test_continuous_through_snap_at_every_boundary(outback):
    _, traj = outback
    eps = 1e-7
    for seg in traj.segments[1:]:
        a = traj.sample([seg.t0 - eps])
        b = traj.sample([seg.t0 + eps])
        for name in ("pos", "vel", "acc", "jerk", "snap"):
            jump = np.abs(getattr(a, name) - getattr(b, name)).max()
            assert jump < 1e-4, (seg.phase, name, jump)


def test_derivatives_are_consistent(outback):
    _, traj = outback
    t = np.linspace(5.0, traj.duration_s - 5.0, 4001)
    h = 1e-4
    s, sp, sm = traj.sample(t), traj.sample(t + h), traj.sample(t - h)
    for lo, hi in (("pos", "vel"), ("vel", "acc"), ("acc", "jerk"), ("jerk", "snap")):
        num = (getattr(sp, lo) - getattr(sm, lo)) / (2 * h)
        assert np.abs(num - getattr(s, hi)).max() < 1e-4 * max(1.0, np.abs(getattr(s, hi)).max())


def test_move_duration_respects_both_limits():
    # speed-limited: T = 2.4609 L / v
    assert np.isclose(move_duration(7.5, 0.5, 10.0), 630 / 256 * 7.5 / 0.5)
    # acceleration-limited for a short, fast move
    t = move_duration(0.2, 10.0, 0.5)
    traj = plan_mission([0, 0], 0.0, 0.2, [], 10.0, 0.5, 0.0, 0.0, 0.0)
    assert np.isclose(traj.segments[0].duration_s, t)
    assert traj.peak_accel_mps2() <= 0.5 + 1e-9 and np.isclose(traj.peak_accel_mps2(), 0.5)


def test_legs_follow_headings():
    traj = plan_mission([1.0, 2.0], 0.1, 1.5, [Leg(2.0, 90.0, 1.0, 0.0), Leg(3.0, 0.0, 1.0, 0.0)], 0.5, 1.0, 0, 0, 0)
    ends = [seg.end for seg in traj.segments]
    assert np.allclose(ends[1], [1.0, 4.0, 1.5]) and np.allclose(ends[2], [4.0, 4.0, 1.5])
    assert np.allclose(ends[-1], [4.0, 4.0, 0.1])


def test_land_after_finishes_the_move_then_lands_smoothly(outback):
    from vitlctl.core.trajectory import land_after

    cfg, traj = outback
    leg1 = next(s for s in traj.segments if s.phase == "leg1")
    t_req = leg1.t0 + 0.3 * leg1.duration_s
    landed = land_after(traj, t_req, 0.3, 1.0, cfg.vehicle.gear_height_m)
    assert [s.phase for s in landed.segments][-3:] == ["leg1", "hover", "land"]
    end = landed.sample([landed.duration_s + 1.0])
    assert np.allclose(end.pos[0], [leg1.end[0], leg1.end[1], cfg.vehicle.gear_height_m])
    # identical up to the request, smooth through snap afterwards
    t = np.linspace(0, t_req, 500)
    assert np.allclose(traj.sample(t).pos, landed.sample(t).pos)
    for seg in landed.segments[1:]:
        a, b = landed.sample([seg.t0 - 1e-7]), landed.sample([seg.t0 + 1e-7])
        assert np.abs(a.vel - b.vel).max() < 1e-4 and np.abs(a.snap - b.snap).max() < 1e-3
    assert landed.duration_s < traj.duration_s - 30.0  # the return leg is dropped


def test_land_during_a_hover_lands_now_not_after_the_hover(outback):
    from vitlctl.core.trajectory import land_after

    cfg, traj = outback
    hover = next(s for s in traj.segments if s.phase == "hover" and s.duration_s > 2.0)
    t_req = hover.t0 + 0.5
    landed = land_after(traj, t_req, 0.3, 1.0, cfg.vehicle.gear_height_m, hover_s=1.0)
    cut = landed.segments[traj.segments.index(hover)]
    assert cut.phase == "hover" and np.isclose(cut.t1, t_req)
    assert [s.phase for s in landed.segments][-2:] == ["hover", "land"] and np.isclose(landed.segments[-2].t0, t_req)
    t = np.linspace(0, landed.duration_s, 4000)
    a, b = traj.sample(t[t <= t_req]), landed.sample(t[t <= t_req])
    assert np.allclose(a.pos, b.pos)  # identical up to the request
    for seg in landed.segments[1:]:  # and smooth through snap at every joint
        a, b = landed.sample([seg.t0 - 1e-7]), landed.sample([seg.t0 + 1e-7])
        assert np.abs(a.vel - b.vel).max() < 1e-4 and np.abs(a.snap - b.snap).max() < 1e-3
    assert np.isclose(landed.segments[-1].t0, t_req + 1.0)  # the descent starts after the 1 s settling hover


def test_land_request_in_flight(tmp_path):
    from vitlctl.config import compose
    from vitlctl.pipeline import FlightControl, run_flight

    ctl = FlightControl()
    requested = []

    def tap(topic, msg, t):
        if topic == "desired" and msg.phase == "leg1" and not requested:
            requested.append(t)
            ctl.land()

    m = run_flight(compose(["perception=oracle", "+mission=outback", "estimator=truth", "run.record=false"]), tmp_path,
                   extra_taps=(tap,), control=ctl).metrics
    assert m["stop_reason"] == "mission_complete" and m["duration_s"] < 75.0  # the full mission takes ~100 s
    assert m["control"]["position"]["mae"] < 0.01


def test_pace_keeps_simulated_time_on_the_wall_clock(tmp_path):
    import time

    from vitlctl.config import compose
    from vitlctl.pipeline import run_flight

    t0 = time.monotonic()
    m = run_flight(compose(["perception=oracle", "+mission=hover", "mission.hover_s=0", "mission.idle_s=0.5", "runtime.pace=4",
                            "run.record=false", "estimator=truth"]), tmp_path).metrics
    wall = time.monotonic() - t0
    assert wall > m["duration_s"] / 4 * 0.95


@pytest.mark.parametrize("t", [4.5, 6.0, 14.0, 19.0, 30.0, 45.0])  # climbing, mid-climb, hover, leg start, mid-leg
def test_stop_and_land_stops_where_it_is_smoothly(outback, t):
    """The failsafe's trajectory: unchanged up to t, then a stop within a few seconds (not the rest of the move),
    continuous through snap, within the acceleration limit, a hover and a landing right there."""
    cfg, traj = outback
    m = cfg.mission
    ground = cfg.vehicle.gear_height_m
    stop = stop_and_land(traj, t, m.climb_speed_mps, m.accel_limit_mps2, ground, land_push_m=m.land_push_m)
    before = np.linspace(0.0, t, 400)
    assert np.abs(stop.sample(before).pos - traj.sample(before).pos).max() < 1e-9
    eps = 1e-7
    for t_join in [t] + [seg.t0 for seg in stop.segments if seg.t0 > t]:
        a, b = stop.sample([t_join - eps]), stop.sample([t_join + eps])
        for name in ("pos", "vel", "acc", "jerk", "snap"):
            assert np.abs(getattr(a, name) - getattr(b, name)).max() < 1e-3, (t_join, name)
    assert stop.peak_accel_mps2() <= m.accel_limit_mps2 + 1e-6
    now = traj.sample([t])
    phases = [seg.phase for seg in stop.segments if seg.t0 >= t - 1e-9]
    moving = np.linalg.norm(now.vel[0]) > 1e-9 or np.linalg.norm(now.acc[0]) > 1e-9
    assert phases == (["stop", "hover", "land"] if moving else ["hover", "land"]), phases
    stop_seg = [seg for seg in stop.segments if seg.phase == "stop"]
    if stop_seg:
        assert stop_seg[0].duration_s <= 3.0  # a few seconds, however long the move had to go
        speed = np.linalg.norm(now.vel[0])
        assert np.linalg.norm(np.subtract(stop_seg[0].end, now.pos[0])) <= 0.5 * speed * stop_seg[0].duration_s + 1e-9
    end = stop.sample([stop.duration_s])
    assert np.allclose(end.pos[0][:2], stop.segments[-1].start[:2]) and np.isclose(end.pos[0][2], ground - m.land_push_m)
    assert np.abs(end.vel[0]).max() < 1e-12
    t_grid = np.linspace(t, stop.duration_s, 3000)
    dense = stop.sample(t_grid)
    assert np.linalg.norm(dense.pos[:, :2] - now.pos[0][:2], axis=1).max() < 0.5  # it lands where it was


def test_stop_and_land_keeps_a_landing_under_way(outback):
    cfg, traj = outback
    land = [seg for seg in traj.segments if seg.phase == "land"][0]
    t = land.t0 + 0.3 * land.duration_s
    assert stop_and_land(traj, t, 0.3, 1.0, cfg.vehicle.gear_height_m) is traj


@pytest.mark.parametrize("mission,reach_m,bearing_deg,height_m", [("leg15", 15.0, 180.0, 1.5), ("quarter30", 7.5, 150.0, 1.0)])
def test_the_wider_missions_reach_where_they_say_and_stay_in_their_geofence(mission, reach_m, bearing_deg, height_m):
    cfg = validate(compose([f"+mission={mission}"]))
    traj = plan(cfg.mission, cfg.vehicle.gear_height_m)
    s = traj.sample(np.linspace(0.0, traj.duration_s, 4001))
    d = s.pos[:, :2] - np.asarray(cfg.mission.start_xy_m)
    far = int(np.argmax(np.linalg.norm(d, axis=1)))
    assert np.linalg.norm(d[far]) == pytest.approx(reach_m, abs=1e-6)
    assert np.degrees(np.arctan2(d[far, 1], d[far, 0])) == pytest.approx(bearing_deg, abs=1e-6)
    assert s.pos[far, 2] == pytest.approx(height_m, abs=1e-6)  # the CoM's height above the deck
    lo = np.asarray(cfg.failsafe.geofence_min_m) + cfg.failsafe.geofence_margin_m
    hi = np.asarray(cfg.failsafe.geofence_max_m) - cfg.failsafe.geofence_margin_m
    assert np.all(s.pos >= lo - 1e-9) and np.all(s.pos <= hi + 1e-9)
    assert np.linalg.norm(d[-1]) < 1e-6  # back where it took off

import numpy as np
import pytest

from vitlctl.config import compose, validate
from vitlctl.core.trajectory import Leg, move_duration, plan_mission
from vitlctl.nodes.mission import plan


@pytest.fixture(scope="module")
def outback():
    cfg = validate(compose(["+mission=outback"]))
    return cfg, plan(cfg.mission, cfg.vehicle.gear_height_m)


def test_outback_geometry(outback):
    cfg, traj = outback
    phases = [s.phase for s in traj.segments]
    assert phases == ["idle", "takeoff", "hover", "leg1", "hover", "leg2", "hover", "land"]
    s = traj.sample(np.linspace(0, traj.duration_s, 20001))
    assert np.isclose(s.pos[:, 2].max(), 1.0)
    assert np.isclose(s.pos[:, 0].min(), -7.5)  # 7.5 m aft and back
    assert np.allclose(s.pos[-1], [0, 0, cfg.vehicle.gear_height_m])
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

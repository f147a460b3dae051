"""The flight computer's failsafe: vision lost or the estimate too uncertain -> stop where it is and land."""

import numpy as np
import pytest

from vitlctl.config import build, compose, validate
from vitlctl.messages import Desired, Estimate, FixOutcome
from vitlctl.nodes.perception import OraclePerception
from vitlctl.pipeline import Collector, run_flight

LOSS_AT_S = 30.0  # mid-way out on the first leg of the outback


@pytest.fixture
def vision_lost_at(monkeypatch):
    """From ``LOSS_AT_S`` on, every frame gives no fix (as an estimator that stopped seeing the ship)."""
    measure = OraclePerception.measure

    def blind(self, state, t, instance):
        return None if t >= LOSS_AT_S else measure(self, state, t, instance)

    monkeypatch.setattr(OraclePerception, "measure", blind)


def fly(tmp_path, *overrides):
    cfg = compose(["+mission=outback", "perception=oracle", "run.record=false", *overrides])
    col = Collector(("truth", "estimate", "events", "desired"))
    res = run_flight(cfg, tmp_path, extra_taps=(col,))
    return res.metrics, col


def test_vision_lost_mid_leg_stops_and_lands_where_it_is(tmp_path, vision_lost_at):
    m, col = fly(tmp_path)
    assert m["stop_reason"] == "landed_failsafe_vision"
    fs = m["failsafe"]
    assert fs["fired"] and fs["reason"] == "vision_timeout" and fs["action"] == "land_here"
    # the freshest fix was captured at most a frame (0.2 s) before the loss; 2 s after its capture it trips
    assert LOSS_AT_S + 2.0 - 0.2 - 1e-6 <= fs["t_s"] <= LOSS_AT_S + 2.0 + 0.01
    kinds = [e.kind for e in col.rows["events"]]
    assert "failsafe_vision_timeout" in kinds and "failsafe_landing" in kinds
    truth = col.columns("truth")
    at_fire = truth["x"][np.searchsorted(truth["t"], fs["t_s"])]
    # landed on the gear within a bounded time, near where vision was lost, not 7.5 m out and back
    assert truth["on_ground"][-1] and m["duration_s"] < fs["t_s"] + 15.0
    assert np.linalg.norm(truth["x"][-1][:2] - at_fire[:2]) < 0.5
    est = col.columns("estimate")
    # about 12 s of dead reckoning (stop, hover, descent, rest): it drifts, but by well under a metre
    assert np.linalg.norm(est["x"][-1] - truth["x"][-1]) < 1.0
    phases = [d.phase for d in col.rows["desired"]]
    assert "stop" in phases and "leg2" not in phases


def test_without_the_failsafe_the_vehicle_flies_on_blind(tmp_path, vision_lost_at):
    m, col = fly(tmp_path, "failsafe.vision_timeout_s=0", "failsafe.max_position_sigma_m=0")
    assert not m["failsafe"]["fired"] and m["failsafe"]["reason"] is None
    # the mission goes on on dead reckoning: out to the end of the leg and back, until the safety pilot (3 m off the
    # path) takes over, or to its end metres off
    assert m["stop_reason"] in ("mission_complete", "tracking_lost") and m["duration_s"] > LOSS_AT_S + 15.0
    truth, est = col.columns("truth"), col.columns("estimate")
    k = np.searchsorted(est["t"], truth["t"][-1])
    assert np.linalg.norm(est["x"][min(k, len(est["t"]) - 1)] - truth["x"][-1]) > 1.0  # blind: metres off


def test_an_estimate_too_uncertain_trips_it(tmp_path):
    """A bound below what the filter reaches (position sigma about 1-2 cm): it fires once flying, and lands."""
    m, _ = fly(tmp_path, "failsafe.max_position_sigma_m=0.005", "mission.leg_length_m=2")
    assert m["stop_reason"] == "landed_failsafe_sigma" and m["failsafe"]["reason"] == "position_sigma"


def _node(**kw):
    cfg = validate(compose([*(f"failsafe.{k}={v}" for k, v in kw.items())]))
    return build(cfg.failsafe, period_s=0.005)


class _Bus:
    def __init__(self):
        self.sent = []

    def publish(self, topic, msg, delay_s=0.0):
        self.sent.append((topic, msg))


def _desired(t, phase):
    z = np.zeros(3)
    return Desired(t, z, z, z, z, z, np.array([1.0, 0.0, 0.0]), phase)


def _estimate(t, sigma):
    z = np.zeros(3)
    return Estimate(t, z, z, np.eye(3), z, z, np.array([0.0] * 3 + [sigma**2] * 3 + [0.0] * 9))


def test_the_node_fires_once_only_while_flying_and_only_with_vision_in_the_loop():
    node, bus = _node(vision_timeout_s=2.0), _Bus()
    node.on_message("desired", _desired(0.0, "idle"), 0.0)
    node.tick(100.0, bus)
    assert bus.sent == []  # no fix ever (estimator=truth or mocap): the vision timer never starts
    node.on_message("dkf", FixOutcome(0.0, 0.55, "init", "", np.nan, 0), 0.55)
    node.on_message("dkf", FixOutcome(0.2, 0.75, "rejected", "gate", 40.0, 1), 0.75)
    node.tick(10.0, bus)
    assert bus.sent == []  # on the deck (idle) it does nothing
    node.on_message("desired", _desired(10.0, "takeoff"), 10.0)
    node.on_message("dkf", FixOutcome(9.4, 9.95, "applied", "", 3.0, 0), 9.95)
    node.tick(11.39, bus)
    assert bus.sent == []  # the freshest accepted fix was captured 1.99 s ago (gated ones do not count)
    node.tick(11.41, bus)
    assert [t for t, _ in bus.sent] == ["failsafe", "events"] and bus.sent[1][1].kind == "failsafe_vision_timeout"
    assert bus.sent[0][1].reason == "vision_timeout" and bus.sent[0][1].action == "land_here"
    node.tick(13.0, bus)
    assert len(bus.sent) == 2  # once
    assert node.summary().reason == "vision_timeout" and node.summary().t_s == 11.41

    node, bus = _node(vision_timeout_s=0, max_position_sigma_m=0.5), _Bus()
    node.on_message("desired", _desired(0.0, "land"), 0.0)
    node.on_message("estimate", _estimate(0.0, 0.8), 0.0)
    node.tick(1.0, bus)
    assert bus.sent == []  # already landing: nothing to do
    node.on_message("desired", _desired(1.0, "leg1"), 1.0)
    node.tick(1.0, bus)
    assert bus.sent[1][1].kind == "failsafe_position_sigma" and bus.sent[0][1].reason == "position_sigma"


@pytest.mark.parametrize("estimator, waits", [("dkf", True), ("truth", False)])
def test_no_take_off_before_the_filter_has_a_fix(tmp_path, estimator, waits):
    """The first frame comes at 6 s (scheduling.start_s), after the planned 3 s on the deck: a vision-fusing filter
    has nothing until 6.55 s, so the mission waits and takes off at 7.55 s (arm_after_fix_s = 1 s after it), the
    whole flight that much later; with an estimator that needs no fix it takes off as planned."""
    cfg = compose(["+mission=hover", "mission.hover_s=2", "perception=oracle", "run.record=false",
                   "scheduling.start_s=6", f"estimator={estimator}"])
    col = Collector(("events", "desired", "truth"))
    m = run_flight(cfg, tmp_path, extra_taps=(col,)).metrics
    assert m["stop_reason"] == "mission_complete"
    ev = col.columns("events")
    kinds = list(ev["kind"])
    takeoff = float(ev["t"][kinds.index("phase")])  # idle -> takeoff
    truth = col.columns("truth")
    lifted = float(truth["t"][np.argmax(truth["x"][:, 2] > truth["x"][0, 2] + 0.02)])
    if waits:
        assert kinds[:2] == ["waiting_for_fix", "armed"] and takeoff == pytest.approx(7.55, abs=1e-6)
        assert "first fix accepted at 6.55 s" in ev["detail"][1]
        assert 7.55 < lifted < 9.5
    else:
        assert "waiting_for_fix" not in kinds and takeoff == pytest.approx(3.0, abs=1e-6) and 3.0 < lifted < 5.0


def test_a_filter_started_on_one_fix_whose_later_fixes_are_rejected_does_not_arm():
    """The real-time Gaussian flight on a 2-core machine: one fix started the filter, every later one came too late
    (stale).  The mission must not take off on that filter: it holds the deck; a fresh accepted fix arms it."""
    from vitlctl.messages import FixOutcome
    from vitlctl.nodes.mission import MissionNode, plan

    cfg = validate(compose(["+mission=hover"])).mission
    node = MissionNode(cfg, plan(cfg, 0.1), 0.005, 0.1, wait_for_fix=True)

    class Bus:
        def __init__(self):
            self.events = []

        def publish(self, topic, msg, delay_s=0.0):
            if topic == "events":
                self.events.append(msg.kind)

    bus = Bus()
    node.on_message("dkf", FixOutcome(0.0, 0.3, "init", "", float("nan"), 0), 0.3)
    for k in range(0, 1600):  # 8 s: stale fixes only
        t = k * 0.005
        if k % 60 == 0:
            node.on_message("dkf", FixOutcome(t - 1.5, t, "rejected", "stale", float("nan"), 0), t)
        node.tick(t, bus)
    assert not node.armed and node.phase == "idle" and bus.events == ["waiting_for_fix"]
    node.on_message("dkf", FixOutcome(7.6, 8.0, "applied", "", 3.0, 0), 8.0)
    node.tick(8.0, bus)
    assert node.armed and bus.events[1:] == ["armed", "phase"]  # takes off on it

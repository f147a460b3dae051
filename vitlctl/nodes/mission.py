"""The mission node: publishes the desired trajectory of the configured mission."""

from __future__ import annotations

import numpy as np

from vitlctl.config.mission import MissionConfig
from vitlctl.core.trajectory import Leg, Trajectory, land_after, plan_mission, stop_and_land
from vitlctl.messages import Desired, Event, Failsafe
from vitlctl.nodes.failsafe import STOP_REASONS
from vitlctl.nodes.base import Bus, Node


def plan(cfg: MissionConfig, gear_height_m: float) -> Trajectory:
    """The trajectory a mission config describes (CoM heights: deck rest = gear height)."""
    legs = [Leg(float(l.length_m), float(l.heading_deg), float(l.speed_mps), float(l.hover_s)) for l in cfg.legs]
    return plan_mission(
        start_xy_m=cfg.start_xy_m,
        ground_z_m=gear_height_m,
        altitude_m=cfg.altitude_m,
        legs=legs,
        climb_speed_mps=cfg.climb_speed_mps,
        accel_limit_mps2=cfg.accel_limit_mps2,
        idle_s=cfg.idle_s,
        hover_s=cfg.hover_s,
        yaw_deg=cfg.yaw_deg,
        land_push_m=cfg.land_push_m,
    )


ACCEPTED_FIX = ("init", "applied", "reset")  # filter outcomes of a fix it took


class MissionNode(Node):
    """Samples the trajectory on its tick grid once, then publishes one sample per tick.

    With ``wait_for_fix`` (the estimator fuses vision fixes) it arms only once the
    filter has accepted a fix and ``arm_after_fix_s`` has passed since: until then it
    holds the last moment of the idle phase on the deck, and the rest of the
    mission follows that much later (``t_offset``, the mission's clock behind the
    flight's).
    """

    name = "mission"
    subscribes = ("failsafe", "dkf")
    optional = ("dkf",)  # only a vision-fusing estimator publishes it
    publishes = ("desired", "events")

    def __init__(self, cfg: MissionConfig, trajectory: Trajectory, period_s: float, gear_height_m: float = 0.0,
                 wait_for_fix: bool = False, failsafe_hover_s: float = 1.0, return_speed_mps: float = 0.5):
        self.cfg = cfg
        self.failsafe_hover_s = failsafe_hover_s
        self.return_speed_mps = return_speed_mps
        self.armed = not wait_for_fix
        self.first_fix_t = float("nan")  # filter time of the first accepted fix
        self.last_fix_t = float("nan")  # filter time of the latest
        self.t_offset = 0.0  # how long the take-off waited for a fix
        self._waiting_said = False
        self.period_s = period_s
        self.gear_height_m = gear_height_m
        self._b1 = np.array([np.cos(trajectory.yaw_rad), np.sin(trajectory.yaw_rad), 0.0])
        self._use(trajectory)
        self.phase = self._names[0]
        self._land_requested = False
        self._stop_requested: Failsafe | None = None
        self.failsafe: Failsafe | None = None  # the failsafe that made this mission stop and land

    def _use(self, trajectory: Trajectory) -> None:
        self.trajectory = trajectory
        self.end_s = trajectory.duration_s + self.cfg.settle_s
        n = int(np.ceil(self.end_s / self.period_s)) + 2
        self._grid = trajectory.sample(np.arange(n) * self.period_s)
        self._names = trajectory.phase_names()

    def request_land(self) -> None:
        """Finish the current move, hover, land there (thread-safe: a flag read on the next tick)."""
        self._land_requested = True

    def on_message(self, topic: str, msg, t: float) -> None:
        if topic == "dkf":
            if msg.status in ACCEPTED_FIX:
                if self.first_fix_t != self.first_fix_t:
                    self.first_fix_t = float(msg.t_handled)
                self.last_fix_t = float(msg.t_handled)
            return
        if self.failsafe is None and self._stop_requested is None:
            self._stop_requested = msg  # a failsafe: stop where it is and land (on the next tick)

    def _arm(self, t: float, bus: Bus) -> None:
        """Arm once the filter has taken fixes for arm_after_fix_s and is still taking them (a fix after the one
        that started it, the latest within arm_after_fix_s: a filter started on one fix whose later ones are all
        rejected does not arm); until then hold the end of the idle phase."""
        wait = self.cfg.arm_after_fix_s
        fixed = self.first_fix_t == self.first_fix_t
        tracking = self.last_fix_t > self.first_fix_t and t - self.last_fix_t <= max(wait, self.period_s)
        if fixed and tracking and t >= self.first_fix_t + wait:
            self.armed = True
            bus.publish("events", Event(t, "armed", f"first fix accepted at {self.first_fix_t:.2f} s"
                                                    + (f"; take-off {self.t_offset:.2f} s later than planned"
                                                       if self.t_offset > 0 else "")))
            return
        hold = max(0.0, self.cfg.idle_s - self.period_s)  # the last idle sample: on the deck, rotors off
        if t - self.t_offset > hold:
            self.t_offset = t - hold
            if not self._waiting_said:
                self._waiting_said = True
                bus.publish("events", Event(t, "waiting_for_fix", "no take-off before the filter has accepted a fix "
                                                                  f"(and {self.cfg.arm_after_fix_s:g} s since)"))

    def tick(self, t: float, bus: Bus) -> None:
        if not self.armed:
            self._arm(t, bus)
        t_flight, t = t, t - self.t_offset  # t: the mission's clock
        if self._stop_requested is not None:
            self.failsafe, self._stop_requested = self._stop_requested, None
            self._land_requested = False
            fs = self.failsafe
            then_to = fs.target[:2] if fs.action == "land_at" else None
            self._use(stop_and_land(self.trajectory, t, self.cfg.climb_speed_mps, self.cfg.accel_limit_mps2,
                                    self.gear_height_m, hover_s=self.failsafe_hover_s, land_push_m=self.cfg.land_push_m,
                                    then_to=then_to, speed_mps=self.return_speed_mps))
            where = "there" if then_to is None else f"at ({then_to[0]:.2f}, {then_to[1]:.2f}) m"
            bus.publish("events", Event(t_flight, "failsafe_landing", f"{fs.reason}: stopping during {self.phase}, "
                                                                      f"landing {where}"))
        if self._land_requested:
            self._land_requested = False
            self._use(land_after(self.trajectory, t, self.cfg.climb_speed_mps, self.cfg.accel_limit_mps2,
                                 self.gear_height_m, land_push_m=self.cfg.land_push_m))
            bus.publish("events", Event(t_flight, "land_requested", f"landing after {self.phase}"))
        k = min(int(round(t / self.period_s)), len(self._grid.t) - 1)
        g = self._grid
        if abs(g.t[k] - t) > 1e-9:
            g = self.trajectory.sample([t])
            k = 0
        phase = self._names[int(g.phase_index[k])]
        if phase != self.phase:
            bus.publish("events", Event(t_flight, "phase", f"{self.phase} -> {phase}"))
            self.phase = phase
        bus.publish(
            "desired",
            Desired(t_flight, g.pos[k], g.vel[k], g.acc[k], g.jerk[k], g.snap[k], self._b1, self.phase),
        )

    def complete(self, t: float) -> bool:
        return t - self.t_offset >= self.end_s

    def end_reason(self, t: float) -> str | None:
        """The stop reason once the (possibly re-planned) mission has ended: a failsafe's landing or the mission's."""
        if not self.complete(t):
            return None
        return STOP_REASONS[self.failsafe.reason] if self.failsafe is not None else "mission_complete"

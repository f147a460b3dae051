"""The simple estimators: ground truth and motion capture."""

from __future__ import annotations

import numpy as np

from vitlctl.config.estimator import MocapEstimatorConfig, TruthEstimatorConfig
from vitlctl.core.sensors import ls_slope
from vitlctl.frames import Pose
from vitlctl.messages import Estimate, State
from vitlctl.nodes.base import Bus, Node
from vitlctl.vehicle import Quadrotor

_EMPTY = np.zeros(0)


class TruthEstimator(Node):
    """Publishes the true state: the only node allowed to read ``truth`` for control."""

    name = "estimator"
    subscribes = ("truth",)
    publishes = ("estimate",)

    def __init__(self, cfg: TruthEstimatorConfig, vehicle: Quadrotor, ship: Pose, period_s: float, camera=None,
                 failsafe=None):
        self.period_s = period_s
        self.state: State | None = None
        self._zero3 = np.zeros(3)

    def on_message(self, topic: str, msg: State, t: float) -> None:
        self.state = msg

    def tick(self, t: float, bus: Bus) -> None:
        s = self.state
        if s is not None:
            bus.publish("estimate", Estimate(t, s.x, s.v, s.R, s.omega, self._zero3, _EMPTY))


def marker_to_body_in_ship(p_wm, r_wm, marker_offset_b, ship: Pose):
    """Body pose in S from a Vicon marker pose in W (``ship`` is T_WS)."""
    r_wb = r_wm  # the marker frame is aligned with the body frame
    p_wb = p_wm - r_wb @ marker_offset_b
    return ship.R.T @ (p_wb - ship.p), ship.R.T @ r_wb


class MocapEstimator(Node):
    """Vicon pose (marker offset removed, mapped into S), least-squares velocity, gyro rate."""

    name = "estimator"
    subscribes = ("mocap", "imu")
    publishes = ("estimate",)

    def __init__(self, cfg: MocapEstimatorConfig, vehicle: Quadrotor, ship: Pose, period_s: float, camera=None,
                 failsafe=None):
        self.period_s = period_s
        self.offset = vehicle.marker_offset
        self.ship = ship
        self.n_win = cfg.velocity_window
        self.ts = np.zeros(self.n_win)
        self.xs = np.zeros((self.n_win, 3))
        self.count = 0
        self.x = None
        self.R = None
        self.v = np.zeros(3)
        self.omega = np.zeros(3)
        self._zero3 = np.zeros(3)

    def on_message(self, topic: str, msg, t: float) -> None:
        if topic == "imu":
            self.omega = msg.gyro
            return
        x, r = marker_to_body_in_ship(msg.p, msg.R, self.offset, self.ship)
        self.x, self.R = x, r
        i = self.count % self.n_win  # ring buffer; the fit does not depend on row order
        self.ts[i] = msg.t
        self.xs[i] = x
        self.count += 1
        n = min(self.count, self.n_win)
        if n >= 2:
            self.v = ls_slope(self.ts, self.xs, n)

    def tick(self, t: float, bus: Bus) -> None:
        if self.x is not None:
            bus.publish("estimate", Estimate(t, self.x, self.v, self.R, self.omega, self._zero3, _EMPTY))


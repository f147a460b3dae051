"""The flight-controller node: geometric SE(3) tracking on the current estimate."""

from __future__ import annotations

import numpy as np

from vitlctl.config.controller import GeometricControllerConfig
from vitlctl.core import control
from vitlctl.frames import G
from vitlctl.messages import Command, Desired, Estimate
from vitlctl.nodes.base import Bus, Node
from vitlctl.vehicle import Quadrotor

DISARMED_PHASES = ("idle", "done")


class GeometricController(Node):
    """Runs Lee et al.'s controller at ``rate_hz`` and mixes to rotor speed commands.

    Disarmed (rotors stopped, integrators reset) while the mission is idle or done.
    """

    name = "controller"
    subscribes = ("estimate", "desired")
    publishes = ("command",)

    def __init__(self, cfg: GeometricControllerConfig, vehicle: Quadrotor):
        self.cfg = cfg
        self.vehicle = vehicle
        self.period_s = 1.0 / cfg.rate_hz
        self.gains = control.pack_gains(cfg.kx, cfg.kv, cfg.kr, cfg.kw, cfg.ki_x, cfg.ki_x_limit, cfg.ki_r, cfg.ki_r_limit)
        self.integ = np.zeros(6)
        self.estimate: Estimate | None = None
        self.desired: Desired | None = None
        self._zero4 = np.zeros(4)
        self._zero3 = np.zeros(3)
        self.killed_at: float | None = None  # the operator's kill: rotors stopped from then on, whatever comes

    def on_message(self, topic: str, msg, t: float) -> None:
        if topic == "estimate":
            self.estimate = msg
        else:
            self.desired = msg

    def warm_up(self) -> None:
        """One control step of a throwaway copy at hover."""
        import copy

        from vitlctl.nodes.base import DiscardBus

        spare, z = copy.deepcopy(self), np.zeros(3)
        spare.estimate = Estimate(0.0, np.array([0.0, 0.0, 1.0]), z.copy(), np.eye(3), z.copy(), z.copy(), np.ones(15))
        spare.desired = Desired(0.0, np.array([0.0, 0.0, 1.0]), z.copy(), z.copy(), z.copy(), z.copy(),
                                np.array([1.0, 0.0, 0.0]), "hover")
        spare.tick(0.0, DiscardBus())

    def kill(self, t: float, by: str = "operator") -> None:
        """Cut the motors now and for the rest of the run (latched: nothing re-arms a killed controller)."""
        if self.killed_at is None:
            self.killed_at = t

    def tick(self, t: float, bus: Bus) -> None:
        est, des = self.estimate, self.desired
        if self.killed_at is not None or est is None or des is None or des.phase in DISARMED_PHASES:
            self.integ[:] = 0.0
            r_c = np.eye(3) if est is None else est.R
            bus.publish("command", Command(t, 0.0, self._zero3, self._zero4, r_c, False))
            return
        veh = self.vehicle
        out, r_c = control.control_step(
            est.x, est.v, est.R, est.omega, des.x, des.v, des.a, des.jerk, des.snap, des.b1,
            self.gains, veh.mass, veh.inertia, G, self.integ, self.period_s,
            veh.alloc_inv, veh.t_min, veh.t_max, veh.kf,
        )
        bus.publish("command", Command(t, float(out[0]), out[1:4], out[4:8], r_c, True))

"""The lab's ``plant`` node: the vehicle's state as motion capture sees it (``/truth``), the safety pilot's view.

In simulation ``/truth`` is the simulated plant's state; in the lab the vehicle is real and the best account of
where it is, what the safety checks (``vitlctl.nodes.safety``) stop a flight on and what the figures are
measured against (as in the paper) is the motion-capture pose.  ``MocapTruthNode`` reads ``/mocap`` (``T_WM``)
and publishes, for each pose, a ``State``:

* ``x``, ``R``: the body in the ship frame S (``vitlctl.nodes.estimators.marker_to_body_in_ship``: the marker
  offset removed, then mapped into S);
* ``v``: the least-squares slope of the last ``velocity_window`` positions against their capture times
  (``vitlctl.core.sensors.ls_slope``, as ``estimator=mocap`` does);
* ``omega``: the body rate ``log(R_ref^T R) / dt`` against the last pose at least ``OMEGA_MIN_DT_S`` older (a
  burst of poses stamped on arrival, microseconds apart, would divide the attitude noise by microseconds);
* ``on_ground``: the body within ``ground_margin_m`` of its resting height (``vehicle.gear_height_m``) above the
  deck;
* ``rotor_speed`` and ``specific_force``: not observed by motion capture; NaN (the safety checks read neither).

A pose that is not finite never reaches ``/mocap`` (the driver counts it); a pose stamped at or before the
previous one is skipped and counted (``out_of_order``).  Pure apart from the bus.
"""

from __future__ import annotations

import numpy as np

from vitlctl.core import so3
from vitlctl.core.sensors import ls_slope
from vitlctl.messages import MocapPose, State
from vitlctl.nodes.base import Bus, Node
from vitlctl.nodes.estimators import marker_to_body_in_ship

VELOCITY_WINDOW = 10  # poses in the velocity fit: 50 ms at Vicon's 200 Hz, 100 ms at 100 Hz
GROUND_MARGIN_M = 0.02
OMEGA_MIN_DT_S = 0.002  # the shortest interval the body rate is taken over (a 500 Hz capture system's period)


class MocapTruthNode(Node):
    name = "plant"
    subscribes = ("mocap",)
    publishes = ("truth",)

    def __init__(self, vehicle, ship, dt_s: float, velocity_window: int = VELOCITY_WINDOW,
                 ground_margin_m: float = GROUND_MARGIN_M):
        self.period_s = None  # every tick: each pose goes out in the tick it arrived in
        self.offset = np.asarray(vehicle.marker_offset, float)
        self.rest_height = float(vehicle.gear_height) + float(ground_margin_m)
        self.ship = ship
        self.n_win = int(velocity_window)
        self.ts = np.zeros(self.n_win)
        self.xs = np.zeros((self.n_win, 3))
        self.count = 0
        self.out_of_order = 0
        self.published = 0
        self._last_t = -np.inf  # the stamp of the latest pose taken
        self._omega_ref: tuple[float, np.ndarray] | None = None  # the pose the body rate is taken against
        self._omega = np.zeros(3)
        self._pending: list[State] = []
        self._unobserved = np.full(4, np.nan), np.full(3, np.nan)

    def on_message(self, topic: str, msg: MocapPose, t: float) -> None:
        if msg.t <= self._last_t:
            self.out_of_order += 1
            return
        x, r = marker_to_body_in_ship(np.asarray(msg.p, float), np.asarray(msg.R, float), self.offset, self.ship)
        i = self.count % self.n_win
        self.ts[i], self.xs[i] = msg.t, x
        self.count += 1
        n = min(self.count, self.n_win)
        v = ls_slope(self.ts, self.xs, n) if n >= 2 else np.zeros(3)
        ref = self._omega_ref
        if ref is None:
            self._omega_ref = (msg.t, r)
        elif msg.t - ref[0] >= OMEGA_MIN_DT_S:
            self._omega = so3.log(ref[1].T @ r) / (msg.t - ref[0])
            self._omega_ref = (msg.t, r)
        self._last_t = msg.t
        rotor, force = self._unobserved
        self._pending.append(State(msg.t, x, v, r, self._omega.copy(), rotor, force, bool(x[2] <= self.rest_height)))

    def tick(self, t: float, bus: Bus) -> None:
        for s in self._pending:
            bus.publish("truth", s)
        self.published += len(self._pending)
        self._pending.clear()

    def summary(self) -> dict:
        return {"published": self.published, "out_of_order": self.out_of_order}

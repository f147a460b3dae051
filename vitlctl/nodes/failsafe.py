"""The flight computer's failsafe: when vision is lost or the estimate grows too uncertain, stop and land there.

``FailsafeNode`` watches what the filter did with each fix (``/dkf``), the
estimate's covariance (``/estimate``) and the mission phase (``/desired``).
While the vehicle flies (from take-off until the landing begins) it fires once:

``vision_timeout``   no fix accepted (applied, or a filter reset) for ``vision_timeout_s``;
``position_sigma``   the estimate's position sigma, largest axis, above ``max_position_sigma_m``.

Firing publishes the reason on ``/failsafe`` (the mission node answers with a
smooth stop where the vehicle is, a hover and a landing: ``trajectory.stop_and_land``,
flown on dead reckoning) and on ``/events``.  The vision timer starts at the
first accepted fix, so an estimator without vision fixes (``estimator=truth``
or ``mocap``) never trips it.  Runs on the flight computer in both runtimes.
"""

from __future__ import annotations

import math

import numpy as np

from vitlctl.config.failsafe import FailsafeConfig
from vitlctl.messages import Desired, Estimate, Event, FixOutcome
from vitlctl.nodes.base import Bus, Node
from vitlctl.summaries import FailsafeSummary

ACCEPTED = ("init", "applied", "reset")
NOT_FLYING = ("idle", "land", "done")


class FailsafeNode(Node):
    name = "failsafe"
    subscribes = ("dkf", "estimate", "desired")
    optional = ("dkf",)  # only a vision-fusing estimator publishes it
    publishes = ("failsafe", "events")

    def __init__(self, cfg: FailsafeConfig, period_s: float):
        self.cfg = cfg
        self.period_s = period_s
        self.last_fix_t = math.nan  # filter time of the last accepted fix
        self.sigma_m = 0.0
        self.phase = "idle"
        self.fired: tuple[float, str, str] | None = None  # (t, reason, detail)

    def on_message(self, topic: str, msg, t: float) -> None:
        if topic == "dkf":
            out: FixOutcome = msg
            if out.status in ACCEPTED:
                self.last_fix_t = out.t_handled if math.isnan(self.last_fix_t) else max(self.last_fix_t, out.t_handled)
        elif topic == "estimate":
            est: Estimate = msg
            cd = est.cov_diag
            self.sigma_m = float(math.sqrt(max(np.max(cd[3:6]), 0.0))) if len(cd) >= 6 else 0.0
        else:
            des: Desired = msg
            self.phase = des.phase

    def check(self, t: float) -> tuple[str, str] | None:
        """The reason to land now, if any: ``(reason, detail)``."""
        cfg = self.cfg
        if cfg.vision_timeout_s > 0 and not math.isnan(self.last_fix_t) and t - self.last_fix_t > cfg.vision_timeout_s:
            return "vision_timeout", (f"no fix accepted for {t - self.last_fix_t:.2f} s (last at {self.last_fix_t:.2f} s, "
                                      f"limit {cfg.vision_timeout_s:g} s)")
        if cfg.max_position_sigma_m > 0 and self.sigma_m > cfg.max_position_sigma_m:
            return "position_sigma", (f"estimate position sigma {self.sigma_m:.2f} m above "
                                      f"{cfg.max_position_sigma_m:g} m")
        return None

    def tick(self, t: float, bus: Bus) -> None:
        if self.fired is not None or self.phase in NOT_FLYING:
            return
        hit = self.check(t)
        if hit is None:
            return
        reason, detail = hit
        self.fired = (t, reason, detail)
        msg = Event(t, f"failsafe_{reason}", f"{detail}: stopping and landing where it is, on dead reckoning")
        bus.publish("failsafe", msg)
        bus.publish("events", msg)

    def summary(self) -> FailsafeSummary:
        if self.fired is None:
            return FailsafeSummary(fired=False)
        t, reason, detail = self.fired
        return FailsafeSummary(fired=True, reason=reason, t_s=t, detail=detail)

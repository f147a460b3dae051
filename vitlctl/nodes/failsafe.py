"""The flight computer's failsafe: when vision, the IMU or the flight volume fails, land - in both runtimes.

``FailsafeNode`` watches what the filter did with each fix (``/dkf``), the
estimate (``/estimate``), the IMU stream (``/imu``), motion capture (``/mocap``,
where the flight computer gets it: the geofence's second opinion and the vision
backup) and the mission phase (``/desired``).  While the vehicle flies (from
take-off until the landing begins) it fires once, on the first of:

``imu``             no valid IMU sample for ``imu_timeout_s``, or more than
                    ``imu_max_bad_per_s`` samples in a second not finite or out of range
``geofence``        the estimate or motion capture outside the configured box (ship frame)
``vision_timeout``  the freshest accepted fix was captured more than ``vision_timeout_s`` ago
``instances``       fewer than ``min_instances`` estimator instances delivered a fix in
                    the last ``instance_timeout_s``
``position_sigma``  the estimate's position sigma, largest axis, above ``max_position_sigma_m``
``recording``       the recorder cannot write the log (``/recording``: a full disk), with
                    ``land_on_log_failure``

Firing publishes a ``Failsafe`` on ``/failsafe`` and an event on ``/events``.  The
action: for the vision reasons with ``backup=mocap``, the filter switches to motion
capture and the vehicle lands at the mission's landing spot (``land_at``); with no
backup, and for ``imu``, it stops and lands where it is on dead reckoning
(``land_here``); for ``geofence`` it stops, flies back ``geofence_margin_m`` inside the
box and lands there (``land_at``); for ``recording`` it stops and lands where it is, the
estimate still vision's (``land_here``).  The mission node flies it (``trajectory.stop_and_land``).

Counted whether flying or not: IMU gaps and bad samples, geofence breaches, vision
outages (the freshest fix older than half the timeout) and recoveries from them.
The vision timers start at the first accepted fix, so an estimator without vision
fixes (``estimator=truth`` or ``mocap``) never trips them.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from vitlctl.config.failsafe import FailsafeConfig
from vitlctl.core.sensors import imu_sample_ok
from vitlctl.frames import Pose
from vitlctl.messages import Desired, Estimate, Event, Failsafe, FixOutcome, ImuSample, MocapPose, Recording
from vitlctl.nodes.base import Bus, Node
from vitlctl.nodes.estimators import marker_to_body_in_ship
from vitlctl.summaries import FailsafeSummary

ACCEPTED = ("init", "applied", "reset")
NOT_FLYING = ("idle", "land", "done")
VISION_REASONS = ("vision_timeout", "instances", "position_sigma")
# the stop reason of a flight that a failsafe landed, by failsafe reason (documented in the README)
STOP_REASONS = {
    "vision_timeout": "landed_failsafe_vision",
    "instances": "landed_failsafe_instances",
    "position_sigma": "landed_failsafe_sigma",
    "geofence": "landed_failsafe_geofence",
    "imu": "landed_failsafe_imu",
    "recording": "landed_failsafe_log",
}


def outside(p, lo, hi) -> bool:
    """``p`` (3 values) is outside the box [lo, hi] (or not finite: a NaN fails every comparison).  Plain float
    comparisons: it runs on every 200 Hz tick, where two numpy reductions cost 14 us."""
    x, y, z = p.tolist() if isinstance(p, np.ndarray) else p
    return not (lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2])


class FailsafeNode(Node):
    name = "failsafe"
    publishes = ("failsafe", "events")

    def __init__(self, cfg: FailsafeConfig, period_s: float, ship: Pose | None = None, marker_offset=None,
                 landing_xyz=None, instances: int = 1):
        self.cfg = cfg
        self.period_s = period_s
        self.ship = ship
        self.marker_offset = np.zeros(3) if marker_offset is None else np.asarray(marker_offset, float)
        self.landing_xyz = np.zeros(3) if landing_xyz is None else np.asarray(landing_xyz, float)
        self.instances = int(instances)
        wants_mocap = ship is not None and (cfg.geofence or cfg.backup == "mocap")
        self.subscribes = ("dkf", "estimate", "desired", "imu", "recording") + (("mocap",) if wants_mocap else ())
        # only a vision-fusing estimator publishes dkf; mocap where it is routed; recording where a recorder runs
        self.optional = ("dkf", "mocap", "recording")
        self._max_rate_rps = math.radians(cfg.imu_max_rate_dps)
        self.lo = np.asarray(cfg.geofence_min_m, float)
        self.hi = np.asarray(cfg.geofence_max_m, float)
        self._lo, self._hi = tuple(self.lo.tolist()), tuple(self.hi.tolist())
        self.last_fix_capture = math.nan  # capture time of the freshest accepted fix
        self.heard: dict[int, float] = {}  # instance -> filter time of its latest fix (any outcome)
        self.sigma_m = 0.0
        self.est_x: np.ndarray | None = None
        self.mocap_x: np.ndarray | None = None
        self.phase = "idle"
        self.log_failure: str | None = None  # the recorder's word that the log cannot be written
        self.fired: Failsafe | None = None
        # counters
        self.last_imu_t = math.nan  # time of the latest valid sample
        self.imu_gaps = 0
        self.imu_longest_gap_s = 0.0
        self._in_gap = False
        self.imu_bad = 0
        self._bad_times: deque[float] = deque()
        self.breaches = 0
        self._breached = False
        self._breach_at: tuple[float, str | None] = (math.nan, None)  # (tick, what _count found outside)
        self.outages = 0
        self.recoveries = 0
        self._in_outage = False

    # ------------------------------------------------------------------ inputs

    def on_message(self, topic: str, msg, t: float) -> None:
        if topic == "imu":
            self._on_imu(msg, t)
        elif topic == "dkf":
            out: FixOutcome = msg
            if out.instance >= 0:
                self.heard[out.instance] = t
            if out.status in ACCEPTED and out.instance >= 0 and math.isfinite(out.t):
                if math.isnan(self.last_fix_capture) or out.t > self.last_fix_capture:
                    self.last_fix_capture = float(out.t)
                if self._in_outage:
                    self._in_outage = False
                    self.recoveries += 1
        elif topic == "estimate":
            est: Estimate = msg
            cd = est.cov_diag
            if len(cd) >= 6:  # plain floats (np.max costs 5 us at 200 Hz); a NaN gives NaN, as np.max does
                a, b, c = cd[3:6].tolist()
                self.sigma_m = math.sqrt(max(max(a, b, c), 0.0)) if a == a and b == b and c == c else math.nan
            else:
                self.sigma_m = 0.0
            self.est_x = np.asarray(est.x, float)
        elif topic == "recording":
            rec: Recording = msg
            if not rec.ok and self.log_failure is None:
                self.log_failure = rec.detail
        elif topic == "mocap":
            m: MocapPose = msg
            self.mocap_x, _r = marker_to_body_in_ship(np.asarray(m.p, float), np.asarray(m.R, float),
                                                      self.marker_offset, self.ship)
        else:
            des: Desired = msg
            self.phase = des.phase

    def _on_imu(self, imu: ImuSample, t: float) -> None:
        cfg = self.cfg
        if not imu_sample_ok(imu.gyro, imu.accel, cfg.imu_max_accel_mps2, self._max_rate_rps):
            self.imu_bad += 1
            self._bad_times.append(t)
            return
        t_s = float(imu.t)
        if not math.isnan(self.last_imu_t):
            self._gap_check(t_s)  # a gap in the stamps (simulated time, or a sensor that skipped samples)
        self._in_gap = False
        self.last_imu_t = t_s if math.isnan(self.last_imu_t) else max(self.last_imu_t, t_s)

    def _gap_check(self, t: float) -> None:
        """Count a gap once it is longer than imu_gap_periods periods at ``t`` (a sample's stamp, or a tick's time:
        a stalled plant's samples come late with their stamps in order), and keep its length."""
        gap = t - self.last_imu_t
        if gap > self.cfg.imu_gap_periods * self.period_s + 1e-9:
            if not self._in_gap:
                self._in_gap = True
                self.imu_gaps += 1
            self.imu_longest_gap_s = max(self.imu_longest_gap_s, gap)

    # ------------------------------------------------------------------ checks

    def _count(self, t: float) -> None:
        """The counters that run whether flying or not: vision outages, geofence breaches."""
        cfg = self.cfg
        if not math.isnan(self.last_imu_t):
            self._gap_check(t)
        if cfg.vision_timeout_s > 0 and not math.isnan(self.last_fix_capture) and not self._in_outage:
            if t - self.last_fix_capture > 0.5 * cfg.vision_timeout_s:
                self._in_outage = True
                self.outages += 1
        if cfg.geofence:
            self._breach_at = (t, self._fence_breach())  # check() at the same tick reads it
            out = self._breach_at[1] is not None
            if out and not self._breached:
                self.breaches += 1
            self._breached = out
        while self._bad_times and self._bad_times[0] < t - 1.0:
            self._bad_times.popleft()

    def _fence_breach(self) -> str | None:
        for what, x in (("estimate", self.est_x), ("motion capture", self.mocap_x)):
            if x is not None and outside(x, self._lo, self._hi):
                return f"{what} at ({x[0]:.2f}, {x[1]:.2f}, {x[2]:.2f}) m"
        return None

    def check(self, t: float) -> tuple[str, str] | None:
        """The reason to land now, if any: ``(reason, detail)``, the first of imu, geofence, vision_timeout,
        instances, position_sigma, recording."""
        cfg = self.cfg
        if cfg.imu_timeout_s > 0 and not math.isnan(self.last_imu_t) and t - self.last_imu_t > cfg.imu_timeout_s:
            return "imu", (f"no valid IMU sample for {t - self.last_imu_t:.2f} s (limit {cfg.imu_timeout_s:g} s)")
        if cfg.imu_max_bad_per_s > 0 and len(self._bad_times) > cfg.imu_max_bad_per_s:
            return "imu", f"{len(self._bad_times)} bad IMU samples in the last second (limit {cfg.imu_max_bad_per_s})"
        if cfg.geofence:
            where = self._breach_at[1] if self._breach_at[0] == t else self._fence_breach()
            if where is not None:
                return "geofence", (f"{where} outside the flight volume [{', '.join(f'{v:g}' for v in self.lo)}] .. "
                                    f"[{', '.join(f'{v:g}' for v in self.hi)}]")
        if (cfg.vision_timeout_s > 0 and not math.isnan(self.last_fix_capture)
                and t - self.last_fix_capture > cfg.vision_timeout_s):
            return "vision_timeout", (f"the freshest accepted fix was captured {t - self.last_fix_capture:.2f} s ago "
                                      f"(at {self.last_fix_capture:.2f} s; limit {cfg.vision_timeout_s:g} s)")
        if cfg.min_instances > 1 and not math.isnan(self.last_fix_capture):
            alive = sorted(k for k, tk in self.heard.items() if t - tk <= cfg.instance_timeout_s)
            if len(alive) < cfg.min_instances:
                return "instances", (f"{len(alive)} of {self.instances} estimator instances delivered a fix in the "
                                     f"last {cfg.instance_timeout_s:g} s (minimum {cfg.min_instances})")
        if cfg.max_position_sigma_m > 0 and self.sigma_m > cfg.max_position_sigma_m:
            return "position_sigma", (f"estimate position sigma {self.sigma_m:.2f} m above "
                                      f"{cfg.max_position_sigma_m:g} m")
        if cfg.land_on_log_failure and self.log_failure is not None:
            return "recording", f"the log cannot be written: {self.log_failure}"
        return None

    def decide(self, t: float, reason: str, detail: str) -> Failsafe:
        """The action for ``reason`` (pure given the node's state)."""
        cfg = self.cfg
        if reason in VISION_REASONS and cfg.backup == "mocap":
            return Failsafe(t, reason, "land_at", self.landing_xyz.copy(), "mocap",
                            f"{detail}: switching to motion capture, landing at the landing spot")
        if reason == "geofence":
            # motion capture saw it leave: the estimate may be what is wrong, so with a backup the filter takes it
            seen_by_mocap = self.mocap_x is not None and outside(self.mocap_x, self.lo, self.hi)
            x = self.mocap_x if seen_by_mocap else self.est_x
            m = cfg.geofence_margin_m
            inside = np.clip(np.nan_to_num(np.asarray(x, float)), self.lo + m, self.hi - m)
            backup = "mocap" if seen_by_mocap and cfg.backup == "mocap" else "none"
            return Failsafe(t, reason, "land_at", inside, backup,
                            f"{detail}: stopping, flying back to ({inside[0]:.2f}, {inside[1]:.2f}) m, landing there"
                            + ("; switching to motion capture" if backup != "none" else ""))
        how = "still on vision" if reason == "recording" else "on dead reckoning"
        return Failsafe(t, reason, "land_here", np.zeros(3), "none", f"{detail}: stopping and landing where it is, {how}")

    def tick(self, t: float, bus: Bus) -> None:
        self._count(t)
        if self.fired is not None or self.phase in NOT_FLYING:
            return
        hit = self.check(t)
        if hit is None:
            return
        self.fired = self.decide(t, *hit)
        bus.publish("failsafe", self.fired)
        bus.publish("events", Event(t, f"failsafe_{self.fired.reason}", self.fired.detail))

    def summary(self) -> FailsafeSummary:
        counts = dict(vision_outages=self.outages, vision_recoveries=self.recoveries, imu_gaps=self.imu_gaps,
                      imu_longest_gap_s=self.imu_longest_gap_s, imu_bad=self.imu_bad,
                      geofence_breaches=self.breaches)
        f = self.fired
        if f is None:
            return FailsafeSummary(fired=False, **counts)
        return FailsafeSummary(fired=True, reason=f.reason, t_s=f.t, detail=f.detail, action=f.action,
                               backup=f.backup, **counts)

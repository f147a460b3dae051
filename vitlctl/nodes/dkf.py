"""The delayed-Kalman-filter estimator node: IMU propagation, delayed pose fixes, current-time estimate."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np

from vitlctl.config.estimator import DkfEstimatorConfig
from vitlctl.config.failsafe import FailsafeConfig
from vitlctl.core import dkf as dkf_core
from vitlctl.core.sensors import ImuNoise, imu_sample_ok
from vitlctl.estimation.dkf import CHECK_REASON, DelayedKalmanFilter
from vitlctl.frames import Pose
from vitlctl.messages import Covariance, Event, FixOutcome, ImuSample, PoseMeasurement
from vitlctl.nodes.base import Bus, Node
from vitlctl.nodes.estimators import marker_to_body_in_ship
from vitlctl.scene.camera import Camera
from vitlctl.vehicle import Quadrotor
from vitlctl.summaries import FilterSummary


class DkfEstimator(Node):
    """Fuses 200 Hz IMU with delayed, out-of-order camera pose fixes (``estimator=dkf``).

    The filter starts from its first fix that passes the checks every fix gets
    (finite, a rotation, a positive-definite covariance: a failing one is a
    counted rejection) - pose from the fix, at rest, with the fix's covariance
    and the configured priors; no estimate is published before that, so the
    controller stays disarmed.  Every later fix goes through
    ``DelayedKalmanFilter.fuse`` and its outcome is published on ``/dkf``; a
    reset after a gate lock-out is also an event on ``/events``.  The full
    covariance goes out on ``/estimate_cov`` at ``cov_rate_hz``, on a fixed time
    grid so that flights of different seeds line up.

    While the controller is disarmed (before take-off and after touch-down: the
    vehicle rests on the deck) and ``rest_update`` is set, the filter fuses a
    resting update at every IMU sample: the velocity in S is zero, with sigma
    ``rest_velocity_sigma_mps`` (``DelayedKalmanFilter.rest``).  The estimate of a
    vehicle sitting on the deck then does not drift on the IMU's noise and
    biases, the vision fixes still place it, and they are not gated against a
    drifted estimate.  Counted apart (``rest_updates``, ``rest_gated``).
    """

    name = "estimator"
    subscribes = ("imu", "fix", "command")
    optional = ("command",)  # the controller's, for bridging an IMU gap on the vehicle model
    publishes = ("estimate", "estimate_cov", "dkf", "events")

    def __init__(self, cfg: DkfEstimatorConfig, vehicle: Quadrotor, ship: Pose, period_s: float, camera: Camera,
                 failsafe: FailsafeConfig | None = None):
        self.cfg = cfg
        self.ship = ship
        self.marker_offset = np.asarray(vehicle.marker_offset, float)
        self.backup = failsafe.backup if failsafe is not None else "none"
        if self.backup == "mocap":  # after a vision failsafe, motion capture poses are fused as fixes
            self.subscribes = (*type(self).subscribes, "failsafe", "mocap")
            self.optional = (*type(self).optional, "mocap")
            self.backup_every = 1.0 / failsafe.backup_rate_hz
            sp, sr = failsafe.backup_position_sigma_m, math.radians(failsafe.backup_attitude_sigma_deg)
            self.backup_cov = np.diag([sp**2] * 3 + [sr**2] * 3)
        self.on_backup = False
        self.backup_fixes = 0
        self._next_backup_t = -math.inf
        self.imu_limits = ((failsafe.imu_max_accel_mps2, math.radians(failsafe.imu_max_rate_dps))
                           if failsafe is not None else (1e12, 1e12))
        self.imu_rejected = 0
        # an IMU gap longer than this is bridged on the vehicle model under the latest command (_bridge_gap)
        self.gap_fill_s = (failsafe.imu_gap_periods if failsafe is not None else 4) * period_s + 1e-9
        self._last_imu = None
        self.imu_filled = 0
        self.mass = float(vehicle.mass)
        self.inertia = np.asarray(vehicle.inertia, float)
        self.inertia_inv = np.asarray(vehicle.inertia_inv, float)
        self._command = None  # the controller's latest (thrust, moment)
        self._gap_omega = None  # the body rate the model carries through a gap
        self.period_s = period_s
        self.T_BC = camera.T_BC
        self.noise = ImuNoise(cfg.gyro_noise_density, cfg.accel_noise_density, cfg.gyro_bias_walk, cfg.accel_bias_walk)
        sp, sr = cfg.default_fix_position_sigma_m, math.radians(cfg.default_fix_attitude_sigma_deg)
        self.default_cov = np.diag([sp**2] * 3 + [sr**2] * 3)
        self.filter: DelayedKalmanFilter | None = None
        self.cov_every = max(1, int(round(1.0 / (cfg.cov_rate_hz * period_s)))) if cfg.cov_rate_hz > 0 else 0
        self._pending: list[FixOutcome] = []
        self._held: list[PoseMeasurement] = []  # fixes ahead of the filter's IMU time, fused when it gets there
        self.held = 0
        self._events: list[Event] = []
        self.rest_updates = 0
        self.rest_gated = 0
        self.rejected_before_start: Counter = Counter()  # fixes that failed the checks before the filter started

    # -------------------------------------------------------------- inputs

    def _start(self, fix: PoseMeasurement, t: float) -> None:
        cfg = self.cfg
        r_sb = fix.R @ self.T_BC.R.T
        p_sb = fix.p - r_sb @ self.T_BC.p
        cov = fix.cov if (fix.cov is not None and np.any(fix.cov)) else self.default_cov
        n = dkf_core.N_ERR_GYRO_BIAS if cfg.estimate_gyro_bias else dkf_core.N_ERR
        p0 = np.zeros((n, n))
        # Attitude block: the fix's camera-frame rotation covariance, mapped to the body.
        p0[0:3, 0:3] = self.T_BC.R @ cov[3:, 3:] @ self.T_BC.R.T
        p0[3:6, 3:6] = cov[:3, :3] + 1e-6 * np.eye(3)
        p0[6:9, 6:9] = np.eye(3) * cfg.initial_velocity_sigma_mps**2
        p0[9:12, 9:12] = np.eye(3) * cfg.initial_accel_bias_sigma**2
        if n == 15:
            p0[12:15, 12:15] = np.eye(3) * cfg.initial_gyro_bias_sigma**2
        self.filter = DelayedKalmanFilter(
            imu_noise=self.noise,
            T_BC=self.T_BC,
            default_fix_cov=self.default_cov,
            state0=dkf_core.make_state(R=r_sb, x=p_sb),
            P0=p0,
            estimate_gyro_bias=cfg.estimate_gyro_bias,
            mode=cfg.mode,
            tau_max_s=cfg.tau_max_s,
            imu_rate_hz=1.0 / self.period_s,
            gate_probability=cfg.gate_probability if cfg.gate_probability > 0 else None,
            future_tolerance_s=cfg.future_tolerance_s,
            reset_gated_fixes=cfg.reset_gated_fixes,
            reset_gated_s=cfg.reset_gated_s,
            reset_inflation=cfg.reset_inflation,
            reset_velocity_sigma_mps=cfg.initial_velocity_sigma_mps,
        )
        self._pending.append(FixOutcome(fix.t, t, "init", "", math.nan, fix.instance))

    def _first_fix_problem(self, fix: PoseMeasurement) -> str:
        """'' if the first fix can start the filter, else its rejection class (the checks every fix gets)."""
        try:
            z_p = np.ascontiguousarray(fix.p, dtype=np.float64).reshape(3)
            z_R = np.ascontiguousarray(fix.R, dtype=np.float64).reshape(3, 3)
            cov = (np.zeros((6, 6)) if fix.cov is None
                   else np.ascontiguousarray(fix.cov, dtype=np.float64).reshape(6, 6))
            t_m = float(fix.t)
        except (ValueError, TypeError):
            return "malformed"
        if not math.isfinite(t_m):
            return "nonfinite"
        check = dkf_core.check_fix(z_p, z_R, cov, 1e-6)
        return "" if check in (dkf_core.FIX_OK, dkf_core.FIX_NO_COVARIANCE) else CHECK_REASON[check]

    def _record(self, out, instance: int) -> None:
        self._pending.append(FixOutcome(out.t, self.filter.t, out.status, out.reason, out.nis, instance))
        if out.status == "reset":
            self._events.append(Event(self.filter.t, "filter_reset", (
                f"{self.cfg.reset_gated_fixes}+ consecutive fixes gated over {self.cfg.reset_gated_s:g} s+: attitude and "
                f"position reset to the fix captured at {out.t:.3f} s (NIS {out.nis:.1f}); reset {self.filter.resets}")))

    def _backup_fix(self, m) -> PoseMeasurement | None:
        """A motion-capture pose as a camera pose fix (the body pose in S through T_BC), at backup_rate_hz."""
        if float(m.t) < self._next_backup_t:
            return None
        self._next_backup_t = float(m.t) + self.backup_every - 1e-9
        p_sb, r_sb = marker_to_body_in_ship(np.asarray(m.p, float), np.asarray(m.R, float), self.marker_offset,
                                            self.ship)
        self.backup_fixes += 1
        return PoseMeasurement(float(m.t), p_sb + r_sb @ self.T_BC.p, r_sb @ self.T_BC.R, self.backup_cov.copy(),
                               "mocap", -2)

    def on_message(self, topic: str, msg, t: float) -> None:
        if topic == "failsafe":
            if msg.backup == "mocap" and self.backup == "mocap" and not self.on_backup:
                self.on_backup = True
                self._events.append(Event(t, "backup_source", "the filter fuses motion capture from now on"))
            return
        if topic == "command":
            self._command = msg
            return
        if topic == "mocap":
            if not self.on_backup:
                return
            msg = self._backup_fix(msg)
            if msg is None:
                return
            topic = "fix"
        if topic == "imu":
            if not imu_sample_ok(msg.gyro, msg.accel, *self.imu_limits):
                self.imu_rejected += 1  # not propagated: the gap it leaves is bridged on the last good sample
                return
            self._last_imu = msg
            self._gap_omega = None
            if self.filter is not None:
                for out in self.filter.predict(msg):
                    self._record(out, -1)
                while self._held and self._held[0].t <= self.filter.t + self.cfg.future_tolerance_s:
                    fix = self._held.pop(0)
                    self._record(self.filter.fuse(fix), fix.instance)
            return
        fix: PoseMeasurement = msg
        if _time_of(fix) > t + self.cfg.future_tolerance_s:  # stamped after it arrived: the sender's clock is off
            if self.filter is None:
                self.rejected_before_start["future"] += 1
                self._pending.append(FixOutcome(_time_of(fix), t, "rejected", "future", math.nan, fix.instance))
            else:
                self._record(self.filter._reject("future", _time_of(fix)), fix.instance)
            return
        if self.filter is None:
            problem = self._first_fix_problem(fix)
            if problem:
                self.rejected_before_start[problem] += 1
                t_fix = float(fix.t) if isinstance(fix.t, (int, float)) else math.nan
                self._pending.append(FixOutcome(t_fix, t, "rejected", problem, math.nan, fix.instance))
                return
            self._start(fix, t)
            return
        ahead = _time_of(fix) - self.filter.t
        if self.cfg.future_tolerance_s < ahead <= self.cfg.hold_future_s:  # the filter runs behind: hold it
            self._held.append(fix)
            self._held.sort(key=_time_of)
            self.held += 1
            return
        self._record(self.filter.fuse(fix), fix.instance)

    def warm_up(self) -> None:
        """A throwaway copy starts on a fix, predicts on level IMU samples, fuses a late fix and publishes."""
        import copy

        from vitlctl.messages import ImuSample
        from vitlctl.nodes.base import DiscardBus

        spare, bus = copy.deepcopy(self), DiscardBus()
        p_sc, r_sc = self.T_BC.p + np.array([0.0, 0.0, 1.0]), np.ascontiguousarray(self.T_BC.R)
        spare.on_message("fix", PoseMeasurement(0.0, p_sc, r_sc, self.default_cov.copy(), "warm_up", 0), 0.0)
        zero, up = np.zeros(3), np.array([0.0, 0.0, 9.81])
        for k in range(1, 121):
            t = k * self.period_s
            spare.on_message("imu", ImuSample(t, zero.copy(), up.copy()), t)
            if k == 110:  # 0.55 s after its capture, as a fix arrives in flight
                spare.on_message("fix", PoseMeasurement(t - 0.5, p_sc, r_sc, self.default_cov.copy(), "warm_up", 0), t)
            spare.tick(t, bus)

    # -------------------------------------------------------------- outputs

    def _bridge_gap(self, t: float) -> None:
        """No good IMU sample for ``gap_fill_s``: propagate to ``t`` a period at a time on the samples the vehicle
        model gives for the controller's latest command (specific force thrust / m along b3; the body rate from
        the last good gyro reading under the commanded moment, J w' = M - w x J w).  A frozen estimate, or one
        coasting on a held sample, would have the controller fly the vehicle into the deck within the gap."""
        f, last, cmd = self.filter, self._last_imu, self._command
        if self._gap_omega is None:
            self._gap_omega = np.asarray(last.gyro, float).copy()
        dt = self.period_s
        while t - f.t > self.gap_fill_s:
            w = self._gap_omega
            if cmd is not None:
                accel = np.array([0.0, 0.0, float(cmd.thrust) / self.mass])
                m = np.asarray(cmd.moment, float)
                w = w + dt * (self.inertia_inv @ (m - np.cross(w, self.inertia @ w)))
                self._gap_omega = w
            else:
                accel = np.asarray(last.accel, float)
            for out in f.predict(ImuSample(f.t + dt, w.copy(), accel)):
                self._record(out, -1)
            self.imu_filled += 1

    def tick(self, t: float, bus: Bus) -> None:
        f = self.filter
        if f is not None and self._last_imu is not None and f.t == f.t and t - f.t > self.gap_fill_s:
            self._bridge_gap(t)
        for out in self._pending:
            bus.publish("dkf", out)
        self._pending.clear()
        for ev in self._events:
            bus.publish("events", ev)
        self._events.clear()
        f = self.filter
        if f is None or not f.t == f.t:  # not started, or no IMU sample yet
            return
        if self.cfg.rest_update:
            self._rest(f)
        bus.publish("estimate", f.estimate())
        # on a fixed time grid, so that the covariance samples of flights of different seeds line up (Monte-Carlo NEES)
        if self.cov_every and round(t / self.period_s) % self.cov_every == 0:
            bus.publish("estimate_cov", Covariance(f.t, f.P))

    def _rest(self, f: DelayedKalmanFilter) -> None:
        """The resting update (class docstring) while the controller is disarmed."""
        cmd = self._command
        if cmd is None or cmd.armed:
            return
        if f.rest(self.cfg.rest_velocity_sigma_mps):
            self.rest_updates += 1
        else:
            self.rest_gated += 1

    def summary(self) -> FilterSummary:
        """Fix bookkeeping for metrics.json."""
        if self.filter is None:
            return FilterSummary(started=False, rejected=dict(self.rejected_before_start),
                                 imu_rejected=self.imu_rejected)
        c = self.filter.counts()
        rejected = {k: v + self.rejected_before_start.get(k, 0) for k, v in c["rejected"].items()}
        return FilterSummary(started=True, fixes_applied=c["applied"], rejected=rejected,
                             mode=self.cfg.mode, rest_updates=self.rest_updates, rest_gated=self.rest_gated,
                             imu_out_of_order=c["imu_out_of_order"], imu_rejected=self.imu_rejected,
                             resets=c["resets"], held=self.held, backup_fixes=self.backup_fixes,
                             imu_filled=self.imu_filled)


def _time_of(fix: PoseMeasurement) -> float:
    """The fix's capture time, or NaN when it has none a filter could use (then ``fuse`` rejects it)."""
    try:
        t = float(fix.t)
    except (TypeError, ValueError):
        return math.nan
    return t


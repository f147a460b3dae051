"""The delayed-Kalman-filter estimator node: IMU propagation, delayed pose fixes, current-time estimate."""

from __future__ import annotations

import math

import numpy as np

from vitlctl.config.schema import DkfEstimatorConfig
from vitlctl.core import dkf as dkf_core
from vitlctl.core.sensors import ImuNoise
from vitlctl.estimation.dkf import DelayedKalmanFilter
from vitlctl.frames import Pose
from vitlctl.messages import Covariance, FixOutcome, PoseMeasurement
from vitlctl.nodes.base import Bus, Node
from vitlctl.scene.camera import Camera
from vitlctl.vehicle import Quadrotor


class DkfEstimator(Node):
    """Fuses 200 Hz IMU with delayed, out-of-order camera pose fixes (``estimator=dkf``).

    The filter starts from its first fix (pose from the fix, at rest, with the
    fix's covariance and the configured priors): no estimate is published
    before that, so the controller stays disarmed.  Every later fix goes
    through ``DelayedKalmanFilter.fuse`` and its outcome is published on
    ``/dkf``; the full covariance goes out on ``/estimate_cov`` at ``cov_rate_hz``.
    """

    name = "estimator"
    subscribes = ("imu", "fix")
    publishes = ("estimate", "estimate_cov", "dkf")

    def __init__(self, cfg: DkfEstimatorConfig, vehicle: Quadrotor, ship: Pose, period_s: float, camera: Camera):
        self.cfg = cfg
        self.period_s = period_s
        self.T_BC = camera.T_BC
        self.noise = ImuNoise(cfg.gyro_noise_density, cfg.accel_noise_density, cfg.gyro_bias_walk, cfg.accel_bias_walk)
        sp, sr = cfg.default_fix_position_sigma_m, math.radians(cfg.default_fix_attitude_sigma_deg)
        self.default_cov = np.diag([sp**2] * 3 + [sr**2] * 3)
        self.filter: DelayedKalmanFilter | None = None
        self.cov_every = max(1, int(round(1.0 / (cfg.cov_rate_hz * period_s)))) if cfg.cov_rate_hz > 0 else 0
        self._ticks = 0
        self._pending: list[FixOutcome] = []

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
        )
        self._pending.append(FixOutcome(fix.t, t, "init", "", math.nan, fix.instance))

    def on_message(self, topic: str, msg, t: float) -> None:
        if topic == "imu":
            if self.filter is not None:
                for out in self.filter.predict(msg):
                    self._pending.append(FixOutcome(out.t, self.filter.t, out.status, out.reason, out.nis, -1))
            return
        fix: PoseMeasurement = msg
        if self.filter is None:
            if np.all(np.isfinite(fix.p)) and np.all(np.isfinite(fix.R)):
                self._start(fix, t)
            return
        out = self.filter.fuse(fix)
        self._pending.append(FixOutcome(fix.t, self.filter.t, out.status, out.reason, out.nis, fix.instance))

    # -------------------------------------------------------------- outputs

    def tick(self, t: float, bus: Bus) -> None:
        for out in self._pending:
            bus.publish("dkf", out)
        self._pending.clear()
        f = self.filter
        if f is None or not f.t == f.t:  # not started, or no IMU sample yet
            return
        bus.publish("estimate", f.estimate())
        self._ticks += 1
        if self.cov_every and self._ticks % self.cov_every == 0:
            bus.publish("estimate_cov", Covariance(f.t, f.P))

    def summary(self) -> dict:
        """Fix bookkeeping for metrics.json."""
        if self.filter is None:
            return {"started": False}
        c = self.filter.counts()
        return {"started": True, "fixes_applied": c["applied"], "rejected": c["rejected"], "mode": self.cfg.mode,
                "imu_out_of_order": c["imu_out_of_order"]}


"""The ``estimator`` group: truth, motion capture, the delayed Kalman filter."""

from __future__ import annotations

from dataclasses import dataclass

from vitlctl.config.fields import fld


@dataclass
class TruthEstimatorConfig:
    """Passes the plant's true state through (an upper bound for every other estimator)."""

    _target_: str = "vitlctl.nodes.estimators.TruthEstimator"


@dataclass
class MocapEstimatorConfig:
    """Vicon pose, finite-difference velocity, gyro rate."""

    _target_: str = "vitlctl.nodes.estimators.MocapEstimator"
    velocity_window: int = fld(10, "Vicon samples in the least-squares velocity fit", ge=2)


@dataclass
class DkfEstimatorConfig:
    """Delayed Kalman filter: IMU propagation, pose fixes applied at their capture time."""

    _target_: str = "vitlctl.nodes.dkf.DkfEstimator"
    mode: str = fld("delayed", "delayed: exact, at capture time; naive: the fix treated as current (ablation)",
                    choices=("delayed", "naive"))
    tau_max_s: float = fld(0.6, "oldest fix the history buffer can take (its size); must cover the latency's tail",
                           unit="s", gt=0, le=10.0, why="the buffer holds tau_max_s of 200 Hz states, covariances "
                                                        "and IMU samples; the paper uses 0.55 s and 5.5 s")
    estimate_gyro_bias: bool = fld(True, "estimate the gyro bias too (15 instead of 12 error states); a VN-100 turn-on bias tilts the estimate otherwise")
    gate_probability: float = fld(0.9999, "chi-square innovation gate on the 6-dof NIS (0 disables)", ge=0, lt=1)
    future_tolerance_s: float = fld(0.01, "fixes stamped later than now + this are rejected", unit="s", ge=0)
    hold_future_s: float = fld(0.5, "a fix stamped up to this far ahead of the filter's IMU time is held and fused when "
                                    "the IMU stream reaches it (a real-time flight computer running behind its IMU "
                                    "stream); further ahead it is rejected as future", unit="s", ge=0)
    rest_update: bool = fld(True, "while the controller is disarmed (the vehicle resting on the deck) fuse a "
                                  "resting update at every IMU sample: the velocity is zero")
    rest_velocity_sigma_mps: float = fld(0.01, "velocity sigma of the resting update", unit="m/s", gt=0)
    reset_gated_fixes: int = fld(5, "reset attitude and position to the fix after this many consecutive gated fixes "
                                    "(as PX4's EKF2 does; 0: never)", ge=0)
    reset_gated_s: float = fld(1.0, "... when they also span at least this much capture time", unit="s", ge=0)
    reset_inflation: float = fld(4.0, "the reset's attitude and position covariance: the fix's, times this", ge=1)
    gyro_noise_density: float = fld(6.1e-5, "assumed gyro white noise (VN-100)", unit="rad/s/sqrt(Hz)", gt=0)
    accel_noise_density: float = fld(1.37e-3, "assumed accelerometer white noise (VN-100)", unit="m/s^2/sqrt(Hz)", gt=0)
    gyro_bias_walk: float = fld(1e-5, "assumed gyro bias random walk", unit="rad/s^2/sqrt(Hz)", ge=0)
    accel_bias_walk: float = fld(1e-4, "assumed accelerometer bias random walk", unit="m/s^3/sqrt(Hz)", gt=0)
    default_fix_position_sigma_m: float = fld(0.1, "fix position sigma when a fix carries no covariance", unit="m", gt=0)
    default_fix_attitude_sigma_deg: float = fld(2.0, "fix attitude sigma when a fix carries no covariance", unit="deg", gt=0)
    initial_velocity_sigma_mps: float = fld(0.1, "prior velocity sigma at start (on the deck)", unit="m/s", gt=0)
    initial_accel_bias_sigma: float = fld(0.05, "prior accelerometer bias sigma", unit="m/s^2", gt=0)
    initial_gyro_bias_sigma: float = fld(0.002, "prior gyro bias sigma (with estimate_gyro_bias)", unit="rad/s", gt=0)
    cov_rate_hz: float = fld(20.0, "rate of the full covariance on /estimate_cov (for NEES)", unit="Hz", ge=0)


SCHEMAS: dict[str, type] = {"truth": TruthEstimatorConfig, "mocap": MocapEstimatorConfig, "dkf": DkfEstimatorConfig}


def register(cs) -> None:
    """Store this group's schemas in Hydra's ConfigStore under ``schema/estimator/<option>``."""
    for name, node in SCHEMAS.items():
        cs.store(group="schema/estimator", name=name, node=node)

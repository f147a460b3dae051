"""Structured-config schemas: one dataclass per config group option.

Each YAML option in ``conf/`` starts from its schema (``defaults: [/schema/...]``),
so Hydra rejects an unknown key or a wrong type while composing; the ranges in
the field metadata and each schema's ``check()`` are enforced by
``vitlctl.config.validate`` before anything runs.  ``_target_`` names the class
that the pipeline builds from the option (it receives this config object).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from vitlctl.config.fields import fld
from vitlctl.gui.config import ViewerConfig
from vitlctl.perception.config import TnnmoPerceptionConfig
from vitlctl.render.config import GaussianRendererConfig, MeshRendererConfig
from vitlctl.runtime.realtime import RealtimeRuntimeConfig
from vitlctl.scene.config import CameraConfig

# --------------------------------------------------------------------------- vehicle


@dataclass
class VehicleConfig:
    """The airframe.  Figures for FDCL's (GWU) ~2 kg lab quadrotor, see conf/vehicle/fdcl_quad.yaml."""

    _target_: str = "vitlctl.vehicle.Quadrotor"
    name: str = fld("quad", "vehicle name")
    mass_kg: float = fld(1.95, "total mass", unit="kg", gt=0)
    inertia_kgm2: list[float] = fld([0.02, 0.02, 0.04], "principal inertia Jxx, Jyy, Jzz", unit="kg m^2", gt=0, length=3)
    frame: str = fld("plus", "rotor layout: 'plus' (rotor 1 on +x) or 'x' (rotor 1 at +45 deg)", choices=("plus", "x"))
    arm_length_m: float = fld(0.23, "CoM to rotor axis distance", unit="m", gt=0)
    thrust_coeff: float = fld(1.48e-5, "rotor thrust = thrust_coeff * w^2", unit="N s^2/rad^2", gt=0)
    torque_to_thrust_m: float = fld(0.0135, "rotor reaction torque per newton of thrust", unit="m", gt=0)
    motor_tau_s: float = fld(0.03, "first-order motor speed time constant", unit="s", gt=0)
    rotor_speed_min_rad_s: float = fld(0.0, "lowest rotor speed while armed", unit="rad/s", ge=0)
    rotor_speed_max_rad_s: float = fld(920.0, "highest rotor speed (loaded, full throttle)", unit="rad/s", gt=0)
    drag_coeff_ns_per_m: float = fld(0.0, "linear translational drag coefficient", unit="N s/m", ge=0)
    gear_height_m: float = fld(0.1, "CoM height above the deck when resting on the gear", unit="m", ge=0)
    marker_offset_m: list[float] = fld([0.0, 0.0, 0.08], "Vicon marker-frame origin in the body frame", unit="m", length=3)

    def check(self) -> list[str]:
        errs = []
        if self.rotor_speed_max_rad_s <= self.rotor_speed_min_rad_s:
            errs.append(f"rotor_speed_max_rad_s: must exceed rotor_speed_min_rad_s ({self.rotor_speed_min_rad_s})")
        lift = 4.0 * self.thrust_coeff * self.rotor_speed_max_rad_s**2
        weight = self.mass_kg * 9.81
        if lift <= weight:
            errs.append(f"thrust_coeff: the rotors cannot lift the vehicle ({lift:.1f} N max < {weight:.1f} N weight)")
        return errs


# --------------------------------------------------------------------------- mission


@dataclass
class LegConfig:
    """One straight leg of a mission at mission altitude."""

    length_m: float = fld(7.5, "leg length", unit="m", ge=0)
    heading_deg: float = fld(180.0, "leg direction in the ship frame (0 = toward the bow, 90 = to port)", unit="deg")
    speed_mps: float = fld(0.5, "peak speed along the leg", unit="m/s", gt=0)
    hover_s: float = fld(3.0, "hover at the end of the leg", unit="s", ge=0)


@dataclass
class MissionConfig:
    """A mission: idle, take off, fly legs, land.  Missions are configs (conf/mission/)."""

    name: str = fld("hover", "mission name (names the run folder)")
    start_xy_m: list[float] = fld([0.0, 0.0], "take-off point on the deck in the ship frame", unit="m", length=2)
    altitude_m: float = fld(1.0, "cruise height of the CoM above the deck", unit="m", gt=0)
    yaw_deg: float = fld(0.0, "constant heading in the ship frame (0 = facing the bow)", unit="deg")
    leg_length_m: float = fld(0.0, "leg length the mission's legs refer to", unit="m", ge=0)
    speed_mps: float = fld(0.5, "peak leg speed the mission's legs refer to", unit="m/s", gt=0)
    climb_speed_mps: float = fld(0.3, "peak vertical speed of take-off and landing", unit="m/s", gt=0)
    accel_limit_mps2: float = fld(1.0, "peak acceleration of any move", unit="m/s^2", gt=0)
    idle_s: float = fld(3.0, "time on the deck before take-off (the estimator converges on its first fixes)", unit="s", ge=0)
    hover_s: float = fld(3.0, "hover after take-off (and after each leg unless the leg says otherwise)", unit="s", ge=0)
    settle_s: float = fld(1.0, "time on the deck after landing before the run ends", unit="s", ge=0)
    land_push_m: float = fld(0.05, "the landing aims this far below the deck, so touchdown comes before disarming",
                             unit="m", ge=0)
    legs: list[LegConfig] = field(default_factory=list)


# --------------------------------------------------------------------------- controller


@dataclass
class GeometricControllerConfig:
    """Geometric tracking controller on SE(3) (Lee, Leok, McClamroch 2010)."""

    _target_: str = "vitlctl.nodes.controller.GeometricController"
    rate_hz: float = fld(200.0, "control rate", unit="Hz", gt=0)
    kx: list[float] = fld([16.0, 16.0, 20.0], "position gain per axis", unit="N/m", gt=0, length=3)
    kv: list[float] = fld([12.0, 12.0, 12.0], "velocity gain per axis", unit="N s/m", gt=0, length=3)
    kr: list[float] = fld([1.6, 1.6, 0.6], "attitude gain per body axis", unit="N m/rad", gt=0, length=3)
    kw: list[float] = fld([0.4, 0.4, 0.1], "angular-rate gain per body axis", unit="N m s/rad", gt=0, length=3)
    ki_x: float = fld(0.0, "position integral gain (0 disables)", unit="N/(m s)", ge=0)
    ki_x_limit: float = fld(1.0, "saturation of the position integral state", unit="m s", gt=0)
    ki_r: float = fld(0.0, "attitude integral gain (0 disables)", unit="N m/(rad s)", ge=0)
    ki_r_limit: float = fld(0.5, "saturation of the attitude integral state", unit="rad s", gt=0)


# --------------------------------------------------------------------------- estimators


@dataclass
class TruthEstimatorConfig:
    """Passes the plant's true state through (an upper bound for every other estimator)."""

    _target_: str = "vitlctl.nodes.estimators.TruthEstimator"


@dataclass
class MocapEstimatorConfig:
    """Vicon pose, finite-difference velocity, gyro rate."""

    _target_: str = "vitlctl.nodes.estimators.MocapEstimator"
    velocity_window: int = fld(10, "Vicon samples in the least-squares velocity fit", ge=2)


# --------------------------------------------------------------------------- perception and scheduling


@dataclass
class GridSchedulingConfig:
    """N estimator instances on staggered frames of a fixed time grid (explicit wait)."""

    rate_hz: float = fld(5.0, "commanded fix rate over all instances (set below sustained throughput)", unit="Hz", gt=0)
    instances: int = fld(2, "parallel estimator instances; instance k takes frames k, k+N, ...", ge=1)
    start_s: float = fld(0.0, "time of the grid's first frame", unit="s", ge=0)


@dataclass
class OraclePerceptionConfig:
    """True camera pose + estimator-like noise, delivered late (fast sweeps, no images).

    Defaults: the paper's worst case, 0.55 s from capture to fix at 5 Hz from 2
    instances (0.19 s render and WiFi + 0.36 s busy in inference, so each
    instance waits 0.04 s of its 0.4 s slot: the explicit wait that keeps the
    link's jitter from dropping frames), and the errors of the shipped TNN-MO
    checkpoint (``perception=tnnmo``) measured on its calibration frames
    (``data.CALIBRATION_SEED``, 200 outback poses, the 95 % of fixes with the
    smallest NEES): 0.21 % of range in depth, 0.40 % / 0.72 % across (camera x /
    y), 0.71 / 0.27 / 0.10 deg about the camera axes, lateral and rotation errors
    correlated at 0.9.  The paper's own TNN-MO on real images is several times
    noisier (0.66-0.97 % of range, 1.1-4.0 deg): ``depth_error_pct=1.0
    lateral_error_pct=[0.3,0.3] attitude_sigma_deg=[1.5,1.5,1.5]
    lateral_rotation_corr=0`` is the error model this option had before.
    """

    _target_: str = "vitlctl.nodes.perception.OraclePerception"
    link_s: float = fld(0.19, "capture to instance: render + WiFi latency (mean)", unit="s", ge=0)
    link_jitter_s: float = fld(0.01, "std of the link latency", unit="s", ge=0)
    inference_s: float = fld(0.36, "time an instance is busy with one frame (mean)", unit="s", ge=0)
    inference_jitter_s: float = fld(0.0, "std of the inference time", unit="s", ge=0)
    depth_error_pct: float = fld(0.21, "position error along the optical axis, % of range to the ship (1 sigma)",
                                 unit="%", ge=0)
    lateral_error_pct: list[float] = fld([0.40, 0.72], "position error across the optical axis (camera x right, y down), "
                                                       "% of range (1 sigma)", unit="%", ge=0, length=2)
    attitude_sigma_deg: list[float] = fld([0.71, 0.27, 0.10], "attitude error about the camera's x, y, z axes (1 sigma)",
                                          unit="deg", ge=0, length=3)
    lateral_rotation_corr: float = fld(0.9, "correlation of each lateral error with the rotation that looks alike "
                                            "(a monocular camera confuses them)", ge=0, lt=1)
    reported_cov_scale: float = fld(1.0, "scale of the covariance the fixes report (1 = honest)", gt=0)
    ship_reference_m: list[float] = fld([8.0, 0.0, 2.5], "ship point that range is measured to, in S", unit="m", length=3)


@dataclass
class DkfEstimatorConfig:
    """Delayed Kalman filter: IMU propagation, pose fixes applied at their capture time."""

    _target_: str = "vitlctl.nodes.dkf.DkfEstimator"
    mode: str = fld("delayed", "delayed: exact, at capture time; naive: the fix treated as current (ablation)",
                    choices=("delayed", "naive"))
    tau_max_s: float = fld(0.6, "oldest fix the history buffer can take (its size); must cover the latency's tail",
                           unit="s", gt=0)
    estimate_gyro_bias: bool = fld(True, "estimate the gyro bias too (15 instead of 12 error states); a VN-100 turn-on bias tilts the estimate otherwise")
    gate_probability: float = fld(0.9999, "chi-square innovation gate on the 6-dof NIS (0 disables)", ge=0, lt=1)
    future_tolerance_s: float = fld(0.01, "fixes stamped later than now + this are rejected", unit="s", ge=0)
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


# --------------------------------------------------------------------------- failsafe


@dataclass
class FailsafeConfig:
    """The flight computer's failsafe: stop and land where it is when vision is lost (``vitlctl.nodes.failsafe``)."""

    _target_: str = "vitlctl.nodes.failsafe.FailsafeNode"
    vision_timeout_s: float = fld(2.0, "land when no fix has been accepted for this long while flying (0: never)",
                                  unit="s", ge=0)
    max_position_sigma_m: float = fld(1.0, "land when the estimate's position sigma (largest axis) exceeds this "
                                           "(0: never)", unit="m", ge=0)


# --------------------------------------------------------------------------- runtime


@dataclass
class SimRuntimeConfig:
    """Deterministic simulated-time executor (faster than real time)."""

    _target_: str = "vitlctl.runtime.sim.SimRuntime"
    dt_s: float = fld(0.005, "base tick: IMU, Vicon and control period", unit="s", gt=0, le=0.1)
    plant_substeps: int = fld(1, "integration steps of the plant per tick", ge=1)
    max_duration_s: float = fld(1800.0, "stop the run after this much simulated time at the latest", unit="s", gt=0)
    pace: float = fld(0.0, "0: as fast as possible; 1: paced to the wall clock (watching in the GUI); 2: twice as fast",
                      ge=0)


# --------------------------------------------------------------------------- ship and run


@dataclass
class ShipConfig:
    """Where the (static, level) virtual ship sits in the lab's world frame."""

    position_in_world_m: list[float] = fld([0.0, 0.0, 0.0], "origin of S in W", unit="m", length=3)
    yaw_in_world_deg: float = fld(0.0, "heading of the ship's x axis in W", unit="deg")


@dataclass
class RunConfig:
    """What a run writes."""

    record: bool = fld(True, "write the MCAP log of every topic")
    print_table: bool = fld(True, "print the evaluation table at the end")
    viz_rate_hz: float = fld(50.0, "rate of the Foxglove pose/transform views of truth and estimate (0: off)", unit="Hz", ge=0)
    abort_tracking_error_m: float = fld(
        3.0, "stop the flight as 'tracking_lost' when the vehicle is this far from its desired position (0: never)",
        unit="m", ge=0)


@dataclass
class VitlConfig:
    """The root: one field per config group plus run-wide settings."""

    vehicle: VehicleConfig = MISSING
    controller: Any = MISSING
    estimator: Any = MISSING
    runtime: Any = MISSING
    hardware: Any = MISSING
    perception: Any = MISSING
    scheduling: Any = MISSING
    renderer: Any = MISSING
    camera: CameraConfig = MISSING  # intrinsics and T_BC: the renderer, the perception, the filter and the GUI use it
    failsafe: FailsafeConfig = MISSING
    mission: MissionConfig = field(default_factory=MissionConfig)
    ship: ShipConfig = field(default_factory=ShipConfig)
    run: RunConfig = field(default_factory=RunConfig)
    seed: int = fld(0, "seed of every random generator in the run (each component derives its own stream)", ge=0)
    gui: bool = fld(False, "open the web GUI (viser) beside the flight (a simulated one is paced to the wall clock "
                           "unless runtime.pace is set; a real-time one is watched over its ZeroMQ stream)")
    viewer: ViewerConfig = field(default_factory=ViewerConfig)


# Schemas that YAML options extend, by group.
GROUP_SCHEMAS: dict[str, dict[str, type]] = {
    "vehicle": {"quadrotor": VehicleConfig},
    "controller": {"geometric": GeometricControllerConfig},
    "estimator": {"truth": TruthEstimatorConfig, "mocap": MocapEstimatorConfig, "dkf": DkfEstimatorConfig},
    "runtime": {"sim": SimRuntimeConfig, "realtime": RealtimeRuntimeConfig},
    "perception": {"oracle": OraclePerceptionConfig, "tnnmo": TnnmoPerceptionConfig},
    "scheduling": {"grid": GridSchedulingConfig},
    "renderer": {"mesh": MeshRendererConfig, "gaussian": GaussianRendererConfig},
    "failsafe": {"default": FailsafeConfig},
    "camera": {"default": CameraConfig},
}


def register(cs: ConfigStore | None = None) -> None:
    """Store the root schema and every group schema under ``schema/<group>/<name>``."""
    cs = cs or ConfigStore.instance()
    cs.store(name="vitl_schema", node=VitlConfig)
    for group, options in GROUP_SCHEMAS.items():
        for name, node in options.items():
            cs.store(group=f"schema/{group}", name=name, node=node)


__all__ = [
    "VehicleConfig",
    "LegConfig",
    "MissionConfig",
    "GeometricControllerConfig",
    "TruthEstimatorConfig",
    "MocapEstimatorConfig",
    "DkfEstimatorConfig",
    "FailsafeConfig",
    "SimRuntimeConfig",
    "GridSchedulingConfig",
    "OraclePerceptionConfig",
    "ShipConfig",
    "RunConfig",
    "ViewerConfig",
    "VitlConfig",
    "GROUP_SCHEMAS",
    "register",
]

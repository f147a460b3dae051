"""Config schemas of ``hardware=mock`` (light: the entry point loads only this module, never the plant)."""

from __future__ import annotations

from dataclasses import dataclass, field

from vitlctl.config.fields import fld


@dataclass
class PlantConfig:
    """Initial condition and disturbances of the simulated vehicle."""

    initial_rpy_deg: list[float] = fld([0.0, 0.0, 0.0], "initial roll, pitch, yaw (added to the mission heading)", unit="deg", length=3)
    initial_offset_m: list[float] = fld([0.0, 0.0, 0.0], "initial position offset from the take-off point", unit="m", length=3)
    disturbance_force_n: list[float] = fld([0.0, 0.0, 0.0], "constant external force in S (wind)", unit="N", length=3)


@dataclass
class ImuConfig:
    """IMU error model (VN-100 class, see module doc)."""

    rate_hz: float = fld(200.0, "sample rate", unit="Hz", gt=0)
    latency_s: float = fld(0.0, "sample-to-delivery latency (the VN-100 over a UART is well under one period)", unit="s",
                           ge=0)
    gyro_noise_density: float = fld(6.1e-5, "gyro white-noise density", unit="rad/s/sqrt(Hz)", ge=0)
    accel_noise_density: float = fld(1.37e-3, "accelerometer white-noise density", unit="m/s^2/sqrt(Hz)", ge=0)
    gyro_bias_walk: float = fld(1e-5, "gyro bias random-walk density", unit="rad/s^2/sqrt(Hz)", ge=0)
    accel_bias_walk: float = fld(1e-4, "accelerometer bias random-walk density", unit="m/s^3/sqrt(Hz)", ge=0)
    gyro_bias_init_std: float = fld(5e-4, "spread of the turn-on gyro bias", unit="rad/s", ge=0)
    accel_bias_init_std: float = fld(0.02, "spread of the turn-on accelerometer bias", unit="m/s^2", ge=0)


@dataclass
class ViconConfig:
    """Motion-capture model."""

    rate_hz: float = fld(200.0, "frame rate", unit="Hz", gt=0)
    latency_s: float = fld(0.005, "capture-to-delivery latency", unit="s", ge=0)
    position_noise_m: float = fld(2e-4, "position noise (1 sigma, per axis)", unit="m", ge=0)
    attitude_noise_deg: float = fld(0.05, "attitude noise (1 sigma, per axis)", unit="deg", ge=0)


@dataclass
class MockHardwareConfig:
    """Simulated plant, IMU and Vicon."""

    _target_: str = "vitlctl_mock.hardware.MockHardware"
    plant: PlantConfig = field(default_factory=PlantConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    vicon: ViconConfig = field(default_factory=ViconConfig)


@dataclass
class ImuWatchConfig:
    """A watch on the IMU stream: counts the samples and the gaps between them (``+nodes=imu_watch``; place it in a
    graph with ``built_from: nodes.imu_watch``)."""

    _target_: str = "vitlctl_mock.nodes.ImuWatch"
    max_gap_s: float = fld(0.02, "a gap between two samples' stamps longer than this is counted and reported as an "
                                 "imu_gap event", unit="s", gt=0)
    period_s: float = fld(0.1, "how often it looks at what it has counted", unit="s", gt=0)


def register(cs) -> None:
    """Entry point: adds the ``hardware=mock`` option and the ``imu_watch`` node (``+nodes=imu_watch``)."""
    cs.store(group="hardware", name="mock", node=MockHardwareConfig)
    cs.store(group="nodes", name="imu_watch", node=ImuWatchConfig, package="nodes.imu_watch")

"""``hardware=mock``: the simulated plant, Vicon and IMU that stand in for the lab.

Registered through the ``vitlctl.plugins`` entry point like any outside
hardware plugin; the lab's real drivers (Vicon SDK, VN-100, motor drivers)
plug in the same way with their own ``hardware=<name>`` option.

Sensor figures
--------------
IMU, VectorNav VN-100 datasheet: gyro noise density 0.0035 deg/s/sqrt(Hz)
(6.1e-5 rad/s/sqrt(Hz)), accelerometer 0.14 mg/sqrt(Hz) (1.37e-3 m/s^2/sqrt(Hz)),
gyro in-run bias stability 5-10 deg/h, accelerometer 0.04 mg; the bias
random-walk densities below are of that order.  Vicon (Vantage/Valkyrie class,
as in the paper): 200 Hz, about 5 ms latency, sub-millimetre position noise.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from hydra.core.config_store import ConfigStore

from vitlctl.config.fields import fld
from vitlctl.core import dynamics, sensors, so3
from vitlctl.frames import Pose
from vitlctl.messages import ImuSample, MocapPose, State
from vitlctl.nodes.base import Bus, Node
from vitlctl.seeding import component_rng
from vitlctl.vehicle import Quadrotor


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

    _target_: str = "vitlctl_mock.MockHardware"
    plant: PlantConfig = field(default_factory=PlantConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    vicon: ViconConfig = field(default_factory=ViconConfig)


def register(cs: ConfigStore) -> None:
    """Entry point: adds the ``hardware=mock`` option."""
    cs.store(group="hardware", name="mock", node=MockHardwareConfig)


def _period(rate_hz: float, dt_s: float, what: str) -> float:
    ticks = round(1.0 / (rate_hz * dt_s))
    if ticks < 1 or abs(ticks * dt_s * rate_hz - 1.0) > 1e-6:
        from vitlctl.config import ConfigError

        raise ConfigError(f"hardware.{what}.rate_hz: {rate_hz} Hz is not a whole number of runtime ticks of {dt_s} s")
    return ticks * dt_s


class PlantNode(Node):
    """Integrates the vehicle under the latest rotor command and publishes the truth."""

    name = "plant"
    subscribes = ("command",)
    publishes = ("truth",)

    def __init__(self, vehicle: Quadrotor, state0: np.ndarray, cfg: PlantConfig, dt_s: float, substeps: int):
        self.vehicle = vehicle
        self.s = state0.copy()
        self.period_s = dt_s
        self.h = dt_s / substeps
        self.substeps = substeps
        self.f_ext = np.asarray(cfg.disturbance_force_n, dtype=float)
        self.w_cmd = np.zeros(4)
        self.t_state = 0.0
        self.on_ground = True
        self.ground_z = 0.0
        self.fs = None

    def on_message(self, topic: str, msg, t: float) -> None:
        self.w_cmd = msg.rotor_speed_cmd

    def tick(self, t: float, bus: Bus) -> None:
        sc, inertia, pos, spin = self.vehicle.packed
        steps = 0
        while self.t_state + steps * self.period_s < t - 1e-12:
            steps += 1
        if steps or self.fs is None:
            self.s, self.on_ground, self.fs = dynamics.advance(
                self.s, self.on_ground, self.w_cmd, self.h, steps * self.substeps, sc, inertia, self.vehicle.inertia_inv,
                pos, spin, self.f_ext, self.ground_z,
            )
            self.t_state += steps * self.period_s
        s = self.s
        bus.publish(
            "truth",
            State(t, s[0:3], s[3:6], s[6:15].reshape(3, 3), s[15:18], s[18:22], self.fs, self.on_ground),
        )


class ImuNode(Node):
    """IMU at the CoM, aligned with the body: truth + bias random walk + white noise."""

    name = "imu"
    subscribes = ("truth",)
    publishes = ("imu",)

    def __init__(self, cfg: ImuConfig, dt_s: float, rng: np.random.Generator):
        self.period_s = _period(cfg.rate_hz, dt_s, "imu")
        self.latency_s = cfg.latency_s
        noise = sensors.ImuNoise(cfg.gyro_noise_density, cfg.accel_noise_density, cfg.gyro_bias_walk, cfg.accel_bias_walk)
        self.sg, self.sa, self.sbg, self.sba = noise.per_sample(cfg.rate_hz)
        self.rng = rng
        self.bias_gyro = cfg.gyro_bias_init_std * rng.standard_normal(3)
        self.bias_accel = cfg.accel_bias_init_std * rng.standard_normal(3)
        self.truth: State | None = None

    def on_message(self, topic: str, msg: State, t: float) -> None:
        self.truth = msg

    def tick(self, t: float, bus: Bus) -> None:
        s = self.truth
        if s is None:
            return
        gyro, accel = sensors.imu_step(
            s.omega, s.specific_force, self.bias_gyro, self.bias_accel, self.rng.standard_normal(12),
            self.sg, self.sa, self.sbg, self.sba,
        )
        bus.publish("imu", ImuSample(s.t, gyro, accel), delay_s=self.latency_s)


class ViconNode(Node):
    """Tracks the marker frame in W and delivers it ``latency_s`` after capture."""

    name = "vicon"
    subscribes = ("truth",)
    publishes = ("mocap",)

    def __init__(self, cfg: ViconConfig, vehicle: Quadrotor, ship: Pose, dt_s: float, rng: np.random.Generator):
        self.period_s = _period(cfg.rate_hz, dt_s, "vicon")
        self.cfg = cfg
        self.offset = vehicle.marker_offset
        self.ship = ship
        self.sig_rot = np.deg2rad(cfg.attitude_noise_deg)
        self.rng = rng
        self.truth: State | None = None

    def on_message(self, topic: str, msg: State, t: float) -> None:
        self.truth = msg

    def tick(self, t: float, bus: Bus) -> None:
        s = self.truth
        if s is None:
            return
        p, r = sensors.mocap_step(
            self.ship.R, self.ship.p, s.x, s.R, self.offset, self.rng.standard_normal(6),
            self.cfg.position_noise_m, self.sig_rot,
        )
        bus.publish("mocap", MocapPose(s.t, p, r), delay_s=self.cfg.latency_s)


class MockHardware:
    """Builds the plant-role nodes of ``hardware=mock``."""

    def __init__(self, cfg: MockHardwareConfig, *, vehicle: Quadrotor, ship: Pose, dt_s: float, substeps: int,
                 start_xyz: np.ndarray, yaw_rad: float, seed: int):
        self.cfg = cfg
        pc = cfg.plant
        roll, pitch, yaw = np.deg2rad(pc.initial_rpy_deg)
        x0 = np.asarray(start_xyz, dtype=float) + np.asarray(pc.initial_offset_m, dtype=float)
        state0 = dynamics.make_state(x=x0, rot=so3.from_rpy(roll, pitch, yaw + yaw_rad))
        self.plant = PlantNode(vehicle, state0, pc, dt_s, substeps)
        self.imu = ImuNode(cfg.imu, dt_s, component_rng(seed, "imu"))
        self.vicon = ViconNode(cfg.vicon, vehicle, ship, dt_s, component_rng(seed, "vicon"))

    def nodes(self) -> dict[str, Node]:
        return {"plant": self.plant, "imu": self.imu, "vicon": self.vicon}

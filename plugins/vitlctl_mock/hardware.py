"""The nodes of ``hardware=mock``: plant, IMU and Vicon (figures: see the package docstring)."""

from __future__ import annotations

import numpy as np

from vitlctl.core import dynamics, sensors, so3
from vitlctl.frames import Pose
from vitlctl.messages import ImuSample, MocapPose, State
from vitlctl.nodes.base import Bus, Node
from vitlctl.seeding import component_rng
from vitlctl.vehicle import Quadrotor
from vitlctl_mock.config import ImuConfig, MockHardwareConfig, PlantConfig, ViconConfig


def _period(rate_hz: float, dt_s: float, what: str) -> float:
    ticks = round(1.0 / (rate_hz * dt_s))
    if ticks < 1 or abs(ticks * dt_s * rate_hz - 1.0) > 1e-6:
        from vitlctl.config import ConfigError

        raise ConfigError(f"hardware.{what}.rate_hz: {rate_hz} Hz is not a whole number of runtime ticks of {dt_s} s")
    return ticks * dt_s


def _warm_up(node: Node) -> None:
    """Two ticks of a throwaway copy of ``node``, on the resting state (loads its compiled code)."""
    import copy

    from vitlctl.nodes.base import DiscardBus

    spare, z = copy.deepcopy(node), np.zeros(3)
    rest = State(0.0, z.copy(), z.copy(), np.eye(3), z.copy(), np.zeros(4), np.array([0.0, 0.0, 9.81]), True)
    for t in (0.0, node.period_s):
        if "truth" in spare.subscribes:
            spare.on_message("truth", rest, t)
        spare.tick(t, DiscardBus())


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

    def warm_up(self) -> None:
        """Two steps of a throwaway copy (loads the compiled dynamics)."""
        _warm_up(self)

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

    def summary(self) -> dict:
        """Where the vehicle is (``metrics.json``: ``nodes.plant``): the flight's end even where its log stopped."""
        return {"t_s": float(self.t_state), "x_m": [float(v) for v in self.s[0:3]], "on_ground": bool(self.on_ground)}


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

    def warm_up(self) -> None:
        """Two ticks of a throwaway copy on the resting state."""
        _warm_up(self)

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

    def warm_up(self) -> None:
        """Two ticks of a throwaway copy on the resting state."""
        _warm_up(self)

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

    @staticmethod
    def checks(cfg, duration_s: float, role: str):
        """``vitlctl hw check``: the simulated sensors at rest and the renderer (``vitlctl_mock.check``)."""
        from vitlctl_mock.check import checks

        return checks(cfg, duration_s, role)

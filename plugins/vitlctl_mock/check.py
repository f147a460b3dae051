"""``vitlctl hw check`` on ``hardware=mock``: the simulated vehicle resting on its deck, its IMU and Vicon
stepped for the check's duration of simulated time, and the configured renderer as the camera.

The figures are those of the simulation's sensor models (a mis-set noise or bias fails them as a faulty
sensor would); the renderer is timed on the wall clock against the grid rate it must hold.
"""

from __future__ import annotations

import time

import numpy as np

from vitlctl.hwcheck import DeviceCheck, judge_camera, judge_imu, judge_mocap

SOURCE = "simulated (hardware=mock)"


class _Collect:
    """A bus that keeps what the sensors publish, with the delivery delay they ask for."""

    def __init__(self):
        self.got: dict[str, list] = {"imu": [], "mocap": [], "truth": []}
        self.delay_s: dict[str, float] = {}

    def publish(self, topic: str, msg, delay_s: float = 0.0) -> None:
        self.got[topic].append(msg)
        self.delay_s[topic] = delay_s


def sensors_at_rest(cfg, duration_s: float) -> list[DeviceCheck]:
    """The plant, IMU and Vicon nodes of the flight graph, in simulated time, the vehicle on its deck."""
    from vitlctl.graph import build_nodes, flight_graph
    from vitlctl.nodes.base import ticks_per_period

    dt = cfg.runtime.dt_s
    _vehicle, _traj, nodes = build_nodes(cfg, flight_graph(cfg), dt, names=["plant", "imu", "vicon"])
    bus = _Collect()
    schedule = ticks_per_period([nodes["plant"], nodes["imu"], nodes["vicon"]], dt)
    for k in range(int(round(duration_s / dt)) + 1):
        t = k * dt
        for node, every in schedule:
            if k % every == 0:
                node.tick(t, bus)
                if node.name == "plant":  # the sensors read the truth of this tick
                    for n in (nodes["imu"], nodes["vicon"]):
                        n.on_message("truth", bus.got["truth"][-1], t)
    imu, mocap = bus.got["imu"], bus.got["mocap"]
    hw = cfg.hardware
    out = [judge_imu([s.t for s in imu], [s.gyro for s in imu], [s.accel for s in imu], hw.imu.rate_hz, SOURCE,
                     latency_ms=1e3 * bus.delay_s.get("imu", 0.0))]
    out.append(judge_mocap([m.t for m in mocap], [m.p for m in mocap], hw.vicon.rate_hz, SOURCE, body="vehicle",
                           bodies_seen=["vehicle"] if mocap else [], latency_ms=1e3 * bus.delay_s.get("mocap", 0.0)))
    return out


def renderer_camera(cfg, duration_s: float, max_frames: int = 10) -> DeviceCheck:
    """The configured renderer as the ground's camera: frames over the deck, timed on the wall clock, against
    the grid rate the ground must hold (``scheduling.rate_hz``)."""
    from vitlctl.config import build
    from vitlctl.frames import Pose
    from vitlctl.scene.camera import Camera

    renderer = build(cfg.renderer, camera=Camera.from_config(cfg.camera))
    cam = renderer.camera
    pose = cam.pose_in_ship(Pose(np.eye(3), np.array([0.0, 0.0, 2.0])))
    renderer.render(pose)  # compile and warm up, as the ground does before its clock starts
    stamps, shape = [], (0, 0)
    end = time.perf_counter() + duration_s
    while len(stamps) < max_frames and (len(stamps) < 3 or time.perf_counter() < end):
        frame = renderer.render(pose)
        stamps.append(time.perf_counter())
        shape = frame.image.shape
    return judge_camera(stamps, shape, cfg.scheduling.rate_hz, f"{type(renderer).__name__} (the ground renders)")


def checks(cfg, duration_s: float, role: str) -> list[DeviceCheck]:
    """Every simulated device: the plant-role sensors (the ground's machine in the graph) and the renderer."""
    if role == "onboard":  # the mock's sensors all sit in the plant role, on the ground's machine
        return []
    return [*sensors_at_rest(cfg, duration_s), renderer_camera(cfg, duration_s)]

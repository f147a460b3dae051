"""The lab's vehicle on the bench, props off: ``vitlctl fly hardware=lab`` against the emulators (a VN-100 on a
pseudo-terminal, a PX4-like autopilot on loopback UDP, libmotioncapture's mock backend holding the vehicle at its
start on the deck).  The lab graph (``pipelines/vitl_lab.yaml``) runs in real time; the autopilot is armed only
after the preflight check passed, gets the controller's setpoints at its rate and is disarmed when the mission
ends; with the preflight off the arm is refused and the autopilot never arms."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import RecordingBus, free_base_port, write_video

from vitlctl.config import ConfigError, compose, validate
from vitlctl.core import so3
from vitlctl.graph import flight_graph, processes, ship_pose
from vitlctl.nodes.mission import plan

# a short hover: the bench flight's figures are the devices' and the motors', not the paper's
MISSION = ["+mission=hover", "mission.idle_s=1.5", "mission.hover_s=0.5", "mission.altitude_m=0.6",
           "mission.climb_speed_mps=1.0", "perception=oracle", "perception.inference_s=0.2"]


def _resting_marker(typed) -> str:
    """The mock body ``vitl`` where the vehicle rests at the mission's start (``T_WM``, as Vicon would see it)."""
    ship = ship_pose(typed)
    gear = typed.vehicle.gear_height_m
    yaw = plan(typed.mission, gear).yaw_rad
    r_wb = ship.R @ so3.from_rpy(0.0, 0.0, yaw)
    x, y = typed.mission.start_xy_m
    p_wm = ship.R @ np.array([x, y, gear]) + ship.p + r_wb @ np.asarray(typed.vehicle.marker_offset_m)
    q = so3.to_quat(r_wb)
    return "vitl(" + ",".join(f"{v:.6f}" for v in (*p_wm, *q)) + ")"


def _lab(imu_port: str, autopilot_port: int, *extra: str) -> list[str]:
    base = [*MISSION, "hardware=lab", "runtime=realtime", "hardware.mocap.type=mock"]
    body = _resting_marker(validate(compose([*base, 'hardware.mocap.mock_bodies="vitl(0,0,0,1,0,0,0)"'])))
    return [*base, f"hardware.imu.port={imu_port}", f"hardware.motors.connection=udpout:127.0.0.1:{autopilot_port}",
            f'hardware.mocap.mock_bodies="{body}"', "hardware.mocap.rate_hz=100", "hardware.mocap.rate_tol=0.15",
            "run.abort_tracking_error_m=0", "run.print_table=false", f"runtime.base_port={free_base_port()}", *extra]


def test_the_lab_graph_places_the_devices_and_simulated_time_refuses_them():
    typed = validate(compose(["hardware=lab", "hardware.mocap.type=mock", 'hardware.mocap.mock_bodies="vitl(0,0,0,1,0,0,0)"']))
    graph = flight_graph(typed)
    assert graph.name == "vitl_lab"
    where = {p.name: p.role.machine for p in processes(graph, typed)}
    assert where == {"mocap": "ground", "ground": "ground", "instance-0": "onboard", "instance-1": "onboard",
                     "imu": "onboard", "fc": "onboard", "recorder": "ground"}
    roles = {n.name: n.role for n in graph.nodes}
    assert roles["motors"] == roles["controller"] == "onboard" and roles["plant"] == roles["vicon"] == "mocap"
    assert flight_graph(validate(compose(["run.pipeline=vitl"]))).name == "vitl"  # the mock's, by default too
    from vitlctl.pipeline import run_flight

    with pytest.raises(ConfigError, match="fly it with runtime=realtime"):
        run_flight(compose(["hardware=lab", "hardware.mocap.type=mock", 'hardware.mocap.mock_bodies="vitl(0,0,0,1,0,0,0)"']),
                   "/nonexistent/run")


def test_truth_from_motion_capture_is_the_body_in_the_ship_frame_with_its_rates():
    from vitlctl.messages import MocapPose
    from vitlctl.vehicle import Quadrotor
    from vitlctl_lab.truth import MocapTruthNode

    typed = validate(compose([]))
    vehicle, ship = Quadrotor(typed.vehicle), ship_pose(typed)
    node = MocapTruthNode(vehicle, ship, 0.005)
    v_s, w_b = np.array([0.3, -0.2, 0.5]), np.array([0.0, 0.0, 0.4])  # the body's velocity in S, its yaw rate
    bus = RecordingBus()
    for k in range(40):  # 100 Hz
        t = 0.01 * k
        r_sb = so3.exp(w_b * t)
        x_s = np.array([1.0, 2.0, 1.5]) + v_s * t
        r_wb = ship.R @ r_sb
        node.on_message("mocap", MocapPose(t, ship.R @ x_s + ship.p + r_wb @ vehicle.marker_offset, r_wb), t)
        node.tick(t, bus)
    node.on_message("mocap", MocapPose(0.2, np.zeros(3), np.eye(3)), 0.4)  # out of order: skipped
    out = [msg for _topic, msg in bus.sent]
    last = out[-1]
    assert len(out) == 40 and node.summary() == {"published": 40, "out_of_order": 1}
    assert np.allclose(last.x, np.array([1.0, 2.0, 1.5]) + v_s * 0.39, atol=1e-9)
    assert np.allclose(last.v, v_s, atol=1e-9) and np.allclose(last.omega, w_b, atol=1e-9)
    assert np.allclose(last.R, so3.exp(w_b * 0.39), atol=1e-9) and not last.on_ground
    assert np.isnan(last.rotor_speed).all() and np.isnan(last.specific_force).all()  # not what a camera system sees


def test_a_bench_flight_of_the_lab_vehicle_arms_only_after_the_preflight(cli, tmp_path):
    """The armed flight takes its frames from a video file (``hardware.use_camera``) instead of the renderer."""
    from vitlctl.pipeline import run_flight
    from vitlctl_lab.autopilot_emulator import AutopilotEmulator
    from vitlctl_lab.vn100_emulator import Vn100Emulator

    video = write_video(tmp_path / "deck.avi", lambda i, h, w: np.full((h, w, 3), (0, 5 * i, 200), np.uint8))
    images = []

    def tap(topic, msg, t_arrival):
        if topic.startswith("image.") and len(images) < 50:
            images.append(msg)

    with Vn100Emulator(gyro_noise=1e-3, accel_noise=0.01) as imu, AutopilotEmulator() as ap:
        run = tmp_path / "armed"
        cam = ["hardware.use_camera=true", f"hardware.camera.source={video}", "hardware.camera.rate_hz=25",
               "hardware.camera.loop=true"]
        m = run_flight(compose(_lab(imu.port, ap.port, "run.preflight=true", "run.preflight_s=0.5",
                                    "runtime.show_status=false", *cam)), run, extra_taps=(tap,)).metrics
        arms = [c for c in ap.commands(400) if c.params[0] == 1.0]  # MAV_CMD_COMPONENT_ARM_DISARM, arm
        disarms = [c for c in ap.commands(400) if c.params[0] == 0.0]
        setpoints = ap.attitude_setpoints()
        assert m["stop_reason"] == "mission_complete" and arms and disarms, (m["stop_reason"], m["events"])
        armed_at, disarmed_at = arms[0].t_rx, disarms[-1].t_rx
        in_flight = [s for s in setpoints if armed_at < s.t_rx < disarmed_at]
        thrust_before = [s.thrust for s in setpoints if s.t_rx < armed_at]
        was_armed, mode_end = ap.armed, ap.mode
    assert len(in_flight) > 100 and "camera" in m["timing"], (len(in_flight), m["timing"])
    rate = (len(in_flight) - 1) / (in_flight[-1].t_rx - in_flight[0].t_rx)
    print(f"flown {m['duration_s']:.1f} s; preflight {[(d['device'], round(d['rate_hz'] or 0, 1)) for d in m['preflight']]}; "
          f"arm {arms[0].t_rx - setpoints[0].t_rx:.2f} s after the first setpoint, {len(in_flight)} setpoints armed at "
          f"{rate:.1f} Hz, thrust max {max(s.thrust for s in in_flight):.3f}; IMU samples {m['nodes']['imu']['samples']}, "
          f"mocap {m['nodes']['vicon']['rate_hz']:.1f} Hz; camera {m['timing']['camera']['frames']} frames, "
          f"{m['timing']['frames_rendered']} sent; fixes {m['consistency']['fixes_applied']}, delay p50 "
          f"{m['timing']['delay_p50_s']:.3f} s; est MAE {m['estimation']['position']['mae']:.4f} m")
    assert m["stop_reason"] == "mission_complete"
    assert [d["device"] for d in m["preflight"]] == ["imu", "motors", "mocap", "camera"]
    # the video's frames went to the instances in place of rendered ones: RGB at the estimator's size, stamped with
    # their capture, the camera's pose from motion capture beside them (the oracle's fixes are made from it)
    cam = m["timing"]["camera"]
    assert cam["frames"] > 20 and cam["failed_reads"] == 0 and m["timing"]["frames_rendered"] >= 0.8 * 5 * (m["duration_s"] - 1)
    assert len(images) >= 20 and all(im.pixels.shape == (480, 640, 3) for im in images)
    means = np.array([im.pixels.reshape(-1, 3).mean(axis=0) for im in images])
    assert np.allclose(means[:, 0], 200, atol=3) and np.allclose(means[:, 2], 0, atol=3)  # BGR (0, g, 200) as RGB
    assert len(np.unique(np.round(means[:, 1] / 5))) > 5  # successive frames of the file, not one frame again
    assert all(np.isfinite(im.p_SC).all() for im in images if im.t > 0.5)  # NaN only before the first pose came
    assert set(m["processes"]) == {"mocap", "ground", "instance-0", "instance-1", "imu", "fc", "recorder"}
    motors = m["nodes"]["motors"]
    assert motors["outcomes"] == {"arm_accepted": 1, "disarm_accepted": 1} and not motors["left_armed"], motors
    assert len(arms) == 1 and len(disarms) == 1 and not was_armed  # disarmed on the deck at the mission's end
    # the controller's setpoints at its 200 Hz while armed, thrust 0 before the arm (the rotors idle)
    assert 190 < rate < 210 and max(thrust_before) == 0.0 and max(s.thrust for s in in_flight) > 0.1, (rate, mode_end)
    # the VN-100's samples ticked the flight computer; the oracle's fixes came from frames rendered at the mocap pose
    assert m["nodes"]["imu"]["samples"] > 0.9 * 200 * m["duration_s"] and m["nodes"]["imu"]["crc_errors"] == 0
    assert m["consistency"]["fixes_applied"] > 0.6 * 5 * (m["duration_s"] - 1)
    assert m["estimation"]["position"]["mae"] < 0.05  # on the bench the filter holds the vehicle where Vicon has it

    with Vn100Emulator() as imu, AutopilotEmulator() as ap:
        run = tmp_path / "unchecked"
        r = cli("fly", *_lab(imu.port, ap.port, "mission.idle_s=1.2", "mission.hover_s=0"), f"hydra.run.dir={run}")
        assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
        arms = [c for c in ap.commands(400) if c.params[0] == 1.0]
    motors = json.loads((run / "metrics.json").read_text())["nodes"]["motors"]
    # the arm never went out; the landing's disarm did (disarming is always let through)
    assert arms == [] and motors["outcomes"] == {"arm_refused": 1, "disarm_accepted": 1}, motors
    assert motors["details"] == ["arm refused: preflight: run.preflight=false: this machine's devices were not "
                                 "checked before the flight"]

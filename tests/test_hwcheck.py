"""``vitlctl hw check``: the judging rules on known inputs, and the command on the mock hardware."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vitlctl.hwcheck import G, judge_camera, judge_imu, judge_link, judge_mocap, judge_motors


def _imu(n=400, rate=200.0, bias_deg_s=0.05, g=G, accel_std=0.01, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    gyro = np.radians(bias_deg_s) * np.array([1.0, 0.0, 0.0]) + 1e-4 * rng.standard_normal((n, 3))
    accel = np.array([0.0, 0.0, g]) + accel_std * rng.standard_normal((n, 3))
    return t, gyro, accel


def test_imu_at_rest_passes_with_its_figures_and_each_fault_fails_it_by_name():
    row = judge_imu(*_imu(), 200.0, "test")
    assert row.ok and row.detail == ""
    assert row.rate_hz == pytest.approx(200.0) and row.values["samples"] == 400
    assert row.values["gravity_mps2"] == pytest.approx(G, abs=0.005)
    assert row.values["gyro_bias_deg_s"] == pytest.approx(0.05, abs=0.005)
    assert row.figure.startswith("gravity 9.80")
    assert judge_imu(*_imu(g=9.3, accel_std=0.0), 200.0, "test").detail == "gravity 9.300 m/s^2, 9.807 +- 0.2 expected"
    assert judge_imu(*_imu(bias_deg_s=2.0), 200.0, "test").detail == "gyro bias 2.00 deg/s > 1"
    assert judge_imu(*_imu(rate=180.0), 200.0, "test").detail == "rate 180.0 Hz, configured 200 Hz"
    moving = judge_imu(*_imu(accel_std=1.0), 200.0, "test")
    assert not moving.ok and "not at rest" in moving.detail
    assert judge_imu(*_imu(), 200.0, "test", errors="9 CRC errors in 400 frames").detail == \
        "9 CRC errors in 400 frames"
    few = judge_imu(*_imu(n=5), 200.0, "test")
    assert not few.ok and few.detail == "5 samples in the check (10 needed)"


def test_mocap_jitter_rate_and_dropouts():
    rng = np.random.default_rng(1)
    t = np.arange(200) / 100.0
    p = np.array([1.0, 2.0, 0.5]) + 2e-4 * rng.standard_normal((200, 3))
    row = judge_mocap(t, p, 100.0, "mock", body="vitl", bodies_seen=["vitl", "ship"])
    assert row.ok and 0.15 < row.values["jitter_mm"] < 0.25 and row.values["interval_std_ms"] < 1e-6
    assert row.figure.startswith("2 bodies (vitl, ship), vitl: jitter 0.")
    assert judge_mocap(t, p, 100.0, "mock", body="vitl", bodies_seen=["vitl"], dropouts=20).detail == \
        "body missing in 9.1 % of frames"
    shaky = judge_mocap(t, p + 0.01 * rng.standard_normal((200, 3)), 100.0, "mock", body="vitl", bodies_seen=["vitl"])
    assert not shaky.ok and shaky.detail.startswith("jitter ")
    gone = judge_mocap([], [], 100.0, "mock", body="vitl", bodies_seen=["ship"])
    assert not gone.ok and gone.detail == "body 'vitl' in 0 frames (bodies streamed: ship)"


def test_link_camera_and_motors_rules():
    summary = {"samples": 20, "offset_s": 0.3001, "uncertainty_s": 1e-4, "delay_min_s": 2e-4, "delay_median_s": 3e-4,
               "converged": True}
    row = judge_link(summary, "loopback")
    assert row.ok and row.figure == "round trip 0.30 ms (min 0.20), clock offset +300.100 +- 0.100 ms"
    assert judge_link({**summary, "converged": False}, "x").detail == "clock offset not converged"
    assert judge_link({"samples": 0, "timeouts": 4}, "x").detail == "no clock exchange answered (4 timeouts)"
    cam = judge_camera(np.arange(20) / 30.0, (480, 640, 3), 30.0, "file")
    assert cam.ok and cam.figure == "640x480, 30.0 frames/s"
    assert judge_camera(np.arange(20) / 10.0, (480, 640, 3), 30.0, "file").detail == "10.0 frames/s, 30 needed"
    mot = judge_motors(4, 2.0, [0.002] * 10, "emulator")
    assert mot.ok and mot.figure == "heartbeat 2.0 Hz, command round trip 2.0 ms"
    bad = judge_motors(0, 2.0, [None, 0.002], "emulator", armed=True)
    assert bad.detail == "heartbeat 0.00 Hz < 0.5; 1 of 2 commands unanswered; armed before the check (disarm it)"


def _cfg(*overrides):
    from conftest import free_base_port

    from vitlctl.config import load

    # the clock service listens at base_port - 1: inside the free range
    return load(["runtime=realtime", f"runtime.base_port={free_base_port() + 1}", *overrides])[1]


def test_mock_hardware_passes_every_device_and_a_faulty_sensor_model_fails_its_line():
    from vitlctl.hwcheck import run_checks

    rows = {r.device: r for r in run_checks(_cfg(), 0.5)}
    assert set(rows) == {"imu", "mocap", "camera", "link"} and all(r.ok for r in rows.values()), rows
    assert rows["imu"].rate_hz == pytest.approx(200.0) and abs(rows["imu"].values["gravity_mps2"] - 9.81) < 0.1
    assert rows["mocap"].values["bodies"] == ["vehicle"] and rows["mocap"].values["jitter_mm"] < 0.5
    assert rows["mocap"].latency_ms == pytest.approx(5.0)
    assert rows["link"].values["converged"] and abs(rows["link"].values["offset_s"]) < 1e-3
    # a gyro turned on with 0.1 rad/s of bias (5.7 deg/s): the IMU's line fails, the others do not
    bad = {r.device: r for r in run_checks(_cfg("hardware.imu.gyro_bias_init_std=0.1"), 0.5, role="ground")
           if r.device != "link"}
    assert not bad["imu"].ok and bad["imu"].detail.startswith("gyro bias ") and bad["mocap"].ok


def test_the_onboard_side_measures_the_grounds_clock_offset_over_the_link():
    """Two machines in one process: the ground serves its clock (0.3 s ahead), the onboard side asks it."""
    import threading
    import time

    from vitlctl.hwcheck import run_checks

    cfg = _cfg()
    ground = threading.Thread(target=run_checks, args=(cfg, 2.0, "ground", lambda: time.monotonic() + 0.3))
    ground.start()
    try:
        time.sleep(0.3)
        rows = run_checks(cfg, 1.0, "onboard")
    finally:
        ground.join()
    assert [r.device for r in rows] == ["link"]  # the mock's sensors sit on the ground's machine
    link = rows[0]
    assert link.ok and "served here" not in link.source, link
    assert link.values["offset_s"] == pytest.approx(0.3, abs=1e-3) and link.values["uncertainty_s"] < 1e-3


def test_hw_check_command_prints_a_line_per_device_writes_json_and_exits_1_on_a_failure(cli, tmp_path):
    from conftest import free_base_port

    out = tmp_path / "hw.json"
    port = f"runtime.base_port={free_base_port() + 1}"
    r = cli("hw", "check", "--duration", "0.3", "--json", str(out), port, "hardware.vicon.position_noise_m=0.01")
    assert r.returncode == 1, r.stdout + r.stderr
    got = json.loads(out.read_text())
    assert [d["device"] for d in got["devices"]] == ["imu", "mocap", "camera", "link"] and not got["ok"]
    assert [d["ok"] for d in got["devices"]] == [True, False, True, True]
    assert "3/4 devices pass; failed: mocap" in r.stdout and "jitter 1" in r.stdout
    r = cli("hw", "check", "--role", "nowhere")
    assert r.returncode == 2 and "--role: 'nowhere' is none of both, ground, onboard" in r.stderr + r.stdout
    r = cli("hw", "check", "hardware.imu.rate_hz=-1")
    assert r.returncode == 2 and "hardware.imu.rate_hz" in r.stderr + r.stdout and "Traceback" not in r.stderr


def _bar(i, h, w, n=50):
    """Frame ``i`` of 50: white up to ``(i + 1) / 50`` of the width."""
    img = np.zeros((h, w, 3), np.uint8)
    img[:, : (i + 1) * w // n] = 255
    return img


def test_hw_check_hardware_lab_against_the_emulators(cli, tmp_path):
    """``vitlctl hw check hardware=lab``: a VN-100 on a pseudo-terminal, a PX4-like autopilot on loopback UDP,
    libmotioncapture's mock backend and a video file as the camera; every line passes with the devices'
    figures, and a body the capture system does not stream fails its line and the exit code."""
    from conftest import free_base_port, write_video

    from vitlctl_lab.autopilot_emulator import AutopilotEmulator
    from vitlctl_lab.vn100_emulator import Vn100Emulator

    video = write_video(tmp_path / "deck.avi", _bar)
    out = tmp_path / "hw.json"
    with Vn100Emulator(gyro_noise=1e-3, accel_noise=0.01) as imu, AutopilotEmulator() as ap:
        args = ["hw", "check", "hardware=lab", "--duration", "1.5", "--json", str(out),
                f"runtime.base_port={free_base_port() + 1}", f"hardware.imu.port={imu.port}",
                f"hardware.motors.connection=udpout:127.0.0.1:{ap.port}", "hardware.mocap.type=mock",
                'hardware.mocap.mock_bodies="vitl(1.0,2.0,0.1,1,0,0,0);ship(0,0,0,1,0,0,0)"',
                "hardware.mocap.rate_hz=100", "hardware.mocap.rate_tol=0.15", "hardware.use_camera=true", f"hardware.camera.source={video}",
                "hardware.camera.rate_hz=25", "hardware.camera.loop=true"]
        r = cli(*args)
        assert r.returncode == 0, r.stdout + r.stderr
        rows = {d["device"]: d for d in json.loads(out.read_text())["devices"]}
        assert list(rows) == ["imu", "motors", "mocap", "camera", "link"] and all(d["ok"] for d in rows.values())
        imu_row = rows["imu"]
        assert imu_row["source"] == f"VN-100 on {imu.port} at 921600" and imu_row["rate_hz"] == pytest.approx(200, rel=0.01)
        assert imu_row["values"]["gravity_mps2"] == pytest.approx(9.81, abs=0.02) and imu_row["values"]["crc_errors"] == 0
        assert rows["motors"]["values"]["answered"] == rows["motors"]["values"]["commands"] >= 5
        assert rows["motors"]["rate_hz"] >= 5  # the emulator beats at 10 Hz
        assert rows["mocap"]["values"]["bodies"] == ["ship", "vitl"] and rows["mocap"]["values"]["jitter_mm"] < 0.01
        assert 90 < rows["mocap"]["rate_hz"] < 110
        assert rows["camera"]["figure"].startswith("160x120, ") and 22 < rows["camera"]["rate_hz"] < 28
        assert "5/5 devices pass" in r.stdout
        r = cli(*args, "hardware.mocap.rigid_body=ghost", "hardware.use_camera=false")
    assert r.returncode == 1
    rows = {d["device"]: d for d in json.loads(out.read_text())["devices"]}
    assert list(rows) == ["imu", "motors", "mocap", "link"] and not rows["mocap"]["ok"]
    assert "no body 'ghost'" in rows["mocap"]["detail"] and "ship, vitl" in rows["mocap"]["detail"]
    assert "3/4 devices pass; failed: mocap" in r.stdout


def test_a_failing_preflight_starts_nothing_and_says_why_in_one_line(cli, tmp_path):
    """``run.preflight=true``: a real-time flight checks this machine's devices first; a failure is one line naming
    each failed device, exit 1, and no process starts (so nothing can arm)."""
    from conftest import free_base_port

    run = tmp_path / "run"
    r = cli("fly", "+mission=hover", "perception=oracle", "runtime=realtime", "run.preflight=true",
            "hardware.imu.gyro_bias_init_std=0.1", f"runtime.base_port={free_base_port()}", f"hydra.run.dir={run}")
    assert r.returncode == 1, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: preflight: imu: gyro bias ") and \
        lines[0].endswith("nothing was started"), r.stderr
    assert not (run / "flight.mcap").exists() and "Traceback" not in r.stderr

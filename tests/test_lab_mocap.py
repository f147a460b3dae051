"""The lab's motion capture: the object-to-marker transform against the consumers' marker-to-body one, the driver and
node on libmotioncapture's own mock backend (known poses, rate, jitter, errors), and the replay of a flight log's
/mocap topic written with the project's writer (same poses back, its gap counted)."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest

_PLUGINS = str(Path(__file__).resolve().parents[1] / "plugins")
if _PLUGINS not in sys.path:  # vitlctl_lab is not in pyproject's package list yet
    sys.path.append(_PLUGINS)

pytest.importorskip("motioncapture")

from vitlctl.config import ConfigError  # noqa: E402
from vitlctl.core import so3  # noqa: E402
from vitlctl.frames import Pose  # noqa: E402
from vitlctl.messages import ImuSample, MocapPose  # noqa: E402
from vitlctl.nodes.estimators import marker_to_body_in_ship  # noqa: E402
from vitlctl.records.mcap_log import McapWriterTap  # noqa: E402
from vitlctl_lab.config_mocap import MocapConfig, parse_mock_bodies  # noqa: E402
from vitlctl_lab.mocap import MocapDriver, MocapError, MocapNode, marker_pose, object_to_marker  # noqa: E402

DT = 0.005
S = math.sqrt(0.5)
BODIES = "vitl(1,2,3,0.7071,0,0,0.7071);cf2(-1,0.5,0,1,0,0,0)"  # vitl: yawed 90 deg


def rz(deg: float) -> np.ndarray:
    return so3.from_rpy(0.0, 0.0, math.radians(deg))


# -- the transform ------------------------------------------------------------------------------------------------

def test_marker_pose_known_answer():
    # object yawed 90 deg at (1, 2, 3); its origin 0.1 m ahead of M along the body's x: M is 0.1 m behind it,
    # and "behind" is -y in W after the yaw
    p, R = marker_pose(np.array([1.0, 2.0, 3.0]), rz(90.0), np.eye(3), np.array([0.1, 0.0, 0.0]))
    np.testing.assert_allclose(p, [1.0, 1.9, 3.0], atol=1e-12)
    np.testing.assert_allclose(R, rz(90.0), atol=1e-12)
    # an object created with its x along the body's left (R_MO = Rz(90)) and reported at yaw 90: the body faces +x
    R_mo, p_mo = object_to_marker(MocapConfig(object_to_marker_rpy_deg=[0.0, 0.0, 90.0]))
    np.testing.assert_allclose(R_mo, rz(90.0), atol=1e-12)
    assert np.array_equal(p_mo, np.zeros(3))
    p, R = marker_pose(np.array([1.0, 2.0, 3.0]), rz(90.0), R_mo, p_mo)
    np.testing.assert_allclose(R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(p, [1.0, 2.0, 3.0], atol=1e-12)


def test_consumers_recover_the_body_from_what_the_driver_publishes():
    """Any body pose, marker offset and object mounting: T_WO = T_WB T_BO is what the capture system reports;
    configured with R_MO = R_BO and p_MO = p_BO - marker_offset, the driver's T_WM through the consumers'
    ``marker_to_body_in_ship`` gives T_SB back."""
    rng = np.random.default_rng(11)
    ship = Pose(rz(30.0), np.array([2.0, -1.0, 0.0]))
    for _ in range(20):
        R_wb, p_wb = so3.exp(rng.normal(size=3)), rng.normal(size=3) * 3
        R_bo, p_bo = so3.exp(rng.normal(size=3)), rng.normal(size=3) * 0.2
        offset = rng.normal(size=3) * 0.1
        T_wo = Pose(R_wb, p_wb).compose(Pose(R_bo, p_bo))
        R_mo, p_mo = R_bo, p_bo - offset
        p_wm, R_wm = marker_pose(T_wo.p, T_wo.R, R_mo, p_mo)
        x, R = marker_to_body_in_ship(p_wm, R_wm, offset, ship)
        np.testing.assert_allclose(R, ship.R.T @ R_wb, atol=1e-12)
        np.testing.assert_allclose(x, ship.R.T @ (p_wb - ship.p), atol=1e-12)


# -- the config -------------------------------------------------------------------------------------------------

def test_config_checks():
    assert list(MocapConfig(hostname="192.168.1.10").check()) == []
    assert list(MocapConfig(type="mock", mock_bodies=BODIES).check()) == []
    assert list(MocapConfig(type="recorded", recorded_path="f.mcap", rigid_body="").check()) == []
    assert list(MocapConfig().check()) == ["hostname: type vicon needs the address of its capture server"]
    assert list(MocapConfig(type="kinect").check()) == [
        "type: must be one of vicon, optitrack, optitrack_closed_source, qualisys, vrpn, nokov, mock, recorded; "
        "got 'kinect'"]
    assert list(MocapConfig(type="recorded").check()) == [
        "recorded_path: type recorded needs the MCAP flight log to replay"]
    assert list(MocapConfig(type="qualisys", hostname="qtm", recorded_path="f.mcap", rigid_body=" ").check()) == [
        "rigid_body: empty; the name of the tracked object is needed",
        "recorded_path: only type recorded reads it (type is qualisys); leave it empty"]
    assert list(MocapConfig(type="mock").check()) == [
        "mock_bodies: type mock needs at least one body, name(x,y,z,qw,qx,qy,qz)"]
    assert list(MocapConfig(type="mock", mock_bodies="vitl(1,2,3,1,0,0)").check()) == [
        "mock_bodies: 'vitl(1,2,3,1,0,0)' is not name(x,y,z,qw,qx,qy,qz)"]
    assert list(MocapConfig(type="mock", mock_bodies="a(0,0,0,0,0,0,0);a(0,0,0,1,0,0,0)").check()) == [
        "mock_bodies: body 'a' is given twice"]
    assert list(MocapConfig(type="mock", mock_bodies="a(0,0,0,0,0,0,0)").check()) == [
        "mock_bodies: body 'a' has a zero quaternion"]
    assert list(MocapConfig(hostname="h", mock_bodies="a(0,0,0,1,0,0,0)").check()) == [
        "mock_bodies: only type mock reads it (type is vicon); leave it empty"]
    assert parse_mock_bodies(BODIES + ";") == {"vitl": ((1.0, 2.0, 3.0), (0.7071, 0.0, 0.0, 0.7071)),
                                                "cf2": ((-1.0, 0.5, 0.0), (1.0, 0.0, 0.0, 0.0))}
    with pytest.raises(ConfigError, match=r"^hardware\.mocap\.hostname: type vicon needs the address"):
        MocapDriver(MocapConfig())


# -- the mock backend -------------------------------------------------------------------------------------------

class ListBus:
    def __init__(self):
        self.got: list[tuple[float, MocapPose]] = []

    def publish(self, topic, msg, delay_s=0.0):
        assert topic == "mocap" and delay_s == 0.0
        self.got.append((self.now, msg))


def test_mock_backend_through_the_node_gives_the_configured_pose_at_100_hz():
    # the object yawed 90 deg at (1, 2, 3); it was created with its x along the body's left and its origin 5 cm
    # above M: the body faces +x in W, M is at (1, 2, 2.95)
    cfg = MocapConfig(type="mock", mock_bodies=BODIES, rigid_body="vitl", rate_hz=100.0, latency_s=0.004,
                      object_to_marker_rpy_deg=[0.0, 0.0, 90.0], object_to_marker_position_m=[0.0, 0.0, 0.05],
                      timeout_s=1.0)
    node = MocapNode(cfg, DT)
    bus = ListBus()
    try:
        before = time.monotonic()
        node.warm_up()
        time.sleep(0.05)
        t0, k = time.monotonic(), 0
        while k * DT < 0.5:
            while time.monotonic() - t0 < k * DT:
                time.sleep(0.0005)
            bus.now = k * DT
            node.tick(k * DT, bus)
            k += 1
    finally:
        node.close()
    after = time.monotonic()
    s = node.summary()
    assert s["error"] == "" and s["bodies"] == ["cf2", "vitl"]
    assert s["poses"] == s["frames"] and s["body_missing"] == s["nonfinite"] == 0
    assert 90.0 <= s["rate_hz"] <= 110.0, s  # libmotioncapture's mock: 10 ms a frame
    assert s["jitter_s"] < 3e-3, s  # 1e-5 s on an idle machine
    assert s["published"] + s["before_start"] + len(node.driver.queue) == s["poses"]
    ts = np.array([m.t for _, m in bus.got])
    assert 0.5 * 90 <= len(ts) <= 0.5 * 110 + 1 and np.all(np.diff(ts) > 0)
    assert all(0.0 <= m.t <= now for now, m in bus.got)  # never a stamp after its tick
    last = node.driver.latest
    assert before - 0.004 < last.t_host < after - 0.004
    for _, m in bus.got:
        np.testing.assert_allclose(m.p, [1.0, 2.0, 2.95], atol=1e-6)  # float32 positions
        np.testing.assert_allclose(m.R, np.eye(3), atol=1e-6)  # 0.7071: a unit quaternion to 4e-5, normalised


def test_mock_backend_without_the_body_names_the_bodies_it_streams():
    cfg = MocapConfig(type="mock", mock_bodies=BODIES, rigid_body="vitl2", rate_hz=100.0, timeout_s=0.3)
    d = MocapDriver(cfg)
    with pytest.raises(MocapError) as err:
        d.start()
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith("hardware.mocap.rigid_body: no body 'vitl2' in the stream of mock within 0.3 s (")
    assert msg.endswith("frames); the bodies streamed: cf2, vitl")
    assert 15 <= d.frames <= 40 and d.counts()["error"] == msg


def test_unreachable_servers_are_one_line_errors_not_a_hung_process():
    t = time.monotonic()
    with pytest.raises(MocapError, match=r"^hardware\.mocap\.hostname: no answer from vicon at 127\.0\.0\.1 within "
                                         r"0\.5 s \(libmotioncapture's connect did not return"):
        MocapDriver(MocapConfig(type="vicon", hostname="127.0.0.1", timeout_s=0.5)).start()
    assert time.monotonic() - t < 2.0  # libmotioncapture's own connect to it never returns, holding the GIL
    with pytest.raises(MocapError, match=r"^hardware\.mocap\.hostname: cannot connect to qualisys at 127\.0\.0\.1: "
                                         r"Error connecting QTM on address: 127\.0\.0\.1:22222$"):
        MocapDriver(MocapConfig(type="qualisys", hostname="127.0.0.1", timeout_s=2.0)).start()


# -- a recorded flight ------------------------------------------------------------------------------------------

def write_log(path: Path, rate_hz=100.0, n=30, missing=range(10, 15), nan_at=20, latency_s=0.005):
    """A flight log as the recorder writes it: /mocap at ``rate_hz`` arriving ``latency_s`` after capture (with
    ``missing`` frames not there and frame ``nan_at``'s position NaN), /imu beside it."""
    tap = McapWriterTap(path)
    rng = np.random.default_rng(5)
    sent = []
    for i in range(n):
        t = 1.0 + i / rate_hz
        tap("imu", ImuSample(t, rng.normal(size=3), rng.normal(size=3)), t)
        if i in missing:
            continue
        p = rng.normal(size=3)
        if i == nan_at:
            p[1] = np.nan
        m = MocapPose(t, p, so3.exp(rng.normal(size=3)))
        tap("mocap", m, t + latency_s)
        sent.append(m)
    tap.close()
    return sent


def test_a_recorded_flight_is_replayed_at_its_times_with_its_gap_counted(tmp_path):
    sent = write_log(tmp_path / "flight.mcap")
    d = MocapDriver(MocapConfig(type="recorded", recorded_path=str(tmp_path / "flight.mcap"), rate_hz=100.0))
    start = time.monotonic()
    d.start()
    try:
        while not d.ended and time.monotonic() - start < 2.0:
            time.sleep(0.005)
        took = time.monotonic() - start
    finally:
        d.close()
    s = d.counts()
    assert s["ended"] and s["error"] == ""
    assert s["frames"] == 25 and s["poses"] == 24 and s["nonfinite"] == 1
    assert (s["gaps"], s["frames_missed"], s["dropouts"]) == (1, 5, 6)
    assert s["max_gap_s"] == pytest.approx(0.06, abs=1e-9)
    assert s["rate_hz"] == pytest.approx(24 / 0.29, rel=1e-9)  # 25 frames over 0.29 s of recorded stamps
    assert s["jitter_s"] < 1e-9  # the gap apart, the recorded stamps are 10 ms apart (to the host clock's rounding)
    assert 0.29 - 0.01 <= took <= 0.29 + 0.2  # 29 periods from the first arrival to the last
    got = list(d.queue)
    want = [m for m in sent if np.all(np.isfinite(m.p))]
    assert len(got) == len(want) == 24
    for g, m in zip(got, want):
        assert np.array_equal(g.p, m.p) and np.array_equal(g.R, m.R)  # JSON floats round-trip exactly
        # stamps: the recorded capture times, put on this clock with the first arrival at the start
        assert g.t_host - got[0].t_host == pytest.approx(m.t - want[0].t, abs=1e-9)
    assert start - 0.005 <= got[0].t_host <= start - 0.005 + 0.05


def test_recorded_errors_name_the_log(tmp_path):
    with pytest.raises(MocapError, match=r"^hardware\.mocap\.recorded_path: .*nope\.mcap: no such MCAP file$"):
        MocapDriver(MocapConfig(type="recorded", recorded_path=str(tmp_path / "nope.mcap"))).start()
    tap = McapWriterTap(tmp_path / "imu_only.mcap")
    tap("imu", ImuSample(0.0, np.zeros(3), np.zeros(3)), 0.0)
    tap.close()
    with pytest.raises(MocapError, match=r"^hardware\.mocap\.recorded_path: .*imu_only\.mcap has no /mocap messages$"):
        MocapDriver(MocapConfig(type="recorded", recorded_path=str(tmp_path / "imu_only.mcap"))).start()

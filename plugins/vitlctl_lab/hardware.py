"""``hardware=lab``: the lab's devices as graph nodes, and ``vitlctl hw check`` of each (``vitlctl.hwcheck``).

Nodes: ``imu`` (``vitlctl_lab.imu_vn100.Vn100Node``), ``vicon`` (``vitlctl_lab.mocap.MocapNode``: whichever
system ``mocap.type`` names), ``plant`` (``vitlctl_lab.truth.MocapTruthNode``: the vehicle is real, so its
``/truth`` is the motion-capture pose) and ``motors`` (``vitlctl_lab.motor_output.MotorOutputNode`` over MAVLink).
Its flight graph is ``pipelines/vitl_lab.yaml`` (where each runs), in real time only.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from vitlctl.hwcheck import DeviceCheck, failed, judge_camera, judge_imu, judge_mocap, judge_motors

log = logging.getLogger(__name__)

CRC_ERROR_MAX = 0.01  # share of a VN-100's frames that may fail their CRC in the check (a bad cable beyond it)


def _reason(exc: BaseException) -> str:
    """A device's failure as its line says it: the first line of its message, or the exception's name."""
    text = str(exc)
    return text.splitlines()[0] if text else type(exc).__name__


def _record(device: str, source: str, driver, duration_s: float):
    """Start a queueing driver, let it run ``duration_s``, close it: ``(samples, counts, None)``, or
    ``(None, None, failed line)`` where it could not start or stopped with an error."""
    try:
        driver.start()
        time.sleep(duration_s)
        return list(driver.queue), driver.counts(), None
    except Exception as exc:  # noqa: BLE001 - the device's one-line reason is the line
        return None, None, failed(device, source, _reason(exc))
    finally:
        driver.close()


class LabHardware:
    """Builds the lab's device nodes (nothing opens before ``warm_up`` or the first tick)."""

    pipeline = "vitl_lab"  # the flight graph where run.pipeline names none (vitlctl.graph.graph_name)
    realtime_only = True  # the devices run on the wall clock: simulated time refuses it

    def __init__(self, cfg, *, vehicle, ship, dt_s: float, substeps: int = 1, start_xyz=None, yaw_rad: float = 0.0,
                 seed: int = 0):
        self.cfg, self.vehicle, self.ship, self.dt_s = cfg, vehicle, ship, dt_s

    def nodes(self) -> dict:
        from vitlctl_lab.imu_vn100 import Vn100Node
        from vitlctl_lab.mavlink_out import mavlink_motor_output
        from vitlctl_lab.mocap import MocapNode
        from vitlctl_lab.truth import MocapTruthNode

        return {"imu": Vn100Node(self.cfg.imu, self.dt_s), "vicon": MocapNode(self.cfg.mocap, self.dt_s),
                "plant": MocapTruthNode(self.vehicle, self.ship, self.dt_s),
                "motors": mavlink_motor_output(self.cfg.motors, self.vehicle)}

    @staticmethod
    def frame_source(hw):
        """The ground's frames from the camera (``use_camera``: a ``vitlctl_lab.camera.CameraSource``), else
        ``None`` (the renderer's)."""
        if not hw.use_camera:
            return None
        from vitlctl_lab.camera import CameraSource

        return CameraSource(hw.camera)

    @staticmethod
    def checks(cfg, duration_s: float, role: str) -> list[DeviceCheck]:
        """The IMU and the autopilot on the onboard machine, motion capture and the camera on the ground's."""
        hw = cfg.hardware
        out = []
        if role in ("both", "onboard"):
            out += [check_imu(hw.imu, duration_s), check_motors(hw.motors, cfg, duration_s)]
        if role in ("both", "ground"):
            out.append(check_mocap(hw.mocap, duration_s))
            if hw.use_camera:
                out.append(check_camera(hw.camera, duration_s))
        return out


def check_imu(icfg, duration_s: float) -> DeviceCheck:
    """The VN-100 at rest for ``duration_s``: rate on the sensor's clock, gravity and gyro bias, CRC errors."""
    from vitlctl_lab.config_imu import FRAME_BYTES
    from vitlctl_lab.imu_vn100 import Vn100Driver

    source = f"VN-100 on {icfg.port} at {icfg.baud}"
    samples, counts, bad = _record("imu", source, Vn100Driver(icfg), duration_s)
    if bad is not None:
        return bad
    frames = max(1, counts["frames"] + counts["crc_errors"])
    errors = (f"{counts['crc_errors']} CRC errors in {frames} frames" if counts["crc_errors"] > CRC_ERROR_MAX * frames
              else "")
    row = judge_imu([1e-9 * s.time_startup_ns for s in samples], [s.gyro for s in samples],
                    [s.accel for s in samples], icfg.rate_hz, source, latency_ms=1e3 * FRAME_BYTES * 10 / icfg.baud,
                    errors=errors)
    row.values.update({k: counts[k] for k in ("crc_errors", "resyncs", "dropouts", "samples_missed")})
    return row


def check_motors(mcfg, cfg, duration_s: float) -> DeviceCheck:
    """The autopilot: its heartbeats over ``duration_s`` and a harmless command's round trip, 5 times a second;
    it must be disarmed (the check never arms)."""
    from vitlctl.vehicle import Quadrotor
    from vitlctl_lab.mavlink_out import mavlink_motor_output

    source = f"MAVLink {mcfg.connection}"
    try:
        out = mavlink_motor_output(mcfg, Quadrotor(cfg.vehicle)).output
        out.start()
    except Exception as exc:  # noqa: BLE001
        return failed("motors", source, _reason(exc))
    try:
        hb0 = out.status().counters.get("heartbeats_received", 0)
        t0 = time.monotonic()
        rtts = []
        while time.monotonic() - t0 < duration_s:
            rtts.append(out.ping())
            time.sleep(max(0.0, 0.2 - (rtts[-1] or 0.0)))
        st = out.status()
        return judge_motors(st.counters.get("heartbeats_received", 0) - hb0, time.monotonic() - t0, rtts,
                            f"{source} ({st.mode or 'no mode'})", armed=st.armed)
    finally:
        out.close()


def check_mocap(mcfg, duration_s: float) -> DeviceCheck:
    """The tracked body at rest for ``duration_s``: frame rate, bodies seen, jitter, dropouts."""
    from vitlctl_lab.mocap import MocapDriver

    source = f"{mcfg.type} {mcfg.hostname}".strip() if mcfg.type not in ("mock", "recorded") else mcfg.type
    poses, counts, bad = _record("mocap", source, MocapDriver(mcfg), duration_s)
    if bad is not None:
        return bad
    row = judge_mocap([p.t_host for p in poses], np.array([p.p for p in poses]).reshape(-1, 3), mcfg.rate_hz, source,
                      body=mcfg.rigid_body, bodies_seen=list(counts["bodies"]), dropouts=int(counts["dropouts"]),
                      latency_ms=None if mcfg.type == "recorded" else 1e3 * mcfg.latency_s, rate_tol=mcfg.rate_tol)
    row.values.update({k: counts[k] for k in ("body_missing", "nonfinite", "gaps", "frames_missed", "max_gap_s")})
    return row


def check_camera(ccfg, duration_s: float) -> DeviceCheck:
    """The camera (or video file) for ``duration_s``: its frame rate and size, failed reads."""
    from vitlctl_lab.camera import CameraSource

    source = f"camera {ccfg.source}"
    cam = CameraSource(ccfg)
    stamps, shape, last = [], (0, 0), None
    try:
        cam.start()
        end = time.monotonic() + duration_s
        while time.monotonic() < end:  # each new frame once, polled at 4x the configured rate
            f = cam.latest_frame()
            if f is not None and f.index != last:
                last, shape = f.index, f.bgr.shape
                stamps.append(f.t_host)
            time.sleep(0.25 / ccfg.rate_hz)
        counts = cam.counts()
    except Exception as exc:  # noqa: BLE001
        return failed("camera", source, _reason(exc))
    finally:
        cam.close()
    return judge_camera(stamps, shape, ccfg.rate_hz, source, errors=int(counts["failed_reads"]),
                        latency_ms=1e3 * ccfg.latency_s)

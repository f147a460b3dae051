"""Config schema of ``hardware=lab`` (light: the entry point loads only the config modules, never a driver).

Each device is its own sub-config, replaceable on its own: ``imu`` (the VN-100 over a serial line),
``mocap`` (motion capture through libmotioncapture), ``motors`` (MAVLink to a PX4 autopilot) and ``camera``
(a real camera or a video file instead of the ground's renderer, with ``use_camera``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from vitlctl.config.fields import fld

from vitlctl_lab.config_camera import CameraSourceConfig
from vitlctl_lab.config_imu import Vn100Config
from vitlctl_lab.config_mocap import MocapConfig
from vitlctl_lab.config_motors import MavlinkOutputConfig


@dataclass
class LabHardwareConfig:
    """The lab's vehicle: its IMU, motion capture, autopilot and (optionally) a real camera."""

    _target_: str = "vitlctl_lab.hardware.LabHardware"
    imu: Vn100Config = field(default_factory=Vn100Config)
    mocap: MocapConfig = field(default_factory=MocapConfig)
    motors: MavlinkOutputConfig = field(default_factory=MavlinkOutputConfig)
    camera: CameraSourceConfig = field(default_factory=CameraSourceConfig)
    use_camera: bool = fld(False, "the ground's frames come from hardware.camera (a camera or a video file) "
                                  "instead of the renderer; false: the camera is neither opened nor checked")


def register(cs) -> None:
    """Entry point: adds the ``hardware=lab`` option."""
    cs.store(group="hardware", name="lab", node=LabHardwareConfig)

"""The pinhole camera: intrinsics K and the body-from-camera extrinsic T_BC.  Pure.

Frames as in ``vitlctl.frames``: C is the OpenCV camera frame (x right, y
down, z along the optical axis).  A camera pose ``T_SC`` maps camera points
into the ship frame; a body pose ``T_SB`` gives ``T_SC = T_SB * T_BC``.
Pixel coordinates (u, v) put the centre of the top-left pixel at (0, 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vitlctl.frames import Pose, camera_rotation_forward
from vitlctl.config.camera import CameraConfig


@dataclass(frozen=True)
class Camera:
    """Image size, intrinsics and extrinsic of the vehicle's camera."""

    width: int
    height: int
    K: np.ndarray  # 3x3
    T_BC: Pose
    near_m: float = 0.05

    @staticmethod
    def from_config(cfg: CameraConfig) -> "Camera":
        K = np.array([[cfg.fx_px, 0.0, cfg.cx_px], [0.0, cfg.fy_px, cfg.cy_px], [0.0, 0.0, 1.0]])
        T_BC = Pose(camera_rotation_forward(cfg.pitch_down_deg), np.asarray(cfg.position_in_body_m, dtype=float))
        return Camera(int(cfg.width_px), int(cfg.height_px), K, T_BC, float(cfg.near_m))

    @staticmethod
    def default() -> "Camera":
        """The camera of ``CameraConfig()``'s defaults (= ``conf/camera/default.yaml``: the frames the network learnt)."""
        return Camera.from_config(CameraConfig())

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def tan_half_fov(self) -> tuple[float, float]:
        """tan of half the horizontal and vertical field of view (3DGS convention W / 2fx)."""
        return self.width / (2.0 * self.fx), self.height / (2.0 * self.fy)

    @property
    def fov_deg(self) -> tuple[float, float]:
        tx, ty = self.tan_half_fov
        return math.degrees(2 * math.atan(tx)), math.degrees(2 * math.atan(ty))

    def pose_in_ship(self, T_SB: Pose) -> Pose:
        """``T_SC`` of the camera on a body at ``T_SB``."""
        return T_SB.compose(self.T_BC)

    def scaled(self, factor: int) -> "Camera":
        """The same view at ``factor`` times the resolution (for supersampling).

        Pixel centres stay consistent: u_big = factor * (u + 0.5) - 0.5.
        """
        f = float(factor)
        K = self.K.copy()
        K[0, 0] *= f
        K[1, 1] *= f
        K[0, 2] = f * (K[0, 2] + 0.5) - 0.5
        K[1, 2] = f * (K[1, 2] + 0.5) - 0.5
        return Camera(self.width * factor, self.height * factor, K, self.T_BC, self.near_m)

    def project(self, T_SC: Pose, points_S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pinhole projection of ship-frame points: pixels (N, 2) and camera depth z (N,).

        Points at or behind the camera (z <= 0) get NaN pixels.
        """
        p_C = T_SC.inverse().apply(np.asarray(points_S, dtype=float).reshape(-1, 3))
        z = p_C[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack([self.fx * p_C[:, 0] / z + self.cx, self.fy * p_C[:, 1] / z + self.cy], axis=1)
        uv[z <= 0] = np.nan
        return uv, z

    def in_image(self, uv: np.ndarray) -> np.ndarray:
        """Whether pixel positions fall on the image (pixel areas span -0.5 .. W - 0.5)."""
        u, v = uv[..., 0], uv[..., 1]
        with np.errstate(invalid="ignore"):
            return (u >= -0.5) & (u < self.width - 0.5) & (v >= -0.5) & (v < self.height - 0.5)


def body_pose(xyz, yaw_rad: float, roll_rad: float = 0.0, pitch_rad: float = 0.0) -> Pose:
    """``T_SB`` from a CoM position and Z-Y-X angles in S."""
    return Pose.from_xyz_rpy_deg(xyz, np.rad2deg([roll_rad, pitch_rad, yaw_rad]))

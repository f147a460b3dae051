"""The camera frame shown in the GUI's camera window.

When the flight's stream carries rendered frames (``Image`` on ``image.<k>``)
the newest is shown.  When it does not (simulated time with the oracle), the GUI
renders the view from the true pose itself, with the mesh renderer of the
configured camera, at a low rate and in its own thread, so the flight never
pays for it.
"""

from __future__ import annotations

import cv2
import numpy as np

from vitlctl.frames import Pose
from vitlctl.config.renderer import MeshRendererConfig
from vitlctl.config.camera import CameraConfig
from vitlctl.config.scene import AppearanceConfig


def mesh_renderer_config(renderer_cfg) -> MeshRendererConfig:
    """A mesh renderer with the flight's nominal look (any renderer option; no supersampling)."""
    return MeshRendererConfig(appearance=getattr(renderer_cfg, "appearance", None) or AppearanceConfig())


def downscale(image: np.ndarray, width_px: int) -> np.ndarray:
    """``image`` resized to ``width_px`` wide (aspect kept; never enlarged)."""
    h, w = image.shape[:2]
    if w <= width_px:
        return image
    return cv2.resize(image, (int(width_px), max(1, round(h * width_px / w))), interpolation=cv2.INTER_AREA)


class FrameFeed:
    """Renders the camera view of a body pose on demand (one renderer, used from the GUI thread only)."""

    def __init__(self, renderer_cfg, camera, width_px: int):
        from vitlctl.render.mesh import MeshRenderer

        self.renderer = MeshRenderer(mesh_renderer_config(renderer_cfg), camera=camera)
        self.width_px = int(width_px)
        self.rendered = 0

    def render(self, x: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
        """The (downscaled) RGB frame the camera sees from the body pose ``(x, quat)`` in S."""
        from vitlctl.core import so3

        T_SB = Pose(so3.from_quat(np.asarray(quat_wxyz, float)), np.asarray(x, float))
        self.rendered += 1
        return downscale(self.renderer.render_body(T_SB).image, self.width_px)


def camera_config(d: dict | None) -> CameraConfig:
    """A ``CameraConfig`` from a run's recorded ``camera`` mapping (unknown keys ignored)."""
    fields = CameraConfig.__dataclass_fields__
    return CameraConfig(**{k: v for k, v in (d or {}).items() if k in fields})

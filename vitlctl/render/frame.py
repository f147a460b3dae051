"""What a renderer returns for one camera pose."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vitlctl.frames import Pose
from vitlctl.scene.randomize import Appearance
from vitlctl.scene.ship import KeypointView


@dataclass(frozen=True)
class RenderedFrame:
    """One rendered camera frame with its keypoint ground truth.

    ``image`` is (H, W, 3) uint8 RGB.  ``keypoints`` holds every component's 32
    keypoints: pixels (u, v) with (0, 0) the centre of the top-left pixel, and
    occlusion-aware visibility.  ``T_SC`` is the camera pose in the ship frame.
    ``inv_depth`` (1 / camera z, 0 on sea and sky) and ``part_id`` (index into
    ``ShipModel.parts``, -1 on sea and sky) come from the mesh renderer;
    ``alpha`` (accumulated opacity) from the Gaussian renderer.
    """

    image: np.ndarray
    keypoints: KeypointView
    T_SC: Pose
    appearance: Appearance
    inv_depth: np.ndarray | None = None
    part_id: np.ndarray | None = None
    alpha: np.ndarray | None = None

    @property
    def depth_m(self) -> np.ndarray | None:
        """Camera z per pixel (inf on sea and sky); mesh renderer only."""
        if self.inv_depth is None:
            return None
        with np.errstate(divide="ignore"):
            return np.where(self.inv_depth > 0, 1.0 / self.inv_depth, np.inf).astype(np.float32)

    @property
    def ship_mask(self) -> np.ndarray | None:
        """Pixels that show the ship (mesh: any part; Gaussians: alpha >= 0.5)."""
        if self.inv_depth is not None:
            return self.inv_depth > 0
        if self.alpha is not None:
            return self.alpha >= 0.5
        return None

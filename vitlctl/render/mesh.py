"""``renderer=mesh``: the procedural ship rasterised on the CPU, with keypoint ground truth.

Per frame: flat Lambert shading of every triangle for the frame's sun, back
faces culled, triangles moved into the camera frame, clipped at the near plane
and z-buffered (``vitlctl.render.raster``); the sea and sky fill the pixels no
triangle covers (``vitlctl.render.background``); keypoint visibility comes
from exact ray tests against the solid parts (``vitlctl.scene.ship``).
"""

from __future__ import annotations

import cv2
import numpy as np

from vitlctl.frames import Pose
from vitlctl.render.background import background_image, coprime_stride, to_u8
from vitlctl.config.renderer import MeshRendererConfig
from vitlctl.render.frame import RenderedFrame
from vitlctl.render.raster import clip_and_project, rasterize
from vitlctl.scene import randomize
from vitlctl.scene.camera import Camera
from vitlctl.scene.ship import ShipModel, build_ship, keypoint_view

BAND_PX = 16


class MeshRenderer:
    """Renders the procedural ship from a camera pose ``T_SC`` (or a body pose ``T_SB``).

    ``render(T_SC, rng=None)``: with no Generator the frame has the nominal
    look and no sensor effects (exactly repeatable); with one, the look and the
    sensor effects are drawn from ``cfg.randomize`` (reproducible by seed).
    One instance reuses scratch buffers: use one per thread.  Kernels run on
    numba's threads (``NUMBA_NUM_THREADS``).
    """

    name = "mesh"

    def __init__(self, cfg: MeshRendererConfig | None = None, ship: ShipModel | None = None,
                 camera: Camera | None = None):
        self.cfg = cfg or MeshRendererConfig()
        self.ship = ship or build_ship()
        self.camera = camera or Camera.default()
        self._raster_camera = self.camera.scaled(self.cfg.supersample) if self.cfg.supersample > 1 else self.camera
        m = self.ship
        self._tri = m.tri_vertices.astype(np.float64)
        self._centroid = self._tri.mean(axis=1)
        self._normals = m.tri_normals.astype(np.float64)
        self._plane_d = np.einsum("tk,tk->t", self._normals, self._centroid)
        self._colours = m.tri_colours.astype(np.float64)
        self._owner = m.tri_part.astype(np.int16)
        n = len(self._tri)
        self._xy = np.empty((2 * n, 3, 2))
        self._iz = np.empty((2 * n, 3))
        self._col = np.empty((2 * n, 3), dtype=np.float32)
        self._own = np.empty(2 * n, dtype=np.int16)

    # ------------------------------------------------------------------ looks

    def appearance(self, rng: np.random.Generator | None = None) -> randomize.Appearance:
        """The look of the next frame: nominal without a Generator, else drawn from ``cfg.randomize``."""
        if rng is None or not self.cfg.randomize.enabled:
            return randomize.nominal(self.cfg.appearance)
        return randomize.sample(self.cfg.appearance, self.cfg.randomize, rng)

    # ------------------------------------------------------------------ rendering

    def render_body(self, T_SB: Pose, rng: np.random.Generator | None = None) -> RenderedFrame:
        """Render from the body pose ``T_SB`` (the camera sits at ``T_SB * T_BC``)."""
        return self.render(self.camera.pose_in_ship(T_SB), rng)

    def render(self, T_SC: Pose, rng: np.random.Generator | None = None,
               look: randomize.Appearance | None = None) -> RenderedFrame:
        """Render the camera pose ``T_SC`` (camera frame C in the ship frame S)."""
        look = look or self.appearance(rng)
        cam = self._raster_camera
        c = np.asarray(T_SC.p, dtype=float)
        R_CS = T_SC.R.T
        front = self._normals @ c > self._plane_d  # faces that look at the camera
        tri_C = (self._tri[front] - c) @ R_CS.T
        shaded = look.shade(self._normals[front], self._colours[front])
        H, W = cam.height, cam.width
        colour = np.empty((H, W, 3), dtype=np.float32)
        inv_depth = np.zeros((H, W), dtype=np.float32)
        part_id = np.full((H, W), -1, dtype=np.int16)
        m = clip_and_project(tri_C, shaded, self._owner[front], cam.near_m, cam.fx, cam.fy, cam.cx, cam.cy, W, H,
                             self._xy, self._iz, self._col, self._own)
        n_bands = (H + BAND_PX - 1) // BAND_PX
        rasterize(self._xy, self._iz, self._col, self._own, m, colour, inv_depth, part_id, BAND_PX,
                  coprime_stride(n_bands))
        background_image(look, cam, T_SC, key=inv_depth, fill_where_positive=False, out=colour)
        image = np.empty((H, W, 3), dtype=np.uint8)
        to_u8(colour, look.gain, image)
        if cam is not self.camera:
            f = self.cfg.supersample
            image = cv2.resize(image, (self.camera.width, self.camera.height), interpolation=cv2.INTER_AREA)
            inv_depth = inv_depth[f // 2 :: f, f // 2 :: f].copy()
            part_id = part_id[f // 2 :: f, f // 2 :: f].copy()
        image = randomize.sensor_effects(image, look, rng)
        keypoints = keypoint_view(self.ship, self.camera, T_SC)
        return RenderedFrame(image, keypoints, T_SC, look, inv_depth=inv_depth, part_id=part_id)

"""``renderer=gaussian``: 3D Gaussian Splatting of a standard .ply, on the CPU (numba) or with gsplat on CUDA.

The model lives in its own frame M, placed in the ship frame by the
similarity ``p_S = scale * R_SM p_M + p_SM`` (config ``ply_*``); the camera
is moved into M rather than the Gaussians into S, so spherical harmonics need
no rotation.  Splats are composited over the same sea and sky as the mesh
renderer (``background: sea_sky``), or over black or white for a model that
carries its own surroundings.  Keypoints come from the procedural ship model
(the ship frame S is defined by it), so they are exact for the exported ship
and as good as the model's registration for a lab's own .ply.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from vitlctl.config import ConfigError
from vitlctl.frames import Pose
from vitlctl.render import gaussian_cpu as gk
from vitlctl.render.background import background_image, composite, coprime_stride, to_u8
from vitlctl.config.renderer import GaussianRendererConfig
from vitlctl.render.frame import RenderedFrame
from vitlctl.render.ply import GaussianModel, PlyFormatError, check_ply, read_ply
from vitlctl.scene import randomize
from vitlctl.scene.camera import Camera
from vitlctl.scene.ship import ShipModel, build_ship, keypoint_view


def gsplat_status() -> tuple[bool, str]:
    """Whether gsplat's CUDA rasteriser can run here, and why not."""
    if importlib.util.find_spec("torch") is None:
        return False, "torch is not installed"
    import torch

    if not torch.cuda.is_available():
        return False, "no CUDA device"
    if importlib.util.find_spec("gsplat") is None:
        return False, "gsplat is not installed"
    try:
        import gsplat  # noqa: F401
    except Exception as exc:  # noqa: BLE001 - any import failure means: not usable
        return False, f"gsplat does not import ({type(exc).__name__})"
    return True, "CUDA and gsplat present"


class _CpuBackend:
    """The numba tile rasteriser (``vitlctl.render.gaussian_cpu``) with buffers reused across frames."""

    name = "cpu"

    def __init__(self, model: GaussianModel, max_degree: int):
        self.degree = min(model.sh_degree, max_degree)
        k = (self.degree + 1) ** 2
        self.means = np.ascontiguousarray(model.means, dtype=np.float32)
        self.cov3 = gk.upper_covariances(model.covariances())
        self.opac = np.ascontiguousarray(model.opacities, dtype=np.float32)
        self.sh = np.ascontiguousarray(model.sh[:, :k], dtype=np.float32)
        n = len(model)
        self.xy = np.empty((n, 2), np.float32)
        self.depth = np.empty(n, np.float32)
        self.conic = np.empty((n, 3), np.float32)
        self.rgb = np.empty((n, 3), np.float32)
        self.thr = np.empty(n, np.float32)
        self.bbox = np.empty((n, 4), np.int32)
        self.rect = np.empty((n, 4), np.int32)
        self.ntiles = np.empty(n, np.int32)

    def render(self, R_CM: np.ndarray, p_CM: np.ndarray, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
        """Accumulated colour (H, W, 3) and transmittance (H, W), both float32."""
        W, H = cam.width, cam.height
        tan_x, tan_y = cam.tan_half_fov
        campos = -R_CM.T @ p_CM
        gk.preprocess(self.means, self.cov3, self.opac, self.sh, self.degree, R_CM, p_CM, campos, cam.fx, cam.fy,
                      cam.cx, cam.cy, W, H, tan_x, tan_y, self.xy, self.depth, self.conic, self.rgb, self.thr,
                      self.bbox, self.rect, self.ntiles)
        order = gk.depth_order(self.depth, np.flatnonzero(self.ntiles))
        tiles_x, tiles_y = (W + gk.TILE - 1) // gk.TILE, (H + gk.TILE - 1) // gk.TILE
        offsets, ids = gk.bin_tiles(order, self.rect, tiles_x * tiles_y, tiles_x)
        colour = np.empty((H, W, 3), np.float32)
        T = np.empty((H, W), np.float32)
        gk.raster_tiles(offsets, ids, self.xy, self.conic, self.rgb, self.opac, self.thr, self.bbox, W, H,
                        coprime_stride(tiles_x * tiles_y), colour, T)
        return colour, T


class _GsplatBackend:
    """gsplat's CUDA rasteriser (``gsplat.rasterization``, classic mode, eps2d 0.3, near plane 0.2)."""

    name = "gsplat"

    def __init__(self, model: GaussianModel, max_degree: int):
        import torch

        self.torch = torch
        dev = torch.device("cuda")
        self.degree = min(model.sh_degree, max_degree)
        k = (self.degree + 1) ** 2
        self.means = torch.as_tensor(model.means, device=dev)
        self.quats = torch.as_tensor(model.quats, device=dev)
        self.scales = torch.as_tensor(model.scales, device=dev)
        self.opac = torch.as_tensor(model.opacities, device=dev)
        self.sh = torch.as_tensor(np.ascontiguousarray(model.sh[:, :k]), device=dev)

    def render(self, R_CM: np.ndarray, p_CM: np.ndarray, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
        import gsplat

        torch = self.torch
        view = np.eye(4, dtype=np.float32)
        view[:3, :3] = R_CM
        view[:3, 3] = p_CM
        K = cam.K.astype(np.float32).copy()
        K[0, 2] += 0.5  # gsplat puts pixel centres at +0.5, OpenCV (and vitlctl) at integers
        K[1, 2] += 0.5
        with torch.no_grad():
            colors, alphas, _ = gsplat.rasterization(
                self.means, self.quats, self.scales, self.opac, self.sh,
                torch.as_tensor(view, device="cuda")[None], torch.as_tensor(K, device="cuda")[None],
                cam.width, cam.height, near_plane=0.2, eps2d=0.3, sh_degree=self.degree, packed=False,
                rasterize_mode="classic",
            )
        colour = colors[0].float().cpu().numpy()
        T = 1.0 - alphas[0, ..., 0].float().cpu().numpy()
        return np.ascontiguousarray(colour), np.ascontiguousarray(T)


class GaussianRenderer:
    """Renders a 3DGS model from a camera pose ``T_SC`` (or a body pose ``T_SB``).

    ``GaussianRenderer(cfg)`` loads ``cfg.ply_path`` (or builds the procedural
    ship's Gaussians); ``GaussianRenderer(cfg, model=...)`` renders a model in
    memory.  ``render(T_SC, rng=None)`` follows ``MeshRenderer.render``.
    One instance reuses scratch buffers: use one per thread.
    """

    name = "gaussian"

    @staticmethod
    def check_inputs(cfg: GaussianRendererConfig) -> list[str]:
        """The .ply as ``read_ply`` will load it, checked at validation (``check_ply``: bounded memory, the result
        kept per file and modification time): one line per problem, none for a good file."""
        try:
            check_ply(Path(cfg.ply_path).expanduser())
        except PlyFormatError as exc:
            return [f"ply_path: {exc}"]
        return []

    def __init__(self, cfg: GaussianRendererConfig | None = None, model: GaussianModel | None = None,
                 ship: ShipModel | None = None, camera: Camera | None = None):
        self.cfg = cfg or GaussianRendererConfig()
        self.ship = ship or build_ship()
        self.camera = camera or Camera.default()
        if model is None:
            if self.cfg.ply_path:
                model = read_ply(Path(self.cfg.ply_path).expanduser())
            else:
                from vitlctl.render.export import ship_gaussians

                model = ship_gaussians(self.cfg.procedural_gaussians, randomize.nominal(self.cfg.appearance), self.ship)
        self.model = model
        self.T_SM = Pose.from_xyz_rpy_deg(self.cfg.ply_position_in_ship_m, self.cfg.ply_rpy_deg)
        self.scale = float(self.cfg.ply_scale)
        self.backend = self._backend(self.cfg.backend)

    def _backend(self, choice: str):
        ok, why = gsplat_status() if choice in ("auto", "gsplat") else (False, "")
        if choice == "gsplat" and not ok:
            raise ConfigError(f"renderer.backend: gsplat cannot run here ({why}); use backend=cpu or auto")
        if ok:
            return _GsplatBackend(self.model, self.cfg.max_sh_degree)
        return _CpuBackend(self.model, self.cfg.max_sh_degree)

    def appearance(self, rng: np.random.Generator | None = None) -> randomize.Appearance:
        if rng is None or not self.cfg.randomize.enabled:
            return randomize.nominal(self.cfg.appearance)
        return randomize.sample(self.cfg.appearance, self.cfg.randomize, rng)

    def camera_in_model(self, T_SC: Pose) -> tuple[np.ndarray, np.ndarray]:
        """``(R_CM, p_CM)``: the model-frame-to-camera transform for camera pose ``T_SC``."""
        R_MC = self.T_SM.R.T @ T_SC.R
        p_MC = self.T_SM.R.T @ (np.asarray(T_SC.p, float) - self.T_SM.p) / self.scale
        R_CM = np.ascontiguousarray(R_MC.T)
        return R_CM, np.ascontiguousarray(-R_CM @ p_MC)

    def render_linear(self, T_SC: Pose, look: randomize.Appearance) -> tuple[np.ndarray, np.ndarray]:
        """Float image ``C + T * background`` (before exposure and sensor effects) and transmittance T."""
        R_CM, p_CM = self.camera_in_model(T_SC)
        colour, T = self.backend.render(R_CM, p_CM, self.camera)
        H, W = T.shape
        if self.cfg.background == "sea_sky":
            bg = background_image(look, self.camera, T_SC, key=T, fill_where_positive=True,
                                  out=np.empty((H, W, 3), np.float32))
        else:
            bg = np.full((H, W, 3), 0.0 if self.cfg.background == "black" else 1.0, np.float32)
        out = np.empty((H, W, 3), np.float32)
        composite(colour, T, bg, out)
        return out, T

    def render_body(self, T_SB: Pose, rng: np.random.Generator | None = None) -> RenderedFrame:
        return self.render(self.camera.pose_in_ship(T_SB), rng)

    def render(self, T_SC: Pose, rng: np.random.Generator | None = None,
               look: randomize.Appearance | None = None) -> RenderedFrame:
        """Render the camera pose ``T_SC`` (camera frame C in the ship frame S)."""
        look = look or self.appearance(rng)
        linear, T = self.render_linear(T_SC, look)
        image = np.empty(linear.shape, np.uint8)
        to_u8(linear, look.gain, image)
        image = randomize.sensor_effects(image, look, rng)
        return RenderedFrame(image, keypoint_view(self.ship, self.camera, T_SC), T_SC, look, alpha=1.0 - T)

"""``perception=tnnmo``: the flight's pose fixes from rendered frames through the trained TNN-MO.

``TnnmoPerception`` is a ``GridPerception`` (timing, grid scheduling and drops as
the oracle's).  For every frame taken it renders, with the flight's renderer
option and camera, the view from the true pose at capture, ``T_SC = T_SB * T_BC`` (standing in for the ground station:
the frame the mocap pose would give), runs ``TnnmoEstimator`` on it and
publishes the fix after the link and inference delays.  A frame with no fix is
counted (``summary()["no_fix"]`` by reason) and announced on ``events``.
"""

from __future__ import annotations

import numpy as np

from vitlctl.config import ConfigError
from vitlctl.messages import PoseMeasurement
from vitlctl.nodes.perception import GridPerception
from vitlctl.config.perception import TnnmoPerceptionConfig
from vitlctl.scene.camera import Camera
from vitlctl.summaries import FixTiming


def estimator_from_config(cfg: TnnmoPerceptionConfig, camera: Camera):
    """The ``TnnmoEstimator`` a ``perception=tnnmo`` config describes, for frames of ``camera``.

    Also what each real-time estimator instance runs.  A missing checkpoint is a one-line ``ConfigError``.
    """
    from vitlctl.perception.estimator import BackendError, TnnmoEstimator

    try:
        return TnnmoEstimator(
            cfg.checkpoint, K=camera.K, image_size=(camera.height, camera.width),
            presence_threshold=cfg.presence_threshold, visibility_threshold=cfg.visibility_threshold,
            sigma_max_px=cfg.sigma_max_px, sigma_floor_px=cfg.sigma_floor_px, use_hidden=cfg.use_hidden,
            weighted_pnp=cfg.weighted_pnp,
            min_points=cfg.min_points, max_rms_px=cfg.max_rms_px, cov_scale=cfg.cov_scale, threads=cfg.threads,
            ship_reference_m=cfg.ship_reference_m, T_BC=camera.T_BC, check_envelope=cfg.check_envelope,
            backend=cfg.backend,
        )
    except FileNotFoundError as exc:
        raise ConfigError(f"perception.checkpoint: {exc}") from None
    except BackendError as exc:
        raise ConfigError(str(exc)) from None


class TnnmoFrameEstimator:
    """``TnnmoEstimator`` on the frame's pixels (the pose it was rendered from is never read): a ``FrameEstimator``."""

    needs_pixels = True
    emulated = False

    def __init__(self, estimator):
        self.estimator = estimator

    def estimate(self, t, instance, p_sc, r_sc, pixels) -> PoseMeasurement | None:
        return self.estimator.estimate(pixels, t, instance)

    def warm_up(self) -> None:
        """Two inferences on a grey frame (the first one sets up torch's kernels: seconds on a CPU)."""
        h, w = self.estimator.image_size
        grey = np.full((h, w, 3), 128, np.uint8)
        for _ in range(2):
            self.estimator.network(grey)

    def summary(self) -> dict:
        return self.estimator.summary()


class TnnmoPerception(GridPerception):
    """Rendered frames -> TNN-MO -> EPnP per component -> fused fix, delivered late."""

    def __init__(self, cfg: TnnmoPerceptionConfig, *, scheduling, vehicle=None, camera: Camera,
                 renderer=None, rng: np.random.Generator, period_s: float):
        from vitlctl.config import build
        from vitlctl.config.renderer import MeshRendererConfig

        super().__init__(cfg, scheduling=scheduling, camera=camera, rng=rng, period_s=period_s)
        # the flight's renderer option (mesh or Gaussian splats), with the flight's camera
        self.renderer = build(renderer if renderer is not None else MeshRendererConfig(), camera=camera)
        self.estimator = self.make_estimator(cfg, camera, rng, renderer if renderer is not None else MeshRendererConfig())
        # Appearance draws get their own stream so that the timing draws stay those of the oracle.
        self.look_rng = np.random.default_rng(rng.integers(2**63)) if cfg.randomize_appearance else None

    @staticmethod
    def make_estimator(cfg: TnnmoPerceptionConfig, camera: Camera, rng: np.random.Generator,
                       renderer=None) -> TnnmoFrameEstimator:
        """The network for frames of ``renderer`` (its config: Gaussian splats get ``checkpoint_splats``)."""
        if cfg.checkpoint_splats and type(renderer).__name__ == "GaussianRendererConfig":
            import dataclasses

            cfg = dataclasses.replace(cfg, checkpoint=cfg.checkpoint_splats)
        return TnnmoFrameEstimator(estimator_from_config(cfg, camera))

    def summary(self) -> FixTiming:
        out = super().summary()
        out.no_fix = self.estimator.summary()["no_fix"]
        return out

"""``TnnmoEstimator``: one RGB frame -> a ``PoseMeasurement`` of the camera in the ship frame, or a counted "no fix".

Chain: frame checks -> TNN-MO (``model.Tnnmo``) -> per component, the keypoints
the network is confident about (presence, visibility and predicted sigma) ->
EPnP + LM (``pnp.solve_component``) -> confidence-weighted fusion
(``fusion.fuse``) -> a sanity check of the fused pose.

Every frame that does not give a fix is counted in ``no_fix`` by reason:

``wrong_type``   not a numpy array
``nonfinite``    a float frame with NaN or infinite values
``wrong_dtype``  not uint8
``wrong_shape``  not (H, W, 3)
``truncated``    fewer rows or bytes than a full frame, or a trailing band of all-zero rows
``wrong_size``   (H, W) other than the camera's
``blank``        (near-)uniform: nothing to see
``no_confident_component``  no component present with enough confident keypoints
``pnp_failed``   every candidate component failed PnP (or its checks: reprojection RMS above ``max_rms_px``)
``components_disagree``  the components left after the fusion's outlier gate still disagree beyond
                 their covariances (two that disagree cannot be told apart)
``implausible``  the fused pose is non-finite, far from the ship, or its covariance is not positive definite
``outside_envelope``  the fused pose puts the vehicle outside the pose envelope the network was trained on
                 (``data.PoseEnvelope``, stored with the checkpoint): there its keypoints are not to be
                 trusted, and a confident fix metres off would mislead the filter
``internal_error``  anything else that went wrong on this frame (caught, so the flight goes on)

It never raises on a frame and never returns a pose that failed these checks.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from vitlctl.frames import Pose
from vitlctl.messages import PoseMeasurement
from vitlctl.config.perception import TnnmoPerceptionConfig
from vitlctl.perception.data import TRAIN_ENVELOPE, PoseEnvelope, envelope_from_dict
from vitlctl.perception.fusion import ComponentFix, FusedFix, fuse
from vitlctl.perception.pnp import MIN_POINTS, PnpResult, solve_component
from vitlctl.scene.ship import build_ship

REPO = Path(__file__).resolve().parents[2]
DEFAULT_CHECKPOINT = REPO / "checkpoints" / "tnnmo_cpu.pt"
TRUNCATED_ROWS = 16
DEFAULT_COV_SCALE = TnnmoPerceptionConfig.cov_scale  # the calibrated default of perception=tnnmo
ENVELOPE_MARGIN_M = 0.2
ENVELOPE_MARGIN_DEG = 2.0
NO_FIX_REASONS = ("wrong_type", "nonfinite", "wrong_dtype", "wrong_shape", "truncated", "wrong_size", "blank",
                  "no_confident_component", "pnp_failed", "components_disagree", "implausible", "outside_envelope",
                  "internal_error")


@dataclass
class EstimateDetail:
    """What one frame gave, for evaluation and debugging."""

    fix: PoseMeasurement | None
    reason: str  # "" when there is a fix
    components: dict[int, PnpResult] = field(default_factory=dict)  # component -> its own PnP fix
    presence: np.ndarray | None = None  # (7,) probabilities
    fused: FusedFix | None = None


class BackendError(ValueError):
    """The inference backend cannot be used (unknown, or its package is missing): one line."""


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


class TnnmoEstimator:
    """TNN-MO + EPnP + fusion.  ``estimate(image, t)`` -> ``PoseMeasurement`` or ``None``.

    ``checkpoint``: the network (default: the shipped ``checkpoints/tnnmo_cpu.pt``).
    ``K``: 3x3 intrinsics of the frames (default: the mesh renderer's camera).
    Keypoint selection: component presence probability > ``presence_threshold``;
    a keypoint is used when it lies on the image, its predicted sigma is below
    ``sigma_max_px`` and either it is predicted visible (probability >
    ``visibility_threshold``) or ``use_hidden`` is set.  ``weighted_pnp`` refines
    each component's EPnP + LM pose on the sigma-weighted, Huber-robust
    reprojection error.  ``cov_scale`` scales the reported covariance (see
    ``TnnmoPerceptionConfig.cov_scale`` for how the default was calibrated).
    ``T_BC`` (the camera in the body, default: the mesh renderer's) turns the
    fused camera pose into the body pose that ``envelope`` (default: the one
    stored with the checkpoint, else ``data.TRAIN_ENVELOPE``) is checked against
    when ``check_envelope`` is set.
    """

    def __init__(self, checkpoint: str | Path | None = None, *, K: np.ndarray | None = None,
                 image_size: tuple[int, int] = (480, 640), presence_threshold: float = 0.5,
                 visibility_threshold: float = 0.5, sigma_max_px: float = 8.0, sigma_floor_px: float = 0.5,
                 use_hidden: bool = False, weighted_pnp: bool = True, min_points: int = MIN_POINTS,
                 max_rms_px: float = 2.5,
                 cov_scale: float = DEFAULT_COV_SCALE, threads: int = 0, source: str = "tnnmo",
                 ship_reference_m=(8.0, 0.0, 2.5), max_range_m: float = 80.0, T_BC: Pose | None = None,
                 envelope: PoseEnvelope | None = None, check_envelope: bool = True, backend: str = "torch"):
        from vitlctl.perception.train import load_model

        path = Path(checkpoint) if checkpoint else DEFAULT_CHECKPOINT
        if not path.is_absolute() and not path.exists():
            path = REPO / path
        if not path.exists():
            raise FileNotFoundError(f"{path}: no TNN-MO checkpoint (train one with `vitlctl train`)")
        if threads > 0:
            torch.set_num_threads(threads)
        self.model, self.checkpoint_info = load_model(path)
        self.checkpoint = path
        self.backend = backend
        self._session = None
        if backend == "onnxruntime":  # the same graph, exported once per checkpoint, run by onnxruntime
            try:
                import onnxruntime  # noqa: F401 - before a multi-second export, not after it

                from vitlctl.perception.onnx_export import OUTPUTS, cached_export, session
                self._session = session(cached_export(self.model, path), threads)
                self._outputs = list(OUTPUTS)
            except ImportError as exc:
                raise BackendError(f"perception.backend=onnxruntime: {exc.name} is not installed (pip install -e "
                                   f"'.[deploy]')") from None
            except (OSError, RuntimeError) as exc:  # the cache cannot be written, the export or the session failed
                raise BackendError(f"perception.backend=onnxruntime: {type(exc).__name__}: "
                                   f"{str(exc).splitlines()[0] if str(exc) else ''} (the export cache is "
                                   f"$VITLCTL_CACHE or ~/.cache/vitlctl)") from None
        elif backend != "torch":
            raise BackendError(f"perception.backend: {backend!r}; one of torch, onnxruntime")
        if K is None or T_BC is None:
            from vitlctl.scene.camera import Camera

            default_camera = Camera.default()
            K = default_camera.K if K is None else K
            T_BC = default_camera.T_BC if T_BC is None else T_BC
        self.K = np.asarray(K, dtype=float)
        self.T_CB = T_BC.inverse()
        stored = self.checkpoint_info.get("envelope")
        self.envelope = envelope or (envelope_from_dict(stored) if stored else TRAIN_ENVELOPE)
        self.check_envelope = check_envelope
        self.image_size = tuple(image_size)
        self.presence_threshold = presence_threshold
        self.visibility_threshold = visibility_threshold
        self.sigma_max_px = sigma_max_px
        self.sigma_floor_px = sigma_floor_px
        self.use_hidden = use_hidden
        self.weighted_pnp = weighted_pnp
        self.min_points = max(int(min_points), MIN_POINTS)
        self.max_rms_px = max_rms_px
        self.cov_scale = cov_scale
        self.source = source
        self.ship_reference = np.asarray(ship_reference_m, dtype=float)
        self.max_range_m = max_range_m
        self.keypoints_S = build_ship().keypoints
        self.no_fix: Counter = Counter()
        self.fixes = 0

    # ------------------------------------------------------------------ frame checks

    def check_frame(self, image) -> str:
        """'' for a usable frame, else the no-fix reason."""
        h, w = self.image_size
        if not isinstance(image, np.ndarray):
            return "wrong_type"
        if image.dtype.kind == "f" and image.size and not np.all(np.isfinite(image)):
            return "nonfinite"
        if image.dtype != np.uint8:
            return "wrong_dtype"
        if image.ndim == 1:
            return "truncated" if image.size < h * w * 3 else "wrong_shape"
        if image.ndim != 3 or image.shape[2] != 3:
            return "wrong_shape"
        if image.shape[1] == w and image.shape[0] < h:
            return "truncated"
        if image.shape[:2] != (h, w):
            return "wrong_size"
        if not image[-TRUNCATED_ROWS:].any() and image[:-TRUNCATED_ROWS].any():
            return "truncated"
        small = image[::8, ::8]
        if int(small.max()) - int(small.min()) < 4 or float(small.std()) < 1.5:
            return "blank"
        return ""

    # ------------------------------------------------------------------ network

    @torch.no_grad()
    def network(self, image: np.ndarray) -> dict[str, np.ndarray]:
        """Raw outputs for one checked frame: presence (7,), uv (6, 32, 2) px, visibility, sigma_px (6, 32)."""
        if self._session is not None:
            x = np.ascontiguousarray(image.transpose(2, 0, 1)[None], dtype=np.float32)
            out = dict(zip(self._outputs, self._session.run(self._outputs, {"frames": x})))
        else:
            x = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1)[None].float()
            out = {k: v.numpy() for k, v in self.model(x).items() if isinstance(v, torch.Tensor)}
        h, w = self.image_size
        kp = out["kp"][0].astype(np.float64)
        uv = np.stack([kp[..., 0] * w - 0.5, kp[..., 1] * h - 0.5], axis=-1)
        return {
            "presence": _sigmoid(out["presence_logit"][0]),
            "uv": uv,
            "visibility": _sigmoid(out["vis_logit"][0]),
            # Laplace scale b -> standard deviation sqrt(2) b.
            "sigma_px": math.sqrt(2.0) * np.exp(out["log_sigma"][0].astype(np.float64)),
        }

    def select(self, net: dict, k: int) -> np.ndarray:
        """(32,) keypoints of component ``k`` to use."""
        h, w = self.image_size
        uv = net["uv"][k]
        on_image = (uv[:, 0] >= -0.5) & (uv[:, 0] < w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < h - 0.5)
        seen = net["visibility"][k] > self.visibility_threshold
        return on_image & (net["sigma_px"][k] < self.sigma_max_px) & (seen | self.use_hidden)

    # ------------------------------------------------------------------ the fix

    def estimate_detailed(self, image, t: float, instance: int = 0) -> EstimateDetail:
        reason = self.check_frame(image)
        if reason:
            self.no_fix[reason] += 1
            return EstimateDetail(None, reason)
        net = self.network(image)
        comps: dict[int, PnpResult] = {}
        fixes: list[ComponentFix] = []
        candidates = 0
        for k in range(len(self.keypoints_S)):
            p = float(net["presence"][k])
            if p <= self.presence_threshold:
                continue
            m = self.select(net, k)
            if m.sum() < self.min_points:
                continue
            candidates += 1
            sig = np.maximum(net["sigma_px"][k][m], self.sigma_floor_px)
            r = solve_component(self.keypoints_S[k][m], net["uv"][k][m], sig, self.K, max_rms_px=self.max_rms_px,
                                weighted=self.weighted_pnp)
            if r is None:
                continue
            comps[k] = r
            fixes.append(ComponentFix(r.T_SC.R, r.T_SC.p, r.cov, p, k))
        if candidates == 0:
            self.no_fix["no_confident_component"] += 1
            return EstimateDetail(None, "no_confident_component", comps, net["presence"])
        if not fixes:
            self.no_fix["pnp_failed"] += 1
            return EstimateDetail(None, "pnp_failed", comps, net["presence"])
        fused = fuse(fixes)
        if not fused.consistent:
            self.no_fix["components_disagree"] += 1
            return EstimateDetail(None, "components_disagree", comps, net["presence"], fused)
        cov = fused.cov * self.cov_scale
        ok = (np.all(np.isfinite(fused.R)) and np.all(np.isfinite(fused.p)) and np.all(np.isfinite(cov))
              and np.linalg.norm(fused.p - self.ship_reference) < self.max_range_m)
        if ok:
            try:
                np.linalg.cholesky(cov)
            except np.linalg.LinAlgError:
                ok = False
        if not ok:
            self.no_fix["implausible"] += 1
            return EstimateDetail(None, "implausible", comps, net["presence"], fused)
        # a margin of a few sigma: a vehicle resting on the deck (the envelope's lowest height) is inside
        if self.check_envelope and not self.envelope.contains(Pose(fused.R, fused.p).compose(self.T_CB),
                                                              ENVELOPE_MARGIN_M, ENVELOPE_MARGIN_DEG):
            self.no_fix["outside_envelope"] += 1
            return EstimateDetail(None, "outside_envelope", comps, net["presence"], fused)
        self.fixes += 1
        fix = PoseMeasurement(float(t), fused.p.copy(), fused.R.copy(), cov, self.source, int(instance))
        return EstimateDetail(fix, "", comps, net["presence"], fused)

    def estimate(self, image, t: float, instance: int = 0) -> PoseMeasurement | None:
        """The fix of one frame captured at ``t`` [s], or ``None`` (counted in ``no_fix``)."""
        try:
            return self.estimate_detailed(image, t, instance).fix
        except Exception:  # noqa: BLE001 - a frame must never crash the flight; counted, not hidden
            self.no_fix["internal_error"] += 1
            return None

    def summary(self) -> dict:
        return {"fixes": self.fixes, "no_fix": {r: int(self.no_fix.get(r, 0)) for r in NO_FIX_REASONS}}

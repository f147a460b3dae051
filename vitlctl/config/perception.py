"""The ``perception`` group: where the flight's pose fixes come from."""

from __future__ import annotations

from dataclasses import dataclass

from vitlctl.config.fields import fld


@dataclass
class OraclePerceptionConfig:
    """True camera pose + estimator-like noise, delivered late (fast sweeps, no images).

    Defaults: the paper's worst case, 0.55 s from capture to fix at 5 Hz from 2
    instances (0.19 s render and WiFi + 0.36 s busy in inference, so each
    instance waits 0.04 s of its 0.4 s slot: the explicit wait that keeps the
    link's jitter from dropping frames), and the errors of the shipped TNN-MO
    checkpoint (``perception=tnnmo``) measured on its calibration frames
    (``data.CALIBRATION_SEED``, 200 outback poses, the 95 % of fixes with the
    smallest NEES): 0.21 % of range in depth, 0.40 % / 0.72 % across (camera x /
    y), 0.71 / 0.27 / 0.10 deg about the camera axes, lateral and rotation errors
    correlated at 0.9.  The paper's own TNN-MO on real images is several times
    noisier (0.66-0.97 % of range, 1.1-4.0 deg): ``depth_error_pct=1.0
    lateral_error_pct=[0.3,0.3] attitude_sigma_deg=[1.5,1.5,1.5]
    lateral_rotation_corr=0`` is the error model this option had before.
    """

    _target_: str = "vitlctl.nodes.perception.OraclePerception"
    link_s: float = fld(0.19, "capture to instance: render + WiFi latency (mean)", unit="s", ge=0)
    link_jitter_s: float = fld(0.01, "std of the link latency", unit="s", ge=0)
    inference_s: float = fld(0.36, "time an instance is busy with one frame (mean)", unit="s", ge=0)
    inference_jitter_s: float = fld(0.0, "std of the inference time", unit="s", ge=0)
    depth_error_pct: float = fld(0.21, "position error along the optical axis, % of range to the ship (1 sigma)",
                                 unit="%", ge=0)
    lateral_error_pct: list[float] = fld([0.40, 0.72], "position error across the optical axis (camera x right, y down), "
                                                       "% of range (1 sigma)", unit="%", ge=0, length=2)
    attitude_sigma_deg: list[float] = fld([0.71, 0.27, 0.10], "attitude error about the camera's x, y, z axes (1 sigma)",
                                          unit="deg", ge=0, length=3)
    lateral_rotation_corr: float = fld(0.9, "correlation of each lateral error with the rotation that looks alike "
                                            "(a monocular camera confuses them)", ge=0, lt=1)
    reported_cov_scale: float = fld(1.0, "scale of the covariance the fixes report (1 = honest)", gt=0)
    ship_reference_m: list[float] = fld([8.0, 0.0, 2.5], "ship point that range is measured to, in S", unit="m", length=3)


@dataclass
class TnnmoPerceptionConfig:
    """Frames rendered from the true pose at capture (the ground station's job), TNN-MO + EPnP + fusion onboard.

    Timing as ``perception=oracle``: defaults are the paper's worst case (0.55 s
    from capture to fix at 5 Hz from 2 instances with ``scheduling=grid``).
    Frames come from the flight's ``renderer`` option (mesh or Gaussian
    splats) with the flight's ``camera``, the same K the PnP uses and the same
    T_BC the filter maps fixes with.
    """

    _target_: str = "vitlctl.perception.node.TnnmoPerception"
    checkpoint: str = fld("checkpoints/tnnmo_cpu.pt", "TNN-MO weights (relative paths: from the repository root)")
    checkpoint_splats: str = fld("checkpoints/tnnmo_splat_cpu.pt", "TNN-MO weights for frames of renderer=gaussian "
                                 "(fine-tuned on splatted frames; empty: `checkpoint` for every renderer)")
    link_s: float = fld(0.19, "capture to instance: render + WiFi latency (mean)", unit="s", ge=0)
    link_jitter_s: float = fld(0.01, "std of the link latency", unit="s", ge=0)
    inference_s: float = fld(0.36, "time an instance is busy with one frame (mean)", unit="s", ge=0)
    inference_jitter_s: float = fld(0.0, "std of the inference time", unit="s", ge=0)
    randomize_appearance: bool = fld(True, "draw sea, sky, light and sensor effects anew for every frame")
    presence_threshold: float = fld(0.5, "component presence probability a component needs", gt=0, lt=1)
    visibility_threshold: float = fld(0.5, "visibility probability of a keypoint counted as seen", gt=0, lt=1)
    sigma_max_px: float = fld(8.0, "keypoints with a larger predicted error (1 sigma) are not used", unit="px", gt=0)
    sigma_floor_px: float = fld(0.5, "smallest keypoint sigma the PnP covariance assumes", unit="px", gt=0)
    use_hidden: bool = fld(False, "also use confident keypoints the network predicts as occluded")
    weighted_pnp: bool = fld(True, "refine each component's pose on the sigma-weighted, Huber-robust reprojection error")
    min_points: int = fld(6, "keypoints a component needs for its PnP", ge=6)
    max_rms_px: float = fld(2.5, "a component whose PnP reprojection RMS (median) exceeds this is rejected: inside "
                                 "the training envelope the components reproject within ~1 px, beyond it the "
                                 "network's keypoints stop fitting the ship (3-7 px)", unit="px", gt=0)
    cov_scale: float = fld(7.0, "scale of the fused PnP covariance the fixes report, calibrated for the filter on "
                                "calibration flights (seeds 100-109 of the outback, never reported: vitlctl bench "
                                "accuracy --first-seed 100 --seeds 10 perception.cov_scale=S): the time-averaged Monte-Carlo "
                                "NEES (9 dof) is 9.75 at 6 and 7.64 at 9, so 7 puts it at 9.  A single frame's covariance is honest near 0.9 (eval "
                                "perception --calibration); the errors of frames along a path are correlated (the same "
                                "view, the same network error), which a filter fusing them one by one cannot know", gt=0)
    check_envelope: bool = fld(True, "no fix when the fused pose puts the vehicle outside the pose envelope the network "
                                     "was trained on (stored with the checkpoint)")
    threads: int = fld(0, "intra-op threads for inference (0: leave the backend's setting)", ge=0)
    backend: str = fld("torch", "what runs the network: torch, or onnxruntime (the same graph exported to ONNX once "
                                "per checkpoint into ~/.cache/vitlctl/onnx; 28 ms a frame on one thread here against "
                                "torch's 46 ms; needs the deploy extra)", choices=("torch", "onnxruntime"))
    ship_reference_m: list[float] = fld([8.0, 0.0, 2.5], "ship point that range is measured to, in S", unit="m",
                                        length=3)


SCHEMAS: dict[str, type] = {"oracle": OraclePerceptionConfig, "tnnmo": TnnmoPerceptionConfig}


def register(cs) -> None:
    """Store this group's schemas in Hydra's ConfigStore under ``schema/perception/<option>``."""
    for name, node in SCHEMAS.items():
        cs.store(group="schema/perception", name=name, node=node)

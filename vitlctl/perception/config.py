"""Config schema of ``perception=tnnmo`` (``conf/perception/tnnmo.yaml``), registered in ``vitlctl.config.schema``."""

from __future__ import annotations

from dataclasses import dataclass

from vitlctl.config.fields import fld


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
    threads: int = fld(0, "torch intra-op threads for inference (0: leave torch's setting)", ge=0)
    ship_reference_m: list[float] = fld([8.0, 0.0, 2.5], "ship point that range is measured to, in S", unit="m",
                                        length=3)

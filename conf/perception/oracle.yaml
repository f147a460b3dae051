# Noisy true camera pose, delivered late: the stand-in for the image-based
# estimator in fast sweeps.  Defaults are the paper's worst case (0.55 s total,
# with scheduling=grid at 5 Hz from 2 instances).
defaults:
  - /schema/perception/oracle@_here_
  - _self_

link_s: 0.19
link_jitter_s: 0.01
inference_s: 0.36
inference_jitter_s: 0.0
# errors of the shipped TNN-MO on its calibration frames (see OraclePerceptionConfig)
depth_error_pct: 0.21
lateral_error_pct: [0.40, 0.72]
attitude_sigma_deg: [0.71, 0.27, 0.10]
lateral_rotation_corr: 0.9

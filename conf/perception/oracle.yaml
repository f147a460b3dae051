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
depth_error_pct: 1.0
lateral_error_pct: 0.3
attitude_sigma_deg: 1.5

# The trained TNN-MO on rendered frames: the camera view of the true pose at
# capture is rendered by the flight's renderer (renderer=mesh or gaussian: the
# ground station's job) with the flight's camera, the network finds each ship
# component's keypoints, EPnP per component, confidence-weighted fusion.
# Timing as perception=oracle (the paper's worst case, 0.55 s at 5 Hz from 2
# instances with scheduling=grid).
defaults:
  - /schema/perception/tnnmo@_here_
  - _self_

checkpoint: checkpoints/tnnmo_cpu.pt
link_s: 0.19
link_jitter_s: 0.01
inference_s: 0.36
inference_jitter_s: 0.0
randomize_appearance: true

# The trained TNN-MO on rendered frames: the camera view of the true pose at
# capture is rendered (the ground station's job), the network finds each ship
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
renderer:
  camera:   # the flight's camera, field by field: frames and fixes use the same K and T_BC
    width_px: ${renderer.camera.width_px}
    height_px: ${renderer.camera.height_px}
    fx_px: ${renderer.camera.fx_px}
    fy_px: ${renderer.camera.fy_px}
    cx_px: ${renderer.camera.cx_px}
    cy_px: ${renderer.camera.cy_px}
    position_in_body_m: ${renderer.camera.position_in_body_m}
    pitch_down_deg: ${renderer.camera.pitch_down_deg}
    near_m: ${renderer.camera.near_m}

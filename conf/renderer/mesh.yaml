# Fast CPU rasteriser of the procedural research vessel (z-buffer, flat Lambert
# shading, analytic sea and sky) with every keypoint's pixel and visibility:
# the training-data engine.  >= 200 FPS at 640x480 on 2 CPU cores.
defaults:
  - /schema/renderer/mesh@_here_
  - _self_

supersample: 1
camera:
  width_px: 640
  height_px: 480
  fx_px: 420.0          # 74.6 x 59.5 deg field of view
  fy_px: 420.0
  cx_px: 319.5          # pixel centres at integer (u, v)
  cy_px: 239.5
  position_in_body_m: [0.10, 0.0, -0.05]
  pitch_down_deg: 8.0   # keeps superstructure, bridge and funnel in view along the outback leg
randomize:
  enabled: true         # only used when render() is given a numpy Generator

# The vehicle's camera: pinhole intrinsics (OpenCV frame C: x right, y down,
# z forward) and where it sits on the body (T_BC).  One group, used by the
# renderer (the frames), the perception (PnP), the filter (fixes mapped to the
# body) and the GUI (the frustum).  The shipped TNN-MO learnt these frames.
defaults:
  - /schema/camera/default@_here_
  - _self_

width_px: 640
height_px: 480
fx_px: 420.0          # 74.6 x 59.5 deg field of view
fy_px: 420.0
cx_px: 319.5          # pixel centres at integer (u, v)
cy_px: 239.5
position_in_body_m: [0.10, 0.0, -0.05]
pitch_down_deg: 8.0   # keeps superstructure, bridge and funnel in view along the outback leg
near_m: 0.05

# Geometric SE(3) tracking (Lee, Leok, McClamroch 2010).  Gains from FDCL's
# flight software for this vehicle (fdcl-gwu/uav_simulator, control.py).
defaults:
  - /schema/controller/geometric@_here_
  - _self_

rate_hz: 200.0
kx: [16.0, 16.0, 20.0]
kv: [12.0, 12.0, 12.0]
kr: [1.6, 1.6, 0.6]
kw: [0.4, 0.4, 0.1]
ki_x: 0.0
ki_r: 0.0

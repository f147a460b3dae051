# The plant stops for 1 s mid-leg (real time: SIGSTOP): IMU and mocap stop with it.
# (vitlctl/config/faults.py documents every key; override any: faults.at_s=12)
defaults:
  - /schema/faults/default@_here_
  - _self_

kind: plant_stall
at_s: 30.0
duration_s: 1.0

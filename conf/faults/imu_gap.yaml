# No IMU sample for 1 s mid-leg: the IMU watchdog lands.
# (vitlctl/config/faults.py documents every key; override any: faults.at_s=12)
defaults:
  - /schema/faults/default@_here_
  - _self_

kind: imu_gap
at_s: 30.0
duration_s: 1.0

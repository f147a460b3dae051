# One NaN IMU sample mid-leg: rejected and counted, the flight goes on.
# (vitlctl/config/faults.py documents every key; override any: faults.at_s=12)
defaults:
  - /schema/faults/default@_here_
  - _self_

kind: imu_nan
at_s: 30.0
count: 1

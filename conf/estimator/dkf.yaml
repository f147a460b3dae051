# Delayed Kalman filter (the paper's estimator): 200 Hz IMU propagation, vision
# fixes applied at their capture time from a history buffer, then re-propagated
# to now.  estimator.mode=naive is the ablation (fix treated as current).
# tau_max_s: the paper's worst-case latency is ~0.55 s; the buffer must also
# hold its jitter, hence 0.6 s (estimator.tau_max_s=5.5 as in the paper's
# flight software also works, at a larger buffer).
defaults:
  - /schema/estimator/dkf@_here_
  - _self_

mode: delayed
tau_max_s: 0.6
estimate_gyro_bias: true
gate_probability: 0.9999

# Estimator instance 0 dies mid-leg (with failsafe.min_instances=2 the flight lands).
# (vitlctl/config/faults.py documents every key; override any: faults.at_s=12)
defaults:
  - /schema/faults/default@_here_
  - _self_

kind: instance_kill
at_s: 30.0
instance: 0

# The first fix's covariance is NaN.
# (vitlctl/config/faults.py documents every key; override any: faults.at_s=12)
defaults:
  - /schema/faults/default@_here_
  - _self_

kind: nan_first_fix
at_s: 0.0

# Every estimator instance dies mid-leg: vision loss.
# (vitlctl/config/faults.py documents every key; override any: faults.at_s=12)
defaults:
  - /schema/faults/default@_here_
  - _self_

kind: instance_kill
at_s: 30.0
instance: -1

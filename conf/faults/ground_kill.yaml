# The ground renderer dies mid-leg: vision loss, the failsafe lands.
# (vitlctl/config/faults.py documents every key; override any: faults.at_s=12)
defaults:
  - /schema/faults/default@_here_
  - _self_

kind: ground_kill
at_s: 30.0

# The ground's clock jumps 1 s ahead mid-leg: every later fix is from the future.
# (vitlctl/config/faults.py documents every key; override any: faults.at_s=12)
defaults:
  - /schema/faults/default@_here_
  - _self_

kind: clock_jump
at_s: 30.0
jump_s: 1.0

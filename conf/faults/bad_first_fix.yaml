# The filter's first fix is 1.5 m off.
# (vitlctl/config/faults.py documents every key; override any: faults.at_s=12)
defaults:
  - /schema/faults/default@_here_
  - _self_

kind: bad_first_fix
at_s: 0.0
offset_m: [1.5, 0.0, 0.0]

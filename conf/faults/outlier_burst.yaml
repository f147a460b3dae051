# Five fixes in a row 1.5 m off, all agreeing: the gate must keep them out.
# (vitlctl/config/faults.py documents every key; override any: faults.at_s=12)
defaults:
  - /schema/faults/default@_here_
  - _self_

kind: outlier_burst
at_s: 30.0
count: 5
offset_m: [1.5, 0.0, 0.0]

# Five fixes held and delivered together, newest first.
# (vitlctl/config/faults.py documents every key; override any: faults.at_s=12)
defaults:
  - /schema/faults/default@_here_
  - _self_

kind: out_of_order_burst
at_s: 30.0
count: 5

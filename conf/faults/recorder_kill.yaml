# The recorder dies mid-leg (real time): the flight flies on, a new log segment starts.
# (vitlctl/config/faults.py documents every key; override any: faults.at_s=12)
defaults:
  - /schema/faults/default@_here_
  - _self_

kind: recorder_kill
at_s: 30.0

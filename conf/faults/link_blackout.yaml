# The ground-onboard link is down for 3 s mid-leg: fixes arrive stale, then vision times out.
# (vitlctl/config/faults.py documents every key; override any: faults.at_s=12)
defaults:
  - /schema/faults/default@_here_
  - _self_

kind: link_blackout
at_s: 30.0
duration_s: 3.0

# The flight computer's failsafe (vitlctl/nodes/failsafe.py): with no fix
# accepted for vision_timeout_s, or the estimate's position sigma above
# max_position_sigma_m, while flying: stop smoothly where it is, hover 1 s, land,
# on dead reckoning.  0 turns a check off.
defaults:
  - /schema/failsafe/default@_here_
  - _self_

vision_timeout_s: 2.0
max_position_sigma_m: 1.0

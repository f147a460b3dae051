# The plant's true state (no estimation error): the controller's upper bound.
defaults:
  - /schema/estimator/truth@_here_
  - _self_

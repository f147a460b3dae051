# Real time: plant, ground, N estimator instances, flight computer and
# recorder as separate OS processes on the wall clock, over ZeroMQ.  Endpoints
# bind 127.0.0.1 unless ground_host / onboard_host say otherwise (then
# runtime.curve.keys_dir is required: `vitlctl keys generate DIR`; see docs/security.md).
defaults:
  - /schema/runtime/realtime@_here_
  - _self_

dt_s: 0.005
ground_host: 127.0.0.1
onboard_host: 127.0.0.1
base_port: 5600
link:
  latency_s: 0.075
  jitter_s: 0.01
  loss: 0.0

# Simulated time: deterministic, faster than real time (sweeps, CI).
defaults:
  - /schema/runtime/sim@_here_
  - _self_

dt_s: 0.005
plant_substeps: 1
max_duration_s: 1800.0

# Fixed-grid staggered scheduling: frame j at j / rate_hz goes to instance j mod N.
defaults:
  - /schema/scheduling/grid@_here_
  - _self_

rate_hz: 5.0
instances: 2

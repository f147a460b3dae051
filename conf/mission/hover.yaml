# @package _global_
# Take off to 1.0 m over the landing spot, hover, land.
mission:
  name: hover
  altitude_m: 1.0
  hover_s: 10.0
  legs: []

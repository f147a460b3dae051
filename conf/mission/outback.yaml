# @package _global_
# The paper's reference mission: take off to 1.0 m, fly a straight 7.5 m leg
# aft (away from the superstructure, which stays in the camera's view) and back
# at 1.0 m in the ship frame, land.
mission:
  name: outback
  altitude_m: 1.0
  leg_length_m: 7.5
  speed_mps: 0.5
  hover_s: 3.0
  yaw_deg: 0.0
  legs:
    - {length_m: "${mission.leg_length_m}", heading_deg: 180.0, speed_mps: "${mission.speed_mps}", hover_s: "${mission.hover_s}"}
    - {length_m: "${mission.leg_length_m}", heading_deg: 0.0, speed_mps: "${mission.speed_mps}", hover_s: "${mission.hover_s}"}

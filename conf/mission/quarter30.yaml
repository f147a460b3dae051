# @package _global_
# A quartering approach: out 7.5 m along a line 30 deg off the stern axis (aft and to
# port), hover, and back in along it to land, facing the bow throughout, so the ship
# is seen from 30 deg off its axis at the far end. The geofence widens to port.
mission:
  name: quarter30
  altitude_m: 1.0
  leg_length_m: 7.5
  speed_mps: 0.5
  hover_s: 3.0
  yaw_deg: 0.0
  legs:
    - {length_m: "${mission.leg_length_m}", heading_deg: 150.0, speed_mps: "${mission.speed_mps}", hover_s: "${mission.hover_s}"}
    - {length_m: "${mission.leg_length_m}", heading_deg: -30.0, speed_mps: "${mission.speed_mps}", hover_s: "${mission.hover_s}"}
failsafe:
  geofence_max_m: [3.5, 5.0, 3.5]

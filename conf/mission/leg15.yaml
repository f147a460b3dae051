# @package _global_
# A 15 m leg aft and back at 1.5 m: twice the outback's reach, out to 15 m from the
# landing spot (the flight volume the pose estimator must cover reaches 25 m). The
# geofence grows aft to hold it.
mission:
  name: leg15
  altitude_m: 1.5
  leg_length_m: 15.0
  speed_mps: 0.75
  hover_s: 3.0
  yaw_deg: 0.0
  legs:
    - {length_m: "${mission.leg_length_m}", heading_deg: 180.0, speed_mps: "${mission.speed_mps}", hover_s: "${mission.hover_s}"}
    - {length_m: "${mission.leg_length_m}", heading_deg: 0.0, speed_mps: "${mission.speed_mps}", hover_s: "${mission.hover_s}"}
failsafe:
  geofence_min_m: [-17.0, -4.0, -0.5]

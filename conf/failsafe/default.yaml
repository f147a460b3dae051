# The flight computer's failsafe (vitlctl/nodes/failsafe.py; every key is
# documented in vitlctl/config/failsafe.py).  While flying it lands when:
#   vision    the freshest accepted fix is older than vision_timeout_s, fewer than
#             min_instances instances deliver, or the position sigma exceeds
#             max_position_sigma_m: with backup=mocap it fuses motion capture and
#             lands at the landing spot; with none, it stops and lands where it is
#             on dead reckoning;
#   geofence  the estimate (or motion capture) leaves the box: stop, fly back
#             geofence_margin_m inside, land;
#   imu       no valid IMU sample for imu_timeout_s, or more than
#             imu_max_bad_per_s bad ones in a second: stop and land where it is;
#   log       the recorder cannot write the log (a full disk; land_on_log_failure):
#             stop and land where it is, on vision.
# 0 turns a check off.
defaults:
  - /schema/failsafe/default@_here_
  - _self_

vision_timeout_s: 2.0
max_position_sigma_m: 1.0
min_instances: 1
backup: none
geofence: true
geofence_min_m: [-9.5, -4.0, -0.5]
geofence_max_m: [3.5, 4.0, 3.5]

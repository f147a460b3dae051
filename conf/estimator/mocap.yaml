# Vicon pose with a least-squares velocity over the last samples and the gyro rate.
defaults:
  - /schema/estimator/mocap@_here_
  - _self_

velocity_window: 10

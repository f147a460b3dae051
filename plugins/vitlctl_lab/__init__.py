"""The lab's hardware drivers, each tested against an emulator of the device, composed as ``hardware=lab``.

``config`` (the ``hardware=lab`` option: imu, mocap, motors, camera, each replaceable on its own),
``hardware`` (its nodes and its ``vitlctl hw check`` of each device); ``vn100`` (VectorNav binary output
codec, pure), ``imu_vn100`` (the VN-100 over pyserial and its ``imu`` node), ``vn100_emulator`` (a VN-100 on
a pseudo-terminal, for tests and bench checks), ``config_imu`` (the IMU's config schema, light: no serial
import); ``motor_output`` (the motor-output interface any driver, a lab's own ESC board too, implements, and
its graph node), ``mavlink_out`` (PX4 over MAVLink with pymavlink: offboard attitude-and-thrust setpoints,
heartbeats, arming behind the preflight check, kill), ``config_motors`` (its schema, light),
``autopilot_emulator`` (a loopback PX4-like autopilot for tests); ``mocap`` (libmotioncapture: Vicon,
OptiTrack, Qualisys, VRPN, NOKOV, mock, or a log's /mocap replayed; ``mocap`` node), ``config_mocap`` (its
schema and the marker-frame convention, light: no motioncapture); ``camera`` (a real camera or a video file
through OpenCV as the estimator's frames, in place of the renderer's), ``config_camera`` (its schema, light:
no cv2).

A flight on ``hardware=lab`` needs a flight graph without the simulated plant (not written yet): the
default graph asks the hardware for a ``plant`` node, and this option builds none.
"""

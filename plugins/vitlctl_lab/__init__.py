"""The lab's hardware drivers, each tested against an emulator of the device.

They are not composed into a ``hardware=lab`` config option yet (a flight still uses ``hardware=mock``);
each module stands on its own:

``vn100`` (VectorNav binary output codec, pure), ``imu_vn100`` (the VN-100 over pyserial and its ``imu``
node), ``vn100_emulator`` (a VN-100 on a pseudo-terminal, for tests and bench checks), ``config_imu`` (the
IMU's config schema, light: no serial import); ``motor_output`` (the motor-output interface any driver,
a lab's own ESC board too, implements, and its graph node), ``mavlink_out`` (PX4 over MAVLink with
pymavlink: offboard attitude-and-thrust setpoints, heartbeats, arming behind the preflight check, kill),
``autopilot_emulator`` (a loopback PX4-like autopilot for tests).
"""

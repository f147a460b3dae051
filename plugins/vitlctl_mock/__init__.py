"""``hardware=mock``: the simulated plant, Vicon and IMU that stand in for the lab.

The schemas and the entry point are in ``vitlctl_mock.config`` (light), the nodes in
``vitlctl_mock.hardware``.

Registered through the ``vitlctl.plugins`` entry point like any outside
hardware plugin; the lab's real drivers (Vicon SDK, VN-100, motor drivers)
plug in the same way with their own ``hardware=<name>`` option.

Sensor figures
--------------
IMU, VectorNav VN-100 datasheet: gyro noise density 0.0035 deg/s/sqrt(Hz)
(6.1e-5 rad/s/sqrt(Hz)), accelerometer 0.14 mg/sqrt(Hz) (1.37e-3 m/s^2/sqrt(Hz)),
gyro in-run bias stability 5-10 deg/h, accelerometer 0.04 mg; the bias
random-walk densities below are of that order.  Vicon (Vantage/Valkyrie class,
as in the paper): 200 Hz, about 5 ms latency, sub-millimetre position noise.
"""

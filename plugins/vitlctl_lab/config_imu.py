"""Config schema of the lab's VN-100 IMU (light: no serial, no numpy; ``vitlctl_lab.imu_vn100`` builds from it)."""

from __future__ import annotations

from dataclasses import dataclass

from vitlctl.config.fields import fld

BAUD_RATES = (9600, 19200, 38400, 57600, 115200, 128000, 230400, 460800, 921600)
"""The serial baud rates a VN-100 supports (register 5)."""
IMU_RATE_HZ = 800.0  # the VN-100's IMU rate, which binary output divides (vitlctl_lab.vn100.IMU_RATE_HZ)
FRAME_BYTES = 38  # a TimeStartup + AngularRate + Accel frame (vitlctl_lab.vn100.frame_length(IMU_FIELDS))


@dataclass
class Vn100Config:
    """The VN-100 on a serial line: its binary output (rate, fields), its mounting and its timing."""

    port: str = fld("/dev/ttyUSB0", "serial device the VN-100 is wired to (a USB adapter: /dev/ttyUSB0; a Jetson "
                                    "UART: /dev/ttyTHS0)")
    baud: int = fld(921600, "serial baud rate; must be the sensor's own (register 5: the driver does not change it)",
                    unit="bit/s", choices=BAUD_RATES)
    rate_hz: float = fld(200.0, "binary output rate: 800 Hz divided by a whole number (register 75's RateDivisor)",
                         unit="Hz", gt=0, le=800, why="the VN-100's IMU rate")
    sensor_to_body_rpy_deg: list[float] = fld(
        [180.0, 0.0, 0.0], "roll, pitch, yaw (Z-Y-X, vitlctl.core.so3.from_rpy) of R_BS, the sensor's axes in the "
        "body: gyro_B = R_BS gyro_S, accel_B = R_BS accel_S.  The VN-100's axes are those printed on its case, z "
        "down when it sits upright; the body is FLU, so an upright sensor with its x forward is [180, 0, 0]",
        unit="deg", length=3)
    configure: bool = fld(True, "at start, switch the ASCII async output off (register 6) and set binary output 1 "
                                "(register 75) to rate_hz with TimeStartup, AngularRate and Accel; false: use the "
                                "output the sensor already has (it must include those three fields)")
    sensor_serial_port: int = fld(1, "which of the VN-100's two serial ports this line is (register 75's AsyncMode)",
                                  choices=(1, 2))
    timeout_s: float = fld(1.0, "how long start waits for each reply to a configuration command and for the first "
                                "frame", unit="s", gt=0, le=30, why="a start that waits longer hangs the launch")
    offset_window_s: float = fld(10.0, "the sensor-to-host clock offset is the least (arrival - TimeStartup) seen "
                                       "over this much sensor time (tracks the two crystals' drift)", unit="s", gt=0)

    def check(self):
        """The rules across fields, each a message naming its key (the validator prefixes the option's path).
        The numeric choices are checked here: the validator checks ``choices`` of strings only."""
        if self.baud not in BAUD_RATES:
            yield f"baud: must be one of {', '.join(map(str, BAUD_RATES))} (the VN-100's rates); got {self.baud}"
            return
        if self.sensor_serial_port not in (1, 2):
            yield f"sensor_serial_port: must be 1 or 2 (the VN-100 has two); got {self.sensor_serial_port}"
        div = round(IMU_RATE_HZ / self.rate_hz) if self.rate_hz > 0 else 0
        if div < 1 or abs(IMU_RATE_HZ / div - self.rate_hz) > 1e-9 * self.rate_hz:
            yield (f"rate_hz: {self.rate_hz:g} Hz is not 800 Hz divided by a whole number (e.g. 800, 400, 200, 100, "
                   f"50)")
        need = FRAME_BYTES * 10 * self.rate_hz
        if need > self.baud:
            yield (f"baud: {self.baud} bit/s cannot carry {self.rate_hz:g} Hz of {FRAME_BYTES}-byte frames "
                   f"({need:.0f} bit/s with start and stop bits)")

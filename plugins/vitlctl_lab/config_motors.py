"""Config schema of the lab's MAVLink motor output (light: no pymavlink, no numpy; ``vitlctl_lab.mavlink_out``
builds from it)."""

from __future__ import annotations

from dataclasses import dataclass

from vitlctl.config.fields import fld


@dataclass
class MavlinkOutputConfig:
    """Motor output to a PX4 autopilot over MAVLink (``vitlctl_lab.mavlink_out``)."""

    _target_: str = "vitlctl_lab.mavlink_out.mavlink_motor_output"
    connection: str = fld("udpout:127.0.0.1:14580", "pymavlink connection string: udpout:HOST:PORT (send to the "
                                                    "autopilot; PX4 SITL's offboard port is 14580), udpin:HOST:PORT "
                                                    "(listen), or a serial device such as /dev/ttyTHS1")
    baud: int = fld(921600, "serial baud rate (serial connections only)", unit="bit/s", gt=0)
    source_system: int = fld(1, "our MAVLink system id (a companion computer shares the vehicle's)", ge=1, le=255)
    source_component: int = fld(191, "our MAVLink component id (191: MAV_COMP_ID_ONBOARD_COMPUTER)", ge=1, le=255)
    target_system: int = fld(1, "the autopilot's system id", ge=1, le=255)
    target_component: int = fld(1, "the autopilot's component id (1: MAV_COMP_ID_AUTOPILOT1)", ge=1, le=255)
    heartbeat_type: str = fld("onboard_controller", "MAV_TYPE our heartbeat announces",
                              choices=("onboard_controller", "gcs"))
    setpoint: str = fld("attitude", "offboard setpoint: attitude (SET_ATTITUDE_TARGET: R_c and normalised thrust) or "
                                    "actuators (SET_ACTUATOR_CONTROL_TARGET: normalised rotor speeds)",
                        choices=("attitude", "actuators"))
    max_thrust_n: float = fld(0.0, "collective thrust that normalises to 1 (0: the vehicle's 4 k_f w_max^2)", unit="N",
                              ge=0)
    max_rotor_speed_rad_s: float = fld(0.0, "rotor speed that normalises to 1 (0: the vehicle's w_max)", unit="rad/s",
                                       ge=0)
    motor_order: list[int] = fld([3, 1, 0, 2], "our rotor index on each autopilot motor output, first output first "
                                               "(PX4's quad + and quad x orders)", length=4, ge=0, le=3)
    actuator_group: int = fld(0, "SET_ACTUATOR_CONTROL_TARGET group_mlx", ge=0, le=255)
    ship_yaw_in_local_deg: float = fld(0.0, "yaw of the ship frame S in the autopilot's local frame (x forward, "
                                            "y left, z up before the NED flip): 0 when its estimator is fed poses "
                                            "in S", unit="deg", ge=-180, le=180)
    heartbeat_hz: float = fld(2.0, "our heartbeat rate", unit="Hz", gt=0, le=50, why="MAVLink heartbeats are 1-2 Hz")
    heartbeat_timeout_s: float = fld(5.0, "how long start() waits for the autopilot's heartbeat", unit="s", gt=0)
    ack_timeout_s: float = fld(0.5, "wait for one COMMAND_ACK before sending the command again", unit="s", gt=0)
    command_retries: int = fld(3, "times a command goes out again after an ACK timeout", ge=0, le=20)
    offboard_stream_min_s: float = fld(1.0, "setpoints must have streamed this long before offboard/arm (PX4: more "
                                            "than a second)", unit="s", ge=0)
    stream_timeout_s: float = fld(0.5, "a setpoint gap longer than this ends the stream (PX4 needs > 2 Hz)", unit="s",
                                  gt=0)
    kill_resend_s: float = fld(0.05, "interval between force-disarm commands until one is acknowledged", unit="s",
                               gt=0, le=1.0, why="a kill must not wait long for its next try")

    def check(self) -> list[str]:
        errs = []
        if sorted(self.motor_order) != [0, 1, 2, 3]:
            errs.append(f"motor_order: must name each rotor 0..3 once, got {list(self.motor_order)}")
        if not (self.connection.startswith(("udpout:", "udpin:", "tcp:", "tcpin:")) or self.connection.startswith("/")
                or self.connection.upper().startswith("COM")):
            errs.append(f"connection: {self.connection!r} is no udpout:/udpin:/tcp:/tcpin: address or serial device")
        return errs

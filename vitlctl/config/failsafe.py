"""The ``failsafe`` group: the flight computer's failsafe (``vitlctl.nodes.failsafe``)."""

from __future__ import annotations

from dataclasses import dataclass

from vitlctl.config.fields import fld

BACKUPS = ("none", "mocap")


@dataclass
class FailsafeConfig:
    """The flight computer's failsafe (``vitlctl.nodes.failsafe``): what makes it land, and how.

    Vision (no fresh fix, too few instances, an estimate too uncertain): with a
    backup source (``backup: mocap``, the lab's motion capture) the filter switches
    to it and the vehicle lands at the mission's landing spot; with none (at sea)
    it stops and lands where it is on dead reckoning.  Geofence: it stops, flies
    back inside the box and lands there.  IMU: it stops and lands where it is.
    The log (the recorder cannot write it: a full disk): it stops and lands where
    it is, still on vision.
    """

    _target_: str = "vitlctl.nodes.failsafe.FailsafeNode"
    vision_timeout_s: float = fld(2.0, "land when the freshest accepted fix was captured longer ago than this while "
                                       "flying (0: never)", unit="s", ge=0)
    max_position_sigma_m: float = fld(1.0, "land when the estimate's position sigma (largest axis) exceeds this "
                                           "(0: never)", unit="m", ge=0)
    min_instances: int = fld(1, "land when fewer estimator instances than this have delivered a fix within "
                                "instance_timeout_s (1: only the vision timeout watches vision)", ge=1)
    instance_timeout_s: float = fld(1.5, "an estimator instance that delivered no fix for this long counts as lost",
                                    unit="s", gt=0)
    backup: str = fld("none", "the pose source the filter switches to when vision is lost: none (land where it is "
                              "on dead reckoning) or mocap (the lab's motion capture: land at the landing spot)",
                      choices=BACKUPS)
    backup_rate_hz: float = fld(20.0, "rate at which the backup's poses are fused", unit="Hz", gt=0)
    backup_position_sigma_m: float = fld(0.005, "position sigma given to a backup pose", unit="m", gt=0)
    backup_attitude_sigma_deg: float = fld(0.5, "attitude sigma given to a backup pose", unit="deg", gt=0)
    geofence: bool = fld(True, "check the flight volume (a box in the ship frame) against the estimate and, where "
                               "the flight computer gets it, motion capture")
    geofence_min_m: list[float] = fld([-9.5, -4.0, -0.5], "the flight volume's low corner in the ship frame "
                                                           "(CoM position; default: the lab hall over the flight deck)", unit="m", length=3)
    geofence_max_m: list[float] = fld([3.5, 4.0, 3.5], "the flight volume's high corner in the ship frame (x 3.5: 2.5 m short of the superstructure)",
                                      unit="m", length=3)
    geofence_margin_m: float = fld(0.5, "a breach flies back this far inside the box before landing; a mission must "
                                        "stay this far inside", unit="m", ge=0)
    return_speed_mps: float = fld(0.5, "peak speed of a failsafe's flight to where it lands (backup, geofence)",
                                  unit="m/s", gt=0)
    imu_gap_periods: int = fld(4, "an IMU gap longer than this many sample periods is counted", ge=1)
    imu_timeout_s: float = fld(0.25, "land when no valid IMU sample came for this long (0: never)", unit="s", ge=0)
    imu_max_accel_mps2: float = fld(160.0, "an accelerometer reading above this (16 g) is out of range", unit="m/s^2",
                                    gt=0)
    imu_max_rate_dps: float = fld(2000.0, "a gyro reading above this is out of range", unit="deg/s", gt=0)
    imu_max_bad_per_s: int = fld(20, "land when more than this many IMU samples in one second were not finite or "
                                     "out of range (0: never)", ge=0)
    land_on_log_failure: bool = fld(True, "land when the recorder cannot write the log (a full disk): a flight "
                                          "goes on only while it is recorded")
    hover_s: float = fld(1.0, "hover before a failsafe landing descends", unit="s", ge=0)

    def check(self) -> list[str]:
        lo, hi = self.geofence_min_m, self.geofence_max_m
        bad = [i for i in range(3) if not hi[i] - lo[i] > 2 * self.geofence_margin_m]
        if self.geofence and bad:
            axis = "xyz"[bad[0]]
            return [f"geofence_max_m: {axis} {hi[bad[0]]:g} is not above geofence_min_m's "
                    f"{lo[bad[0]]:g} by more than twice geofence_margin_m ({self.geofence_margin_m:g} m)"]
        return []


SCHEMAS: dict[str, type] = {"default": FailsafeConfig}


def register(cs) -> None:
    """Store this group's schemas in Hydra's ConfigStore under ``schema/failsafe/<option>``."""
    for name, node in SCHEMAS.items():
        cs.store(group="schema/failsafe", name=name, node=node)

"""Missions (``+mission=...``): legs flown at mission altitude; the root's ``mission`` node."""

from __future__ import annotations

from dataclasses import dataclass, field

from vitlctl.config.fields import fld


@dataclass
class LegConfig:
    """One straight leg of a mission at mission altitude."""

    length_m: float = fld(7.5, "leg length", unit="m", ge=0)
    heading_deg: float = fld(180.0, "leg direction in the ship frame (0 = toward the bow, 90 = to port)", unit="deg")
    speed_mps: float = fld(0.5, "peak speed along the leg", unit="m/s", gt=0)
    hover_s: float = fld(3.0, "hover at the end of the leg", unit="s", ge=0)


@dataclass
class MissionConfig:
    """A mission: idle, take off, fly legs, land.  Missions are configs (conf/mission/)."""

    name: str = fld("hover", "mission name (names the run folder)")
    start_xy_m: list[float] = fld([0.0, 0.0], "take-off point on the deck in the ship frame", unit="m", length=2)
    altitude_m: float = fld(1.0, "cruise height of the CoM above the deck", unit="m", gt=0)
    yaw_deg: float = fld(0.0, "constant heading in the ship frame (0 = facing the bow)", unit="deg")
    leg_length_m: float = fld(0.0, "leg length the mission's legs refer to", unit="m", ge=0)
    speed_mps: float = fld(0.5, "peak leg speed the mission's legs refer to", unit="m/s", gt=0)
    climb_speed_mps: float = fld(0.3, "peak vertical speed of take-off and landing", unit="m/s", gt=0)
    accel_limit_mps2: float = fld(1.0, "peak acceleration of any move", unit="m/s^2", gt=0)
    idle_s: float = fld(3.0, "time on the deck before take-off (the estimator converges on its first fixes)", unit="s", ge=0)
    hover_s: float = fld(3.0, "hover after take-off (and after each leg unless the leg says otherwise)", unit="s", ge=0)
    arm_after_fix_s: float = fld(1.0, "with an estimator that fuses vision fixes, take off no earlier than this long "
                                      "after the filter accepted its first fix, and only while its latest accepted "
                                      "fix is no older than this: the mission waits on the deck past idle_s until "
                                      "then (no take-off on an estimate that does not see the ship)",
                                 unit="s", ge=0)
    settle_s: float = fld(1.0, "time on the deck after landing before the run ends", unit="s", ge=0)
    land_push_m: float = fld(0.05, "the landing aims this far below the deck, so touchdown comes before disarming",
                             unit="m", ge=0)
    legs: list[LegConfig] = field(default_factory=list)

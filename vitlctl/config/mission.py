"""Missions (``+mission=...``): legs flown at mission altitude; the root's ``mission`` node."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from vitlctl.config.fields import fld

# The longest flight vitlctl flies.  A simulated flight keeps its evaluation series (truth, estimate, desired,
# command at 200 Hz) in memory, ~1.4 MB per simulated second (measured: 311 MB peak at 20 s of hover, 564 MB at
# 200 s), ~5 GB an hour, and the mission node samples the whole trajectory on its tick grid when it starts.  4 h
# (~20 GB) holds a battery flight (10-20 min) and the paper's two-hour soak with room; a typo such as hover_s=1e8
# (149 GiB for the grid alone) stops at start.
MAX_FLIGHT_S = 4 * 3600
FLIGHT_WHY = "MAX_FLIGHT_S, 4 h: a simulated flight keeps ~5 GB an hour"


@dataclass
class LegConfig:
    """One straight leg of a mission at mission altitude."""

    length_m: float = fld(7.5, "leg length", unit="m", ge=0)
    heading_deg: float = fld(180.0, "leg direction in the ship frame (0 = toward the bow, 90 = to port)", unit="deg")
    speed_mps: float = fld(0.5, "peak speed along the leg", unit="m/s", gt=0)
    hover_s: float = fld(3.0, "hover at the end of the leg", unit="s", ge=0, le=MAX_FLIGHT_S, why=FLIGHT_WHY)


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
    idle_s: float = fld(3.0, "time on the deck before take-off (the estimator converges on its first fixes)", unit="s",
                        ge=0, le=MAX_FLIGHT_S, why=FLIGHT_WHY)
    hover_s: float = fld(3.0, "hover after take-off (and after each leg unless the leg says otherwise)", unit="s", ge=0,
                         le=MAX_FLIGHT_S, why=FLIGHT_WHY)
    arm_after_fix_s: float = fld(1.0, "with an estimator that fuses vision fixes, take off no earlier than this long "
                                      "after the filter accepted its first fix, and only while its latest accepted "
                                      "fix is no older than this: the mission waits on the deck past idle_s until "
                                      "then (no take-off on an estimate that does not see the ship)",
                                 unit="s", ge=0, le=MAX_FLIGHT_S, why=FLIGHT_WHY)
    settle_s: float = fld(1.0, "time on the deck after landing before the run ends", unit="s", ge=0, le=MAX_FLIGHT_S,
                          why=FLIGHT_WHY)
    land_push_m: float = fld(0.05, "the landing aims this far below the deck, so touchdown comes before disarming",
                             unit="m", ge=0)
    legs: list[LegConfig] = field(default_factory=list)

    def least_duration_s(self, gear_height_m: float) -> list[tuple[float, str, str]]:
        """A lower bound of the mission's length, by part: ``[(seconds, key, the part in words)]``.

        No planner can fly a rest-to-rest move of ``d`` metres at peak speed
        ``v`` and peak acceleration ``a`` faster than ``max(d / v, 2 sqrt(d / a))``
        (the trajectory planner's smootherstep takes 2.46 d / v and 2.40 sqrt(d / a));
        the hovers and waits add as they are.  Computed from the config alone,
        so an absurd mission is refused before anything is sampled.
        """

        def move(what: str, d: float, v: float, speed_key: str) -> tuple[float, str, str]:
            d = max(float(d), 0.0)
            t_v, t_a = d / v, 2.0 * math.sqrt(d / self.accel_limit_mps2)
            if t_v >= t_a:
                return t_v, speed_key, f"{what}, {d:g} m at {v:g} m/s"
            return t_a, "accel_limit_mps2", f"{what}, {d:g} m at {self.accel_limit_mps2:g} m/s^2"

        climb = move("take-off and landing", max(self.altitude_m - gear_height_m, 0.0), self.climb_speed_mps,
                     "climb_speed_mps")
        parts = [(self.idle_s, "idle_s", "the idle on the deck"), (self.hover_s, "hover_s", "the hover after take-off"),
                 (2 * climb[0], climb[1], climb[2] + " each"), (self.settle_s, "settle_s", "the settle after landing")]
        for k, leg in enumerate(self.legs):
            parts.append(move(f"leg {k + 1}", abs(leg.length_m), leg.speed_mps, f"legs[{k}]"))
            parts.append((leg.hover_s, f"legs[{k}].hover_s", f"the hover after leg {k + 1}"))
        return parts

    def length_errors(self, gear_height_m: float) -> list[str]:
        """The mission taking more than ``MAX_FLIGHT_S`` by ``least_duration_s`` (one line naming its largest part)."""
        parts = self.least_duration_s(gear_height_m)
        total = sum(p[0] for p in parts)
        if total <= MAX_FLIGHT_S:
            return []
        t, key, words = max(parts, key=lambda p: p[0])  # the first of equals: mission.hover_s before the legs' copies
        return [f"{key}: the mission takes at least {total:.6g} s ({words}: {t:.6g} s), more than the "
                f"{MAX_FLIGHT_S} s a flight may last ({FLIGHT_WHY})"]

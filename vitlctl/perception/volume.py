"""The flight volume the pose estimator is trained for and evaluated over, in the ship frame.  Pure.

Where a vehicle approaching the ship may be, described about the landing spot
(the origin of S) as a landing pilot would: a range from the spot, an elevation
above the deck and an azimuth about the stern axis (0 deg: straight astern,
``-x``; positive toward +y, port), the vehicle facing the spot to within its
attitude limits, in lighting from ``exposure_ev[0]`` to ``exposure_ev[1]``.  A
frame is *in the volume* when its pose is, and at least ``min_in_frame`` of the
ship's keypoints project into the image (a frame that shows less of the ship is
one the estimator must answer with "no fix" or a covariance that says so).

``FLIGHT_VOLUME`` is the one the shipped checkpoint is meant to cover (the
issue's: 2-25 m, 3-45 deg, +-60 deg, +-15 deg attitude, -1.5 .. +1 EV, 30 % in
frame).  ``sample`` draws a pose uniformly in range, elevation, azimuth, the
three attitude offsets and the exposure; ``coordinates`` gives them back for a
pose (so the evaluation bins any frame, and the estimator checks a fix).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from vitlctl.frames import Pose


@dataclass(frozen=True)
class FlightVolume:
    """Body poses ``T_SB`` about the landing spot, and the lighting, that frames are drawn from."""

    range_m: tuple[float, float] = (2.0, 25.0)
    elevation_deg: tuple[float, float] = (3.0, 45.0)
    azimuth_deg: tuple[float, float] = (-60.0, 60.0)
    attitude_deg: float = 15.0  # roll, pitch, and yaw off facing the landing spot, each within +-this
    exposure_ev: tuple[float, float] = (-1.5, 1.0)
    min_in_frame: float = 0.3  # share of the ship's keypoints that must project into the image
    wild_fraction: float = 0.03  # training only: frames with the yaw anywhere (little or none of the ship)
    kind: str = "volume"

    def sample(self, rng: np.random.Generator) -> tuple[Pose, float]:
        """One ``(T_SB, exposure_ev)`` drawn uniformly over the volume's coordinates."""
        r = rng.uniform(*self.range_m)
        el = math.radians(rng.uniform(*self.elevation_deg))
        az = math.radians(rng.uniform(*self.azimuth_deg))
        a = self.attitude_deg
        roll, pitch, dyaw = rng.uniform(-a, a), rng.uniform(-a, a), rng.uniform(-a, a)
        ev = rng.uniform(*self.exposure_ev)
        p = r * np.array([-math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        yaw = math.degrees(math.atan2(-p[1], -p[0])) + dyaw  # facing the spot, then off it
        if rng.random() < self.wild_fraction:
            yaw = rng.uniform(-180.0, 180.0)
        return Pose.from_xyz_rpy_deg(p, [roll, pitch, yaw]), float(ev)

    @staticmethod
    def coordinates(T_SB: Pose) -> dict[str, float]:
        """Range [m], elevation, azimuth, yaw off facing the spot, roll and pitch [deg] of a body pose."""
        from vitlctl.core import so3

        p = np.asarray(T_SB.p, dtype=float)
        r = float(np.linalg.norm(p))
        el = math.degrees(math.asin(max(-1.0, min(1.0, p[2] / r)))) if r > 0 else 0.0
        az = math.degrees(math.atan2(p[1], -p[0]))
        roll, pitch, yaw = np.degrees(so3.to_rpy(np.ascontiguousarray(T_SB.R, dtype=float)))
        facing = math.degrees(math.atan2(-p[1], -p[0]))
        dyaw = (yaw - facing + 180.0) % 360.0 - 180.0
        return {"range_m": r, "elevation_deg": el, "azimuth_deg": az, "yaw_off_deg": float(dyaw),
                "roll_deg": float(roll), "pitch_deg": float(pitch)}

    def contains(self, T_SB: Pose, margin_m: float = 0.0, margin_deg: float = 0.0) -> bool:
        """Whether a body pose lies in the volume (the wild frames aside), widened by the margins."""
        c = self.coordinates(T_SB)
        (r0, r1), (e0, e1), (a0, a1) = self.range_m, self.elevation_deg, self.azimuth_deg
        att = self.attitude_deg + margin_deg
        # the elevation margin at the deck: a vehicle resting on it, seen from 2 m, is ~0 deg up
        e_margin = margin_deg + math.degrees(math.atan2(margin_m, max(c["range_m"], 1e-6)))
        return (r0 - margin_m <= c["range_m"] <= r1 + margin_m and e0 - e_margin <= c["elevation_deg"] <= e1 + e_margin
                and a0 - margin_deg <= c["azimuth_deg"] <= a1 + margin_deg
                and max(abs(c["roll_deg"]), abs(c["pitch_deg"]), abs(c["yaw_off_deg"])) <= att)

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


FLIGHT_VOLUME = FlightVolume()
"""The flight volume the shipped checkpoint is meant to cover (module docstring)."""


def in_frame_fraction(uv: np.ndarray, depth_m: np.ndarray, width_px: int = 640, height_px: int = 480) -> float:
    """Share of the ship's keypoints (``uv`` (..., 2) pixels, ``depth_m`` camera z) that project into the image,
    hidden or not."""
    u, v = uv[..., 0], uv[..., 1]
    inside = (depth_m > 0) & (u >= -0.5) & (u < width_px - 0.5) & (v >= -0.5) & (v < height_px - 0.5)
    return float(np.mean(inside))

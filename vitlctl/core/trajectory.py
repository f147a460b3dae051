"""Mission trajectories: rest-to-rest segments that are smooth through snap.  Pure.

Each move between two points follows the degree-9 "smootherstep"
``s(u) = 126u^5 - 420u^6 + 540u^7 - 315u^8 + 70u^9``: position, velocity,
acceleration, jerk and snap are continuous everywhere (the first four
derivatives vanish at both ends), so the geometric controller's
feed-forward, which uses jerk and snap, never sees a step.  Holds (idle, hover)
are constant segments.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Peak |s^(k)(u)| of the smootherstep, for sizing durations from limits.
_PEAK_VEL = 630.0 / 256.0  # s'(1/2) = 2.4609
_UGRID = np.linspace(0.0, 1.0, 2001)


def _smootherstep(u: np.ndarray):
    """s(u) and its derivatives d^k s / du^k for k = 1..4."""
    u = np.clip(u, 0.0, 1.0)
    u2 = u * u
    u3 = u2 * u
    u4 = u3 * u
    u5 = u4 * u
    s0 = u5 * (126.0 - 420.0 * u + 540.0 * u2 - 315.0 * u3 + 70.0 * u4)
    s1 = u4 * (630.0 - 2520.0 * u + 3780.0 * u2 - 2520.0 * u3 + 630.0 * u4)
    s2 = u3 * (2520.0 - 12600.0 * u + 22680.0 * u2 - 17640.0 * u3 + 5040.0 * u4)
    s3 = u2 * (7560.0 - 50400.0 * u + 113400.0 * u2 - 105840.0 * u3 + 35280.0 * u4)
    s4 = u * (15120.0 - 151200.0 * u + 453600.0 * u2 - 529200.0 * u3 + 211680.0 * u4)
    return s0, s1, s2, s3, s4


_PEAK_ACC = float(np.max(np.abs(_smootherstep(_UGRID)[2])))


@dataclass(frozen=True)
class Segment:
    """A rest-to-rest move from ``start`` to ``end`` over ``[t0, t0 + duration_s]``."""

    phase: str
    t0: float
    duration_s: float
    start: tuple[float, float, float]
    end: tuple[float, float, float]

    @property
    def t1(self) -> float:
        return self.t0 + self.duration_s


@dataclass(frozen=True)
class TrajectorySample:
    """Desired flat outputs at times ``t`` (arrays with a leading time axis)."""

    t: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    jerk: np.ndarray
    snap: np.ndarray
    phase_index: np.ndarray


@dataclass(frozen=True)
class Trajectory:
    """A piecewise trajectory of segments with a constant heading ``yaw_rad``."""

    segments: tuple[Segment, ...]
    yaw_rad: float = 0.0

    @property
    def duration_s(self) -> float:
        return self.segments[-1].t1 if self.segments else 0.0

    def phase_names(self) -> tuple[str, ...]:
        return tuple(s.phase for s in self.segments) + ("done",)

    def segment_index(self, t: np.ndarray) -> np.ndarray:
        """Index of the segment active at each time (len(segments) once finished)."""
        ends = np.array([s.t1 for s in self.segments])
        return np.searchsorted(ends, np.asarray(t, dtype=float), side="right")

    def sample(self, t) -> TrajectorySample:
        """Evaluate position and its four derivatives at the times ``t`` [s]."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        n = t.shape[0]
        idx = self.segment_index(t)
        pos = np.zeros((n, 3))
        vel = np.zeros((n, 3))
        acc = np.zeros((n, 3))
        jerk = np.zeros((n, 3))
        snap = np.zeros((n, 3))
        last = self.segments[-1]
        done = idx >= len(self.segments)
        pos[done] = last.end
        for k, seg in enumerate(self.segments):
            sel = idx == k
            if not np.any(sel):
                continue
            p0 = np.asarray(seg.start)
            d = np.asarray(seg.end) - p0
            if seg.duration_s <= 0.0 or not np.any(d):
                pos[sel] = p0
                continue
            u = (t[sel] - seg.t0) / seg.duration_s
            s0, s1, s2, s3, s4 = _smootherstep(u)
            T = seg.duration_s
            pos[sel] = p0 + s0[:, None] * d
            vel[sel] = (s1 / T)[:, None] * d
            acc[sel] = (s2 / T**2)[:, None] * d
            jerk[sel] = (s3 / T**3)[:, None] * d
            snap[sel] = (s4 / T**4)[:, None] * d
        return TrajectorySample(t, pos, vel, acc, jerk, snap, idx)

    def peak_speed_mps(self) -> float:
        return max((float(np.linalg.norm(np.subtract(s.end, s.start))) * _PEAK_VEL / s.duration_s
                    for s in self.segments if s.duration_s > 0), default=0.0)

    def peak_accel_mps2(self) -> float:
        return max((float(np.linalg.norm(np.subtract(s.end, s.start))) * _PEAK_ACC / s.duration_s**2
                    for s in self.segments if s.duration_s > 0), default=0.0)


def land_after(traj: Trajectory, t: float, climb_speed_mps: float, accel_limit_mps2: float, ground_z_m: float,
               hover_s: float = 1.0, land_push_m: float = 0.0) -> Trajectory:
    """The trajectory up to the end of the segment active at ``t``, then a hover and a landing there.

    What a "land now" request flies: the current move finishes (so the
    desired path stays smooth through snap), the rest of the mission is dropped.
    A hover (or the idle wait) moves nothing, so it ends at ``t`` instead of
    running out: a Land during a long hover lands now.
    """
    idx = int(traj.segment_index(np.array([t]))[0])
    if idx >= len(traj.segments) or traj.segments[idx].phase in ("land",):
        return traj
    keep = list(traj.segments[: idx + 1])
    seg = keep[-1]
    if seg.start == seg.end and t < seg.t1:  # at rest: every derivative is zero, so cutting it here stays smooth
        keep[-1] = Segment(seg.phase, seg.t0, max(0.0, t - seg.t0), seg.start, seg.end)
    here = keep[-1].end
    t1 = keep[-1].t1
    if hover_s > 0:
        keep.append(Segment("hover", t1, float(hover_s), here, here))
        t1 += hover_s
    down = (here[0], here[1], ground_z_m - land_push_m)
    keep.append(Segment("land", t1, move_duration(here[2] - down[2], climb_speed_mps, accel_limit_mps2), here, down))
    return Trajectory(tuple(keep), traj.yaw_rad)


def move_duration(distance_m: float, peak_speed_mps: float, peak_accel_mps2: float) -> float:
    """Shortest smootherstep duration [s] that respects both limits."""
    if distance_m <= 0.0:
        return 0.0
    t_v = _PEAK_VEL * distance_m / peak_speed_mps
    t_a = np.sqrt(_PEAK_ACC * distance_m / peak_accel_mps2)
    return float(max(t_v, t_a))


@dataclass(frozen=True)
class Leg:
    """A straight move at mission altitude: ``length_m`` along ``heading_deg`` in S."""

    length_m: float
    heading_deg: float
    speed_mps: float
    hover_s: float


def plan_mission(
    start_xy_m,
    ground_z_m: float,
    altitude_m: float,
    legs: list[Leg],
    climb_speed_mps: float,
    accel_limit_mps2: float,
    idle_s: float,
    hover_s: float,
    yaw_deg: float,
    land_push_m: float = 0.0,
) -> Trajectory:
    """Idle on the deck, take off to ``altitude_m``, fly ``legs``, land where the last leg ends.

    ``ground_z_m`` is the CoM height when resting on the deck; ``altitude_m`` is
    the CoM height of the cruise, both in S.  The landing aims ``land_push_m``
    below the deck so the gear touches down while the controller still flies
    (an estimate a few centimetres high would otherwise disarm in the air).
    """
    x0, y0 = float(start_xy_m[0]), float(start_xy_m[1])
    segs: list[Segment] = []
    t = 0.0

    def add(phase: str, start, end, duration: float):
        nonlocal t
        segs.append(Segment(phase, t, float(duration), tuple(map(float, start)), tuple(map(float, end))))
        t += float(duration)

    here = (x0, y0, ground_z_m)
    if idle_s > 0:
        add("idle", here, here, idle_s)
    top = (x0, y0, altitude_m)
    add("takeoff", here, top, move_duration(altitude_m - ground_z_m, climb_speed_mps, accel_limit_mps2))
    here = top
    if hover_s > 0:
        add("hover", here, here, hover_s)
    for k, leg in enumerate(legs):
        h = np.deg2rad(leg.heading_deg)
        nxt = (here[0] + leg.length_m * np.cos(h), here[1] + leg.length_m * np.sin(h), altitude_m)
        add(f"leg{k + 1}", here, nxt, move_duration(abs(leg.length_m), leg.speed_mps, accel_limit_mps2))
        here = nxt
        if leg.hover_s > 0:
            add("hover", here, here, leg.hover_s)
    down = (here[0], here[1], ground_z_m - land_push_m)
    add("land", here, down, move_duration(altitude_m - down[2], climb_speed_mps, accel_limit_mps2))
    return Trajectory(tuple(segs), float(np.deg2rad(yaw_deg)))

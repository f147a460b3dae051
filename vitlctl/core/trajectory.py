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
    """A move from ``start`` to ``end`` over ``[t0, t0 + duration_s]``.

    Rest-to-rest along the smootherstep unless ``poly`` is given: then the
    position is ``sum_k poly[k] u^k`` (10 coefficient rows of 3, u in [0, 1]),
    which can leave or reach any state (a stop from mid-move).
    """

    phase: str
    t0: float
    duration_s: float
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    poly: tuple[tuple[float, float, float], ...] | None = None

    @property
    def t1(self) -> float:
        return self.t0 + self.duration_s


_POW = np.arange(10)
_FALLING = np.array([[np.prod(np.arange(k - n + 1, k + 1)) if k >= n else 0.0 for k in range(10)] for n in range(5)])
"""``_FALLING[n, k] = k! / (k - n)!``: the n-th derivative of u^k is ``_FALLING[n, k] u^(k - n)``."""


def _poly_derivatives(coef: np.ndarray, u: np.ndarray, T: float):
    """Position and its first four time derivatives of ``sum_k coef[k] u^k`` with ``u = (t - t0) / T``."""
    out = []
    for n in range(5):
        powers = np.where(_POW >= n, u[:, None] ** np.maximum(_POW - n, 0), 0.0)  # (m, 10)
        out.append((powers * _FALLING[n]) @ coef / T**n)
    return out


def _smootherstep_poly(start, end, ratio: float) -> np.ndarray:
    """The smootherstep move ``start -> end`` over its first ``ratio`` of time, as coefficients in its own u."""
    d = np.subtract(end, start)
    c = np.zeros((10, 3))
    c[0] = start
    for k, a in zip(range(5, 10), (126.0, -420.0, 540.0, -315.0, 70.0)):
        c[k] = a * ratio**k * d
    return c


def stop_poly(p0, v0, a0, j0, s0, p1, T: float) -> np.ndarray:
    """Degree-9 coefficients from the state ``(p0, v0, a0, j0, s0)`` to rest at ``p1`` in ``T`` seconds."""
    A = np.zeros((10, 10))
    b = np.zeros((10, 3))
    for n, val in enumerate((p0, v0, a0, j0, s0)):  # at u = 0: d^n p / du^n = n! c_n = T^n x^(n)
        A[n, n] = _FALLING[n, n]
        b[n] = np.asarray(val, dtype=float) * T**n
    for n in range(5):  # at u = 1: position p1, derivatives zero
        A[5 + n] = _FALLING[n]
    b[5] = p1
    return np.linalg.solve(A, b)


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
            if seg.poly is not None:
                u = np.clip((t[sel] - seg.t0) / seg.duration_s, 0.0, 1.0)
                pos[sel], vel[sel], acc[sel], jerk[sel], snap[sel] = _poly_derivatives(
                    np.asarray(seg.poly), u, seg.duration_s)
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

    def _poly_peak(self, which: int) -> float:
        peaks = [0.0]
        for s in self.segments:
            if s.poly is not None and s.duration_s > 0:
                d = _poly_derivatives(np.asarray(s.poly), _UGRID[::10], s.duration_s)[which]
                peaks.append(float(np.max(np.linalg.norm(d, axis=1))))
        return max(peaks)

    def peak_speed_mps(self) -> float:
        return max(max((float(np.linalg.norm(np.subtract(s.end, s.start))) * _PEAK_VEL / s.duration_s
                        for s in self.segments if s.duration_s > 0 and s.poly is None), default=0.0),
                   self._poly_peak(1))

    def peak_accel_mps2(self) -> float:
        return max(max((float(np.linalg.norm(np.subtract(s.end, s.start))) * _PEAK_ACC / s.duration_s**2
                        for s in self.segments if s.duration_s > 0 and s.poly is None), default=0.0),
                   self._poly_peak(2))


def _hover_and_land(traj: Trajectory, keep: list, here, t1: float, hover_s: float, ground_z_m: float,
                    land_push_m: float, climb_speed_mps: float, accel_limit_mps2: float) -> Trajectory:
    """``keep`` then a hover at ``here`` from ``t1`` and a landing straight down."""
    if hover_s > 0:
        keep.append(Segment("hover", t1, float(hover_s), here, here))
        t1 += hover_s
    down = (here[0], here[1], ground_z_m - land_push_m)
    keep.append(Segment("land", t1, move_duration(here[2] - down[2], climb_speed_mps, accel_limit_mps2), here, down))
    return Trajectory(tuple(keep), traj.yaw_rad)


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
    return _hover_and_land(traj, keep, here, t1, hover_s, ground_z_m, land_push_m, climb_speed_mps, accel_limit_mps2)


def stop_and_land(traj: Trajectory, t: float, climb_speed_mps: float, accel_limit_mps2: float, ground_z_m: float,
                  hover_s: float = 1.0, land_push_m: float = 0.0, phase: str = "stop", then_to=None,
                  speed_mps: float = 0.5) -> Trajectory:
    """The trajectory up to ``t``, then a smooth stop as soon as the limits allow, a hover and a landing there.

    What a failsafe flies: unlike ``land_after`` it does not finish the
    current move (a leg may have many metres to go).  The stop is a degree-9
    polynomial from the state at ``t`` (position through snap, so the
    controller's feed-forward sees no step) to rest, over the shortest
    duration (at least 1 s, in 0.1 s steps) whose peak acceleration stays within
    ``accel_limit_mps2``; it comes to rest half-way along what the velocity at
    ``t`` would cover in that time.  With ``then_to`` (x, y in S) it then flies at
    the height where it stopped to above that point (a ``return`` move, rest to
    rest within ``speed_mps`` and the acceleration limit) and lands there.  A
    landing already under way is kept.
    """
    idx = int(traj.segment_index(np.array([t]))[0])
    if idx >= len(traj.segments) or traj.segments[idx].phase == "land":
        return traj
    seg = traj.segments[idx]
    keep = list(traj.segments[:idx])
    if t > seg.t0:  # the part of the current move already flown, re-timed to end at t
        if seg.poly is not None:
            ratio = (t - seg.t0) / seg.duration_s
            coef = np.asarray(seg.poly) * (ratio ** np.arange(10))[:, None]
        elif seg.start != seg.end and seg.duration_s > 0:
            coef = _smootherstep_poly(seg.start, seg.end, (t - seg.t0) / seg.duration_s)
        else:
            coef = None
        keep.append(Segment(seg.phase, seg.t0, t - seg.t0, seg.start, seg.end,
                            None if coef is None else tuple(map(tuple, coef))))
    now = traj.sample([t])
    p0, v0, a0, j0, s0 = (x[0] for x in (now.pos, now.vel, now.acc, now.jerk, now.snap))
    here = tuple(map(float, p0))
    t1 = t
    if np.linalg.norm(v0) > 1e-9 or np.linalg.norm(a0) > 1e-9:
        for T in np.arange(1.0, 30.01, 0.1):
            p1 = p0 + 0.5 * v0 * T
            coef = stop_poly(p0, v0, a0, j0, s0, p1, float(T))
            acc = _poly_derivatives(coef, _UGRID[::10], float(T))[2]
            if np.max(np.linalg.norm(acc, axis=1)) <= accel_limit_mps2:
                break
        here = tuple(map(float, p1))
        keep.append(Segment(phase, t, float(T), tuple(map(float, p0)), here, tuple(map(tuple, coef))))
        t1 = t + float(T)
    if then_to is not None:
        goal = (float(then_to[0]), float(then_to[1]), here[2])
        dist = float(np.linalg.norm(np.subtract(goal, here)))
        if dist > 1e-3:
            T = move_duration(dist, speed_mps, accel_limit_mps2)
            keep.append(Segment("return", t1, T, here, goal))
            here, t1 = goal, t1 + T
    return _hover_and_land(traj, keep, here, t1, hover_s, ground_z_m, land_push_m, climb_speed_mps, accel_limit_mps2)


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

"""Mission planning for the GUI: plan -> preview polyline, plan checks, mission overlay text.  Pure.

The preview is the trajectory the mission node will fly (``vitlctl.nodes.mission.plan``),
sampled for drawing.  ``check_plan`` refuses a plan that leaves the configured flight
volume or asks more of the vehicle than its limits allow, with one line per problem.
``mission_overlay`` writes a planned mission as a ``# @package _global_`` overlay, the
form of ``conf/mission/*.yaml``, so ``vitlctl fly +mission=<name>`` flies it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
import yaml

from vitlctl.config.mission import MissionConfig
from vitlctl.config.vehicle import VehicleConfig
from vitlctl.core.trajectory import Trajectory
from vitlctl.frames import G
from vitlctl.config.failsafe import FailsafeConfig
from vitlctl.config.viewer import ViewerConfig
from vitlctl.nodes.mission import plan

# The mission parameters the GUI edits: (key under mission., label, unit, lowest value).
PARAMS: tuple[tuple[str, str, str, float], ...] = (
    ("altitude_m", "altitude", "m", 0.0),
    ("leg_length_m", "leg length", "m", 0.0),
    ("speed_mps", "leg speed", "m/s", 0.01),
    ("hover_s", "hover time", "s", 0.0),
    ("idle_s", "idle before take-off", "s", 0.0),
)

SAVED_MARK = "# saved by vitlctl gui"
MOVE_ARROW = " \u2192 "  # between the plan's moves: one character, which a narrow panel never splits (as it does "->")
_NAME = re.compile(r"^[a-z][a-z0-9_]{0,63}$")


@dataclass(frozen=True)
class PlanLimits:
    """What a plan may do: stay in the flight volume (S), within speed, acceleration and thrust limits."""

    volume_min_m: tuple[float, float, float]
    volume_max_m: tuple[float, float, float]
    max_speed_mps: float
    max_climb_speed_mps: float
    max_accel_mps2: float
    max_thrust_fraction: float

    @staticmethod
    def from_config(cfg: ViewerConfig, failsafe: FailsafeConfig) -> "PlanLimits":
        """The viewer's limits on speed, acceleration and thrust; the flight volume is the failsafe's geofence
        less its margin (the one volume: what the GUI lets a plan use is what the flight refuses to leave)."""
        m = float(failsafe.geofence_margin_m)
        return PlanLimits(
            tuple(float(v) + m for v in failsafe.geofence_min_m),
            tuple(float(v) - m for v in failsafe.geofence_max_m),
            float(cfg.max_speed_mps),
            float(cfg.max_climb_speed_mps),
            float(cfg.max_accel_mps2),
            float(cfg.max_thrust_fraction),
        )


@dataclass(frozen=True)
class Preview:
    """The planned trajectory sampled every ``dt`` (and at its end), for drawing and checking."""

    trajectory: Trajectory
    t: np.ndarray  # (N,) [s]
    pos: np.ndarray  # (N, 3) CoM in S [m]
    phase_index: np.ndarray  # (N,) into trajectory.phase_names()

    @property
    def duration_s(self) -> float:
        return self.trajectory.duration_s

    @property
    def path_length_m(self) -> float:
        return float(np.linalg.norm(np.diff(self.pos, axis=0), axis=1).sum())

    def segments(self) -> np.ndarray:
        """(N-1, 2, 3) line segments of the polyline (viser's ``add_line_segments`` layout)."""
        return np.stack([self.pos[:-1], self.pos[1:]], axis=1)

    def waypoints(self) -> np.ndarray:
        """(M, 3) where each move of the plan ends (take-off top, leg ends, touchdown)."""
        return np.array([s.end for s in self.trajectory.segments if s.start != s.end])


def preview(mission: MissionConfig, gear_height_m: float, dt_s: float = 0.05) -> Preview:
    """The trajectory ``mission`` describes, sampled every ``dt_s`` and at its end."""
    traj = plan(mission, gear_height_m)
    n = int(np.floor(traj.duration_s / dt_s)) + 1
    t = np.arange(n) * dt_s
    if t[-1] < traj.duration_s:
        t = np.append(t, traj.duration_s)
    s = traj.sample(t)
    return Preview(traj, t, s.pos, s.phase_index)


def max_thrust_n(vehicle: VehicleConfig) -> float:
    """Thrust of all four rotors at full speed [N]."""
    return 4.0 * vehicle.thrust_coeff * vehicle.rotor_speed_max_rad_s**2


def check_plan(p: Preview, limits: PlanLimits, vehicle: VehicleConfig, altitude_m: float) -> list[str]:
    """Why the plan is refused, one line per problem (empty: it may fly).

    Moves are straight and rest-to-rest (smootherstep), so a move stays in a box
    when its ends do, its speed peaks at mid-move and its acceleration is
    checked on 201 points of the move.
    """
    errs: list[str] = []
    gear = vehicle.gear_height_m
    if altitude_m <= gear:
        errs.append(f"refused: altitude {altitude_m:g} m is not above the resting height {gear:g} m")
    lo, hi = np.asarray(limits.volume_min_m), np.asarray(limits.volume_max_m)
    traj = p.trajectory
    thrust_cap = limits.max_thrust_fraction * max_thrust_n(vehicle)
    seen: set[str] = set()

    def once(kind: str, msg: str) -> None:
        if kind not in seen:
            seen.add(kind)
            errs.append(msg)

    for seg in traj.segments:
        for point in (seg.start, seg.end):
            for k, axis in enumerate("xyz"):
                if not lo[k] <= point[k] <= hi[k]:
                    once(
                        "volume",
                        f"refused: {seg.phase} reaches {axis} = {point[k]:.2f} m, outside the flight volume "
                        f"({axis} from {lo[k]:g} to {hi[k]:g} m)",
                    )
        if seg.duration_s <= 0 or seg.start == seg.end:
            continue
        mid = traj.sample([seg.t0 + 0.5 * seg.duration_s])
        v_peak = mid.vel[0]
        v_h, v_z = float(np.hypot(v_peak[0], v_peak[1])), float(abs(v_peak[2]))
        if v_h > limits.max_speed_mps + 1e-9:
            once(
                "speed",
                f"refused: {seg.phase} flies at {v_h:.2f} m/s, faster than the limit of {limits.max_speed_mps:g} m/s",
            )
        if v_z > limits.max_climb_speed_mps + 1e-9:
            verb = "climbs" if v_peak[2] > 0 else "descends"
            once(
                "climb",
                f"refused: {seg.phase} {verb} at {v_z:.2f} m/s, faster than the limit of "
                f"{limits.max_climb_speed_mps:g} m/s",
            )
        acc = traj.sample(seg.t0 + np.linspace(0.0, 1.0, 201) * seg.duration_s).acc
        a_peak = float(np.linalg.norm(acc, axis=1).max())
        if a_peak > limits.max_accel_mps2 + 1e-9:
            once(
                "accel",
                f"refused: {seg.phase} accelerates at {a_peak:.2f} m/s^2, more than the limit of "
                f"{limits.max_accel_mps2:g} m/s^2",
            )
        thrust = float(vehicle.mass_kg * np.linalg.norm(acc + np.array([0.0, 0.0, G]), axis=1).max())
        if thrust > thrust_cap:
            once(
                "thrust",
                f"refused: {seg.phase} needs {thrust:.1f} N of thrust, more than "
                f"{limits.max_thrust_fraction:.0%} of the rotors' {max_thrust_n(vehicle):.1f} N",
            )
    return errs


def plan_summary(p: Preview) -> str:
    """One line: duration, path length, moves."""
    moves = [s.phase for s in p.trajectory.segments if s.start != s.end]
    return f"{p.duration_s:.1f} s, {p.path_length_m:.1f} m of path, moves: {MOVE_ARROW.join(moves)}"


def param_overrides(params: dict[str, float]) -> list[str]:
    """Hydra overrides for edited mission parameters (``mission.<key>=<value>``)."""
    known = {k for k, *_ in PARAMS}
    out = []
    for key, value in params.items():
        if key not in known:
            raise KeyError(f"mission parameter {key!r}: not one of {', '.join(sorted(known))}")
        out.append(f"mission.{key}={float(value)!r}")
    return out


def mission_name_problem(name: str) -> str | None:
    """Why ``name`` cannot name a mission config file (None when it can)."""
    if not _NAME.match(name):
        return f"mission name {name!r}: use lower-case letters, digits and _, starting with a letter"
    return None


def mission_overlay(name: str, mission_node: dict, source: str) -> str:
    """The text of ``<viewer.missions_dir>/mission/<name>.yaml`` for a planned mission.

    ``mission_node`` is the composed ``mission`` node with its interpolations kept
    (``OmegaConf.to_container(cfg.mission, resolve=False)``), so legs that refer to
    ``${mission.leg_length_m}`` keep following the edited value.
    """
    problem = mission_name_problem(name)
    if problem:
        raise ValueError(problem)
    node = dict(mission_node)
    node["name"] = name
    body = yaml.safe_dump({"mission": node}, sort_keys=False, default_flow_style=None, width=120)
    return f"# @package _global_\n{SAVED_MARK} (planned from mission {source!r})\n{body}"

"""Perception nodes: produce delayed camera pose fixes on the scheduling grid."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from vitlctl.config.perception import OraclePerceptionConfig
from vitlctl.config.scheduling import GridSchedulingConfig
from vitlctl.core import sensors
from vitlctl.core.scheduling import GridScheduler
from vitlctl.frames import Pose
from vitlctl.messages import Event, PoseMeasurement, State
from vitlctl.nodes.base import Bus, Node
from vitlctl.scene.camera import Camera
from vitlctl.vehicle import Quadrotor
from vitlctl.summaries import FixTiming


class GridPerception(Node):
    """Shared timing of every perception node: grid-scheduled frames, link and inference delays, drops.

    Timing per frame: the frame is captured on the grid, reaches its instance
    after ``link_s`` (render + transport, with jitter), occupies the instance for
    ``inference_s`` (with jitter) and the fix is then delivered to the filter.
    A frame whose instance is still busy is dropped and counted.  Subclasses
    implement ``measure(state, t, instance)``: the fix of the frame captured at
    ``t`` from the true state ``state``, or ``None`` (no fix: counted in
    ``no_fix`` and announced on ``events``).  ``cfg`` needs ``link_s``,
    ``link_jitter_s``, ``inference_s`` and ``inference_jitter_s``.

    Each perception option's node class also provides ``make_estimator(cfg,
    camera, rng, renderer)``: the per-frame estimator (``FrameEstimator``) that both this
    node (simulated time) and each real-time estimator instance run, so the
    estimate of a frame is written once.
    """

    name = "perception"
    subscribes = ("truth",)
    publishes = ("fix", "events")

    def __init__(self, cfg, *, scheduling: GridSchedulingConfig, camera: Camera, rng: np.random.Generator,
                 period_s: float):
        self.cfg = cfg
        self.period_s = period_s
        self.sched = GridScheduler(scheduling.rate_hz, scheduling.instances, t0=scheduling.start_s)
        self.r_bc = camera.T_BC.R
        self.p_bc = camera.T_BC.p
        self.rng = rng
        self.truth: State | None = None
        self.delays: list[float] = []
        self.no_fix = 0

    def on_message(self, topic: str, msg: State, t: float) -> None:
        self.truth = msg

    def summary(self) -> FixTiming:
        """Achieved rate and delay of the fixes, and drops (for metrics.json)."""
        d = np.asarray(self.delays)
        if d.size == 0:
            return FixTiming(fixes=0, dropped=int(self.sched.dropped))
        return FixTiming(
            fixes=int(d.size),
            dropped=int(self.sched.dropped),
            vision_rate_hz=float(self.sched.taken / max(self.sched.grid_time(self.sched.next_frame), 1e-9)),
            delay_mean_s=float(d.mean()),
            delay_p50_s=float(np.percentile(d, 50)),
            delay_p95_s=float(np.percentile(d, 95)),
        )

    estimator: "FrameEstimator"
    renderer = None  # set by options whose estimator needs pixels

    def measure(self, state: State, t: float, instance: int) -> PoseMeasurement | None:
        """The fix of the frame captured at ``t`` from the camera pose the true state gives."""
        r_sc = np.asarray(state.R, float) @ self.r_bc
        p_sc = np.asarray(state.x, float) + np.asarray(state.R, float) @ self.p_bc
        pixels = None
        if self.estimator.needs_pixels:
            pixels = self.renderer.render(Pose(r_sc, p_sc), self.look_rng).image
        return self.estimator.estimate(t, instance, p_sc, r_sc, pixels)

    def tick(self, t: float, bus: Bus) -> None:
        s = self.truth
        if s is None:
            return
        cfg = self.cfg
        for j, k, _t_grid in self.sched.due(t):
            link = max(0.0, cfg.link_s + cfg.link_jitter_s * self.rng.standard_normal())
            service = max(0.0, cfg.inference_s + cfg.inference_jitter_s * self.rng.standard_normal())
            done = self.sched.offer(k, t + link, service)
            if done is None:
                bus.publish("events", Event(t, "frame_dropped", f"frame {j}: instance {k} busy"))
                continue
            fix = self.measure(s, t, k)
            if fix is None:
                self.no_fix += 1
                bus.publish("events", Event(t, "no_fix", f"frame {j}: instance {k} gave no fix"))
                continue
            delay = done - t
            self.delays.append(delay)
            bus.publish("fix", fix, delay_s=delay)


class FrameEstimator(Protocol):
    """What an estimator instance does with one frame: ``estimate(t, instance, p_SC, R_SC, pixels)``.

    ``t`` is the capture time, ``p_SC``/``R_SC`` the camera pose the frame was
    rendered from (ground truth: only an emulated estimator may read it), and
    ``pixels`` the frame (``None`` when ``needs_pixels`` is false).  Returns the
    fix or ``None`` (no fix).  ``emulated``: the estimator computes nothing that
    takes time, so a real-time instance holds the frame for the option's
    ``inference_s`` (with its jitter) as the real network would.
    """

    needs_pixels: bool
    emulated: bool

    def estimate(self, t: float, instance: int, p_sc: np.ndarray, r_sc: np.ndarray,
                 pixels: np.ndarray | None) -> PoseMeasurement | None: ...

    def warm_up(self) -> None:
        """Before a real-time instance's clock starts: run what the first frame would pay for (a network's
        first inference), counting nothing."""


class OracleEstimator:
    """The true camera pose plus the oracle's error model (``oracle_fix``)."""

    needs_pixels = False
    emulated = True

    def warm_up(self) -> None:
        """Nothing to load."""

    def __init__(self, cfg: OraclePerceptionConfig, rng: np.random.Generator):
        self.cfg = cfg
        self.rng = rng

    def estimate(self, t, instance, p_sc, r_sc, pixels=None) -> PoseMeasurement:
        p, r, cov = oracle_fix(self.cfg, p_sc, r_sc, self.rng)
        return PoseMeasurement(t, p, r, cov, "oracle", instance)


class OraclePerception(GridPerception):
    """The true camera pose at capture plus estimator-like noise, delivered late (timing: ``GridPerception``)."""

    def __init__(self, cfg: OraclePerceptionConfig, *, scheduling: GridSchedulingConfig, vehicle: Quadrotor,
                 camera: Camera, rng: np.random.Generator, period_s: float, renderer=None):
        # ``renderer`` (the flight's renderer option) is not used: the oracle renders nothing
        super().__init__(cfg, scheduling=scheduling, camera=camera, rng=rng, period_s=period_s)
        self.estimator = self.make_estimator(cfg, camera, rng)  # one stream: timing and noise draws interleave

    @staticmethod
    def make_estimator(cfg: OraclePerceptionConfig, camera: Camera, rng: np.random.Generator,
                       renderer=None) -> OracleEstimator:
        return OracleEstimator(cfg, rng)


def oracle_fix(cfg: OraclePerceptionConfig, p_sc: np.ndarray, r_sc: np.ndarray, rng: np.random.Generator):
    """The oracle's fix ``(p_SC, R_SC, reported cov)`` of the true camera pose (both runtimes draw it here)."""
    p, r, cov = sensors.oracle_fix_noise(
        p_sc, r_sc, np.asarray(cfg.ship_reference_m, dtype=float), cfg.depth_error_pct / 100.0,
        np.asarray(cfg.lateral_error_pct) / 100.0, np.deg2rad(cfg.attitude_sigma_deg), rng, cfg.lateral_rotation_corr,
    )
    return p, r, cov * cfg.reported_cov_scale

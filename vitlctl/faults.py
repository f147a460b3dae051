"""Fault injection (the ``faults`` group): one fault, at a configured time, written once for both runtimes.

``FaultPlan`` is the fault's rules, pure: what it does to a fix, an IMU sample
or a plant's output at a time.  ``graph.build_nodes`` wraps each node whose
output the fault touches in a ``FaultedNode``, so the same nodes carry the same
fault whichever runtime ticks them.  A fault that is a process's (a kill, a
stall) is the real-time supervisor's to inject (a signal to the process); in
simulated time, which has no processes, the plan emulates what the dead process's
silence does to its outputs (``emulate_processes``):

==================  =====================================================================
fault               emulated in simulated time as
==================  =====================================================================
ground_kill         no fix from a frame captured at or after ``at_s``
instance_kill       no fix from that instance (every instance: -1) from ``at_s`` on
plant_stall         the plant's truth, IMU and mocap are not delivered for ``duration_s``; the
                    vehicle's physics runs on under the commands it gets, as the real-time
                    plant's does when it resumes from SIGSTOP (it catches up on the commands
                    in their order and drops what it would have sent stamped in the past)
==================  =====================================================================

``disk_full`` is the same in both: the recorder node (``vitlctl.nodes.recorder``) limits
the log's file size at ``at_s`` in whichever process writes it.

A link blackout delays what was sent during it until it ends (plus the
inference, which the frame still needs): as TCP delivers it late, stale.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from vitlctl.config.faults import PROCESS_KINDS, FaultsConfig
from vitlctl.messages import ImuSample, PoseMeasurement

FIX_KINDS = ("vision_blackout", "link_blackout", "ground_kill", "instance_kill", "outlier_burst",
             "out_of_order_burst", "bad_first_fix", "nan_first_fix", "clock_jump")
IMU_KINDS = ("imu_gap", "imu_nan")
PLANT_TOPICS = ("truth", "imu", "mocap")


class FaultPlan:
    """The configured fault's effect on each message it touches (pure rules plus the burst's bookkeeping)."""

    def __init__(self, cfg: FaultsConfig, emulate_processes: bool = True, inference_s: float = 0.0):
        self.cfg = cfg
        self.kind = cfg.kind
        self.at_s = float(cfg.at_s)
        self.end_s = float(cfg.at_s + cfg.duration_s)
        self.inference_s = float(inference_s)
        self.here = cfg.kind != "none" and (emulate_processes or cfg.kind not in PROCESS_KINDS)
        self.affected = 0  # messages dropped, delayed or altered
        self.first_affected_s = math.nan  # flight time of the first
        self._fixes_seen = 0
        self._burst = 0
        self._held: list[tuple[PoseMeasurement, float]] = []
        self._nan_left = int(cfg.count)

    @property
    def topics(self) -> tuple[str, ...]:
        """The topics this plan changes (nodes that publish them get wrapped)."""
        if not self.here:
            return ()
        if self.kind in FIX_KINDS:
            return ("fix",)
        if self.kind in IMU_KINDS:
            return ("imu",)
        if self.kind == "plant_stall":
            return PLANT_TOPICS
        return ()

    def hit(self, t: float) -> None:
        """Count a message the fault dropped, delayed or altered at ``t``."""
        self.affected += 1
        if self.first_affected_s != self.first_affected_s:
            self.first_affected_s = t

    # ------------------------------------------------------------------ fixes

    def fixes(self, fix: PoseMeasurement, t_now: float, delay_s: float) -> list[tuple[PoseMeasurement, float]]:
        """What reaches the filter of ``fix``, published at ``t_now`` to arrive ``delay_s`` later: ``[(fix,
        delay)]`` (empty: lost; several: a held burst released)."""
        if not self.here:
            return [(fix, delay_s)]
        k, c = self.kind, self.cfg
        t = float(fix.t)
        first = self._fixes_seen == 0
        self._fixes_seen += 1
        if k == "vision_blackout" and self.at_s <= t < self.end_s:
            self.hit(t_now)
            return []
        if k == "ground_kill" and t >= self.at_s:
            self.hit(t_now)
            return []
        if k == "instance_kill" and t >= self.at_s and c.instance in (-1, fix.instance):
            self.hit(t_now)
            return []
        if k == "link_blackout" and self.at_s <= t < self.end_s:
            self.hit(t_now)
            return [(fix, max(delay_s, self.end_s + self.inference_s - t_now))]
        if k == "clock_jump" and t >= self.at_s:
            self.hit(t_now)
            return [(dataclasses.replace(fix, t=t + float(c.jump_s)), delay_s)]
        if k == "outlier_burst" and t >= self.at_s and self._burst < c.count:
            self._burst += 1
            self.hit(t_now)
            return [(dataclasses.replace(fix, p=np.asarray(fix.p, float) + np.asarray(c.offset_m, float)), delay_s)]
        if k == "out_of_order_burst" and t >= self.at_s and self._burst < c.count:
            self._burst += 1
            self.hit(t_now)
            self._held.append((fix, t_now))
            if self._burst < c.count:
                return []
            held, self._held = self._held, []
            n = len(held)  # all arrive when the last would have, newest first, a millisecond apart
            return [(f, delay_s + 1e-3 * (n - 1 - i)) for i, (f, _t) in enumerate(held)]
        if first and t >= self.at_s and k == "bad_first_fix":
            self.hit(t_now)
            return [(dataclasses.replace(fix, p=np.asarray(fix.p, float) + np.asarray(c.offset_m, float)), delay_s)]
        if first and t >= self.at_s and k == "nan_first_fix":
            self.hit(t_now)
            return [(dataclasses.replace(fix, cov=np.full((6, 6), np.nan)), delay_s)]
        return [(fix, delay_s)]

    # -------------------------------------------------------------------- IMU

    def imu(self, sample: ImuSample) -> ImuSample | None:
        """The IMU sample as the flight computer gets it (``None``: lost)."""
        if not self.here:
            return sample
        t = float(sample.t)
        if self.kind == "imu_gap" and self.at_s <= t < self.end_s:
            self.hit(t)
            return None
        if self.kind == "imu_nan" and t >= self.at_s and self._nan_left > 0:
            self._nan_left -= 1
            self.hit(t)
            nan = np.full(3, np.nan)
            return ImuSample(t, nan, nan.copy())
        return sample

    def disk_full_due(self, t: float) -> bool:
        """The ``disk_full`` fault's time has come at ``t`` (the recorder limits its log's size once)."""
        return self.here and self.kind == "disk_full" and t >= self.at_s

    def stalled(self, t: float) -> bool:
        """The plant is stalled at ``t`` (its outputs are not delivered)."""
        return self.here and self.kind == "plant_stall" and self.at_s <= t < self.end_s

    def summary(self) -> dict:
        return {"kind": self.kind, "at_s": self.at_s, "duration_s": self.end_s - self.at_s, "injected_here": self.here,
                "affected": self.affected,
                "first_affected_s": None if self.first_affected_s != self.first_affected_s else self.first_affected_s}


class _FaultBus:
    """The bus a faulted node publishes on: the plan's rules between the node and the real bus."""

    __slots__ = ("bus", "plan", "t")

    def __init__(self, bus, plan: FaultPlan, t: float):
        self.bus, self.plan, self.t = bus, plan, t

    @property
    def now(self):
        return getattr(self.bus, "now", self.t)

    def publish(self, topic: str, msg: Any, delay_s: float = 0.0) -> None:
        plan = self.plan
        if plan.stalled(self.t) and topic in PLANT_TOPICS:
            plan.hit(self.t)
            return
        if topic == "fix" and "fix" in plan.topics:
            for f, d in plan.fixes(msg, self.t, delay_s):
                self.bus.publish(topic, f, d)
            return
        if topic == "imu" and "imu" in plan.topics:
            msg = plan.imu(msg)
            if msg is None:
                return
        self.bus.publish(topic, msg, delay_s)


class FaultedNode:
    """A node whose publications pass through a ``FaultPlan``; everything else is the node's own."""

    def __init__(self, inner, plan: FaultPlan):
        self.inner = inner
        self.plan = plan
        for attr in ("name", "period_s", "subscribes", "optional", "publishes"):
            setattr(self, attr, getattr(inner, attr))

    def __getattr__(self, name):  # summary, warm_up, estimator, ...: the node's
        return getattr(self.inner, name)

    def on_message(self, topic: str, msg, t: float) -> None:
        self.inner.on_message(topic, msg, t)

    def tick(self, t: float, bus) -> None:
        self.inner.tick(t, _FaultBus(bus, self.plan, t))


def wrap(nodes: dict, plan: FaultPlan) -> dict:
    """``nodes`` with each one that publishes a topic the plan changes wrapped in a ``FaultedNode``."""
    touched = set(plan.topics)
    return {name: FaultedNode(n, plan) if touched & set(n.publishes) else n for name, n in nodes.items()}

"""A node of this plugin beside its hardware: ``imu_watch``, a watch on the IMU stream.

It shows how a plugin adds a node to the flight graph without touching either
runtime: its option (``+nodes=imu_watch``) comes in through the plugin's entry
point, a graph names it (``built_from: nodes.imu_watch``) in some role, and
simulated time and the real-time processes run it like any built-in node.
"""

from __future__ import annotations

from vitlctl.messages import Event
from vitlctl.nodes.base import Bus, Node
from vitlctl_mock.config import ImuWatchConfig


class ImuWatch(Node):
    """Counts IMU samples and the gaps between their stamps longer than ``max_gap_s`` (each an ``imu_gap`` event)."""

    name = "imu_watch"
    subscribes = ("imu",)
    publishes = ("events",)

    def __init__(self, cfg: ImuWatchConfig, **_context):
        self.cfg = cfg
        self.period_s = cfg.period_s
        self.samples = 0
        self.gaps = 0
        self.max_gap_s = 0.0
        self.last_t: float | None = None
        self.ticks = 0
        self._new_gaps: list[tuple[float, float]] = []

    def on_message(self, topic: str, msg, t: float) -> None:
        if self.last_t is not None:
            gap = msg.t - self.last_t
            self.max_gap_s = max(self.max_gap_s, gap)
            if gap > self.cfg.max_gap_s:
                self.gaps += 1
                self._new_gaps.append((msg.t, gap))
        self.last_t = msg.t
        self.samples += 1

    def tick(self, t: float, bus: Bus) -> None:
        self.ticks += 1
        for t_gap, gap in self._new_gaps:
            bus.publish("events", Event(t_gap, "imu_gap", f"no IMU sample for {gap * 1e3:.1f} ms"))
        self._new_gaps.clear()

    def summary(self) -> dict:
        return {"samples": self.samples, "gaps": self.gaps, "max_gap_s": self.max_gap_s, "ticks": self.ticks}

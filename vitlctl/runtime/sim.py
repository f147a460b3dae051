"""Simulated-time executor: deterministic, as fast as the CPU allows.

Time advances in ticks of ``dt_s``.  Each tick first delivers the delayed
messages that are due, then ticks the nodes whose period has come, in the
pipeline's order (plant, sensors, estimator, controller...).  A message
published without delay is delivered at once; one published with
``delay_s > 0`` is delivered at the first tick at or after its due time.
"""

from __future__ import annotations

import heapq
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from vitlctl.config.runtime import SimRuntimeConfig
from vitlctl.nodes.base import Node, ticks_per_period

Tap = Callable[[str, Any, float], None]


class SimBus:
    """Delivers messages to subscribers now or after a delay; taps see every delivery."""

    def __init__(self, nodes: list[Node], taps: list[Tap]):
        self.subs: dict[str, list[Node]] = defaultdict(list)
        for n in nodes:
            for topic in n.subscribes:
                self.subs[topic].append(n)
        self.taps = taps
        self.now = 0.0
        self._heap: list = []
        self._seq = 0
        self._routes: dict[str, tuple] = {}  # topic -> the taps, then its subscribers' on_message (built once)

    def publish(self, topic: str, msg: Any, delay_s: float = 0.0) -> None:
        if delay_s > 0.0:
            self._seq += 1
            heapq.heappush(self._heap, (self.now + delay_s, self._seq, topic, msg))
        else:
            self._deliver(topic, msg)

    def _deliver(self, topic: str, msg: Any) -> None:
        route = self._routes.get(topic)
        if route is None:
            route = self._routes[topic] = (*self.taps, *(n.on_message for n in self.subs.get(topic, ())))
        now = self.now
        for deliver in route:
            deliver(topic, msg, now)

    def flush(self, t: float) -> None:
        heap = self._heap
        while heap and heap[0][0] <= t + 1e-9:
            _, _, topic, msg = heapq.heappop(heap)
            self._deliver(topic, msg)


@dataclass(frozen=True)
class RunOutcome:
    t_end: float
    ticks: int
    stop_reason: str


class SimRuntime:
    """Runs nodes on a simulated clock until a stop predicate fires."""

    def __init__(self, cfg: SimRuntimeConfig):
        self.cfg = cfg
        self.dt_s = cfg.dt_s

    def run(self, nodes: list[Node], stop: Callable[[float], str | None], taps: list[Tap]) -> RunOutcome:
        dt = self.dt_s
        bus = SimBus(nodes, taps)
        every = ticks_per_period(nodes, dt)
        max_ticks = int(self.cfg.max_duration_s / dt)
        k = 0
        reason = "max_duration"
        pace = float(getattr(self.cfg, "pace", 0.0))
        wall0 = time.monotonic()
        while k <= max_ticks:
            t = k * dt
            if pace > 0.0 and k % 10 == 0:  # keep simulated time at `pace` x the wall clock (for watching)
                ahead = t / pace - (time.monotonic() - wall0)
                if ahead > 0:
                    time.sleep(ahead)
            bus.now = t
            bus.flush(t)
            for n, m in every:
                if k % m == 0:
                    n.tick(t, bus)
            r = stop(t)
            if r:
                reason = r
                break
            k += 1
        return RunOutcome(t_end=k * dt, ticks=k + 1, stop_reason=reason)

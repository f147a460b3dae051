"""Staggered inference on a fixed time grid, with explicit wait and a drop policy.  Pure.

Frame j is captured on the grid ``t0 + j / rate_hz`` and goes to instance
``j mod N``; instance k therefore sees frames ``t0 + (k + i N) / rate_hz``,
staggered by ``1 / rate_hz`` from its neighbour.  Because the grid is fixed
(not "start the next frame when the last one finishes"), the achieved rate
cannot drift: an instance that finishes early waits for its next grid slot,
and a frame whose instance is still busy when it arrives is dropped and
counted, never queued into growing delay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass
class GridScheduler:
    """Decides which frames are taken, by which instance, and which are dropped."""

    rate_hz: float
    instances: int
    t0: float = 0.0
    next_frame: int = 0
    busy_until: list[float] = field(default_factory=list)
    taken: int = 0
    dropped: int = 0
    dropped_by_instance: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.rate_hz <= 0 or self.instances < 1:
            raise ValueError("GridScheduler needs rate_hz > 0 and instances >= 1")
        if not self.busy_until:
            self.busy_until = [-math.inf] * self.instances
        if not self.dropped_by_instance:
            self.dropped_by_instance = [0] * self.instances

    def grid_time(self, j: int) -> float:
        return self.t0 + j / self.rate_hz

    def instance_of(self, j: int) -> int:
        return j % self.instances

    def due(self, t: float) -> list[tuple[int, int, float]]:
        """Frames whose grid time has come by ``t``: ``[(j, instance, grid time)]``."""
        out = []
        while self.grid_time(self.next_frame) <= t + 1e-9:
            j = self.next_frame
            out.append((j, self.instance_of(j), self.grid_time(j)))
            self.next_frame += 1
        return out

    def offer(self, instance: int, t_arrive: float, service_s: float) -> float | None:
        """A frame reaches ``instance`` at ``t_arrive`` and needs ``service_s``.

        Returns the time its result is ready, or ``None`` if the instance is still
        busy (the frame is dropped and counted).
        """
        if t_arrive < self.busy_until[instance] - 1e-12:
            self.dropped += 1
            self.dropped_by_instance[instance] += 1
            return None
        done = t_arrive + service_s
        self.busy_until[instance] = done
        self.taken += 1
        return done

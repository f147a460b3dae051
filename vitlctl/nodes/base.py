"""The node interface shared by the simulated-time and real-time runtimes."""

from __future__ import annotations

from typing import Any, Protocol


class Bus(Protocol):
    def publish(self, topic: str, msg: Any, delay_s: float = 0.0) -> None:
        """Send ``msg`` on ``topic``; ``delay_s`` models a link or sensor latency."""


class Node:
    """Base class: a name, a tick period, and the topics it reads and writes."""

    name: str = "node"
    period_s: float | None = None
    subscribes: tuple[str, ...] = ()
    optional: tuple[str, ...] = ()  # subscribed topics that some configurations publish and others do not
    publishes: tuple[str, ...] = ()

    def on_message(self, topic: str, msg: Any, t: float) -> None:
        """Handle a message on a subscribed topic arriving at time ``t``."""

    def tick(self, t: float, bus: Bus) -> None:
        """Periodic work at time ``t``."""

    def warm_up(self) -> None:
        """Called once by a real-time process before the clock starts: exercise the node's compiled code on a
        throwaway copy, so that the flight's first ticks do not pay for loading it (default: nothing)."""


class DiscardBus:
    """A bus that drops what it is given (for warm-ups)."""

    now = 0.0

    def publish(self, topic: str, msg: Any, delay_s: float = 0.0) -> None:
        pass


def ticks_per_period(nodes: list[Node], dt_s: float) -> list[tuple[Node, int]]:
    """``(node, k)``: each node ticks on every k-th runtime tick (its period; none: every tick).

    Both runtimes schedule their nodes with it.  A period that is not a whole
    number of ticks is a ``ConfigError`` naming the node.
    """
    out = []
    for n in nodes:
        period = n.period_s or dt_s
        k = round(period / dt_s)
        if k < 1 or abs(k * dt_s - period) > 1e-9:
            from vitlctl.config import ConfigError

            raise ConfigError(f"{n.name}: period {period} s is not a whole number of runtime ticks of {dt_s} s")
        out.append((n, k))
    return out

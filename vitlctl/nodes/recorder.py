"""The recorder's node: says on ``/recording`` when the log cannot be written, so the failsafe lands.

Both runtimes run it beside the log writer: simulated time ticks it with the
flight's other nodes over the flight's ``McapRecorder``; the real-time
recorder process ticks it on its own clock over the ``McapWriter`` it writes
through.  The writer is its ``source``: anything with ``poll() -> (detail,
size_bytes) | None`` (the failure, once writing failed) and ``limit_size()``
(the ``disk_full`` fault: a file-size limit at the log's present size).  With
no source (a flight that records nothing) it has nothing to say.
"""

from __future__ import annotations

from vitlctl.messages import Event, Recording
from vitlctl.nodes.base import Bus, Node

PERIOD_S = 0.1  # how often it asks the writer: a failed write is on /recording within 0.1 s of the writer knowing


class RecorderNode(Node):
    name = "recorder"
    subscribes = ()
    publishes = ("recording", "events")

    def __init__(self, faults=None, period_s: float = PERIOD_S, path: str = ""):
        self.faults = faults  # a FaultPlan (vitlctl.faults): disk_full limits the source's file at its time
        self.period_s = period_s
        self.path = path
        self.source = None
        self.limited_at_s: float | None = None
        self.failed_at_s: float | None = None
        self.detail = ""
        self.size_bytes = 0

    def tick(self, t: float, bus: Bus) -> None:
        src = self.source
        if src is None or self.failed_at_s is not None:
            return
        if self.limited_at_s is None and self.faults is not None and self.faults.disk_full_due(t):
            self.limited_at_s = t
            src.limit_size()
            self.faults.hit(t)
            bus.publish("events", Event(t, "fault_injected", "disk_full: the log's file size is limited to its "
                                                              "present size"))
        failure = src.poll()
        if failure is None:
            return
        self.detail, self.size_bytes = failure
        self.failed_at_s = t
        bus.publish("recording", Recording(t, False, self.path, int(self.size_bytes), self.detail))
        bus.publish("events", Event(t, "recording_failed", self.detail))

    def summary(self) -> dict:
        """``metrics.json``'s ``recording``: whether the log was written to the end."""
        return {"ok": self.failed_at_s is None, "failed_at_s": self.failed_at_s, "size_bytes": self.size_bytes,
                "detail": self.detail or None, "limited_at_s": self.limited_at_s}


class WriterSource:
    """A ``McapWriter`` as a ``RecorderNode`` source (the real-time recorder process writes through one)."""

    def __init__(self, writer):
        self.writer = writer

    def poll(self) -> tuple[str, int] | None:
        failed = self.writer.failed
        return None if failed is None else (failed, self.writer.size_bytes())

    def limit_size(self) -> None:
        self.writer.limit_size()

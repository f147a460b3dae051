"""The one link from a flight to the GUI: a bus tap that only appends to a bounded buffer.

``run_flight(..., extra_taps=(buffer,))`` calls the buffer on every delivered
message (the stream the MCAP logger sees).  The call takes a lock, appends and
returns: it never waits for the GUI.  When the GUI thread falls behind (a slow
or absent browser, an unpaced flight) the oldest messages go and are counted;
the flight is unchanged.  Camera frames are not queued: only the latest is kept.
"""

from __future__ import annotations

import threading
from collections import deque
from typing import Any

GUI_TOPICS = frozenset({"truth", "estimate", "desired", "command", "fix", "dkf", "events"})
"""Topics the GUI shows (``imu``, ``mocap`` and the covariance are left to the log)."""


class MessageBuffer:
    """Bounded drop-oldest queue of ``(topic, msg, t_arrival)``; the flight thread appends, the GUI drains."""

    def __init__(self, capacity: int, topics: frozenset[str] = GUI_TOPICS):
        if capacity < 1:
            raise ValueError(f"MessageBuffer: capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.topics = topics
        self._queue: deque = deque(maxlen=self.capacity)
        self._lock = threading.Lock()
        self.received = 0  # messages of GUI topics offered to the buffer
        self.dropped = 0  # of those, pushed out unread by newer ones
        self.latest_image: tuple[Any, float] | None = None  # (Image, t_arrival) of the newest camera frame

    def __call__(self, topic: str, msg: Any, t_arrival: float) -> None:
        if topic not in self.topics:
            if topic.startswith("image"):
                self.latest_image = (msg, t_arrival)  # one reference swap: atomic
            return
        with self._lock:
            self.received += 1
            if len(self._queue) == self.capacity:
                self.dropped += 1
            self._queue.append((topic, msg, t_arrival))

    def drain(self) -> list[tuple[str, Any, float]]:
        """Everything queued since the last drain, oldest first."""
        with self._lock:
            items = list(self._queue)
            self._queue.clear()
        return items

    def clear(self) -> None:
        """Forget queued messages and counters (a new flight starts)."""
        with self._lock:
            self._queue.clear()
            self.received = 0
            self.dropped = 0
            self.latest_image = None

    def __len__(self) -> int:
        return len(self._queue)

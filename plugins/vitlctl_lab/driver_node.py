"""The graph node over a device driver that queues host-stamped samples (the VN-100's, the motion capture's).

The driver reads in its own thread and queues what it reads in time order, each stamped on the host's
monotonic clock (``t_host``); the node, ticked every runtime tick, maps those stamps onto the run's clock and
publishes the samples stamped up to the tick's time.  The driver opens in ``warm_up`` (before the run's clock
starts), or at the first tick where nobody called it.
"""

from __future__ import annotations

import logging
import math
import time

from vitlctl.nodes.base import Bus, Node

log = logging.getLogger(__name__)


class DriverNode(Node):
    """Publishes ``message(sample, t_run)`` on ``topic`` for each queued sample; ``summary()`` is the counts
    (``published``, ``before_start``: stamped before the run's t = 0) and the driver's own (``counts()``).
    ``driver`` has ``start()``, ``close()``, ``started``, ``queue``, ``error`` and ``counts()``."""

    topic = ""
    what = ""  # the device, for the one error line in the log

    def __init__(self, driver, dt_s: float, message, *, clock=time.monotonic):
        self.driver = driver
        self.message = message
        self.period_s = dt_s
        self.clock = clock
        self.t0 = math.inf  # host monotonic time of the run's t = 0, as measured
        self.published = self.before_start = 0
        self._error_logged = False

    def warm_up(self) -> None:
        """Open the device (before the run's clock starts)."""
        self.driver.start()

    def close(self) -> None:
        self.driver.close()

    def tick(self, t: float, bus: Bus) -> None:
        d = self.driver
        if not d.started:
            d.start()
        self.t0 = min(self.t0, self.clock() - t)
        limit = t + self.t0
        q = d.queue
        while q and q[0].t_host <= limit:
            s = q.popleft()
            t_run = s.t_host - self.t0
            if t_run < 0.0:
                self.before_start += 1
                continue
            bus.publish(self.topic, self.message(s, t_run))
            self.published += 1
        if d.error and not self._error_logged:
            self._error_logged = True
            log.error("%s: %s at t = %.3f s", self.what, d.error, t)

    def summary(self) -> dict:
        """What ``metrics.json`` reports under ``nodes.<name>``."""
        out = {"published": self.published, "before_start": self.before_start}
        out.update(self.driver.counts())
        return out

"""Clock offset between two machines from NTP-style four-timestamp exchanges.  Pure.

One exchange: the client stamps ``t1`` as it sends a request (client clock),
the server ``t2`` as it receives it and ``t3`` as it replies (server clock),
the client ``t4`` as the reply arrives (client clock).  With ``c`` the server
clock minus the client clock and one-way delays ``d_out``, ``d_back``::

    offset = ((t2 - t1) + (t3 - t4)) / 2 = c + (d_out - d_back) / 2
    delay  = (t4 - t1) - (t3 - t2)       = d_out + d_back

so an exchange's offset is wrong by half the path's asymmetry, never by more
than ``delay / 2``.  Queueing makes delays long and asymmetric; the exchanges
with the least delay are the ones that tell the offset, as in NTP's clock
filter.  ``ClockOffsetFilter`` keeps a window of exchanges and estimates the
offset from its lowest-delay quarter (``low_delay_offset``).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

DELAY_TOLERANCE_S = 1e-6  # a delay this far below zero is rounding of the stamps, not a bad exchange: clamped to 0
LOW_DELAY_FRACTION = 0.25  # the share of the window, lowest delays first, the offset is taken from (at least 1)
_MAD_TO_STD = 1.4826  # std of a normal distribution from its median absolute deviation


def exchange(t1: float, t2: float, t3: float, t4: float) -> tuple[float, float]:
    """``(offset_s, delay_s)`` of one exchange: ``offset_s`` the server clock minus the client clock, ``delay_s``
    the round trip less the server's hold time.  Raises a one-line ``ValueError`` on a non-finite stamp, a server
    that replied before it received, or a negative delay."""
    if not all(math.isfinite(t) for t in (t1, t2, t3, t4)):
        raise ValueError(f"clock exchange: non-finite timestamp in (t1, t2, t3, t4) = ({t1}, {t2}, {t3}, {t4})")
    hold = t3 - t2
    if hold < -DELAY_TOLERANCE_S:
        raise ValueError(f"clock exchange: server replied before it received (t3 - t2 = {hold:.3g} s)")
    delay = (t4 - t1) - hold
    if delay < -DELAY_TOLERANCE_S:
        raise ValueError(f"clock exchange: negative round-trip delay {delay:.3g} s (t4 - t1 = {t4 - t1:.3g} s, "
                         f"server hold {hold:.3g} s)")
    return ((t2 - t1) + (t3 - t4)) / 2.0, max(delay, 0.0)


def to_local(t_remote: float, offset_s: float) -> float:
    """A server-clock stamp on the client's clock (``offset_s``: server minus client)."""
    return t_remote - offset_s


@dataclass(frozen=True)
class OffsetEstimate:
    """The offset a window of exchanges gives, at time ``t_s`` (client clock)."""

    offset_s: float  # server clock minus client clock at t_s
    uncertainty_s: float  # bound on |offset_s - true offset| (see low_delay_offset)
    drift_ppm: float  # server clock rate minus client clock rate [1e-6 s/s]; nan where not fitted
    t_s: float  # the newest exchange's time (client clock, mid round trip)
    used: int  # exchanges the estimate is taken from


def low_delay_offset(t_s, offset_s, delay_s, drift_min_span_s: float = math.inf) -> OffsetEstimate:
    """Offset from the lowest-delay ``LOW_DELAY_FRACTION`` of the exchanges (``t_s``: each one's mid round-trip
    time on the client clock; ``offset_s``, ``delay_s`` from ``exchange``).

    The estimate is the median of the chosen offsets.  Each of them is within its delay / 2 of the true offset,
    so the median is within half the largest chosen delay: that is the hard bound.  ``uncertainty_s`` is the
    larger of it and the chosen offsets' spread (MAD as a std), which covers what the bound does not (drift, a
    step within the window).  Where the chosen exchanges span at least ``drift_min_span_s``, a least-squares
    line through them gives the drift; each offset is carried to the newest time along it before the median,
    and the slope's standard error times that lever arm is added to the uncertainty.
    """
    t = np.asarray(t_s, float)
    off = np.asarray(offset_s, float)
    dly = np.asarray(delay_s, float)
    if t.size == 0:
        return OffsetEstimate(math.nan, math.nan, math.nan, math.nan, 0)
    k = max(1, int(t.size * LOW_DELAY_FRACTION))
    chosen = np.argsort(dly, kind="stable")[:k]
    tc, oc = t[chosen], off[chosen]
    t_ref = float(t.max())
    drift = math.nan
    slope_term = 0.0
    dt = tc - tc.mean()
    sxx = float(dt @ dt)
    if k >= 3 and sxx > 0 and float(tc.max() - tc.min()) >= drift_min_span_s:
        b = float(dt @ (oc - oc.mean())) / sxx
        resid = oc - oc.mean() - b * dt
        se_b = math.sqrt(float(resid @ resid) / (k - 2) / sxx)
        oc = oc + b * (t_ref - tc)
        drift = b * 1e6
        slope_term = se_b * abs(t_ref - float(tc.mean()))
    offset = float(np.median(oc))
    spread = _MAD_TO_STD * float(np.median(np.abs(oc - offset)))
    bound = float(dly[chosen].max()) / 2.0
    return OffsetEstimate(offset, max(bound, spread) + slope_term, drift, t_ref, k)


@dataclass
class ClockOffsetFilter:
    """Server-minus-client clock offset from the last ``window`` exchanges; rejects and counts bad ones."""

    window: int = 64  # exchanges kept
    min_samples: int = 8  # exchanges in the window before it may converge
    max_uncertainty_s: float = 0.002  # converged when uncertainty_s is at most this [s]
    drift_min_span_s: float = 20.0  # fit drift only when the chosen exchanges span this long [s] (inf: never)
    accepted: int = field(default=0, init=False)  # exchanges taken, all time
    rejected: int = field(default=0, init=False)  # exchanges refused (non-finite stamps, negative delay)
    _samples: deque = field(init=False, repr=False)  # (t_mid, offset, delay), oldest first
    _est: OffsetEstimate | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.window < 1 or not 1 <= self.min_samples <= self.window:
            raise ValueError(f"ClockOffsetFilter needs window >= 1 and 1 <= min_samples <= window "
                             f"(got window={self.window}, min_samples={self.min_samples})")
        if not self.max_uncertainty_s > 0:
            raise ValueError(f"ClockOffsetFilter needs max_uncertainty_s > 0 (got {self.max_uncertainty_s})")
        self._samples = deque(maxlen=self.window)

    def add(self, t1: float, t2: float, t3: float, t4: float) -> bool:
        """Take one exchange (``exchange``'s stamps); False, counted in ``rejected``, if it is invalid."""
        try:
            offset, delay = exchange(t1, t2, t3, t4)
        except ValueError:
            self.rejected += 1
            return False
        self._samples.append(((t1 + t4) / 2.0, offset, delay))
        self.accepted += 1
        self._est = None
        return True

    def reset(self) -> None:
        """Forget the window (a new server clock); the counts stay."""
        self._samples.clear()
        self._est = None

    def estimate(self) -> OffsetEstimate:
        if self._est is None:
            s = np.array(self._samples, float).reshape(-1, 3)
            self._est = low_delay_offset(s[:, 0], s[:, 1], s[:, 2], self.drift_min_span_s)
        return self._est

    @property
    def samples(self) -> int:
        return len(self._samples)

    @property
    def offset_s(self) -> float:
        """Server clock minus client clock at the newest exchange [s]; nan before any."""
        return self.estimate().offset_s

    @property
    def uncertainty_s(self) -> float:
        return self.estimate().uncertainty_s

    @property
    def converged(self) -> bool:
        return self.samples >= self.min_samples and self.uncertainty_s <= self.max_uncertainty_s

    def summary(self) -> dict:
        est = self.estimate()
        delays = [d for _, _, d in self._samples]
        return {
            "offset_s": est.offset_s,
            "uncertainty_s": est.uncertainty_s,
            "drift_ppm": est.drift_ppm,
            "t_s": est.t_s,
            "delay_min_s": float(min(delays)) if delays else math.nan,
            "delay_median_s": float(np.median(delays)) if delays else math.nan,
            "samples": self.samples,
            "accepted": self.accepted,
            "rejected": self.rejected,
            "converged": self.converged,
        }


@dataclass
class ClockWatch:
    """Watches the offset measured during a flight against the one the processes fly on (``flown_offset_s``).

    ``update(estimate)`` takes the filter's summary with its ``age_s`` (since the last answered exchange) and
    returns the warnings that start with it, each once until it clears: ``("clock_drift", detail)`` when the
    measured offset has moved more than ``drift_max_s`` from the flown one (the fixes' capture stamps are then that
    far off in the flight computer's clock), ``("clock_stale", detail)`` when no exchange has been answered for
    ``stale_s`` (the link is down: the estimate is not being checked).  ``summary()`` has the largest drift and
    age seen and how often each warning started."""

    flown_offset_s: float
    drift_max_s: float
    stale_s: float
    max_drift_s: float = 0.0
    max_age_s: float = 0.0
    warnings: dict = field(default_factory=lambda: {"clock_drift": 0, "clock_stale": 0})
    _active: set = field(default_factory=set)

    def update(self, estimate: dict) -> list[tuple[str, str]]:
        out = []
        drift = float(estimate["offset_s"]) - self.flown_offset_s
        age = float(estimate.get("age_s", math.nan))
        if math.isfinite(drift):
            self.max_drift_s = max(self.max_drift_s, abs(drift))
        if math.isfinite(age):
            self.max_age_s = max(self.max_age_s, age)
        for kind, bad, detail in (
                ("clock_drift", math.isfinite(drift) and abs(drift) > self.drift_max_s,
                 f"the ground's clock is now {1e3 * drift:+.2f} ms from the offset the flight flies on "
                 f"(limit {1e3 * self.drift_max_s:g} ms): fix stamps are that far off"),
                ("clock_stale", math.isfinite(age) and age > self.stale_s,
                 f"no clock exchange answered for {age:.1f} s: the offset is not being checked")):
            if bad and kind not in self._active:
                self._active.add(kind)
                self.warnings[kind] += 1
                out.append((kind, detail))
            elif not bad:
                self._active.discard(kind)
        return out

    def summary(self) -> dict:
        return {"flown_offset_s": self.flown_offset_s, "max_drift_s": self.max_drift_s, "max_age_s": self.max_age_s,
                "warnings": dict(self.warnings)}

"""What the nodes report at the end of a flight (``summary()``), as typed records.

They cross modules and processes: a node builds one, the simulated-time
pipeline reads it directly, a real-time process sends it in its status message
(JSON: a dataclass serialises as its fields) and the supervisor's side reads it
back with ``from_dict``; ``metrics.json`` holds ``as_dict()``.  Pure: no I/O, no
implementation imports.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any


class _Record:
    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict):
        """From ``as_dict()`` (or its JSON): unknown keys are an error naming them."""
        names = {f.name for f in dataclasses.fields(cls)}
        extra = sorted(set(d) - names)
        if extra:
            raise ValueError(f"{cls.__name__}: unknown fields {extra}")
        return cls(**d)


@dataclass
class FilterSummary(_Record):
    """The estimator node's fix bookkeeping (``metrics.json``: ``consistency``)."""

    started: bool
    rejected: dict[str, int] = field(default_factory=dict)  # rejected fixes by class (nonfinite, stale, future, ...)
    fixes_applied: int = 0
    mode: str = ""  # dkf.mode: delayed or naive
    imu_out_of_order: int = 0
    imu_rejected: int = 0  # IMU samples not finite (not propagated)
    resets: int = 0
    held: int = 0  # fixes stamped ahead of the IMU time, held until the IMU stream reached them
    backup_fixes: int = 0  # backup-source (motion capture) poses fused after a vision failsafe
    imu_filled: int = 0  # IMU periods bridged on the last good sample during a gap
    rest_updates: int = 0  # resting (zero-velocity) updates fused while the vehicle sat disarmed
    rest_gated: int = 0  # resting updates the gate refused (the vehicle was not at rest after all)


@dataclass
class FailsafeSummary(_Record):
    """Whether the flight computer's failsafe fired, why and when (``metrics.json``: ``failsafe``)."""

    fired: bool
    reason: str | None = None  # vision_timeout, instances, position_sigma, geofence, imu, recording
    t_s: float | None = None
    detail: str | None = None
    action: str | None = None  # land_here, land_at
    backup: str = "none"  # the pose source the filter switched to
    vision_outages: int = 0  # times the freshest accepted fix grew older than half the vision timeout
    vision_recoveries: int = 0  # of those, the times an accepted fix came again
    imu_gaps: int = 0  # IMU gaps longer than imu_gap_periods sample periods
    imu_longest_gap_s: float = 0.0
    imu_bad: int = 0  # IMU samples not finite or out of range
    geofence_breaches: int = 0  # checks that found the estimate or motion capture outside the box


@dataclass
class SafetySummary(_Record):
    """Whether the safety node stopped the flight, why and when (``metrics.json``: ``safety``)."""

    stopped: bool
    reason: str | None = None  # diverged, tracking_lost
    t_s: float | None = None
    detail: str | None = None


@dataclass
class FixTiming(_Record):
    """The simulated perception's fixes: rate, capture-to-fix delay, drops (``metrics.json``: ``timing``)."""

    fixes: int
    dropped: int
    vision_rate_hz: float | None = None
    delay_mean_s: float | None = None
    delay_p50_s: float | None = None
    delay_p95_s: float | None = None
    no_fix: dict[str, int] | None = None  # frames without a fix, by reason (a learned estimator's)


def as_json(summary: Any) -> Any:
    """A summary as ``metrics.json`` holds it (a plugin node's may be a plain dict already)."""
    return summary.as_dict() if isinstance(summary, _Record) else summary

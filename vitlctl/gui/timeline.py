"""Replay time: sample lookup on a recorded timeline and the play/pause clock.  Pure.

A replay shows, at time ``t``, each topic's last sample *seen* by then: for
sensor data and estimates that is the sample stamped at or before ``t``; for a
delayed vision fix it is its arrival, so fixes appear as late as they did in
the flight.  Wall time is passed in; nothing here reads a clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def sample_index(times: np.ndarray, t: float) -> int:
    """Index of the last sample with ``times[i] <= t`` in sorted ``times``, clamped to ``[0, n - 1]``.

    Before the first sample it is 0 (the first sample shows); past the last, n - 1.
    Monotone: a later ``t`` never gives a smaller index.  ``times`` must not be empty.
    """
    n = len(times)
    if n == 0:
        raise ValueError("sample_index: no samples")
    i = int(np.searchsorted(times, t, side="right")) - 1
    return min(max(i, 0), n - 1)


def count_until(times: np.ndarray, t: float) -> int:
    """How many samples of sorted ``times`` have been seen by ``t`` (``times[i] <= t``)."""
    return int(np.searchsorted(times, t, side="right"))


def window(times: np.ndarray, t0: float, t1: float) -> slice:
    """The samples of sorted ``times`` in ``(t0, t1]``."""
    return slice(int(np.searchsorted(times, t0, side="right")), int(np.searchsorted(times, t1, side="right")))


@dataclass(frozen=True)
class Timeline:
    """The span of a recording: its first and last sample time [s]."""

    start_s: float
    end_s: float

    @staticmethod
    def of(*time_arrays: np.ndarray) -> "Timeline":
        arrays = [np.asarray(a, float) for a in time_arrays if len(a)]
        if not arrays:
            raise ValueError("Timeline.of: no samples in any series")
        return Timeline(float(min(a[0] for a in arrays)), float(max(a[-1] for a in arrays)))

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s

    def clamp(self, t: float) -> float:
        return float(min(max(t, self.start_s), self.end_s))


@dataclass
class ReplayClock:
    """Replay time that advances ``speed`` times the wall clock while playing, stopping at the end."""

    timeline: Timeline
    t: float
    playing: bool = False
    speed: float = 1.0

    def advance(self, wall_dt_s: float) -> float:
        """Move on by ``speed * wall_dt_s`` if playing; at the end it stops playing.  Returns the new time."""
        if self.playing:
            self.t = self.timeline.clamp(self.t + self.speed * max(wall_dt_s, 0.0))
            if self.t >= self.timeline.end_s:
                self.playing = False
        return self.t

    def seek(self, t: float) -> float:
        self.t = self.timeline.clamp(t)
        return self.t

    def play(self) -> None:
        """Start playing (from the beginning when at the end)."""
        if self.t >= self.timeline.end_s:
            self.t = self.timeline.start_s
        self.playing = True

    def pause(self) -> None:
        self.playing = False

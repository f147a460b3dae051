"""The safety checks that end a flight: one node, run by both runtimes.

``SafetyNode`` reads the plant's truth (``/truth``; in the lab that is the
motion-capture pose the safety pilot sees) and the mission's desired position
(``/desired``) and, at ``rate_hz`` (10 Hz: plenty to stop a run that blew up or
left its path), stops the flight once:

``diverged``       the state is not finite or some component exceeds 1e3 (m, m/s, rad/s)
``tracking_lost``  the vehicle is more than ``abort_tracking_error_m`` from where the
                   mission wants it (0: never): the safety pilot takes over, it is not flown on

Stopping publishes the reason as an ``Event`` on ``/events`` (its kind is the stop
reason); the simulated-time executor stops on ``stop_reason``, the real-time
supervisor on the event.
"""

from __future__ import annotations

import numpy as np

from vitlctl.messages import Desired, Event, State
from vitlctl.nodes.failsafe import STOP_REASONS as FAILSAFE_STOPS
from vitlctl.nodes.base import Bus, Node
from vitlctl.summaries import SafetySummary

STOP_REASONS = ("diverged", "tracking_lost")
KILLED = "killed"  # the operator's kill (console or GUI): the motors were cut where the vehicle was
# the events that end a flight (their kind is the stop reason): the mission's ends (complete, or landed by a
# failsafe: landed_failsafe_<reason>), the safety stops and the kill
FLIGHT_ENDS = ("mission_complete", *FAILSAFE_STOPS.values(), *STOP_REASONS, KILLED)
DIVERGED_LIMIT = 1e3


def kill_nodes(nodes, t: float, by: str) -> list[str]:
    """The operator's kill: every node that drives the motors (``kill(t, by)``: the controller, a motor output)
    latches its kill at once; returns their names.  Both runtimes call it."""
    done = []
    for n in nodes:
        if callable(getattr(n, "kill", None)):
            n.kill(t, by)
            done.append(n.name)
    return done


def unsafe(state: State, desired_x: np.ndarray | None, abort_tracking_error_m: float) -> tuple[str, str] | None:
    """``(reason, detail)`` when ``state`` must end the flight, else ``None`` (pure)."""
    parts = np.concatenate([np.ravel(state.x), np.ravel(state.v), np.ravel(state.R), np.ravel(state.omega)])
    if not (np.abs(parts).max() < DIVERGED_LIMIT):  # also catches NaN
        return "diverged", f"the plant's state left [-{DIVERGED_LIMIT:g}, {DIVERGED_LIMIT:g}] or is not finite"
    if abort_tracking_error_m > 0.0 and desired_x is not None:
        err = float(np.linalg.norm(np.asarray(state.x) - desired_x))
        if err > abort_tracking_error_m:
            return "tracking_lost", f"{err:.2f} m from the desired position (limit {abort_tracking_error_m:g} m)"
    return None


class SafetyNode(Node):
    name = "safety"
    subscribes = ("truth", "desired")
    publishes = ("events",)

    def __init__(self, abort_tracking_error_m: float, period_s: float):
        self.abort_m = float(abort_tracking_error_m)
        self.period_s = period_s
        self.truth: State | None = None
        self.desired_x: np.ndarray | None = None
        self.stop_reason: str | None = None
        self.detail = ""
        self.t_stop = float("nan")

    def on_message(self, topic: str, msg, t: float) -> None:
        if topic == "truth":
            self.truth = msg
        else:
            des: Desired = msg
            self.desired_x = np.asarray(des.x, dtype=float)

    def tick(self, t: float, bus: Bus) -> None:
        if self.stop_reason is not None or self.truth is None:
            return
        hit = unsafe(self.truth, self.desired_x, self.abort_m)
        if hit is None:
            return
        self.stop_reason, self.detail = hit
        self.t_stop = t
        bus.publish("events", Event(t, self.stop_reason, self.detail))

    def summary(self) -> SafetySummary:
        if self.stop_reason is None:
            return SafetySummary(stopped=False)
        return SafetySummary(stopped=True, reason=self.stop_reason, t_s=self.t_stop, detail=self.detail)

"""Motor output: how the flight computer's rotor commands reach the vehicle, and the node that forwards them.

``MotorOutput`` is the interface a driver implements (``vitlctl_lab.mavlink_out.MavlinkOutput`` for a PX4
autopilot over MAVLink; a lab's own ESC board implements the same five methods).  The two safety rules live
here, in the base class, so that every driver gets them without writing them again:

* **arming is gated**: ``arm()`` is refused, with a one-line reason and a count, unless the preflight check
  (a callable returning ``bool`` or ``(bool, reason)``) passes at that moment; with no check wired, it is refused.
* **kill latches**: after ``kill()`` every ``arm()`` is refused until ``clear_kill()``; the driver's ``_kill``
  must not wait on anything else the driver does (its own thread, its own retries).

``arm()`` and ``disarm()`` return a ``concurrent.futures.Future`` of an ``Outcome``: a driver whose commands
take a round trip (MAVLink: ``COMMAND_ACK``, with retries) does them off the caller's thread, so the 200 Hz
graph never waits on the link; a driver that answers at once returns a finished future (``finished``).

``MotorOutputNode`` is the graph's side: it subscribes ``command``, forwards every ``Command`` through the
interface, arms on the rising edge of ``Command.armed`` and disarms on the falling edge, publishes each
outcome as an ``Event`` (``motor_arm_accepted``, ``motor_arm_refused``, ...) and counts them in ``summary()``.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from abc import ABC, abstractmethod
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any, Callable, Union

from vitlctl.messages import Command, Event
from vitlctl.nodes.base import Bus, Node

log = logging.getLogger(__name__)

PreflightCheck = Callable[[], Union[bool, tuple[bool, str]]]
RESULTS = ("accepted", "refused", "denied", "no_ack")  # refused: by us, before asking; denied: the hardware said no


class MotorOutputError(RuntimeError):
    """The motor output cannot start or reach its hardware: the message is one line."""


@dataclass(frozen=True)
class Outcome:
    """What became of one request (``arm``, ``disarm``, ``offboard``, ``kill``)."""

    action: str
    result: str  # one of RESULTS
    detail: str  # one line
    tries: int = 0  # how many times the request went out

    @property
    def ok(self) -> bool:
        return self.result == "accepted"


@dataclass(frozen=True)
class MotorOutputStatus:
    """A driver's state, for the console, the GUI and the log."""

    connected: bool
    armed: bool  # as the hardware last reported it
    mode: str  # the hardware's mode ("OFFBOARD", ...; "" where it has none)
    killed: bool  # the kill latch is set
    kill_acked: bool  # the hardware confirmed the kill
    link_age_s: float  # since the hardware was last heard from (inf: never)
    counters: dict[str, int] = field(default_factory=dict)


def finished(outcome: Outcome) -> Future:
    """A future that already holds ``outcome`` (for answers that need no round trip)."""
    fut: Future = Future()
    fut.set_result(outcome)
    return fut


def preflight_verdict(check: PreflightCheck | None) -> tuple[bool, str]:
    """``(passed, reason)`` of a preflight check; no check, a failing one or one that raises does not pass."""
    if check is None:
        return False, "no preflight check is wired to the motor output"
    try:
        got = check()
    except Exception as exc:  # noqa: BLE001 - a broken check must refuse arming, not crash the caller
        return False, f"the preflight check raised {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
    if isinstance(got, tuple):
        ok, reason = bool(got[0]), str(got[1])
    else:
        ok, reason = bool(got), ""
    return ok, reason if reason else ("passed" if ok else "the preflight check has not passed")


class MotorOutput(ABC):
    """The motor-output interface: ``send``, ``arm``, ``disarm``, ``kill``, ``status`` (and ``start``/``close``)."""

    def __init__(self, preflight_ok: PreflightCheck | None = None):
        self._preflight = preflight_ok
        self._killed = threading.Event()
        self._refusal_lock = threading.Lock()
        self.refusals: dict[str, int] = {}  # arm refusals by class: preflight, killed, stream, not_connected

    # -- the safety rules (not to be overridden) ---------------------------------------------------------------
    def set_preflight(self, check: PreflightCheck | None) -> None:
        """Wire (or replace) the preflight check arming waits for."""
        self._preflight = check

    @property
    def killed(self) -> bool:
        return self._killed.is_set()

    def arm_refusal(self) -> tuple[str, str] | None:
        """``(class, one-line reason)`` why arming is refused now, else ``None``."""
        if self._killed.is_set():
            return "killed", "arm refused: the motors were killed (clear_kill() before arming again)"
        ok, reason = preflight_verdict(self._preflight)
        if not ok:
            return "preflight", f"arm refused: preflight: {reason}"
        return None

    def arm(self) -> Future:
        """Arm if the kill latch is clear and the preflight check passes now; else a refused ``Outcome``."""
        refusal = self.arm_refusal()
        if refusal is not None:
            return finished(self._refused(*refusal))
        return self._arm()

    def kill(self) -> None:
        """Stop the motors now, whatever else is failing; latches until ``clear_kill()``."""
        self._killed.set()
        self._kill()

    def clear_kill(self) -> None:
        """Release the kill latch (an operator's decision; arming still needs the preflight check)."""
        self._killed.clear()

    def _refused(self, key: str, detail: str) -> Outcome:
        with self._refusal_lock:
            self.refusals[key] = self.refusals.get(key, 0) + 1
        return Outcome("arm", "refused", detail)

    # -- what a driver provides ----------------------------------------------------------------------------------
    def start(self) -> None:
        """Open the link (idempotent); raise ``MotorOutputError`` with one line when the hardware is not there."""

    def close(self) -> None:
        """Close the link (idempotent)."""

    @abstractmethod
    def send(self, command: Command, t: float) -> None:
        """Pass one controller command on (never blocks on the link; rotors idle while not armed or killed)."""

    @abstractmethod
    def _arm(self) -> Future:
        """Arm (called only once the gate passed); a future of the ``Outcome``."""

    @abstractmethod
    def disarm(self) -> Future:
        """Disarm the ordinary way (the hardware may refuse in flight); a future of the ``Outcome``."""

    @abstractmethod
    def _kill(self) -> None:
        """Force the motors off; independent of every other request in flight; returns at once."""

    @abstractmethod
    def status(self) -> MotorOutputStatus:
        """The driver's state now."""

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class MotorOutputSummary:
    """The motor-output node's bookkeeping (``metrics.json``: the node's entry)."""

    commands: int = 0  # controller commands forwarded
    arm_requests: int = 0
    disarm_requests: int = 0
    outcomes: dict[str, int] = field(default_factory=dict)  # "<action>_<result>": count
    details: list[str] = field(default_factory=list)  # the last few non-accepted outcomes, one line each
    driver: dict[str, Any] = field(default_factory=dict)  # the driver's status counters
    left_armed: bool = False  # the flight stopped with the hardware armed (see MotorOutputNode.close)
    pending_at_close: int = 0  # requests still unanswered when the link closed

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


class MotorOutputNode(Node):
    """Forwards each ``Command`` to a ``MotorOutput``; arming follows ``Command.armed`` through the driver's gate."""

    name = "motors"  # the lab graph's node (pipelines/vitl_lab.yaml)
    subscribes = ("command",)
    publishes = ("events",)
    KEEP_DETAILS = 8
    CLOSE_WAIT_S = 2.0  # at the close, how long a request on the way may still take

    def __init__(self, output: MotorOutput):
        self.output = output
        self.period_s = None  # every runtime tick: outcomes reach /events within one tick of arriving
        self._armed_cmd = False
        self._pending: list[tuple[str, Future]] = []
        self._started = False
        self.counts = MotorOutputSummary()

    def warm_up(self) -> None:
        """Open the link before the clock starts (the real-time process calls this once)."""
        self._start()

    def set_preflight(self, check: PreflightCheck | None) -> None:
        """The runtime's arming hook: the driver's gate asks ``check`` at each arm (the real-time flight computer
        wires its machine's preflight verdict here)."""
        self.output.set_preflight(check)

    def close(self) -> None:
        """The flight is over: close the link.  A vehicle still armed is left to the autopilot (PX4 leaves
        OFFBOARD when the setpoints stop, ``COM_OF_LOSS_T``) and the safety pilot, not killed: that is counted
        (``left_armed``) and logged, as the one line of a stop that did not land."""
        if not self._started:
            return
        deadline = time.monotonic() + self.CLOSE_WAIT_S  # a disarm on the way (the landing's) is let finish
        for _action, fut in self._pending:
            try:
                fut.result(timeout=max(0.0, deadline - time.monotonic()))
            except Exception:  # noqa: BLE001 - counted below as its outcome (or as still pending)
                pass
        self._settle()
        st = self._read_driver()
        if st.armed and not st.killed:
            self.counts.left_armed = True
            log.warning("motors: the flight stopped with the vehicle armed (autopilot mode %s): the autopilot's "
                        "offboard-loss failsafe and the safety pilot have it", st.mode or "unknown")
        self.output.close()
        self._started = False
        self._settle()  # what the close abandoned (a cancelled request) is counted as no_ack
        self.counts.pending_at_close = len(self._pending)  # still running in the driver's worker: never answered

    def _start(self) -> None:
        if not self._started:
            self.output.start()
            self._started = True

    def on_message(self, topic: str, msg: Command, t: float) -> None:
        self._start()
        self.output.send(msg, t)
        self.counts.commands += 1
        if msg.armed and not self._armed_cmd:
            self.counts.arm_requests += 1
            self._pending.append(("arm", self.output.arm()))
        elif not msg.armed and self._armed_cmd:
            self.counts.disarm_requests += 1
            self._pending.append(("disarm", self.output.disarm()))
        self._armed_cmd = bool(msg.armed)

    def kill(self, t: float, by: str = "operator") -> None:
        """The operator's kill (``vitlctl kill``, the GUI): the driver's kill, at once (latched; see ``MotorOutput``)."""
        self.output.kill()

    def tick(self, t: float, bus: Bus) -> None:
        for key, detail in self._settle():
            bus.publish("events", Event(t, f"motor_{key}", detail))

    def _settle(self) -> list[tuple[str, str]]:
        """Counts the requests that have finished and keeps the others: ``[(<action>_<result>, detail)]``."""
        done, still = [], []
        for action, fut in self._pending:
            if not fut.done():
                still.append((action, fut))
                continue
            exc = None if fut.cancelled() else fut.exception()
            if fut.cancelled():
                out = Outcome(action, "no_ack", f"{action}: abandoned as the link closed")
            else:
                out = fut.result() if exc is None else Outcome(action, "denied", f"{action}: the driver raised "
                                                                                   f"{type(exc).__name__}: {exc}")
            key = f"{out.action}_{out.result}"
            self.counts.outcomes[key] = self.counts.outcomes.get(key, 0) + 1
            if not out.ok:
                self.counts.details = (self.counts.details + [out.detail])[-self.KEEP_DETAILS:]
            done.append((key, out.detail))
        self._pending = still
        return done

    def _read_driver(self) -> MotorOutputStatus:
        """The driver's status now, its counters kept in ``counts.driver``."""
        st = self.output.status()
        self.counts.driver = dict(st.counters, killed=st.killed, kill_acked=st.kill_acked)
        return st

    def summary(self) -> MotorOutputSummary:
        if self._started:  # once closed, the counters it had at the close
            self._read_driver()
        return self.counts

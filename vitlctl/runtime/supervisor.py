"""The real-time supervisor: starts the processes the flight graph's roles name (``graph.processes``), watches
them, restarts a dead estimator instance or recorder (the log goes on in ``flight.<k>.mcap``), flies on without a
dead ground or instance (vision lost: the flight computer's failsafe lands), stops the flight when a process it
cannot fly without dies (``<name>_died``), injects the ``faults`` that are a process's (SIGKILL, SIGSTOP), ends the
flight on a stop event, and stops everything cleanly.
"""

from __future__ import annotations

import logging
import math
import multiprocessing as mp
import os
import signal
import time
import traceback
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from vitlctl.config.runtime import RealtimeRuntimeConfig
from vitlctl.runtime.wall import (SUPERVISOR, ProcessSpec, _Clock, _keys, endpoints, local_machines, machine_time,
                                  set_clock_offset)

log = logging.getLogger(__name__)

CLOCK_STALE_S = 2.0  # the onboard side warns (clock_stale) when no clock exchange has been answered this long
WORKER_STOP_TIMEOUT_S = 10.0  # how long the processes other than the recorder get to stop before SIGKILL
RECORDER_STOP_TIMEOUT_S = 30.0  # how long the recorder gets to log what is queued and close its log before SIGKILL


def _exit_on_term(signum, frame):
    raise SystemExit(0)  # unwinds: the recorder's finally still finishes the MCAP file


def _die_with_supervisor() -> None:
    """SIGTERM this process when its supervisor dies, even by SIGKILL (Linux ``PR_SET_PDEATHSIG``): no orphans."""
    signal.signal(signal.SIGTERM, _exit_on_term)
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the supervisor's own shutdown is what stops us
        pass
    parent = mp.parent_process()
    if parent is not None and os.getppid() != parent.pid:  # it died before the request took effect
        raise SystemExit(0)


def _child_main(target: str, spec: ProcessSpec) -> None:
    """Run the role; then exit at once with its code, once its own cleanup (the recorder's MCAP, its sockets) has
    run.  The interpreter's teardown is skipped: a SIGTERM that lands while a role is still starting leaves a
    ZeroMQ context whose ``__del__`` would wait forever in ``term()`` for a socket another thread holds (an orphan
    the supervisor's death would otherwise leave behind)."""
    code = 0
    try:
        _die_with_supervisor()
        from vitlctl.runtime import roles

        getattr(roles, target)(spec)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except Exception:  # noqa: BLE001 - a child's crash is reported by the supervisor, with its traceback in the log
        path = Path(spec.run_dir) / f"{spec.name}.crash.txt"
        path.write_text(traceback.format_exc())
        code = 1
    finally:
        import logging
        import sys

        logging.shutdown()
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(code)


class StartError(RuntimeError):
    """A real-time flight that cannot start (a process died starting, the other machine is not there, the clocks
    did not converge): the message is one line."""


@dataclass
class SupervisorResult:
    """How a real-time flight ended, as the supervisor saw it."""

    stop_reason: str
    restarts: dict[str, int]  # restarted process -> times
    events: list[tuple[float, str, str]]  # (t, kind, detail) of the supervisor's own events (restarts)
    status: dict[str, dict]  # each process's last status values (its nodes' summaries as JSON)
    processes: dict[str, str]  # process name -> what it ran (its role's ``runs``), in graph order
    recorder_killed: bool = False  # the recorder did not close its log within RECORDER_STOP_TIMEOUT_S: SIGKILLed
    clock: dict | None = None  # the onboard side's: the ground-onboard clock offset it flew on and its track


@dataclass
class Supervised:
    name: str
    target: str
    spec: ProcessSpec
    proc: Any = None
    restarts: int = 0


class _TapFeed:
    """A thread that subscribes to the processes and hands every message to taps (the GUI's buffer)."""

    def __init__(self, ctx, eps: list[str], keys, clock: _Clock, taps, frame_eps: tuple[str, ...] = ()):
        import threading

        self._args = (ctx, eps, keys, frame_eps)  # frame_eps: the renderers', whose ~0.9 MB frames get a short queue
        self.clock = clock
        self.taps = tuple(taps)
        self.delivered = 0
        self.tap_errors = 0  # a tap that raised is counted and logged once; the feed and the flight go on
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="vitl-tap-feed", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        from vitlctl.transport import DEFAULT_HWM, IMAGE_HWM, Subscriber, Subscribers

        ctx, eps, keys, frame_eps = self._args
        rest = [ep for ep in eps if ep not in frame_eps]
        sub = Subscribers([Subscriber(ctx, rest, [""], keys, hwm=DEFAULT_HWM)]
                          + ([Subscriber(ctx, list(frame_eps), [""], keys, hwm=IMAGE_HWM)] if frame_eps else []))
        self.sub = sub
        try:
            while not self._stop.is_set():
                m = sub.recv(timeout_ms=100)
                if m is None:
                    continue
                topic, msg = m
                if topic.startswith("status.") or topic == "control":
                    continue
                now = self.clock.now()
                self.delivered += 1
                for tap in self.taps:
                    try:
                        tap(topic, msg, now)
                    except Exception:  # noqa: BLE001 - a viewer's bug must not blind the others
                        self.tap_errors += 1
                        if self.tap_errors == 1:
                            import logging

                            logging.getLogger(__name__).exception("a tap of the real-time stream raised (counted)")
        finally:
            sub.close()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)


class Supervisor:
    """Starts the processes, watches them, restarts dead instances, stops everything cleanly."""

    def __init__(self, typed_cfg, run_dir: Path, console=None, preflight: tuple[bool, str] | None = None):
        """``preflight``: ``(passed, reason)`` of this machine's preflight check, which a motor output's arming
        waits for (``None``: it did not run, and arming is refused)."""
        self.cfg = typed_cfg
        self.preflight = preflight if preflight is not None else (
            False, "run.preflight=false: this machine's devices were not checked before the flight")
        self.rt: RealtimeRuntimeConfig = typed_cfg.runtime
        self.run_dir = Path(run_dir)
        self.console = console
        from vitlctl.graph import flight_graph, processes

        self.graph = flight_graph(typed_cfg)
        self.procs = processes(self.graph, typed_cfg)  # what the graph's roles start
        self.eps = endpoints(self.rt, self.procs)
        self.ctx_mp = mp.get_context("spawn")
        self.children: dict[str, Supervised] = {}
        self.events: list[tuple[float, str, str]] = []
        self.status: dict[str, dict] = {}
        self.here = local_machines(self.rt)  # the machines whose processes this supervisor starts
        self.clock_estimate: dict = {}  # the onboard side's: the ground-onboard clock offset it flew on

    def supervised(self, p, scripted: bool = False) -> Supervised:
        """The supervised child that runs graph process ``p``."""
        from vitlctl.runtime.roles import RUNNERS

        return Supervised(p.name, RUNNERS[p.role.runs], ProcessSpec(p, self.cfg, self.eps, -1.0, str(self.run_dir),
                                                                    self.graph, tuple(self.procs),
                                                                    scripted=scripted,
                                                                    clock_offset_s=self.rt.clock_skew_s,
                                                                    preflight=self.preflight))

    @property
    def instances(self) -> list[str]:
        """The estimator instances' process names, by instance (a dead one is restarted)."""
        return [p.name for p in self.procs if p.role.runs == "instance"]

    @property
    def recorder(self) -> str:
        return next(p.name for p in self.procs if p.role.runs == "recorder")

    def _start(self, s: Supervised) -> None:
        s.proc = self.ctx_mp.Process(target=_child_main, args=(s.target, s.spec), name=f"vitlctl-{s.name}", daemon=False)
        s.proc.start()

    def run(self, kill_instance_at: tuple[int, float] | None = None, taps: tuple = (), control=None
            ) -> SupervisorResult:
        """Fly; returns the supervisor's counters (restarts, stop reason).  ``kill_instance_at`` is for tests.

        ``taps`` are called with every message the processes publish (a subscriber
        thread; a slow tap only delays that thread, never a flight process);
        ``control`` (a ``FlightControl``) is polled for Land (sent to the flight
        computer) and Abort (the flight stops as ``aborted``).
        """
        from vitlctl.messages import Event
        from vitlctl.console import noteworthy
        from vitlctl.nodes.safety import FLIGHT_ENDS
        from vitlctl.transport import AuthContext, Publisher, Subscriber

        if "ground" not in self.here:
            return self.follow()
        for p in self.procs:
            if p.role.machine in self.here:
                self.children[p.name] = self.supervised(p)
        recorder = self.recorder
        set_clock_offset(self.rt.clock_skew_s)  # t0 and the flight clock are this (the ground's) machine's
        ctx = AuthContext()
        keys = _keys(self.rt, SUPERVISOR, self.eps)
        ctl = Publisher(ctx, self.eps[SUPERVISOR], keys)
        clock_server = None
        if "onboard" not in self.here:  # the vehicle's processes run elsewhere, on our clock: serve it
            from vitlctl.runtime.clocksync import ClockServer
            from vitlctl.runtime.wall import clock_endpoint

            clock_server = ClockServer(ctx, clock_endpoint(self.rt), clock=machine_time, keys=keys).start()
        status = Subscriber(ctx, [ep for n, ep in self.eps.items() if n != SUPERVISOR], ["status.", "events"], keys)
        time.sleep(0.2)  # let the subscriptions reach the children's publishers
        for s in self.children.values():
            self._start(s)
        t0 = self._start_all(ctl, status)
        for s in self.children.values():
            s.spec.t0 = t0  # a restarted instance joins the running clock
        clock = _Clock(t0)
        grounds = tuple(self.eps[p.name] for p in self.procs if p.role.runs == "ground")
        feed = _TapFeed(ctx, [ep for n, ep in self.eps.items() if n != recorder], keys,
                        clock, taps, frame_eps=grounds) if taps else None
        reason = "max_duration"
        live = None
        progress_due = self._progress_due()
        if self.rt.show_status and self.console is not None and self.console.is_terminal:
            from rich.live import Live

            live = Live(self._table(clock), console=self.console, refresh_per_second=4, transient=False)
            live.start()
        killed = False
        fault = self.cfg.faults
        from vitlctl.config.faults import PROCESS_KINDS

        fault_due = fault.at_s if fault.kind in PROCESS_KINDS else float("inf")
        stalled: tuple[Supervised, float] | None = None  # (plant, when to SIGCONT it)
        no_restart: set[str] = set()  # killed by the fault: stays dead
        lost: set[str] = set()  # dead and not restarted; the flight goes on without it
        prev_sigint = signal.getsignal(signal.SIGINT)
        interrupted = [False]
        kill_sent = False

        def on_sigint(signum, frame):
            interrupted[0] = True

        signal.signal(signal.SIGINT, on_sigint)
        try:
            while True:
                now = clock.now()
                for topic, msg in status.drain():
                    if topic.startswith("status.") and msg.t >= 0:
                        self.status[msg.role] = msg.values
                    elif topic == "events" and msg.kind in FLIGHT_ENDS:
                        reason = msg.kind
                    elif topic == "events" and self.console is not None and noteworthy(msg.kind):
                        self.console.print(f"t = {msg.t:7.2f} s  {msg.kind}: {msg.detail}", highlight=False)
                if control is not None and control.abort_requested:
                    reason = "aborted"
                if (reason in (*FLIGHT_ENDS, "aborted") or interrupted[0]
                        or now > self.rt.max_duration_s):
                    if interrupted[0]:
                        reason = "interrupted"
                    break
                if control is not None and control.kill_requested and not kill_sent:
                    kill_sent = True  # the flight computer cuts the motors and says killed: the flight ends there
                    for _ in range(3):
                        ctl.send("control", Event(now, "kill", "gui"))
                if control is not None and control.land_requested:
                    control.land_requested = False
                    ctl.send("control", Event(now, "land", "operator"))
                if kill_instance_at is not None and not killed and now >= kill_instance_at[1]:
                    victim = self.children[self.instances[kill_instance_at[0]]]
                    os.kill(victim.proc.pid, signal.SIGKILL)
                    killed = True
                if now >= fault_due:
                    fault_due = float("inf")
                    stalled = self._inject(fault, now, ctl, no_restart)
                if stalled is not None and now >= stalled[1]:
                    os.kill(stalled[0].proc.pid, signal.SIGCONT)
                    self._event(ctl, now, "fault_cleared", f"{stalled[0].name} continued (SIGCONT)")
                    stalled = None
                for name, s in self.children.items():
                    if s.proc.is_alive() or name in lost:
                        continue
                    runs = next(p.role.runs for p in self.procs if p.name == name)
                    code = s.proc.exitcode
                    if runs in ("instance", "recorder") and name not in no_restart and s.restarts < self.rt.max_restarts:
                        s.restarts += 1
                        if runs == "recorder":  # the log goes on in a new segment; the flight never waits for it
                            s.spec = replace(s.spec, segment=s.spec.segment + 1)
                        s.spec.t0 = t0
                        self._event(ctl, now, "restart", f"{name} exited with code {code}; restart {s.restarts}"
                                    + (f", logging to flight.{s.spec.segment}.mcap" if runs == "recorder" else ""))
                        self._start(s)
                    elif runs in ("instance", "ground", "recorder"):
                        # the flight computer owns the vehicle: a dead renderer or instance is vision lost (its
                        # failsafe lands), a dead recorder is a log cut short; neither stops the flight
                        lost.add(name)
                        what = {"instance": "vision from it is lost", "ground": "no more frames: vision is lost",
                                "recorder": "the log stops here"}[runs]
                        self._event(ctl, now, "process_lost", f"{name} exited with code {code}; {what}")
                    else:
                        reason = f"{name}_died"
                        break
                if reason.endswith("_died"):
                    break
                if live is not None:
                    live.update(self._table(clock))
                elif progress_due():
                    self.console.print(self.progress_line(now), highlight=False, markup=False, soft_wrap=True)
                time.sleep(0.05)
        finally:
            if stalled is not None:  # never leave a stopped process behind
                os.kill(stalled[0].proc.pid, signal.SIGCONT)
            signal.signal(signal.SIGINT, prev_sigint)
            if live is not None:
                live.update(self._table(clock))
                live.stop()
                self.console.print()
            elif self.console is not None and self.rt.show_status:  # a log: the processes' table once, at the end
                self.console.print(self._table(clock))
            recorder_killed = self._shutdown(ctl, clock)
            # each process's last status, sent as it stopped (the recorder's last of all, as it closed its log)
            until = time.monotonic() + 0.5
            while True:
                for topic, msg in status.drain():
                    if topic.startswith("status.") and msg.t >= 0:
                        self.status[msg.role] = msg.values
                if (recorder_killed or self.status.get(self.recorder, {}).get("final")
                        or time.monotonic() > until):
                    break
                time.sleep(0.02)
            if feed is not None:
                feed.stop()
            if clock_server is not None:
                clock_server.stop()
            set_clock_offset(0.0)
            ctx.destroy(linger=0)
        return SupervisorResult(reason, {n: s.restarts for n, s in self.children.items() if s.restarts}, self.events,
                                self.status, {p.name: p.role.runs for p in self.procs}, recorder_killed)

    def follow(self) -> SupervisorResult:
        """The vehicle's side of a flight on two machines (``runtime.roles=[onboard]``): measure the ground's clock
        until the offset converges (else refuse to start), start this machine's processes on the ground's clock,
        restart a dead instance, and stop when the ground says stop.  The offset goes on being measured: its track
        is ``clock.csv`` in the run folder, its summary the result's ``clock``."""
        from vitlctl.messages import Event
        from vitlctl.runtime.wall import clock_endpoint
        from vitlctl.nodes.safety import FLIGHT_ENDS
        from vitlctl.core.clocksync import ClockWatch
        from vitlctl.runtime.clocksync import ClockClient
        from vitlctl.transport import AuthContext, Subscriber, TransportError

        for p in self.procs:
            if p.role.machine in self.here:
                self.children[p.name] = self.supervised(p)
        fc = next((p.name for p in self.procs if p.role.machine == "onboard" and p.role.runs == "nodes"),
                  next(iter(self.children)))
        ep = clock_endpoint(self.rt)
        ctx = AuthContext()
        keys = _keys(self.rt, fc, self.eps)  # the flight computer's identity: it is its clock that is measured
        if keys is not None:
            keys.servers[ep] = SUPERVISOR  # the ground's supervisor serves the clock
        skew = self.rt.clock_skew_s
        try:
            client = ClockClient(ctx, ep, clock=lambda: time.monotonic() + skew, period_s=0.05, keys=keys).start()
            control = Subscriber(ctx, [self.eps[SUPERVISOR]], ["control"], keys)
            status = Subscriber(ctx, [self.eps[n] for n in self.children], ["status.", "events"], keys)
        except TransportError as exc:
            ctx.destroy(linger=0)
            raise StartError(f"realtime: {exc}") from None
        track = (Path(self.run_dir) / "clock.csv").open("w")
        track.write("t_s,offset_s,uncertainty_s,delay_min_s,delay_median_s,samples,converged\n")
        reason, t0, stopping, lost = "stopped", None, None, set()
        watch = None

        def log_clock(t: float) -> dict:
            e = client.estimate()
            track.write(f"{t:.3f},{e['offset_s']!r},{e['uncertainty_s']!r},{e.get('delay_min_s', math.nan)!r},"
                        f"{e.get('delay_median_s', math.nan)!r},{e['samples']},{int(bool(e['converged']))}\n")
            return e

        try:
            if self.console is not None:
                self.console.print(f"onboard: measuring the ground's clock at {ep} ...", highlight=False)
            if not client.wait_converged(self.rt.clock_timeout_s):
                e = client.estimate()
                raise StartError(f"realtime: the ground's clock at {ep} did not converge within "
                                 f"{self.rt.clock_timeout_s:g} s ({e['samples']} exchanges, {e['timeouts']} timeouts; "
                                 f"is the ground running `vitlctl fly ... runtime.roles=[ground]`?)")
            e = log_clock(0.0)
            offset = skew + e["offset_s"]  # this machine's monotonic clock to the ground's
            self.clock_estimate = {"offset_s": e["offset_s"], "uncertainty_s": e["uncertainty_s"]}
            watch = ClockWatch(e["offset_s"], self.rt.clock_drift_max_s, CLOCK_STALE_S)
            if self.console is not None:
                self.console.print(f"onboard: the ground's clock is {1e3 * e['offset_s']:+.3f} +- "
                                   f"{1e3 * e['uncertainty_s']:.3f} ms from ours; starting "
                                   f"{', '.join(self.children)}", highlight=False)
            for ch in self.children.values():
                ch.spec.clock_offset_s = offset
                self._start(ch)
            next_log = time.monotonic() + 1.0

            def flight_t() -> float:  # the flight's time on the ground's clock; -1 before the start
                return -1.0 if t0 is None else time.monotonic() + offset - t0
            while True:
                for _topic, msg in control.drain():
                    if msg.kind == "start":
                        t0 = float(msg.detail)
                    elif msg.kind == "stop" and stopping is None:
                        stopping = time.monotonic()
                for topic, msg in status.drain():
                    if topic.startswith("status.") and msg.t >= 0:
                        self.status[msg.role] = msg.values
                    elif topic == "events" and msg.kind in FLIGHT_ENDS:
                        reason = msg.kind
                if time.monotonic() >= next_log:
                    next_log += 1.0
                    for kind, detail in watch.update(log_clock(flight_t())):  # the offset watched all flight
                        self.events.append((flight_t(), kind, detail))
                        log.warning("onboard: %s", detail)
                        if self.console is not None:
                            self.console.print(f"t = {flight_t():7.2f} s  {kind}: {detail}", highlight=False)
                alive = [n for n, ch in self.children.items() if ch.proc.is_alive()]
                if not alive:
                    break
                if stopping is not None and time.monotonic() - stopping > RECORDER_STOP_TIMEOUT_S:
                    for n in alive:  # the ground said stop long ago: nothing of ours outlives the flight
                        os.kill(self.children[n].proc.pid, signal.SIGKILL)
                    break
                for name, ch in self.children.items():
                    if ch.proc.is_alive() or name in lost or stopping is not None:
                        continue
                    runs = ch.spec.process.role.runs
                    if runs == "instance" and t0 is not None and ch.restarts < self.rt.max_restarts:
                        ch.restarts += 1
                        ch.spec.t0 = t0
                        self.events.append((flight_t(), "restart",
                                            f"{name} exited with code {ch.proc.exitcode}; restart {ch.restarts}"))
                        self._start(ch)
                    else:
                        lost.add(name)
                        self.events.append((flight_t(), "process_lost",
                                            f"{name} exited with code {ch.proc.exitcode}"))
                time.sleep(0.05)
        finally:
            for ch in self.children.values():
                if ch.proc is not None:
                    ch.proc.join(timeout=5.0)
                    if ch.proc.is_alive():
                        ch.proc.kill()
            self.clock_estimate.update({k: v for k, v in client.estimate().items() if k != "age_s"})
            if watch is not None:
                self.clock_estimate["watch"] = watch.summary()
            client.stop()
            track.close()
            ctx.destroy(linger=0)
        return SupervisorResult(reason, {n: ch.restarts for n, ch in self.children.items() if ch.restarts}, self.events,
                                self.status, {p.name: p.role.runs for p in self.procs}, clock=self.clock_estimate)

    def _event(self, ctl, now: float, kind: str, detail: str) -> None:
        """A supervisor's event: in the result, on the console's log and in the flight's log."""
        from vitlctl.messages import Event

        self.events.append((now, kind, detail))
        ctl.send("events", Event(now, kind, detail))
        if self.console is not None:
            self.console.print(f"t = {now:7.2f} s  {kind}: {detail}", highlight=False)

    def _inject(self, fault, now: float, ctl, no_restart: set[str]):
        """A process's fault (``faults``): SIGKILL the ground, an instance (every one: -1) or the recorder, or
        SIGSTOP the plant (returned with when to SIGCONT it)."""
        by_runs = {p.name: p for p in self.procs}
        if fault.kind == "plant_stall":
            plant = next(self.children[n] for n, p in by_runs.items()
                         if p.role.runs == "nodes" and p.role.ticked_by == "clock")
            os.kill(plant.proc.pid, signal.SIGSTOP)
            self._event(ctl, now, "fault_injected", f"plant_stall: {plant.name} stopped (SIGSTOP) for "
                                                    f"{fault.duration_s:g} s")
            return plant, now + fault.duration_s
        if fault.kind == "instance_kill":
            names = self.instances if fault.instance < 0 else [self.instances[fault.instance]]
            no_restart.update(names)
        else:
            names = [n for n, p in by_runs.items() if p.role.runs == {"ground_kill": "ground",
                                                                      "recorder_kill": "recorder"}[fault.kind]]
        for n in names:
            os.kill(self.children[n].proc.pid, signal.SIGKILL)
        self._event(ctl, now, "fault_injected", f"{fault.kind}: {', '.join(names)} killed (SIGKILL)")
        return None

    def _start_all(self, ctl, status) -> float:
        """Wait for every process's hello, then give them all the same t0."""
        from vitlctl.messages import Event

        # the processes started here and, on two machines, the vehicle's (a benchmark starts only some)
        waiting = set(self.children) | {p.name for p in self.procs if p.role.machine not in self.here}
        deadline = time.monotonic() + 120.0
        while waiting and time.monotonic() < deadline:
            for topic, msg in status.drain():
                if topic.startswith("status."):
                    waiting.discard(msg.role)
            dead = [n for n in waiting if n in self.children and not self.children[n].proc.is_alive()]
            if dead:
                ctl.send("control", Event(0.0, "stop", "supervisor"))
                raise StartError(f"realtime: {', '.join(dead)} exited while starting (see {self.run_dir}/*.crash.txt)")
            time.sleep(0.05)
        if waiting:
            ctl.send("control", Event(0.0, "stop", "supervisor"))
            remote = sorted(n for n in waiting if n not in self.children)
            elsewhere = (f" ({', '.join(remote)} run on the onboard machine: is `vitlctl fly ... runtime.roles=[onboard]` "
                         f"running there?)" if remote else "")
            raise StartError(f"realtime: {', '.join(sorted(waiting))} did not start within 120 s{elsewhere}")
        t0 = machine_time() + self.rt.start_delay_s
        for _ in range(5):
            ctl.send("control", Event(0.0, "start", repr(t0)))
            time.sleep(0.02)
        return t0

    def _shutdown(self, ctl, clock: _Clock) -> bool:
        """Stop the workers, then the recorder (it logs what is queued and closes the log); SIGKILL whatever has
        not stopped in time.  Returns whether the recorder had to be killed (its log then has no footer: it is read
        up to its last complete chunk, and the kill is an event of the run)."""
        from vitlctl.messages import Event

        workers = [s for n, s in self.children.items() if n != self.recorder]
        deadline = time.monotonic() + WORKER_STOP_TIMEOUT_S
        while any(s.proc.is_alive() for s in workers) and time.monotonic() < deadline:
            ctl.send("control", Event(clock.now(), "stop", "supervisor"))
            time.sleep(0.1)
        for s in workers:
            if s.proc.is_alive():
                s.proc.kill()
            s.proc.join(timeout=5)
        rec = self.children[self.recorder]
        deadline = time.monotonic() + RECORDER_STOP_TIMEOUT_S
        while rec.proc.is_alive() and time.monotonic() < deadline:
            ctl.send("control", Event(clock.now(), "stop_recorder", "supervisor"))
            rec.proc.join(timeout=0.2)
        if not rec.proc.is_alive():
            return False
        rec.proc.kill()
        rec.proc.join(timeout=5)
        detail = (f"{rec.name} had not closed its log {RECORDER_STOP_TIMEOUT_S:g} s after the stop: killed (SIGKILL); "
                  f"its log is read up to its last complete chunk")
        self.events.append((clock.now(), "recorder_killed", detail))  # nobody is left to log it: metrics.json has it
        if self.console is not None:
            self.console.print(f"t = {clock.now():7.2f} s  recorder_killed: {detail}", highlight=False)
        return True

    def _progress_due(self):
        """Where the output is not a terminal (a log, a pipe), a progress line is due every ``run.progress_log_s`` of
        wall time (``run.progress`` false, 0 s or no console: never); a terminal has the live table instead."""
        from vitlctl.console import Every

        run = self.cfg.run
        if self.console is None or self.console.is_terminal or not run.progress:
            return lambda: False
        return Every(run.progress_log_s)

    def progress_line(self, now: float) -> str:
        """The flight in one line, from the processes' latest status: ``t = 20.0/102.0 s  leg1  fixes 95  delay p50
        112 ms  restarts 0`` (what is not known yet is left out)."""
        from vitlctl.console import flight_line

        fc = next((v for v in self.status.values() if "phase" in v), {})
        line = flight_line(now, max(float(fc.get("end_s", now)), now), str(fc.get("phase", "starting")),
                           fc.get("fixes"), math.nan)
        if "delay_p50_s" in fc:
            line += f"  delay p50 {1e3 * fc['delay_p50_s']:.0f} ms"
        restarts = sum(s.restarts for s in self.children.values())
        if restarts:
            line += f"  restarts {restarts}"
        return line

    def _table(self, clock: _Clock):
        from rich.table import Table

        t = Table(title=f"vitlctl realtime  t = {clock.now():7.2f} s", expand=False)
        for col in ("process", "state", "figures"):
            t.add_column(col)
        for name, s in self.children.items():
            alive = s.proc is not None and s.proc.is_alive()
            vals = self.status.get(name, {})
            shown = ", ".join(
                f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in vals.items() if not isinstance(v, dict)
            )
            state = "running" if alive else "stopped"
            if s.restarts:
                state += f" (restarted {s.restarts})"
            t.add_row(name, state, shown)
        return t

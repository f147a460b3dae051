"""The real-time runtime's plumbing: endpoints, the shared wall clock, the bus of one process, a child's start.
"""

from __future__ import annotations

import signal
import time
from dataclasses import dataclass
from typing import Any

from vitlctl.config.runtime import RealtimeRuntimeConfig

SUPERVISOR = "supervisor"  # the supervisor's endpoint (control messages): base_port; the graph's processes follow


def endpoints(cfg: RealtimeRuntimeConfig, procs) -> dict[str, str]:
    """Where each process publishes: the supervisor at ``base_port``, the graph's processes (``graph.processes``)
    at the ports after it, in graph order, each on the host of its role's machine."""
    host = {"ground": cfg.ground_host, "onboard": cfg.onboard_host}
    eps = {SUPERVISOR: f"tcp://{cfg.ground_host}:{cfg.base_port}"}
    for i, p in enumerate(procs, start=1):
        eps[p.name] = f"tcp://{host[p.role.machine]}:{cfg.base_port + i}"
    return eps


def _bind_probe(host: str, port: int) -> OSError | None:
    """Bind ``host:port`` as ZeroMQ would (``SO_REUSEADDR``: only a live listener blocks); the error, or None."""
    import socket

    try:
        family, _, _, _, addr = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
    except socket.gaierror as exc:
        return exc
    with socket.socket(family, socket.SOCK_STREAM) as sk:
        sk.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sk.bind(addr)
        except OSError as exc:
            return exc
    return None


def ports_in_use(cfg: RealtimeRuntimeConfig, procs) -> list[str]:
    """The endpoints this machine binds (``local_machines``) whose TCP port something here already holds
    (another real-time run)."""
    import errno

    here = local_machines(cfg)
    machine = {SUPERVISOR: "ground", **{p.name: p.role.machine for p in procs}}
    busy = []
    for name, ep in endpoints(cfg, procs).items():
        if machine[name] not in here:
            continue
        host, _, port = ep.removeprefix("tcp://").rpartition(":")
        exc = _bind_probe(host, int(port))
        if exc is not None and exc.errno == errno.EADDRINUSE:  # another error is the host's (host_problem)
            busy.append(f"{port} ({name})")
    return busy


def host_problem(host: str) -> str | None:
    """Why processes cannot bind ``host`` here (every process runs on the supervisor's machine), or None."""
    import errno
    import socket

    exc = _bind_probe(host, 0)
    if exc is None:
        return None
    if isinstance(exc, socket.gaierror):
        return f"{host!r} is not an address (cannot resolve it: {exc.strerror})"
    if exc.errno == errno.EADDRNOTAVAIL:
        return f"{host} is not an address of this machine"
    return f"cannot bind {host} ({exc.strerror})"


def clock_endpoint(cfg: RealtimeRuntimeConfig) -> str:
    """Where the ground's clock service listens (two machines, ``vitlctl hw check``): ``base_port - 1``."""
    return f"tcp://{cfg.ground_host}:{cfg.base_port - 1}"


def kill_endpoint(cfg: RealtimeRuntimeConfig) -> str:
    """Where ``vitlctl kill`` publishes the kill: ``base_port - 2`` on the ground host.  Every process listens to
    it beside the supervisor, so a kill reaches the flight computer whatever the supervisor is doing."""
    return f"tcp://{cfg.ground_host}:{cfg.base_port - 2}"


def local_machines(cfg: RealtimeRuntimeConfig) -> tuple[str, ...]:
    """The machines whose processes this command starts (``runtime.roles``; none given: both)."""
    return tuple(cfg.roles) or ("ground", "onboard")


def key_names(procs) -> list[str]:
    """Whose key pairs a run needs: the supervisor's and each process's (``<name>.key`` / ``.key_secret``)."""
    return [SUPERVISOR, *(p.name for p in procs)]


def check_endpoints(cfg: RealtimeRuntimeConfig, procs) -> None:
    """Before any process starts: the hosts are this machine's, the CURVE keys are there when an endpoint is not
    loopback (or a keys folder is given), the ports are free.  Each problem is a one-line ``ConfigError``."""
    from vitlctl.config import ConfigError
    from vitlctl.transport import TransportError, check_keys_dir, is_loopback

    here = local_machines(cfg)
    for key in (f"{m}_host" for m in here):
        problem = host_problem(getattr(cfg, key))
        if problem:
            raise ConfigError(f"runtime.{key}: {problem}")
    names = [n for n in key_names(procs) if n == SUPERVISOR and "ground" in here
             or any(p.name == n and p.role.machine in here for p in procs)]  # this machine's key pairs
    if cfg.curve.keys_dir:
        try:
            check_keys_dir(cfg.curve.keys_dir, names)
        except TransportError as exc:
            raise ConfigError(f"runtime.curve.keys_dir: {exc}") from None
    else:
        for key in ("ground_host", "onboard_host"):
            host = getattr(cfg, key)
            if not is_loopback(f"tcp://{host}:0"):
                raise ConfigError(
                    f"runtime.{key}={host} is not loopback, so every process needs a CURVE key pair: set "
                    f"runtime.curve.keys_dir to a folder made by `vitlctl keys generate DIR` (pairs for "
                    f"{', '.join(names)})")
    busy = ports_in_use(cfg, procs)
    if busy:
        raise ConfigError(f"runtime.base_port: port{'s' if len(busy) > 1 else ''} {', '.join(busy)} already in use "
                          f"(another real-time run?); pick another base, e.g. runtime.base_port={cfg.base_port + 100}")


@dataclass
class ProcessSpec:
    """Everything a child needs: picklable, so children can be spawned (not forked)."""

    process: Any  # the graph.Process it runs (its name, its role, which instance)
    config: Any  # the typed VitlConfig
    endpoints: dict[str, str]
    t0: float  # monotonic time of t = 0
    run_dir: str = ""
    graph: Any = None  # the flight graph (graph.Graph) and its processes, as the supervisor loaded them
    procs: tuple = ()
    scripted: bool = False  # benchmarks: the ground's camera flies the mission's path instead of following Vicon
    rt_granted: int = 0  # the SCHED_FIFO priority the OS granted the process (set in the child)
    segment: int = 0  # the recorder: which log segment it writes (a restarted one writes flight.<k>.mcap)
    clock_offset_s: float = 0.0  # set_clock_offset's value for this process (its machine's, see there)
    preflight: tuple = (False, "the preflight check did not run")  # (passed, reason): what arming waits for

    @property
    def name(self) -> str:
        return self.process.name

    @property
    def instance(self) -> int:
        return self.process.instance


def _keys(cfg: RealtimeRuntimeConfig, name: str = SUPERVISOR, eps: dict[str, str] | None = None):
    """Process ``name``'s CURVE keys (``eps``: the run's endpoints, whose processes' public keys it checks
    publishers by), or None without a keys folder (loopback only)."""
    from vitlctl.transport import CurveKeys

    if not cfg.curve.keys_dir:
        return None
    return CurveKeys(cfg.curve.keys_dir, name, {ep: n for n, ep in (eps or {}).items()})


_CLOCK_OFFSET_S = 0.0  # this process's machine clock less its monotonic clock (set_clock_offset)


def set_clock_offset(offset_s: float) -> None:
    """Where this process's flight clock stands against its monotonic clock: ``runtime.clock_skew_s`` on the
    ground (which leads), that plus the measured ground-onboard offset on the vehicle, so that both machines'
    processes count flight time from the same t0 of the ground's clock."""
    global _CLOCK_OFFSET_S
    _CLOCK_OFFSET_S = float(offset_s)


def machine_time() -> float:
    """This machine's clock as the flight reads it: monotonic plus its offset [s]."""
    return time.monotonic() + _CLOCK_OFFSET_S


class _Clock:
    def __init__(self, t0: float):
        self.t0 = t0

    def now(self) -> float:
        return time.monotonic() + _CLOCK_OFFSET_S - self.t0

    def sleep_until(self, t: float) -> None:
        d = t - self.now()
        if d > 0:
            time.sleep(d)


class WallBus:
    """The Bus of one process: local delivery, the process's PUB socket, real delays."""

    def __init__(self, nodes, pub, clock: _Clock):
        self.subs: dict[str, list] = {}
        for n in nodes:
            for topic in n.subscribes:
                self.subs.setdefault(topic, []).append(n)
        self.pub = pub
        self.clock = clock
        self.now = 0.0
        self._delayed: list = []
        self._seq = 0

    def publish(self, topic: str, msg: Any, delay_s: float = 0.0) -> None:
        if delay_s > 0.0:
            import heapq

            self._seq += 1
            heapq.heappush(self._delayed, (self.clock.now() + delay_s, self._seq, topic, msg))
            return
        self.deliver_local(topic, msg)
        self.pub.send(topic, msg)

    def deliver_local(self, topic: str, msg: Any, t: float | None = None) -> None:
        """To this process's nodes, as arriving at ``t`` (default: the bus's time, the tick's)."""
        t = self.now if t is None else t
        for n in self.subs.get(topic, ()):
            n.on_message(topic, msg, t)

    def flush_due(self) -> None:
        import heapq

        now = self.clock.now()
        while self._delayed and self._delayed[0][0] <= now:
            _, _, topic, msg = heapq.heappop(self._delayed)
            self.deliver_local(topic, msg)
            self.pub.send(topic, msg)


def _set_priority(spec: ProcessSpec) -> None:
    """The role's scheduling: niced off the 200 Hz path; SCHED_FIFO on it where the OS grants it (else normal
    scheduling, and the process's status says ``rt_priority: 0``)."""
    import os

    role = spec.process.role
    if role.nice:
        os.nice(role.nice)
    spec.rt_granted = 0
    if role.rt_priority and hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(role.rt_priority))
            spec.rt_granted = role.rt_priority
        except (PermissionError, OSError):
            pass


def _child_setup(spec: ProcessSpec, hwm: int = 0):
    """Common start of every child: ignore Ctrl-C (the supervisor stops us), open the sockets (with this process's
    own CURVE key pair where the run has keys).  ``hwm``: the publisher's queue limit per subscriber (ZeroMQ
    takes a socket's limit when it binds: it cannot be lowered afterwards); 0: the transport's default."""
    from vitlctl.transport import DEFAULT_HWM, AuthContext, Publisher, Subscriber

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    set_clock_offset(spec.clock_offset_s)
    _set_priority(spec)
    ctx = AuthContext()
    rt = spec.config.runtime
    keys = _keys(rt, spec.name, spec.endpoints)
    if keys is not None:
        keys.servers[kill_endpoint(rt)] = SUPERVISOR  # `vitlctl kill` speaks as the supervisor (the operator's)
    pub = Publisher(ctx, spec.endpoints[spec.name], keys, hwm=hwm or DEFAULT_HWM)
    control = Subscriber(ctx, [spec.endpoints[SUPERVISOR], kill_endpoint(rt)], ["control"], keys)
    return ctx, pub, control, keys


def _wait_for_start(pub, control, role: str) -> float:
    """Say hello until the supervisor sends ``start``; returns t0 (monotonic time of t = 0)."""
    from vitlctl.messages import Status

    while True:
        pub.send(f"status.{role}", Status(-1.0, role, {"ready": True}))
        for _topic, msg in control.drain():
            if msg.kind == "start":
                return float(msg.detail)
            if msg.kind == "stop":
                raise SystemExit(0)
        time.sleep(0.05)


def _stop_requested(control) -> bool:
    for topic, msg in control.drain():
        if msg.kind == "stop":
            return True
    return False


def _status(pub, clock: _Clock, role: str, values: dict) -> None:
    """A process's status, with the CPU seconds it has used (``cpu_s``: its share of the machine)."""
    from vitlctl.messages import Status

    pub.send(f"status.{role}", Status(clock.now(), role, {**values, "cpu_s": time.process_time()}))


def free_base_port(span: int = 21) -> int:
    """A base port whose slots (base .. base + span - 1) are all free on 127.0.0.1 now."""
    import random
    import socket

    for _ in range(100):
        base = random.randrange(20000, 30000, 32)
        socks = []
        try:
            for port in range(base, base + span):
                s = socket.socket()
                socks.append(s)
                s.bind(("127.0.0.1", port))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free range of ports on 127.0.0.1")


def send_kill(cfg: RealtimeRuntimeConfig, for_s: float = 2.0, by: str = "console") -> int:
    """Publish the kill at ``kill_endpoint`` every 50 ms for ``for_s`` (a subscriber reconnects within 0.1 s);
    returns how many went out.  Speaks as the supervisor where the run has CURVE keys.  A port held by another
    ``vitlctl kill`` is a one-line ``TransportError``."""
    from vitlctl.messages import Event
    from vitlctl.transport import AuthContext, Publisher

    ctx = AuthContext()
    try:
        pub = Publisher(ctx, kill_endpoint(cfg), _keys(cfg, SUPERVISOR))
        sent = 0
        end = time.monotonic() + for_s
        while time.monotonic() < end:
            pub.send("control", Event(-1.0, "kill", by))
            sent += 1
            time.sleep(0.05)
        return sent
    finally:
        ctx.destroy(linger=200)

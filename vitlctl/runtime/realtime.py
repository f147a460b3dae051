"""Real-time executor: the flight as separate OS processes on the wall clock, talking over ZeroMQ.

Processes (roles of ``pipelines/vitl.yaml``; the nodes are the same classes
simulated time runs):

``plant``       simulated vehicle, IMU and Vicon at 200 Hz (the stand-in for the
                physical quadrotor and motion capture)
``ground``      mocap relay and renderer: renders each grid frame from the latest
                Vicon pose and sends it through the link emulator (WiFi latency,
                jitter, loss) to its estimator instance
``instance-k``  one pose-estimator instance per process, on its share of the
                staggered frames; a frame that arrives while it is busy is dropped
                and counted
``fc``          the flight computer: mission, estimator (DKF) and controller,
                driven by the IMU stream
``recorder``    subscribes to every topic and writes the run's MCAP
supervisor      this process: starts everything, shows live status, restarts a
                dead estimator instance, stops everything at mission end or on
                Ctrl-C, then evaluates the log exactly as simulated time does

All processes share ``time.monotonic()`` (one machine); the run's clock is
``monotonic() - t0`` with ``t0`` chosen by the supervisor.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vitlctl.config.runtime import RealtimeRuntimeConfig

# --------------------------------------------------------------------------- endpoints

SLOTS = {"plant": 0, "ground": 1, "fc": 2, "supervisor": 3, "recorder": 4}
INSTANCE_SLOT0 = 10


def endpoints(cfg: RealtimeRuntimeConfig, instances: int) -> dict[str, str]:
    """Where each process publishes."""
    g, o, b = cfg.ground_host, cfg.onboard_host, cfg.base_port
    eps = {
        "plant": f"tcp://{g}:{b + SLOTS['plant']}",
        "ground": f"tcp://{g}:{b + SLOTS['ground']}",
        "fc": f"tcp://{o}:{b + SLOTS['fc']}",
        "supervisor": f"tcp://{g}:{b + SLOTS['supervisor']}",
        "recorder": f"tcp://{g}:{b + SLOTS['recorder']}",
    }
    for k in range(instances):
        eps[f"instance-{k}"] = f"tcp://{o}:{b + INSTANCE_SLOT0 + k}"
    return eps


def ports_in_use(cfg: RealtimeRuntimeConfig, instances: int) -> list[str]:
    """The endpoints whose TCP port something on this machine already holds (another real-time run)."""
    import socket

    busy = []
    for name, ep in endpoints(cfg, instances).items():
        host, _, port = ep.removeprefix("tcp://").rpartition(":")
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sk:
            sk.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as ZeroMQ binds: only a live listener blocks
            try:
                sk.bind((host, int(port)))
            except OSError:
                busy.append(f"{port} ({name})")
    return busy


class RealtimeRuntime:
    """Builds nothing itself: ``vitlctl.pipeline`` hands it the typed config to run as processes."""

    def __init__(self, cfg: RealtimeRuntimeConfig):
        self.cfg = cfg
        self.dt_s = cfg.dt_s


# --------------------------------------------------------------------------- process plumbing


@dataclass
class ProcessSpec:
    """Everything a child needs: picklable, so children can be spawned (not forked)."""

    role: str
    config: Any  # the typed VitlConfig
    endpoints: dict[str, str]
    t0: float  # monotonic time of t = 0
    instance: int = -1
    run_dir: str = ""


def _keys(cfg: RealtimeRuntimeConfig):
    from vitlctl.transport import CurveKeys

    if cfg.curve.secret_file and cfg.curve.server_public_file:
        return CurveKeys(cfg.curve.secret_file, cfg.curve.server_public_file)
    return None


class _Clock:
    def __init__(self, t0: float):
        self.t0 = t0

    def now(self) -> float:
        return time.monotonic() - self.t0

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

    def deliver_local(self, topic: str, msg: Any) -> None:
        for n in self.subs.get(topic, ()):
            n.on_message(topic, msg, self.now)

    def flush_due(self) -> None:
        import heapq

        now = self.clock.now()
        while self._delayed and self._delayed[0][0] <= now:
            _, _, topic, msg = heapq.heappop(self._delayed)
            self.deliver_local(topic, msg)
            self.pub.send(topic, msg)


def _child_setup(spec: ProcessSpec):
    """Common start of every child: ignore Ctrl-C (the supervisor stops us), open the sockets."""
    import zmq

    from vitlctl.transport import Publisher, Subscriber

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    ctx = zmq.Context()
    rt = spec.config.runtime
    keys = _keys(rt)
    me = "ground" if spec.role == "ground-scripted" else spec.role if spec.instance < 0 else f"instance-{spec.instance}"
    pub = Publisher(ctx, spec.endpoints[me], keys) if me in spec.endpoints else None
    control = Subscriber(ctx, [spec.endpoints["supervisor"]], ["control"], keys)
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
    from vitlctl.messages import Status

    pub.send(f"status.{role}", Status(clock.now(), role, values))


# --------------------------------------------------------------------------- plant


def run_plant(spec: ProcessSpec) -> None:
    """Plant nodes (hardware plugin) on 200 Hz wall-clock ticks; commands arrive from the fc."""
    from vitlctl.config import build
    from vitlctl.graph import ship_pose
    from vitlctl.transport import Subscriber
    from vitlctl.vehicle import Quadrotor

    ctx, pub, control, keys = _child_setup(spec)
    cfg = spec.config
    rt = cfg.runtime
    vehicle = Quadrotor(cfg.vehicle)
    from vitlctl.nodes.mission import plan

    traj = plan(cfg.mission, vehicle.gear_height)
    start = np.array([cfg.mission.start_xy_m[0], cfg.mission.start_xy_m[1], vehicle.gear_height])
    hw = build(cfg.hardware, vehicle=vehicle, ship=ship_pose(cfg), dt_s=rt.dt_s, substeps=1, start_xyz=start,
               yaw_rad=traj.yaw_rad, seed=cfg.seed)
    nodes = list(hw.nodes().values())
    cmd = Subscriber(ctx, [spec.endpoints["fc"]], ["command"], keys)
    clock = _Clock(_wait_for_start(pub, control, "plant"))
    bus = WallBus(nodes, pub, clock)
    k = 0
    late = 0
    status_every = max(1, int(round(1.0 / (rt.status_rate_hz * rt.dt_s))))
    while True:
        t_tick = k * rt.dt_s
        clock.sleep_until(t_tick)
        bus.now = t_tick
        for topic, msg in cmd.drain():
            bus.deliver_local(topic, msg)
        if clock.now() - t_tick > rt.dt_s:
            late += 1
        for n in nodes:
            n.tick(t_tick, bus)
        bus.flush_due()
        k += 1
        if k % status_every == 0:
            _status(pub, clock, "plant", {"ticks": k, "late_ticks": late})
            if _stop_requested(control):
                break
    ctx.destroy(linger=200)


# --------------------------------------------------------------------------- ground


def run_ground(spec: ProcessSpec) -> None:
    """Renders each grid frame from the latest Vicon pose; the link emulator delivers it to its instance."""
    from vitlctl.config import build
    from vitlctl.core.scheduling import GridScheduler
    from vitlctl.messages import Image
    from vitlctl.nodes.estimators import marker_to_body_in_ship
    from vitlctl.graph import ship_pose
    from vitlctl.seeding import component_rng
    from vitlctl.transport import LinkEmulator, LinkModel, Subscriber
    from vitlctl.vehicle import Quadrotor
    from vitlctl.scene.camera import Camera
    from vitlctl.frames import Pose

    from vitlctl.core import so3

    ctx, pub, control, keys = _child_setup(spec)
    cfg = spec.config
    rt = cfg.runtime
    vehicle = Quadrotor(cfg.vehicle)
    ship = ship_pose(cfg)
    renderer = build(cfg.renderer, camera=Camera.from_config(cfg.camera))
    cam = renderer.camera
    sched = GridScheduler(cfg.scheduling.rate_hz, cfg.scheduling.instances, t0=cfg.scheduling.start_s)
    link = LinkEmulator(LinkModel(rt.link.latency_s, rt.link.jitter_s, rt.link.loss), component_rng(cfg.seed, "link"))
    mocap = Subscriber(ctx, [spec.endpoints["plant"]], ["mocap"], keys)
    rng = component_rng(cfg.seed, "ground-render")
    renderer.render(cam.pose_in_ship(Pose(np.eye(3), np.array([0.0, 0.0, 1.0]))))  # compile and warm up
    clock = _Clock(_wait_for_start(pub, control, "ground"))
    latest = None
    scripted = None
    if spec.role == "ground-scripted":
        # Benchmarks: the camera flies the mission's trajectory (looped) instead of following Vicon.
        from vitlctl.nodes.mission import plan

        scripted = plan(cfg.mission, vehicle.gear_height)
    rendered = 0
    skipped = 0
    render_s: list[float] = []
    next_status = 0.0
    while True:
        now = clock.now()
        for _topic, msg in mocap.drain():
            latest = msg
        if scripted is not None:
            from vitlctl.messages import MocapPose

            smp = scripted.sample([now % scripted.duration_s])
            r_wb = ship.R @ so3.from_rpy(0.0, 0.0, scripted.yaw_rad)
            latest = MocapPose(now, ship.R @ smp.pos[0] + ship.p + r_wb @ vehicle.marker_offset, r_wb)
        if latest is not None:
            due = sched.due(now)
            # Frames whose grid slot passed while the ground was busy are skipped, not rendered late:
            # a late frame would only carry old data into growing delay.
            skipped += max(0, len(due) - 1)
            for j, k, _tg in due[-1:]:
                x, r = marker_to_body_in_ship(latest.p, latest.R, vehicle.marker_offset, ship)
                T_SC = cam.pose_in_ship(Pose(r, x))
                t_r = time.perf_counter()
                frame = renderer.render(T_SC, rng)
                render_s.append(time.perf_counter() - t_r)
                rendered += 1
                link.push(clock.now(), f"image.{k}", Image(latest.t, j, k, frame.image, T_SC.p, T_SC.R))
        for topic, msg in link.due(clock.now()):
            pub.send(topic, msg)
        if now >= next_status:
            next_status = now + 1.0 / rt.status_rate_hz
            rs = np.asarray(render_s[-50:]) if render_s else np.zeros(1)
            _status(pub, clock, "ground", {"rendered": rendered, "skipped": skipped, "link_queue": link.depth,
                                           "link_lost": link.lost,
                                           "render_ms": float(rs.mean() * 1e3)})
            if _stop_requested(control):
                break
        nxt = [sched.grid_time(sched.next_frame), next_status]
        if link.next_due() is not None:
            nxt.append(link.next_due())
        clock.sleep_until(min(min(nxt), clock.now() + 0.002))
    ctx.destroy(linger=200)


# --------------------------------------------------------------------------- estimator instance


def run_instance(spec: ProcessSpec) -> None:
    """One estimator instance: take a frame, estimate, publish the fix; frames that came while busy are dropped."""
    from vitlctl.transport import Subscriber

    ctx, pub, control, keys = _child_setup(spec)
    cfg = spec.config
    rt = cfg.runtime
    k = spec.instance
    estimator = make_instance_estimator(cfg, k)
    images = Subscriber(ctx, [spec.endpoints["ground"]], [f"image.{k}"], keys)
    clock = _Clock(spec.t0) if spec.t0 > 0 else _Clock(_wait_for_start(pub, control, f"instance-{k}"))
    done = dropped = nofix = 0
    service: list[float] = []
    next_status = 0.0
    while True:
        m = images.recv(timeout_ms=50)
        now = clock.now()
        if m is not None:
            _topic, img = m
            t_start = time.perf_counter()
            fix = estimator(img)
            service.append(time.perf_counter() - t_start)
            if fix is None:
                nofix += 1
            else:
                pub.send("fix", fix)
                done += 1
            dropped += len(images.drain())  # they arrived while this instance was busy
        if now >= next_status:
            next_status = now + 1.0 / rt.status_rate_hz
            sv = np.asarray(service[-20:]) if service else np.zeros(1)
            _status(pub, clock, f"instance-{k}", {"fixes": done, "dropped": dropped, "no_fix": nofix,
                                                  "service_ms": float(sv.mean() * 1e3)})
            if _stop_requested(control):
                break
    ctx.destroy(linger=200)


def make_instance_estimator(cfg, instance: int):
    """``estimate(image) -> PoseMeasurement | None`` for the configured perception option.

    The option's own ``make_estimator`` (the one its simulated-time node runs)
    builds the per-frame estimator; an emulated one (``perception=oracle``) is
    held for the option's inference time, as the network would hold the instance.
    """
    import importlib
    import sys

    from vitlctl.scene.camera import Camera
    from vitlctl.seeding import component_rng

    pc = cfg.perception
    module, _, name = pc._target_.rpartition(".")
    node_cls = getattr(importlib.import_module(module), name)
    rng = component_rng(cfg.seed, f"perception-instance-{instance}")
    est = node_cls.make_estimator(pc, Camera.from_config(cfg.camera), rng)
    if "torch" in sys.modules:  # a learned estimator: each instance gets the runtime's intra-op threads
        sys.modules["torch"].set_num_threads(cfg.runtime.torch_threads)

    def estimate(img):
        t_end = time.perf_counter()
        if est.emulated:  # the instance is busy for the option's inference time
            t_end += max(0.0, pc.inference_s + pc.inference_jitter_s * rng.standard_normal())
        fix = est.estimate(img.t, instance, img.p_SC, img.R_SC, img.pixels if est.needs_pixels else None)
        while time.perf_counter() < t_end:
            time.sleep(min(0.005, max(0.0, t_end - time.perf_counter())))
        return fix

    return estimate


# --------------------------------------------------------------------------- flight computer


def run_fc(spec: ProcessSpec) -> None:
    """Mission, estimator and controller, ticked by each IMU sample (as flight software is)."""
    from vitlctl.config import build
    from vitlctl.core.trajectory import Trajectory  # noqa: F401 - typing only
    from vitlctl.messages import Event
    from vitlctl.nodes.base import ticks_per_period
    from vitlctl.nodes.mission import MissionNode, plan
    from vitlctl.nodes.safety import SafetyNode
    from vitlctl.graph import SAFETY_PERIOD_S, ship_pose
    from vitlctl.scene.camera import Camera
    from vitlctl.transport import Subscriber
    from vitlctl.vehicle import Quadrotor

    ctx, pub, control, keys = _child_setup(spec)
    cfg = spec.config
    rt = cfg.runtime
    vehicle = Quadrotor(cfg.vehicle)
    camera = Camera.from_config(cfg.camera)
    traj = plan(cfg.mission, vehicle.gear_height)
    mission = MissionNode(cfg.mission, traj, rt.dt_s, vehicle.gear_height)
    estimator = build(cfg.estimator, vehicle=vehicle, ship=ship_pose(cfg), period_s=rt.dt_s, camera=camera)
    controller = build(cfg.controller, vehicle=vehicle)
    failsafe = build(cfg.failsafe, period_s=rt.dt_s)
    safety = SafetyNode(cfg.run.abort_tracking_error_m, period_s=SAFETY_PERIOD_S)
    nodes = [mission, estimator, failsafe, controller, safety]  # the graph's onboard order
    schedule = ticks_per_period(nodes, rt.dt_s)
    wanted = sorted((set(estimator.subscribes) | set(safety.subscribes) | {"imu"}) - {"desired"})
    plant_sub = Subscriber(ctx, [spec.endpoints["plant"]], wanted, keys)
    inst_eps = [ep for name, ep in spec.endpoints.items() if name.startswith("instance-")]
    fix_sub = Subscriber(ctx, inst_eps, ["fix"], keys)
    clock = _Clock(_wait_for_start(pub, control, "fc"))
    bus = WallBus(nodes, pub, clock)
    fix_delays: list[float] = []
    misses = 0
    samples = 0
    next_status = 0.0
    finished = False
    while True:
        for _topic, fix in fix_sub.drain():
            fix_delays.append(clock.now() - fix.t)  # capture -> arrival at the filter
            bus.deliver_local("fix", fix)
        m = plant_sub.recv(timeout_ms=20)
        if m is not None:
            topic, msg = m
            if topic != "imu":
                bus.deliver_local(topic, msg)
            else:
                bus.now = msg.t
                bus.deliver_local("imu", msg)
                for n, every in schedule:  # the IMU sample is the tick: k = its index on the 200 Hz grid
                    if round(msg.t / rt.dt_s) % every == 0:
                        n.tick(msg.t, bus)
                samples += 1
                if clock.now() - msg.t > 2 * rt.dt_s:  # the command left more than a period after it was due
                    misses += 1
                if not finished and mission.complete(msg.t):
                    finished = True
                    if mission.failsafe is not None:
                        pub.send("events", Event(msg.t, "failsafe_landed", mission.failsafe.detail))
                    else:
                        pub.send("events", Event(msg.t, "mission_complete", "the mission's last phase ended"))
        now = clock.now()
        if now >= next_status:
            next_status = now + 1.0 / rt.status_rate_hz
            d = np.asarray(fix_delays) if fix_delays else np.zeros(0)
            vals = {"imu_samples": samples, "deadline_misses_200hz": misses, "fixes": int(d.size),
                    "phase": mission.phase}
            if d.size:
                vals.update({"delay_mean_s": float(d.mean()), "delay_p50_s": float(np.percentile(d, 50)),
                             "delay_p95_s": float(np.percentile(d, 95))})
            if hasattr(estimator, "summary"):
                vals["estimator"] = estimator.summary()
            vals["failsafe"] = failsafe.summary()
            vals["safety"] = safety.summary()
            _status(pub, clock, "fc", vals)
            stop = False
            for _topic, cm in control.drain():
                if cm.kind == "stop":
                    stop = True
                elif cm.kind == "land":  # the operator's Land: finish the move, hover, land there
                    mission.request_land()
            if stop:
                break
    ctx.destroy(linger=200)


# --------------------------------------------------------------------------- recorder


def run_recorder(spec: ProcessSpec) -> None:
    """Subscribes to every process and logs every message with its arrival time."""
    from vitlctl.records.mcap_log import McapWriterTap
    from vitlctl.transport import Subscriber

    ctx, pub, control, keys = _child_setup(spec)
    eps = [ep for name, ep in spec.endpoints.items() if name != "recorder"]
    sub = Subscriber(ctx, eps, [""], keys, hwm=200000)
    tap = McapWriterTap(Path(spec.run_dir) / "flight.mcap", viz_rate_hz=spec.config.run.viz_rate_hz)
    t0 = _wait_for_start(pub, control, "recorder")
    clock = _Clock(t0)
    try:
        while True:
            m = sub.recv(timeout_ms=100)
            if m is None:
                continue
            topic, msg = m
            if topic.startswith("status.") and msg.t < 0:
                continue  # hellos before the start
            if topic == "control" and msg.kind == "stop_recorder":
                for topic2, msg2 in sub.drain():
                    tap(topic2, msg2, clock.now())
                break
            tap(topic, msg, clock.now())
    finally:
        tap.close()
        ctx.destroy(linger=0)


# --------------------------------------------------------------------------- supervisor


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
    _die_with_supervisor()
    try:
        globals()[target](spec)
    except Exception:  # noqa: BLE001 - a child's crash is reported by the supervisor, with its traceback in the log
        path = Path(spec.run_dir) / f"{spec.role}{'' if spec.instance < 0 else '-' + str(spec.instance)}.crash.txt"
        path.write_text(traceback.format_exc())
        raise SystemExit(1) from None


@dataclass
class Supervised:
    name: str
    target: str
    spec: ProcessSpec
    proc: Any = None
    restarts: int = 0


class _TapFeed:
    """A thread that subscribes to the processes and hands every message to taps (the GUI's buffer)."""

    def __init__(self, ctx, eps: list[str], keys, clock: _Clock, taps):
        import threading

        self._args = (ctx, eps, keys)
        self.clock = clock
        self.taps = tuple(taps)
        self.delivered = 0
        self.tap_errors = 0  # a tap that raised is counted and logged once; the feed and the flight go on
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="vitl-tap-feed", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        from vitlctl.transport import Subscriber

        ctx, eps, keys = self._args
        sub = Subscriber(ctx, eps, [""], keys, hwm=20000)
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

    def __init__(self, typed_cfg, run_dir: Path, console=None):
        self.cfg = typed_cfg
        self.rt: RealtimeRuntimeConfig = typed_cfg.runtime
        self.run_dir = Path(run_dir)
        self.console = console
        self.n = int(typed_cfg.scheduling.instances)
        self.eps = endpoints(self.rt, self.n)
        self.ctx_mp = mp.get_context("spawn")
        self.children: dict[str, Supervised] = {}
        self.events: list[tuple[float, str, str]] = []
        self.status: dict[str, dict] = {}

    def _start(self, s: Supervised) -> None:
        s.proc = self.ctx_mp.Process(target=_child_main, args=(s.target, s.spec), name=f"vitlctl-{s.name}", daemon=False)
        s.proc.start()

    def run(self, kill_instance_at: tuple[int, float] | None = None, taps: tuple = (), control=None) -> dict:
        """Fly; returns the supervisor's counters (restarts, stop reason).  ``kill_instance_at`` is for tests.

        ``taps`` are called with every message the processes publish (a subscriber
        thread; a slow tap only delays that thread, never a flight process);
        ``control`` (a ``FlightControl``) is polled for Land (sent to the flight
        computer) and Abort (the flight stops as ``aborted``).
        """
        import zmq

        from vitlctl.messages import Event
        from vitlctl.nodes.safety import FLIGHT_ENDS
        from vitlctl.transport import Publisher, Subscriber

        mk = lambda role, inst=-1: ProcessSpec(role, self.cfg, self.eps, -1.0, inst, str(self.run_dir))  # noqa: E731
        self.children["recorder"] = Supervised("recorder", "run_recorder", mk("recorder"))
        self.children["plant"] = Supervised("plant", "run_plant", mk("plant"))
        self.children["ground"] = Supervised("ground", "run_ground", mk("ground"))
        for k in range(self.n):
            self.children[f"instance-{k}"] = Supervised(f"instance-{k}", "run_instance", mk("instance", k))
        self.children["fc"] = Supervised("fc", "run_fc", mk("fc"))
        ctx = zmq.Context()
        keys = _keys(self.rt)
        ctl = Publisher(ctx, self.eps["supervisor"], keys)
        status = Subscriber(ctx, [ep for n, ep in self.eps.items() if n != "supervisor"], ["status.", "events"], keys)
        time.sleep(0.2)  # let the subscriptions reach the children's publishers
        for s in self.children.values():
            self._start(s)
        t0 = self._start_all(ctl, status)
        for s in self.children.values():
            s.spec.t0 = t0  # a restarted instance joins the running clock
        clock = _Clock(t0)
        feed = _TapFeed(ctx, [ep for n, ep in self.eps.items() if n != "recorder"], keys,
                        clock, taps) if taps else None
        reason = "max_duration"
        live = None
        if self.rt.show_status and self.console is not None:
            from rich.live import Live

            live = Live(self._table(clock), console=self.console, refresh_per_second=4, transient=False)
            live.start()
        killed = False
        prev_sigint = signal.getsignal(signal.SIGINT)
        interrupted = [False]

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
                if control is not None and control.abort_requested:
                    reason = "aborted"
                if (reason in (*FLIGHT_ENDS, "aborted") or interrupted[0]
                        or now > self.rt.max_duration_s):
                    if interrupted[0]:
                        reason = "interrupted"
                    break
                if control is not None and control.land_requested:
                    control.land_requested = False
                    ctl.send("control", Event(now, "land", "operator"))
                if kill_instance_at is not None and not killed and now >= kill_instance_at[1]:
                    victim = self.children[f"instance-{kill_instance_at[0]}"]
                    os.kill(victim.proc.pid, signal.SIGKILL)
                    killed = True
                for name, s in self.children.items():
                    if s.proc.is_alive():
                        continue
                    if name.startswith("instance-") and s.restarts < self.rt.max_restarts:
                        s.restarts += 1
                        detail = f"{name} exited with code {s.proc.exitcode}; restart {s.restarts}"
                        self.events.append((now, "restart", detail))
                        ctl.send("events", Event(now, "restart", detail))
                        self._start(s)
                    elif not name.startswith("instance-"):
                        reason = f"{name}_died"
                        break
                if reason.endswith("_died"):
                    break
                if live is not None:
                    live.update(self._table(clock))
                time.sleep(0.05)
        finally:
            signal.signal(signal.SIGINT, prev_sigint)
            if live is not None:
                live.update(self._table(clock))
                live.stop()
                self.console.print()
            self._shutdown(ctl, clock)
            for topic, msg in status.drain():  # each process's last status, sent as it stopped
                if topic.startswith("status.") and msg.t >= 0:
                    self.status[msg.role] = msg.values
            if feed is not None:
                feed.stop()
            ctx.destroy(linger=0)
        return {"stop_reason": reason, "restarts": {n: s.restarts for n, s in self.children.items() if s.restarts},
                "events": self.events, "status": self.status}

    def _start_all(self, ctl, status) -> float:
        """Wait for every process's hello, then give them all the same t0."""
        from vitlctl.messages import Event

        waiting = set(self.children)
        deadline = time.monotonic() + 120.0
        while waiting and time.monotonic() < deadline:
            for topic, msg in status.drain():
                if topic.startswith("status."):
                    waiting.discard(msg.role)
            dead = [n for n in waiting if not self.children[n].proc.is_alive()]
            if dead:
                ctl.send("control", Event(0.0, "stop", "supervisor"))
                raise RuntimeError(f"realtime: {', '.join(dead)} exited while starting (see {self.run_dir}/*.crash.txt)")
            time.sleep(0.05)
        if waiting:
            ctl.send("control", Event(0.0, "stop", "supervisor"))
            raise RuntimeError(f"realtime: {', '.join(sorted(waiting))} did not start within 120 s")
        t0 = time.monotonic() + self.rt.start_delay_s
        for _ in range(5):
            ctl.send("control", Event(0.0, "start", repr(t0)))
            time.sleep(0.02)
        return t0

    def _shutdown(self, ctl, clock: _Clock) -> None:
        from vitlctl.messages import Event

        workers = [s for n, s in self.children.items() if n != "recorder"]
        deadline = time.monotonic() + 10.0
        while any(s.proc.is_alive() for s in workers) and time.monotonic() < deadline:
            ctl.send("control", Event(clock.now(), "stop", "supervisor"))
            time.sleep(0.1)
        for s in workers:
            if s.proc.is_alive():
                s.proc.kill()
            s.proc.join(timeout=5)
        rec = self.children["recorder"]
        deadline = time.monotonic() + 30.0
        while rec.proc.is_alive() and time.monotonic() < deadline:
            ctl.send("control", Event(clock.now(), "stop_recorder", "supervisor"))
            rec.proc.join(timeout=0.2)
        if rec.proc.is_alive():
            rec.proc.kill()
            rec.proc.join(timeout=5)

    def _table(self, clock: _Clock):
        from rich.table import Table

        t = Table(title=f"vitlctl realtime  t = {clock.now():7.2f} s", expand=False)
        for col in ("process", "state", "figures"):
            t.add_column(col)
        for name, s in self.children.items():
            alive = s.proc is not None and s.proc.is_alive()
            vals = self.status.get(name, {})
            shown = ", ".join(
                f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in vals.items() if k != "estimator"
            )
            state = "running" if alive else "stopped"
            if s.restarts:
                state += f" (restarted {s.restarts})"
            t.add_row(name, state, shown)
        return t


# --------------------------------------------------------------------------- inference benchmark


class _Stream:
    """Ground (camera flying the mission), N instances and optionally the plant + FC, with this process as the sink."""

    def __init__(self, cfg, run_dir: Path, with_fc: bool):
        self.cfg = cfg
        self.n = int(cfg.scheduling.instances)
        self.sup = Supervisor(cfg, Path(run_dir), console=None)
        self.with_fc = with_fc

    def __enter__(self):
        import zmq

        from vitlctl.transport import Publisher, Subscriber

        sup, cfg, n = self.sup, self.cfg, self.n
        names = ["ground"] + [f"instance-{k}" for k in range(n)] + (["plant", "fc"] if self.with_fc else [])
        mk = lambda role, inst=-1: ProcessSpec(role, cfg, sup.eps, -1.0, inst, str(sup.run_dir))  # noqa: E731
        sup.children = {"ground": Supervised("ground", "run_ground", mk("ground-scripted"))}
        for k in range(n):
            sup.children[f"instance-{k}"] = Supervised(f"instance-{k}", "run_instance", mk("instance", k))
        if self.with_fc:
            sup.children["plant"] = Supervised("plant", "run_plant", mk("plant"))
            sup.children["fc"] = Supervised("fc", "run_fc", mk("fc"))
        self.ctx = zmq.Context()
        keys = _keys(cfg.runtime)
        self.ctl = Publisher(self.ctx, sup.eps["supervisor"], keys)
        self.status = Subscriber(self.ctx, [sup.eps[x] for x in names], ["status."], keys)
        self.fixes = Subscriber(self.ctx, [sup.eps[f"instance-{k}"] for k in range(n)], ["fix"], keys)
        time.sleep(0.2)
        for c in sup.children.values():
            sup._start(c)
        self.clock = _Clock(sup._start_all(self.ctl, self.status))
        return self

    def poll_status(self) -> None:
        for topic, msg in self.status.drain():
            if topic.startswith("status.") and msg.t >= 0:
                self.sup.status[msg.role] = msg.values

    def rss_mb(self) -> dict[str, float]:
        """Resident memory of each process [MB] (from /proc)."""
        out = {}
        page = os.sysconf("SC_PAGE_SIZE") / 1e6
        for name, c in self.sup.children.items():
            try:
                out[name] = int(open(f"/proc/{c.proc.pid}/statm").read().split()[1]) * page
            except (OSError, ValueError, IndexError):
                out[name] = float("nan")
        return out

    def __exit__(self, *exc):
        from vitlctl.messages import Event

        workers = list(self.sup.children.values())
        deadline = time.monotonic() + 10.0
        while any(w.proc.is_alive() for w in workers) and time.monotonic() < deadline:
            self.ctl.send("control", Event(0.0, "stop", "bench"))
            time.sleep(0.1)
        for w in workers:
            if w.proc.is_alive():
                w.proc.kill()
            w.proc.join(timeout=5)
        self.ctx.destroy(linger=0)
        return False


def bench_inference(typed_cfg, instances: list[int], duration_s: float, run_dir: Path, warmup_s: float = 3.0,
                    progress=None) -> dict:
    """Fix rate and delay of N staggered estimator instances, without and with the flight controller.

    For each N the ground renders frames along the mission (looped) on a grid
    fast enough to keep every instance busy (``scheduling.rate_hz``), N
    instance processes estimate, and this process, in the filter's seat,
    times each fix from capture to arrival.  "with FC" also runs the plant
    and the flight computer (DKF + controller at 200 Hz) beside them, as on
    the vehicle.  Returns ``{"rows": [{"instances", "with_fc", "frequency_hz",
    "delay_s", "delay_p95_s", ...}]}``.
    """
    import dataclasses as dc

    rows = []
    for n in instances:
        for with_fc in (False, True):
            cfg = dc.replace(typed_cfg, scheduling=dc.replace(typed_cfg.scheduling, instances=n))
            with _Stream(cfg, run_dir, with_fc) as st:
                caps, arrivals = [], []
                end = warmup_s + duration_s
                while st.clock.now() < end:
                    m = st.fixes.recv(timeout_ms=50)
                    now = st.clock.now()
                    if m is not None and now >= warmup_s:
                        caps.append(m[1].t)
                        arrivals.append(now)
                    if progress is not None:
                        progress(n, with_fc, min(1.0, now / end))
                st.poll_status()
                status = dict(st.sup.status)
            arr = np.asarray(arrivals)
            delay = arr - np.asarray(caps) if arr.size else np.zeros(0)
            inst = [status.get(f"instance-{k}", {}) for k in range(n)]
            rows.append({
                "instances": n,
                "with_fc": with_fc,
                "frequency_hz": float(arr.size / duration_s),
                "delay_s": float(delay.mean()) if delay.size else float("nan"),
                "delay_p50_s": float(np.percentile(delay, 50)) if delay.size else float("nan"),
                "delay_p95_s": float(np.percentile(delay, 95)) if delay.size else float("nan"),
                "service_ms_mean": float(np.mean([i.get("service_ms", np.nan) for i in inst])),
                "fixes": int(arr.size),
                "dropped_frames": int(sum(i.get("dropped", 0) for i in inst)),
                "fc_deadline_misses": int(status.get("fc", {}).get("deadline_misses_200hz", 0)) if with_fc else 0,
            })
    return {"rows": rows, "duration_s": duration_s, "commanded_rate_hz": float(typed_cfg.scheduling.rate_hz)}


def soak(typed_cfg, duration_s: float, window_s: float, run_dir: Path, progress=None) -> dict:
    """Run the staggered instances and the flight computer at the commanded rate for a long time.

    Per window: achieved fix rate, delay mean and p95, dropped frames, and the
    resident memory of every process; plus the linear trend of each over the
    run (per hour), which should be nil: the grid holds the rate and nothing
    accumulates.
    """
    windows = []
    interrupted = False
    with _Stream(typed_cfg, run_dir, with_fc=True) as st:
        caps, arrivals = [], []
        w_start = 0.0
        try:
            while st.clock.now() < duration_s:
                m = st.fixes.recv(timeout_ms=50)
                now = st.clock.now()
                if m is not None:
                    caps.append(m[1].t)
                    arrivals.append(now)
                if now - w_start >= window_s:
                    st.poll_status()
                    arr = np.asarray(arrivals)
                    d = arr - np.asarray(caps) if arr.size else np.zeros(0)
                    inst = [st.sup.status.get(f"instance-{k}", {}) for k in range(st.n)]
                    windows.append({
                        "t_end_s": now,
                        "frequency_hz": float(arr.size / (now - w_start)),
                        "delay_mean_s": float(d.mean()) if d.size else float("nan"),
                        "delay_p95_s": float(np.percentile(d, 95)) if d.size else float("nan"),
                        "dropped_total": int(sum(i.get("dropped", 0) for i in inst)),
                        "rss_mb": st.rss_mb(),
                    })
                    caps, arrivals = [], []
                    w_start = now
                    if progress is not None:
                        progress(min(1.0, now / duration_s), windows[-1])
        except KeyboardInterrupt:  # Ctrl-C: keep the windows measured so far
            interrupted = True

    def trend(values):
        """Slope per hour over the windows that measured the value (a window with no fix has no delay)."""
        t = np.array([w["t_end_s"] for w in windows]) / 3600.0
        v = np.asarray(values, dtype=float)
        ok = np.isfinite(v)
        return float(np.polyfit(t[ok], v[ok], 1)[0]) if ok.sum() >= 3 else float("nan")

    rss_total = [sum(v for v in w["rss_mb"].values() if v == v) for w in windows]
    return {
        "commanded_rate_hz": float(typed_cfg.scheduling.rate_hz),
        "instances": int(typed_cfg.scheduling.instances),
        "duration_s": duration_s,
        "interrupted": interrupted,
        "window_s": window_s,
        "windows": windows,
        "trend_per_hour": {
            "frequency_hz": trend([w["frequency_hz"] for w in windows]),
            "delay_mean_s": trend([w["delay_mean_s"] for w in windows]),
            "rss_total_mb": trend(rss_total),
        },
    }

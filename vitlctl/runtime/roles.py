"""The real-time processes, one function per kind of role (``runs:`` in the graph): a role's nodes, the ground's
renderer, an estimator instance, the recorder.

A node process (the plant, the flight computer) runs the nodes the flight graph
gives its role (``vitlctl.graph``), subscribed to exactly the topics that cross roles.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from vitlctl.runtime.wall import (
    ProcessSpec,
    WallBus,
    _child_setup,
    _Clock,
    _status,
    _stop_requested,
    _wait_for_start,
)


def _role_nodes(spec: ProcessSpec):
    """This process's nodes (its role's in the graph) and a subscriber group per set of other processes, for
    exactly the topics its nodes read that other roles write."""
    from vitlctl.graph import build_nodes, inputs, make_faults, role_nodes, writers

    cfg, graph, procs = spec.config, spec.graph, list(spec.procs)
    # a process's fault (kill, stall) is the supervisor's to inject; the others ride on the nodes as in simulated time
    _vehicle, _trajectory, built = build_nodes(cfg, graph, cfg.runtime.dt_s, role_nodes(graph, spec.process.role.name),
                                               faults=make_faults(cfg, emulate_processes=False))
    by_endpoint: dict[tuple[str, ...], set[str]] = {}
    for topic, nodes in inputs(graph, built).items():
        for w in nodes:
            eps = tuple(spec.endpoints[name] for name in writers(graph, procs, w))
            by_endpoint.setdefault(eps, set()).add(topic)
    return built, by_endpoint


def _writer_endpoints(spec: ProcessSpec, topic: str) -> list[str]:
    """The endpoints of the processes whose nodes write ``topic``."""
    from vitlctl.graph import writers

    graph, procs = spec.graph, list(spec.procs)
    names = {w for g in graph.nodes if topic in g.writes and not g.runs_as for w in writers(graph, procs, g.name)}
    if not names:
        raise RuntimeError(f"{spec.name}: no process of the graph writes {topic!r}")
    return [spec.endpoints[n] for n in sorted(names)]


class _NoSend:
    """A publisher that sends nothing (a stalled process catching up: its outputs would be stamped in the past)."""

    @staticmethod
    def send(topic, msg) -> None:
        pass


IMU_GAP_TICKS = 4  # a node process ticked by the IMU ticks on the wall clock after this many periods without a sample
RUNNERS = {"nodes": "run_nodes", "ground": "run_ground", "instance": "run_instance", "recorder": "run_recorder"}


def _freeze_garbage() -> None:
    """Collect once and move everything alive now (modules, compiled code, the nodes) out of the cyclic
    collector's reach (``gc.freeze``): a full collection in flight then walks only what the flight allocated,
    instead of stalling a 200 Hz loop for tens of milliseconds."""
    import gc

    gc.collect()
    gc.freeze()


def _summaries(nodes) -> dict:
    """Each node's ``summary()`` by node name (in its process's status: what metrics.json reports)."""
    return {n.name: n.summary() for n in nodes if hasattr(n, "summary")}


def _subscribers(ctx, by_endpoint, keys) -> list[tuple[frozenset, Any]]:
    """``(topics, Subscriber)`` per group of publishing processes."""
    from vitlctl.transport import Subscriber

    return [(frozenset(topics), Subscriber(ctx, list(eps), sorted(topics), keys)) for eps, topics in by_endpoint.items()]


def run_nodes(spec: ProcessSpec) -> None:
    """The graph's nodes of this process's role, ticked on the 5 ms grid: by the wall clock (``ticked_by:
    clock``, the plant) or by each IMU sample that arrives (``ticked_by: imu``, the flight computer, whose
    cycle the IMU clocks, as on the vehicle).  The process that runs the mission also ends the flight when the
    mission's last phase ends and takes the operator's Land."""
    from vitlctl.messages import Event
    from vitlctl.nodes.safety import KILLED, kill_nodes
    from vitlctl.nodes.base import ticks_per_period
    from vitlctl.nodes.mission import MissionNode

    ctx, pub, control, keys = _child_setup(spec)
    cfg = spec.config
    rt = cfg.runtime
    name = spec.name
    built, by_endpoint = _role_nodes(spec)
    nodes = list(built.values())
    schedule = ticks_per_period(nodes, rt.dt_s)
    mission = next((n for n in nodes if isinstance(n, MissionNode)), None)
    by_imu = spec.process.role.ticked_by == "imu"
    if by_imu and not any("imu" in topics for topics in by_endpoint.values()):  # ticks it though no node reads it
        by_endpoint.setdefault(tuple(_writer_endpoints(spec, "imu")), set()).add("imu")
    subs = _subscribers(ctx, by_endpoint, keys)
    tick_sub = next((sub for topics, sub in subs if "imu" in topics), None) if by_imu else None
    others = [sub for _topics, sub in subs if sub is not tick_sub]
    for n in nodes:  # a motor output arms only once this machine's preflight check passed (run.preflight)
        if callable(getattr(n, "set_preflight", None)):
            n.set_preflight(lambda: spec.preflight)
    for n in nodes:  # load compiled code now, not in the flight's first ticks (and open the devices)
        n.warm_up()
    _freeze_garbage()
    clock = _Clock(_wait_for_start(pub, control, name))
    bus = WallBus(nodes, pub, clock)
    fix_delays: list[float] = []
    k = ticks = late = gap_ticks = caught_up_ticks = 0
    catching_up = False
    queued: list = []  # (stamp, topic, msg, arrival) while catching up
    last_tick = None
    finished = False
    killed: list[str] = []
    next_status = 0.0

    def tick(t: float, index: int) -> None:
        nonlocal ticks, finished
        bus.now = t
        for n, every in schedule:
            if index % every == 0:
                n.tick(t, bus)
        ticks += 1
        ended = None if finished or mission is None else mission.end_reason(t)
        if ended:
            finished = True
            detail = mission.failsafe.detail if mission.failsafe is not None else "the mission's last phase ended"
            pub.send("events", Event(t, ended, detail))

    try:
        while True:
            if not by_imu:
                clock.sleep_until(k * rt.dt_s)
                if not catching_up and clock.now() - k * rt.dt_s > IMU_GAP_TICKS * rt.dt_s:
                    # resuming from a stall (SIGSTOP, faults=plant_stall): the ticks it missed are run now, each on the
                    # inputs that had come by its time (the physics flew on under the commands), and what they would
                    # send, stamped in the past, is dropped, as a stalled sensor driver resumes at the present
                    catching_up = True
            for sub in others:
                for topic, msg in sub.drain():
                    arrival = clock.now()
                    if topic == "fix":
                        fix_delays.append(arrival - msg.t)  # capture -> arrival at the filter
                    if catching_up:  # what came while the process was stopped, applied in its time order
                        queued.append((float(getattr(msg, "t", 0.0)), topic, msg, arrival))
                        continue
                    bus.deliver_local(topic, msg, arrival)  # as it arrived: a fix stamped later was never captured
            if by_imu:
                m = tick_sub.recv(timeout_ms=20)
                if m is not None:
                    topic, msg = m
                    if topic == "imu":
                        bus.now = msg.t
                    bus.deliver_local(topic, msg)
                    if topic == "imu":
                        last_tick = msg.t
                        tick(msg.t, round(msg.t / rt.dt_s))  # the sample is the tick: its index on the 5 ms grid
                        if clock.now() - msg.t > 2 * rt.dt_s:  # the command left more than a period after it was due
                            late += 1
                elif last_tick is not None and clock.now() - last_tick > IMU_GAP_TICKS * rt.dt_s:
                    # no IMU sample: the nodes tick on the wall clock meanwhile (the failsafe's IMU watchdog, the
                    # filter's bridge over the gap), on the 5 ms grid
                    k_now = int(clock.now() / rt.dt_s)
                    last_tick = k_now * rt.dt_s
                    bus.now = last_tick
                    tick(last_tick, k_now)
                    gap_ticks += 1
            else:
                behind = clock.now() - k * rt.dt_s
                if behind > rt.dt_s and not catching_up:
                    late += 1
                t_k = k * rt.dt_s
                if catching_up:
                    queued.sort(key=lambda q: q[0])
                    while queued and queued[0][0] <= t_k:
                        _t, topic, msg, arrival = queued.pop(0)
                        bus.deliver_local(topic, msg, arrival)
                    if behind <= 2 * rt.dt_s:  # caught up: what is left is delivered as it came
                        catching_up = False
                        for _t, topic, msg, arrival in queued:
                            bus.deliver_local(topic, msg, arrival)
                        queued.clear()
                    else:
                        caught_up_ticks += 1
                        saved, bus.pub = bus.pub, _NoSend
                        tick(t_k, k)
                        bus.pub = saved
                        k += 1
                        continue
                tick(t_k, k)
                bus.flush_due()
                k += 1
            now = clock.now()
            stop = False
            for _topic, cm in control.drain():  # every turn: a kill acts within a tick
                if cm.kind == "stop":
                    stop = True
                elif cm.kind == "land" and mission is not None:  # the operator's Land: finish the move, hover, land
                    mission.request_land()
                elif cm.kind == "kill" and not killed:
                    killed = kill_nodes(nodes, now, cm.detail)
                    if killed:
                        bus.publish("events", Event(now, KILLED, f"motors cut ({cm.detail}): {', '.join(killed)}"))
            if stop:  # the devices close before the last status, which then says how they were left
                for n in nodes:
                    if callable(getattr(n, "close", None)):
                        n.close()
            if now >= next_status or stop:  # the last status goes out as it stops: its nodes' final summaries
                next_status = now + 1.0 / rt.status_rate_hz
                vals: dict = ({"imu_samples": ticks - gap_ticks, "deadline_misses_200hz": late,
                               "imu_gap_ticks": gap_ticks}
                              if by_imu else {"ticks": ticks, "late_ticks": late, "caught_up_ticks": caught_up_ticks})
                if fix_delays:
                    d = np.asarray(fix_delays)
                    vals.update({"fixes": int(d.size), "delay_mean_s": float(d.mean()),
                                 "delay_p50_s": float(np.percentile(d, 50)),
                                 "delay_p95_s": float(np.percentile(d, 95))})
                vals["t_s"] = now  # flight time of this status: how long it flew, even where the log stopped short
                vals["queue_dropped"] = sum(sub.dropped for _topics, sub in subs)  # the queue limits' drops, counted
                if mission is not None:
                    vals["phase"] = mission.phase
                    vals["end_s"] = mission.end_s + mission.t_offset  # the mission's end in flight time (progress)
                vals.update(_summaries(nodes))
                if spec.process.role.rt_priority:
                    vals["rt_priority"] = spec.rt_granted  # 0: the OS did not grant SCHED_FIFO
                if spec.clock_offset_s:
                    vals["clock_offset_s"] = spec.clock_offset_s  # its machine's clock to the flight's (two machines)
                _status(pub, clock, name, vals)
            if stop:
                break
    finally:  # whatever ended the loop (a stop, an exception): the devices are released
        for n in nodes:
            if callable(getattr(n, "close", None)):
                n.close()
    ctx.destroy(linger=200)


def run_ground(spec: ProcessSpec) -> None:
    """Renders each grid frame from the latest Vicon pose (or, where the hardware option has a camera in use, takes
    the camera's newest frame, stamped with its capture time); the link emulator delivers it to its instance."""
    from vitlctl.config import build, target_of
    from vitlctl.core import so3
    from vitlctl.core.scheduling import GridScheduler
    from vitlctl.frames import Pose
    from vitlctl.graph import ship_pose
    from vitlctl.messages import Image
    from vitlctl.nodes.estimators import marker_to_body_in_ship
    from vitlctl.scene.camera import Camera
    from vitlctl.seeding import component_rng
    from vitlctl.transport import IMAGE_HWM, LinkEmulator, LinkModel, Subscriber
    from vitlctl.vehicle import Quadrotor

    ctx, pub, control, keys = _child_setup(spec, IMAGE_HWM)  # frames of ~0.9 MB: seconds of them, not GB
    cfg = spec.config
    rt = cfg.runtime
    vehicle = Quadrotor(cfg.vehicle)
    ship = ship_pose(cfg)
    cam = Camera.from_config(cfg.camera)
    frames = getattr(target_of(cfg.hardware), "frame_source", None)  # a real camera instead of the renderer
    source = frames(cfg.hardware) if frames is not None else None
    renderer = build(cfg.renderer, camera=cam) if source is None else None
    sched = GridScheduler(cfg.scheduling.rate_hz, cfg.scheduling.instances, t0=cfg.scheduling.start_s)
    link = LinkEmulator(LinkModel(rt.link.latency_s, rt.link.jitter_s, rt.link.loss), component_rng(cfg.seed, "link"))
    fault = cfg.faults
    blackout = ((fault.at_s, fault.at_s + fault.duration_s) if fault.kind == "link_blackout"
                else (float("inf"), float("inf")))
    mocap = Subscriber(ctx, _writer_endpoints(spec, "mocap"), ["mocap"], keys)
    rng = component_rng(cfg.seed, "ground-render")
    if source is None:
        renderer.render(cam.pose_in_ship(Pose(np.eye(3), np.array([0.0, 0.0, 1.0]))))  # compile and warm up
    else:
        source.start()  # opens it and waits for its first frame (a one-line error where it cannot)
    _freeze_garbage()
    clock = _Clock(_wait_for_start(pub, control, spec.name))
    latest = None
    scripted = None
    if spec.scripted:
        # Benchmarks: the camera flies the mission's trajectory (looped) instead of following Vicon.
        from vitlctl.nodes.mission import plan

        scripted = plan(cfg.mission, vehicle.gear_height)
    rendered = 0
    skipped = 0
    stale = 0  # camera: grid slots with no frame newer than the last one sent
    last_frame = -1
    render_s: list[float] = []
    next_status = 0.0
    try:
        while True:
            now = clock.now()
            for _topic, msg in mocap.drain():
                latest = msg
            if scripted is not None:
                from vitlctl.messages import MocapPose

                smp = scripted.sample([now % scripted.duration_s])
                r_wb = ship.R @ so3.from_rpy(0.0, 0.0, scripted.yaw_rad)
                latest = MocapPose(now, ship.R @ smp.pos[0] + ship.p + r_wb @ vehicle.marker_offset, r_wb)
            if latest is not None or source is not None:
                due = sched.due(now)
                # Frames whose grid slot passed while the ground was busy are skipped, not rendered late:
                # a late frame would only carry old data into growing delay.
                skipped += max(0, len(due) - 1)
                for j, k, _tg in due[-1:]:
                    T_SC = None
                    if latest is not None:
                        x, r = marker_to_body_in_ship(latest.p, latest.R, vehicle.marker_offset, ship)
                        T_SC = cam.pose_in_ship(Pose(r, x))
                    t_r = time.perf_counter()
                    if source is None:
                        image = Image(latest.t, j, k, renderer.render(T_SC, rng).image, T_SC.p, T_SC.R)
                    else:  # the camera's newest frame, stamped with its capture on the run's clock; the pose, if any
                        f = source.latest_frame()
                        if f is None or f.index == last_frame:
                            stale += 1
                            continue
                        last_frame = f.index
                        t_run = f.t_host - (time.monotonic() - clock.now())
                        image = source.image(f, t_run, j, k, cam.width, cam.height, T_SC)
                    render_s.append(time.perf_counter() - t_r)
                    rendered += 1
                    sent = clock.now()
                    hold = blackout[1] if blackout[0] <= sent < blackout[1] else None  # faults=link_blackout
                    link.push(sent, f"image.{k}", image, hold_until=hold)
            for topic, msg in link.due(clock.now()):
                pub.send(topic, msg)
            if now >= next_status:
                next_status = now + 1.0 / rt.status_rate_hz
                rs = np.asarray(render_s[-50:]) if render_s else np.zeros(1)
                _status(pub, clock, spec.name, {"rendered": rendered, "skipped": skipped, "slots": sched.next_frame,
                                                "link_queue": link.depth,
                                               "link_lost": link.lost,
                                               "render_ms": float(rs.mean() * 1e3),
                                                "queue_dropped": mocap.dropped,
                                                **({} if source is None else {"camera_stale": stale,
                                                                              **_camera_counts(source)})})
                if _stop_requested(control):
                    break
            nxt = [sched.grid_time(sched.next_frame), next_status]
            if link.next_due() is not None:
                nxt.append(link.next_due())
            clock.sleep_until(min(min(nxt), clock.now() + 0.002))
    finally:  # whatever ended the loop: the camera is released
        if source is not None:
            source.close()
    ctx.destroy(linger=200)


def _camera_counts(source) -> dict:
    """A camera's counts for the ground's status (``camera_<name>``; its numbers only)."""
    return {f"camera_{k}": v for k, v in source.counts().items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


def run_instance(spec: ProcessSpec) -> None:
    """One estimator instance: take a frame, estimate, publish the fix; frames that came while busy are dropped."""
    from vitlctl.transport import IMAGE_HWM, Subscriber

    ctx, pub, control, keys = _child_setup(spec)
    cfg = spec.config
    rt = cfg.runtime
    k = spec.instance
    estimator = make_instance_estimator(cfg, k)
    plan = instance_faults(cfg, k)
    _freeze_garbage()
    grounds = [spec.endpoints[p.name] for p in spec.procs if p.role.runs == "ground"]
    images = Subscriber(ctx, grounds, [f"image.{k}"], keys, hwm=IMAGE_HWM)
    clock = _Clock(spec.t0) if spec.t0 > 0 else _Clock(_wait_for_start(pub, control, spec.name))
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
                for f, _delay in sorted(plan.fixes(fix, now, 0.0), key=lambda fd: fd[1]):  # a held burst: in order
                    pub.send("fix", f)
                done += 1
            dropped += len(images.drain())  # they arrived while this instance was busy
        if now >= next_status:
            next_status = now + 1.0 / rt.status_rate_hz
            sv = np.asarray(service[-20:]) if service else np.zeros(1)
            _status(pub, clock, spec.name, {"fixes": done, "dropped": dropped, "no_fix": nofix,
                                                  "service_ms": float(sv.mean() * 1e3),
                                                  "queue_dropped": images.dropped})
            if _stop_requested(control):
                break
    ctx.destroy(linger=200)


def instance_faults(cfg, instance: int):
    """The fault plan an instance applies to its fixes (``vitlctl.faults``): blackouts and clock jumps on every
    instance; bursts and first-fix faults on instance 0's fixes only (one burst, one first fix, as in simulated
    time); a link blackout is the ground's link's, kills are the supervisor's."""
    from dataclasses import replace

    from vitlctl.faults import FaultPlan

    fc = cfg.faults
    per_flight = ("outlier_burst", "out_of_order_burst", "bad_first_fix", "nan_first_fix")
    if fc.kind == "link_blackout" or (fc.kind in per_flight and instance != 0):
        fc = replace(fc, kind="none")
    return FaultPlan(fc, emulate_processes=False)


def make_instance_estimator(cfg, instance: int):
    """``estimate(image) -> PoseMeasurement | None`` for the configured perception option.

    The option's own ``make_estimator`` (the one its simulated-time node runs)
    builds the per-frame estimator; an emulated one (``perception=oracle``) is
    held for the option's inference time, as the network would hold the instance.
    """
    import sys

    from vitlctl.config import target_of
    from vitlctl.scene.camera import Camera
    from vitlctl.seeding import component_rng

    pc = cfg.perception
    rng = component_rng(cfg.seed, f"perception-instance-{instance}")
    est = target_of(pc).make_estimator(pc, Camera.from_config(cfg.camera), rng, cfg.renderer)
    if "torch" in sys.modules:  # a learned estimator: each instance gets the runtime's intra-op threads
        sys.modules["torch"].set_num_threads(cfg.runtime.torch_threads)
    est.warm_up()  # before the clock starts, not on the flight's first frame

    def estimate(img):
        t_end = time.perf_counter()
        if est.emulated:  # the instance is busy for the option's inference time
            t_end += max(0.0, pc.inference_s + pc.inference_jitter_s * rng.standard_normal())
        fix = est.estimate(img.t, instance, img.p_SC, img.R_SC, img.pixels if est.needs_pixels else None)
        while time.perf_counter() < t_end:
            time.sleep(min(0.005, max(0.0, t_end - time.perf_counter())))
        return fix

    return estimate


def recorder_subscribers(ctx, spec: ProcessSpec, keys):
    """The recorder's subscriptions to every other process: the renderers' (frames of ~0.9 MB) with a queue of
    ``IMAGE_HWM`` messages, the others' with ``DEFAULT_HWM``, so a recorder that falls behind holds tens of MB, not
    gigabytes; what the limits drop is counted (``dropped``)."""
    from vitlctl.transport import DEFAULT_HWM, IMAGE_HWM, Subscriber, Subscribers

    grounds = {p.name for p in spec.procs if p.role.runs == "ground"}
    eps = {name: ep for name, ep in spec.endpoints.items() if name != spec.name}
    frames = [ep for name, ep in eps.items() if name in grounds]
    rest = [ep for name, ep in eps.items() if name not in grounds]
    subs = [Subscriber(ctx, rest, [""], keys, hwm=DEFAULT_HWM)]
    if frames:
        subs.append(Subscriber(ctx, frames, [""], keys, hwm=IMAGE_HWM))
    return Subscribers(subs)


def run_recorder(spec: ProcessSpec) -> None:
    """Subscribes to every process and logs every message with its arrival time; runs the graph's recorder node
    over its writer (``/recording``: the log cannot be written, so the failsafe lands; the ``disk_full`` fault).
    Every ``run.log_fsync_s`` the log is pushed to the disk; its status (at the status rate, and a last one,
    ``final``, once the log is closed) has the node's summary and the messages the queue limits dropped before they
    reached it (``queue_dropped``, ``queue_dropped_by_topic``)."""
    from vitlctl.graph import build_nodes, make_faults, role_nodes
    from vitlctl.nodes.recorder import WriterSource
    from vitlctl.records.mcap_log import McapWriterTap

    ctx, pub, control, keys = _child_setup(spec)
    cfg = spec.config
    sub = recorder_subscribers(ctx, spec, keys)
    name = "flight.mcap" if spec.segment == 0 else f"flight.{spec.segment}.mcap"  # a restarted recorder: a new segment
    tap = McapWriterTap(Path(spec.run_dir) / name, viz_rate_hz=cfg.run.viz_rate_hz, fsync_s=cfg.run.log_fsync_s)
    _v, _t, built = build_nodes(cfg, spec.graph, cfg.runtime.dt_s, role_nodes(spec.graph, spec.process.role.name),
                                faults=make_faults(cfg, emulate_processes=False))
    nodes = list(built.values())  # the recorder node (a graph may give the role none)
    for n in nodes:
        if hasattr(n, "source"):
            n.source, n.path = WriterSource(tap.writer), str(tap.writer.path)
    t0 = spec.t0 if spec.t0 > 0 else _wait_for_start(pub, control, spec.name)
    clock = _Clock(t0)

    class _Bus:  # the recorder's own messages: out to the others, and into its log
        @staticmethod
        def publish(topic, msg, delay_s=0.0):
            pub.send(topic, msg)
            tap(topic, msg, clock.now())

    def status(final: bool) -> None:
        _status(pub, clock, spec.name, {**_summaries(nodes), "unrecorded": tap.writer.unrecorded,
                                        "messages": int(sum(tap.writer.counts.values())),
                                        "queue_dropped": sub.dropped, "queue_dropped_by_topic": sub.dropped_by_topic,
                                        "fsyncs": tap.writer.fsyncs,
                                        "final": final})

    next_tick = {id(n): 0.0 for n in nodes}
    next_status = 0.0
    try:
        while True:
            m = sub.recv(timeout_ms=20)
            now = clock.now()
            for n in nodes:
                if now >= next_tick[id(n)]:
                    next_tick[id(n)] = now + n.period_s
                    n.tick(now, _Bus)
            tap.writer.tick()
            if now >= next_status:  # what it has logged and dropped so far, should it be killed before its last
                next_status = now + 1.0 / cfg.runtime.status_rate_hz
                status(final=False)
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
        status(final=True)
        ctx.destroy(linger=200)

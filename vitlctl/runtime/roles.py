"""The real-time processes, one function per role: plant, ground, estimator instance, flight computer, recorder.

The plant and the flight computer run the nodes the flight graph gives their role
(``vitlctl.graph``), subscribed to exactly the topics that cross roles.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from vitlctl.runtime.wall import (
    ROLE_PROCESS,
    ProcessSpec,
    WallBus,
    _child_setup,
    _Clock,
    _status,
    _stop_requested,
    _wait_for_start,
)


def _role_nodes(spec: ProcessSpec, role: str):
    """This process's nodes (the graph's ``role``, perception excepted: the ground and the instances run it) and a
    subscriber per other process for exactly the topics they read that other roles write."""
    from vitlctl.graph import build_nodes, inputs, load_graph, role_nodes

    cfg = spec.config
    graph = load_graph(cfg.run.pipeline)
    _vehicle, _trajectory, built = build_nodes(cfg, graph, cfg.runtime.dt_s,
                                               role_nodes(graph, role, exclude=("perception",)))
    role_of = {n.name: n.role for n in graph.nodes}
    by_endpoint: dict[tuple[str, ...], set[str]] = {}
    for topic, writers in inputs(graph, built).items():
        for w in writers:
            if w == "perception":  # its fixes come from the estimator instances
                eps = tuple(ep for name, ep in spec.endpoints.items() if name.startswith("instance-"))
            else:
                eps = (spec.endpoints[ROLE_PROCESS[role_of[w]]],)
            by_endpoint.setdefault(eps, set()).add(topic)
    return built, by_endpoint


def _summaries(nodes) -> dict:
    """Each node's ``summary()`` by node name (in its process's status: what metrics.json reports)."""
    return {n.name: n.summary() for n in nodes if hasattr(n, "summary")}


def _subscribers(ctx, by_endpoint, keys) -> list[tuple[frozenset, Any]]:
    """``(topics, Subscriber)`` per group of publishing processes."""
    from vitlctl.transport import Subscriber

    return [(frozenset(topics), Subscriber(ctx, list(eps), sorted(topics), keys)) for eps, topics in by_endpoint.items()]


def run_plant(spec: ProcessSpec) -> None:
    """The graph's plant-role nodes (the hardware plugin's) on 200 Hz wall-clock ticks; commands from the fc."""
    from vitlctl.nodes.base import ticks_per_period

    ctx, pub, control, keys = _child_setup(spec)
    cfg = spec.config
    rt = cfg.runtime
    built, by_endpoint = _role_nodes(spec, "plant")
    nodes = list(built.values())
    schedule = ticks_per_period(nodes, rt.dt_s)
    subs = _subscribers(ctx, by_endpoint, keys)
    clock = _Clock(_wait_for_start(pub, control, "plant"))
    bus = WallBus(nodes, pub, clock)
    k = 0
    late = 0
    status_every = max(1, int(round(1.0 / (rt.status_rate_hz * rt.dt_s))))
    while True:
        t_tick = k * rt.dt_s
        clock.sleep_until(t_tick)
        bus.now = t_tick
        for _topics, sub in subs:
            for topic, msg in sub.drain():
                bus.deliver_local(topic, msg)
        if clock.now() - t_tick > rt.dt_s:
            late += 1
        for n, every in schedule:
            if k % every == 0:
                n.tick(t_tick, bus)
        bus.flush_due()
        k += 1
        if k % status_every == 0:
            _status(pub, clock, "plant", {"ticks": k, "late_ticks": late, **_summaries(nodes)})
            if _stop_requested(control):
                break
    ctx.destroy(linger=200)


def run_ground(spec: ProcessSpec) -> None:
    """Renders each grid frame from the latest Vicon pose; the link emulator delivers it to its instance."""
    from vitlctl.config import build
    from vitlctl.core import so3
    from vitlctl.core.scheduling import GridScheduler
    from vitlctl.frames import Pose
    from vitlctl.graph import ship_pose
    from vitlctl.messages import Image
    from vitlctl.nodes.estimators import marker_to_body_in_ship
    from vitlctl.scene.camera import Camera
    from vitlctl.seeding import component_rng
    from vitlctl.transport import LinkEmulator, LinkModel, Subscriber
    from vitlctl.vehicle import Quadrotor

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
    import sys

    from vitlctl.config import target_of
    from vitlctl.scene.camera import Camera
    from vitlctl.seeding import component_rng

    pc = cfg.perception
    rng = component_rng(cfg.seed, f"perception-instance-{instance}")
    est = target_of(pc).make_estimator(pc, Camera.from_config(cfg.camera), rng)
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


def run_fc(spec: ProcessSpec) -> None:
    """The graph's onboard nodes (mission, estimator, failsafe, controller, safety), ticked by each IMU sample."""
    from vitlctl.messages import Event
    from vitlctl.nodes.base import ticks_per_period

    ctx, pub, control, keys = _child_setup(spec)
    cfg = spec.config
    rt = cfg.runtime
    built, by_endpoint = _role_nodes(spec, "onboard")
    nodes = list(built.values())
    if "mission" not in built:
        raise RuntimeError("fc: the graph puts the mission on another role; the flight computer owns the mission")
    mission = built["mission"]
    schedule = ticks_per_period(nodes, rt.dt_s)
    by_endpoint.setdefault((spec.endpoints["plant"],), set()).add("imu")  # ticks it even if no node reads it
    subs = _subscribers(ctx, by_endpoint, keys)
    imu_sub = next(sub for topics, sub in subs if "imu" in topics)  # the IMU stream ticks the flight computer
    others = [sub for topics, sub in subs if "imu" not in topics]
    clock = _Clock(_wait_for_start(pub, control, "fc"))
    bus = WallBus(nodes, pub, clock)
    fix_delays: list[float] = []
    misses = 0
    samples = 0
    next_status = 0.0
    finished = False
    while True:
        for sub in others:
            for topic, msg in sub.drain():
                if topic == "fix":
                    fix_delays.append(clock.now() - msg.t)  # capture -> arrival at the filter
                bus.deliver_local(topic, msg)
        m = imu_sub.recv(timeout_ms=20)
        if m is not None:
            topic, msg = m
            if topic != "imu":
                bus.deliver_local(topic, msg)
            else:
                bus.now = msg.t
                bus.deliver_local("imu", msg)
                k = round(msg.t / rt.dt_s)  # the IMU sample is the tick: k = its index on the 200 Hz grid
                for n, every in schedule:
                    if k % every == 0:
                        n.tick(msg.t, bus)
                samples += 1
                if clock.now() - msg.t > 2 * rt.dt_s:  # the command left more than a period after it was due
                    misses += 1
                ended = None if finished else mission.end_reason(msg.t)
                if ended:
                    finished = True
                    detail = mission.failsafe.detail if mission.failsafe is not None else "the mission's last phase ended"
                    pub.send("events", Event(msg.t, ended, detail))
        now = clock.now()
        if now >= next_status:
            next_status = now + 1.0 / rt.status_rate_hz
            d = np.asarray(fix_delays) if fix_delays else np.zeros(0)
            vals = {"imu_samples": samples, "deadline_misses_200hz": misses, "fixes": int(d.size),
                    "phase": mission.phase}
            if d.size:
                vals.update({"delay_mean_s": float(d.mean()), "delay_p50_s": float(np.percentile(d, 50)),
                             "delay_p95_s": float(np.percentile(d, 95))})
            vals.update(_summaries(nodes))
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

"""The one place that wires a flight: builds every node from its config and runs the graph.

The process graph (``pipelines/<name>.yaml``) says which nodes exist, their
role and their order within a tick; this module builds each from its config
group via ``_target_``, checks the graph against what the nodes declare, and
hands the ordered nodes to the configured runtime.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from vitlctl import messages
from vitlctl.config import ConfigError, build, target_of, validate
from vitlctl.config.schema import VitlConfig
from vitlctl.core.trajectory import Trajectory
from vitlctl.evaluation import align, consistency_of, evaluate, nees_series
from vitlctl.graph import Graph, build_nodes, check_graph, flight_graph, make_faults
from vitlctl.nodes.base import Node
from vitlctl.nodes.mission import MissionNode
from vitlctl.nodes.safety import KILLED, SafetyNode, kill_nodes
from vitlctl.records import McapRecorder
from vitlctl.summaries import FilterSummary, as_json
from vitlctl.vehicle import Quadrotor



@dataclass
class Flight:
    cfg: VitlConfig
    vehicle: Quadrotor
    trajectory: Trajectory
    runtime: Any
    nodes: list[Node]
    mission: MissionNode
    graph: Graph
    faults: Any = None  # the fault plan (vitlctl.faults.FaultPlan)


def fix_delay_bound_s(cfg: VitlConfig) -> float:
    """The longest capture-to-fix delay [s] the configuration can produce.

    Transport plus inference, each with 4 sigma of its configured jitter (a
    Gaussian has no maximum; beyond 4 sigma lie 3 fixes in 100,000), plus the
    tick on which the fix is delivered.  In real time the transport is the
    emulated link (``runtime.link``); inference is the perception option's budget.
    """
    p = cfg.perception
    link = getattr(cfg.runtime, "link", None)
    if link is not None:
        transport, transport_jitter = link.latency_s, link.jitter_s
    else:
        transport, transport_jitter = getattr(p, "link_s", 0.0), getattr(p, "link_jitter_s", 0.0)
    inference, inference_jitter = getattr(p, "inference_s", 0.0), getattr(p, "inference_jitter_s", 0.0)
    return float(transport + inference + 4.0 * math.hypot(transport_jitter, inference_jitter) + cfg.runtime.dt_s)


def check_timing(cfg: VitlConfig) -> None:
    """Cross-group timing rules: the filter's history must hold the latest fix the configuration can produce."""
    tau = getattr(cfg.estimator, "tau_max_s", None)
    if tau is None:
        return
    bound = fix_delay_bound_s(cfg)
    if tau < bound:
        raise ConfigError(
            f"estimator.tau_max_s: {tau:g} s is shorter than the longest fix delay this configuration can produce "
            f"({bound:.3f} s: transport + inference with 4 sigma of their jitter, plus a tick); every later fix would "
            f"be rejected as stale - set it to at least {math.ceil(bound * 100) / 100:g}")


def check_mission(cfg: VitlConfig, trajectory: Trajectory) -> None:
    """Refuse a mission that leaves the flight volume or outlasts the run (one line naming the key)."""
    limit = float(cfg.runtime.max_duration_s)
    needed = trajectory.duration_s + cfg.mission.settle_s
    if needed > limit:
        raise ConfigError(f"runtime.max_duration_s: the mission takes {needed:.1f} s (with mission.settle_s), longer "
                          f"than the run may last ({limit:g} s); the vehicle would be stopped in the air")
    fs = cfg.failsafe
    if not fs.geofence:
        return
    lo = np.asarray(fs.geofence_min_m, float) + fs.geofence_margin_m
    hi = np.asarray(fs.geofence_max_m, float) - fs.geofence_margin_m
    t = np.arange(0.0, trajectory.duration_s + 1e-9, 0.05)
    pos = trajectory.sample(t).pos
    out = np.flatnonzero(np.any((pos < lo) | (pos > hi), axis=1))
    if out.size:
        k = int(out[0])
        x = pos[k]
        side = "max" if np.any(x > hi) else "min"  # the corner it crosses names the key
        raise ConfigError(f"failsafe.geofence_{side}_m: the mission leaves the flight volume (less "
                          f"failsafe.geofence_margin_m = {fs.geofence_margin_m:g} m) at {t[k]:.1f} s, at "
                          f"({x[0]:.2f}, {x[1]:.2f}, {x[2]:.2f}) m in the ship frame; the volume is "
                          f"{list(fs.geofence_min_m)} .. {list(fs.geofence_max_m)} (widen failsafe.geofence_min_m / _max_m to fly it)")


def check_failsafe(cfg: VitlConfig) -> None:
    """Cross-group failsafe rules: instances it can count, an instance timeout longer than an instance's frames."""
    fs, sched = cfg.failsafe, cfg.scheduling
    if fs.min_instances > sched.instances:
        raise ConfigError(f"failsafe.min_instances: {fs.min_instances} is more than the scheduling.instances "
                          f"({sched.instances}) the flight runs; it would land at once")
    if cfg.faults.kind == "instance_kill" and cfg.faults.instance >= sched.instances:
        raise ConfigError(f"faults.instance: {cfg.faults.instance} names no instance (scheduling.instances="
                          f"{sched.instances}: 0 to {sched.instances - 1}, or -1 for every one)")
    every = sched.instances / sched.rate_hz  # an instance's frame period
    if fs.min_instances > 1 and fs.instance_timeout_s < 1.5 * every:
        raise ConfigError(f"failsafe.instance_timeout_s: {fs.instance_timeout_s:g} s is under 1.5 frames of one "
                          f"instance ({every:g} s each at scheduling.rate_hz={sched.rate_hz:g} over "
                          f"{sched.instances}); a healthy instance would count as lost")


def build_flight(cfg: VitlConfig, faults=None) -> Flight:
    """Every node of the flight graph, from its config group (``graph.build_nodes``); ``faults``: the fault plan
    (default: the config's, as simulated time injects it)."""
    check_timing(cfg)
    check_failsafe(cfg)
    runtime = build(cfg.runtime)
    graph = flight_graph(cfg)
    if faults is None:
        faults = make_faults(cfg, emulate_processes=True)
    vehicle, trajectory, built = build_nodes(cfg, graph, runtime.dt_s, substeps=getattr(cfg.runtime, "plant_substeps", 1),
                                             faults=faults)
    check_mission(cfg, trajectory)
    return Flight(cfg, vehicle, trajectory, runtime, check_graph(graph, built), built["mission"], graph, faults)


class Collector:
    """Keeps the messages of some topics in memory for the end-of-run evaluation."""

    def __init__(self, topics: tuple[str, ...]):
        self.rows: dict[str, list] = {t: [] for t in topics}

    def __call__(self, topic: str, msg: Any, t_arrival: float) -> None:
        rows = self.rows.get(topic)
        if rows is not None:
            rows.append(msg)

    def columns(self, topic: str) -> dict[str, np.ndarray]:
        rows = self.rows[topic]
        if not rows:
            return {}
        out = {}
        for name in messages.field_names(type(rows[0])):
            vals = [getattr(m, name) for m in rows]
            out[name] = np.asarray(vals, dtype=object) if isinstance(vals[0], str) else np.asarray(vals)
        return out


KILL_LOG_S = 0.1  # simulated time: the flight goes on this long after a kill, so its log shows the motors stopped


class FlightControl:
    """Operator requests into a running flight (the GUI's Land and Abort), read by the flight's own loop."""

    def __init__(self):
        self.abort_requested = False
        self.land_requested = False  # for a real-time flight: the supervisor forwards it to the flight computer
        self.kill_requested = False  # the same, for the kill
        self.killed_at: float | None = None  # simulated time: when the kill cut the motors
        self.flight: Flight | None = None

    def land(self) -> None:
        if self.flight is not None:
            self.flight.mission.request_land()
        else:
            self.land_requested = True

    def abort(self) -> None:
        self.abort_requested = True

    def kill(self) -> None:
        """Cut the motors now (latched) and end the flight as ``killed``."""
        self.kill_requested = True


def stop_when(flight: Flight, control: FlightControl | None = None):
    """Stop predicates, first one to fire names the reason (the safety node's checks are one of them)."""
    safety = next(n for n in flight.nodes if isinstance(n, SafetyNode))

    def stop(t: float) -> str | None:
        ended = flight.mission.end_reason(t)
        if ended:
            return ended
        if safety.stop_reason is not None:
            return safety.stop_reason
        if control is not None and control.kill_requested:
            if control.killed_at is None:  # the motors stop from this tick; the log shows KILL_LOG_S of it
                control.killed_at = t
                kill_nodes(flight.nodes, t, "operator")
            if t >= control.killed_at + KILL_LOG_S:
                return KILLED
        if control is not None and control.abort_requested:
            return "aborted"
        return None

    return stop


def flight_status(flight: Flight):
    """What a progress display shows of a running flight, read only when it redraws: ``status() -> (end_s, phase,
    fixes)``: the mission's end in flight time (later when the take-off waited for a fix, sooner after a failsafe's
    landing) [s], its phase, and the fixes the filter has applied (``None``: an estimator that applies none)."""
    mission = flight.mission
    estimator = next((n for n in flight.nodes if n.name == "estimator" and hasattr(n, "summary")), None)

    def status() -> tuple[float, str, int | None]:
        s = estimator.summary() if estimator is not None else None
        fixes = s.fixes_applied if isinstance(s, FilterSummary) else None
        return mission.end_s + mission.t_offset, mission.phase, fixes

    return status


@dataclass
class FlightResult:
    metrics: dict
    out_dir: Path
    topic_counts: dict[str, int] = field(default_factory=dict)
    nees: tuple[np.ndarray, np.ndarray] | None = None  # (t, 9-dof NEES) at each covariance sample, for Monte-Carlo checks


def evaluate_topics(topics: dict[str, dict], dt_s: float, estimator_summary: FilterSummary | None):
    """The run's figures from its logged topics (both runtimes): ``(metrics, evaluated_s, nees_series)``.

    ``topics`` maps truth, estimate, desired, command (and estimate_cov where
    the estimator reports one) to their columns.  A run stopped before take-off
    (aborted, or a safety stop on the deck) has nothing to evaluate: its
    estimation and control figures are ``None``.
    """
    try:
        hist = align(topics["truth"], topics["estimate"], topics["desired"], topics["command"], dt_s)
        metrics = evaluate(hist)
        evaluated_s = float(hist.t[-1] - hist.t[0])
    except (ValueError, KeyError):
        return {"estimation": None, "control": None}, 0.0, None
    series = None
    if topics.get("estimate_cov") and evaluated_s > 0:
        t_nees, nees = nees_series(topics["truth"], topics["estimate"], topics["estimate_cov"], dt_s)
        armed = (t_nees >= hist.t[0] - 1e-9) & (t_nees <= hist.t[-1] + 1e-9)  # the evaluated (armed) window
        series = (t_nees[armed], nees[armed])
        metrics["consistency"] = consistency_of(series[1])
        est = estimator_summary
        if est is not None and est.started:
            metrics["consistency"].update({"rejected": est.rejected, "fixes_applied": est.fixes_applied,
                                           "mode": est.mode, "resets": est.resets})
        elif est is not None:
            metrics["consistency"]["rejected"] = est.rejected
    return metrics, evaluated_s, series


SUMMARIES_ELSEWHERE = ("estimator", "perception")  # in metrics as consistency and timing


def add_node_summaries(metrics: dict, summaries: dict[str, dict]) -> None:
    """Each node's ``summary()`` into ``metrics`` (both runtimes): the failsafe's and the safety node's under
    their names, any other node's (a plugin's too) under ``nodes.<name>``."""
    for name, summary in summaries.items():
        if name == "recorder":  # whether the log was written to the end
            metrics["recording"] = as_json(summary)
        elif name in ("failsafe", "safety"):
            metrics[name] = as_json(summary)
        elif name not in SUMMARIES_ELSEWHERE:
            metrics.setdefault("nodes", {})[name] = as_json(summary)


def run_flight(cfg: DictConfig, out_dir: Path, record: bool | None = None, extra_taps: tuple = (),
               control: FlightControl | None = None, progress=None) -> FlightResult:
    """Validate, build, fly and evaluate; writes config.yaml, flight.mcap, metrics.json into ``out_dir``.

    ``progress``: a display of the simulated flight (``vitlctl.console.FlightProgress``), fed from the stop
    predicate's path (``flight_status``); a real-time flight's supervisor shows its own.
    """
    from vitlctl.config.runtime import RealtimeRuntimeConfig

    typed: VitlConfig = validate(cfg)
    realtime = isinstance(typed.runtime, RealtimeRuntimeConfig)
    if not realtime and getattr(target_of(typed.hardware), "realtime_only", False):
        raise ConfigError(f"hardware: {typed.hardware._target_.rsplit('.', 1)[-1]} drives real devices on the wall "
                          f"clock; fly it with runtime=realtime")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
    if realtime:
        return run_flight_realtime(typed, out_dir, taps=extra_taps, control=control)
    flight = build_flight(typed)
    if control is not None:
        control.flight = flight
    collector = Collector(("truth", "estimate", "desired", "command", "estimate_cov"))
    taps = [collector, *extra_taps]
    recorder = None
    if typed.run.record if record is None else record:
        recorder = McapRecorder(out_dir / "flight.mcap", flight.graph.topics, viz_rate_hz=typed.run.viz_rate_hz,
                                fsync_s=typed.run.log_fsync_s)
        taps.append(recorder)
        for n in flight.nodes:
            if n.name == "recorder":  # the graph's recorder node watches this flight's writer
                n.source, n.path = recorder, str(recorder.path)
    wall0 = time.perf_counter()
    try:
        stop = stop_when(flight, control)
        if progress is not None:
            stop = progress.watch(stop, flight_status(flight))
        outcome = flight.runtime.run(flight.nodes, stop, taps)
    finally:
        counts = recorder.close() if recorder is not None else {}
    wall = time.perf_counter() - wall0
    cols = {k: collector.columns(k) for k in ("truth", "estimate", "desired", "command", "estimate_cov")}
    summaries = {n.name: n.summary() for n in flight.nodes if hasattr(n, "summary")}
    est = summaries.get("estimator")
    metrics, evaluated_s, series = evaluate_topics(cols, flight.runtime.dt_s,
                                                   est if isinstance(est, FilterSummary) else None)
    perception = summaries.get("perception")
    if perception:
        metrics["timing"] = as_json(perception)
    add_node_summaries(metrics, summaries)
    if recorder is not None and "recording" in metrics:
        metrics["recording"]["unrecorded"] = recorder.unrecorded
        metrics["recording"]["fsyncs"] = recorder.fsyncs
    metrics["faults"] = flight.faults.summary()
    metrics.update(
        {
            "duration_s": outcome.t_end,
            "wall_s": wall,
            "real_time_factor": outcome.t_end / wall if wall > 0 else float("inf"),
            "stop_reason": outcome.stop_reason,
            "evaluated_s": evaluated_s,
        }
    )
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2))
    return FlightResult(metrics, out_dir, counts, series)


def segment_paths(run_dir: Path) -> list[Path]:
    """A run's log files: ``flight.mcap`` and the segments a restarted recorder wrote after it (``flight.1.mcap``,
    ...), those that exist."""
    paths = [run_dir / "flight.mcap"]
    k = 1
    while (run_dir / f"flight.{k}.mcap").is_file():
        paths.append(run_dir / f"flight.{k}.mcap")
        k += 1
    return [p for p in paths if p.is_file()]


def read_segments_checked(run_dir: Path, topics: list[str]) -> tuple[dict[str, dict[str, np.ndarray]], list, list[str]]:
    """``read_segments`` and each segment's ``LogHealth`` (chunks read and skipped, bytes salvaged, whether it was
    finished); a segment that cannot be read at all is left out, its one line in ``errors``."""
    from vitlctl.records import LogReadError, read_log_arrays

    parts, health, errors = [], [], []
    for p in segment_paths(Path(run_dir)):
        try:
            arrays, h = read_log_arrays(p, topics, recover=True)
        except LogReadError as exc:
            errors.append(str(exc))
            continue
        parts.append(arrays)
        health.append(h)
    return _join(parts), health, errors


def read_segments(run_dir: Path, topics: list[str]) -> dict[str, dict[str, np.ndarray]]:
    """A run's log: ``flight.mcap`` and the segments a restarted recorder wrote after it (``flight.1.mcap``, ...),
    each read up to its last complete chunk (a killed recorder's file has no footer), every chunk's CRC checked
    (a corrupt one is skipped and counted), joined per topic."""
    from vitlctl.records import read_topics

    return _join([read_topics(p, topics, recover=True) for p in segment_paths(Path(run_dir))])


def _join(parts: list[dict]) -> dict[str, dict[str, np.ndarray]]:
    if len(parts) == 1:
        return parts[0]
    out: dict[str, dict[str, np.ndarray]] = {}
    for name in {n for part in parts for n in part}:
        have = [part[name] for part in parts if name in part]
        out[name] = {f: np.concatenate([h[f] for h in have]) for f in have[0]}
    return out


REALTIME_TOPICS = ["truth", "estimate", "desired", "command", "estimate_cov", "fix", "dkf"]


def run_flight_realtime(typed: VitlConfig, out_dir: Path, kill_instance_at: tuple[int, float] | None = None,
                        taps: tuple = (), control: FlightControl | None = None) -> FlightResult:
    """The flight as OS processes on the wall clock; evaluated from its MCAP like any other run.

    ``taps`` see every message the processes publish (as the recorder does), from a
    subscriber thread of this process; ``control`` carries the operator's Land and Abort.
    """
    from rich.console import Console

    from vitlctl.graph import flight_graph, processes
    from vitlctl.runtime.supervisor import Supervisor
    from vitlctl.runtime.wall import check_endpoints, local_machines

    build_flight(typed)  # every config error surfaces here, before a process starts
    check_endpoints(typed.runtime, processes(flight_graph(typed), typed))  # hosts, CURVE keys, ports
    console = Console() if typed.runtime.show_status else None
    preflight = run_preflight(typed, console) if typed.run.preflight else None
    wall0 = time.perf_counter()
    verdict = None if preflight is None else (True, f"passed: {', '.join(r.device for r in preflight)}")
    info = Supervisor(typed, out_dir, console, preflight=verdict).run(kill_instance_at=kill_instance_at, taps=taps,
                                                                      control=control)
    wall = time.perf_counter() - wall0
    if "ground" not in local_machines(typed.runtime):  # the vehicle's side: the log and the figures are the ground's
        metrics = onboard_metrics(info, wall)
    else:
        metrics = realtime_metrics(typed, out_dir, info, wall)
    if preflight is not None:
        metrics["preflight"] = [r.as_dict() for r in preflight]
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2))
    return FlightResult(metrics, out_dir, {})


def run_preflight(typed: VitlConfig, console=None):
    """The preflight check of a real-time flight (``run.preflight``): every device of this machine's share
    (``runtime.roles``) measured for ``run.preflight_s``; a ``StartError`` naming each failed line, before any
    process starts.  The link is checked by the flight itself (the vehicle's side waits for the clock)."""
    from vitlctl.hwcheck import device_checks
    from vitlctl.runtime.supervisor import StartError
    from vitlctl.runtime.wall import local_machines

    here = local_machines(typed.runtime)
    rows = device_checks(typed, typed.run.preflight_s, "both" if len(here) == 2 else here[0])
    bad = [f"{r.device}: {r.detail}" for r in rows if not r.ok]
    if bad:
        raise StartError(f"preflight: {'; '.join(bad)} (vitlctl hw check for the whole table); nothing was started")
    if console is not None:
        console.print(f"preflight: {', '.join(r.device for r in rows)} pass", highlight=False)
    return rows


def onboard_metrics(info, wall_s: float) -> dict:
    """The vehicle's side of a flight on two machines: how it ended as its processes said, their last status, the
    clock offset it flew on (``clock``); the flight's figures are the ground's ``metrics.json``."""
    fc = next((v for v in info.status.values() if "phase" in v), {})
    return {"machine": "onboard", "stop_reason": info.stop_reason, "duration_s": float(fc.get("t_s", 0.0)),
            "wall_s": wall_s, "real_time_factor": float(fc.get("t_s", 0.0)) / wall_s if wall_s > 0 else 0.0,
            "estimation": None, "restarts": info.restarts, "events": info.events, "clock": info.clock,
            "timing": {k: fc[k] for k in ("fixes", "delay_mean_s", "delay_p50_s", "delay_p95_s") if k in fc},
            "processes": {n: info.status.get(n, {}) for n, runs in info.processes.items() if n in info.status}}


def realtime_metrics(typed: VitlConfig, out_dir: Path, info, wall_s: float) -> dict:
    """A real-time flight's ``metrics.json`` from its log and the supervisor's result (``SupervisorResult``).

    The log is read with recovery, every chunk checked (``log``: each segment's
    health).  Whatever happened to it (a recorder killed at the stop, corrupt
    chunks, no log at all) is a field, never an exception: ``recording`` says
    what was lost (``ok`` false, ``detail``), and the figures are computed from
    what was logged (``None`` where nothing was).
    """
    topics, health, errors = read_segments_checked(out_dir, REALTIME_TOPICS)
    runs = info.processes  # process name -> what it runs (graph roles)
    status = {name: info.status.get(name, {}) for name in runs}
    node_procs = [v for name, v in status.items() if runs[name] == "nodes"]
    nodes = {k: v for st in node_procs for k, v in st.items() if isinstance(v, dict)}  # each node's summary
    est = FilterSummary.from_dict(nodes["estimator"]) if "estimator" in nodes else None  # from its status message
    metrics, evaluated_s, _ = evaluate_topics(topics, typed.runtime.dt_s, est)
    add_node_summaries(metrics, nodes)  # wherever the graph ran them
    rec = next((v for k, v in status.items() if runs[k] == "recorder"), {})
    recording = dict(rec.get("recorder", {}))  # the recorder's node, in the last status it sent
    recording.setdefault("ok", True)
    recording.update({"unrecorded": int(rec.get("unrecorded", 0)), "dropped": int(rec.get("queue_dropped", 0)),
                      "dropped_by_topic": dict(rec.get("queue_dropped_by_topic", {})),
                      "fsyncs": int(rec.get("fsyncs", 0)), "killed": bool(info.recorder_killed)})
    problems = []
    if info.recorder_killed:
        problems.append(next(e[2] for e in info.events if e[1] == "recorder_killed"))
    problems += errors
    problems += [h.line() for h in health if h.damaged]
    missing = [k for k in ("truth", "estimate", "desired", "command") if k not in topics]
    if missing:
        where = out_dir / "flight.mcap"
        problems.append(f"{where}: the real-time flight logged no {', '.join(missing)}")
    if problems:
        recording["ok"] = False
        recording["detail"] = "; ".join(p for p in [recording.get("detail"), *problems] if p)
    metrics["recording"] = recording
    metrics["log"] = [h.as_json() for h in health]
    by_process = {name: int(st.get("queue_dropped", 0)) for name, st in status.items()}  # what queue limits dropped
    metrics["queues"] = {"dropped": sum(by_process.values()), "by_process": by_process}
    timing = {"deadline_misses_200hz": sum(int(st.get("deadline_misses_200hz", 0)) for st in node_procs),
              # the clock-ticked processes (the plant): ticks run late, and ticks run to catch up after the OS held
              # the process past IMU_GAP_TICKS periods, whose sensor samples were not sent (stamped in the past)
              "late_ticks": sum(int(st.get("late_ticks", 0)) for st in node_procs),
              "caught_up_ticks": sum(int(st.get("caught_up_ticks", 0)) for st in node_procs)}
    if "fix" in topics:
        fx = topics["fix"]
        arrivals = np.sort(fx["t_arrival"])
        delay = fx["t_arrival"] - fx["t"]
        timing.update({
            "vision_rate_hz": float((len(arrivals) - 1) / (arrivals[-1] - arrivals[0])) if len(arrivals) > 1 else 0.0,
            "delay_mean_s": float(np.mean(delay)),
            "delay_p50_s": float(np.percentile(delay, 50)),
            "delay_p95_s": float(np.percentile(delay, 95)),
        })
    inst = {k: v for k, v in status.items() if runs[k] == "instance"}
    timing["dropped"] = int(sum(v.get("dropped", 0) for v in inst.values()))
    timing["no_fix"] = int(sum(v.get("no_fix", 0) for v in inst.values()))
    ground = next((v for k, v in status.items() if runs[k] == "ground"), {})
    timing["link_lost"] = int(ground.get("link_lost", 0))
    timing["frames_rendered"] = int(ground.get("rendered", 0))
    timing["frames_skipped"] = int(ground.get("skipped", 0))
    timing["grid_slots"] = int(ground.get("slots", 0))  # the grid's frames while the ground ran
    if "camera_frames" in ground:  # a real camera's frames instead of rendered ones (frames_rendered: those sent)
        timing["camera"] = {k.removeprefix("camera_"): v for k, v in ground.items() if k.startswith("camera_")}
    metrics["timing"] = timing
    logged_s = float(topics["truth"]["t"][-1]) if "truth" in topics else 0.0
    flown_s = max([logged_s, *(float(st.get("t_s", 0.0)) for st in node_procs)])  # past the log, if it stopped short
    metrics.update({
        "duration_s": flown_s,
        "logged_s": logged_s,
        "wall_s": wall_s,
        "real_time_factor": flown_s / wall_s if wall_s > 0 else float("inf"),
        "stop_reason": info.stop_reason,
        "evaluated_s": evaluated_s,
        "restarts": info.restarts,
        # what each ran, the CPU it used and, on two machines, where its machine's clock stood against the flight's
        "processes": {name: {"runs": r, "cpu_s": float(status[name].get("cpu_s", float("nan"))),
                             **({"clock_offset_s": float(status[name]["clock_offset_s"])}
                                if "clock_offset_s" in status[name] else {})}
                      for name, r in runs.items()},
        "events": [list(e) for e in info.events],
        "faults": {"kind": typed.faults.kind, "at_s": typed.faults.at_s, "duration_s": typed.faults.duration_s,
                   "injected": [list(e) for e in info.events if e[1] == "fault_injected"]},
    })
    return metrics

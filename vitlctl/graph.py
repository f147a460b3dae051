"""The flight graph (``pipelines/<name>.yaml``): which nodes exist, their role and order, the topics.

Both runtimes read it: simulated time ticks the nodes in this order; the
real-time runtime runs each role's nodes in its own process.  Also the small
pieces of wiring both runtimes share (where the ship is, the safety checks' rate).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import yaml

import numpy as np

from vitlctl import messages
from vitlctl.config import ConfigError, build, target_of
from vitlctl.config.schema import VitlConfig
from vitlctl.core.trajectory import Trajectory
from vitlctl.frames import Pose
from vitlctl.nodes.base import Node
from vitlctl.nodes.mission import MissionNode, plan
from vitlctl.nodes.recorder import RecorderNode
from vitlctl.nodes.safety import SafetyNode
from vitlctl.scene.camera import Camera
from vitlctl.seeding import component_rng
from vitlctl.vehicle import Quadrotor

PIPELINES_DIR = Path(__file__).resolve().parents[1] / "pipelines"
SAFETY_PERIOD_S = 0.1  # the safety checks' rate: 10 Hz


RUNS = ("nodes", "ground", "instance", "recorder")  # what a real-time process of a role runs
TICKED_BY = ("clock", "imu")  # a node process's tick: the 5 ms wall clock, or each IMU sample it receives
MACHINES = ("ground", "onboard")  # the host a process binds on: runtime.ground_host / runtime.onboard_host


@dataclass(frozen=True)
class GraphNode:
    name: str
    role: str
    built_from: str
    writes: tuple[str, ...] = ()  # the topics it may publish: what other roles subscribe to it for
    runs_as: tuple[str, ...] = ()  # real time: the roles whose processes do this node's work (perception)


@dataclass(frozen=True)
class Role:
    """A role of the graph, and the real-time processes that run it."""

    name: str
    about: str
    process: str  # the process's name; of several (count), "<process>-<k>"
    runs: str  # one of RUNS: the role's nodes, or the ground's renderer, an estimator instance, the recorder
    machine: str = "ground"  # one of MACHINES
    ticked_by: str = "clock"  # runs=nodes: one of TICKED_BY
    count: str = ""  # a config key whose value is the number of processes (scheduling.instances); "": one
    nice: int = 0  # the processes' niceness (0-19): >0 yields the CPU to the 200 Hz loops on a shared machine
    rt_priority: int = 0  # SCHED_FIFO priority (1-99) where the OS grants it (CAP_SYS_NICE); 0: normal scheduling


@dataclass(frozen=True)
class Process:
    """One real-time process: which role it runs and, of several, which one it is."""

    name: str
    role: Role
    instance: int = -1


@dataclass(frozen=True)
class Graph:
    name: str
    roles: dict[str, Role]
    topics: dict[str, str]
    nodes: tuple[GraphNode, ...]


def load_graph(name: str = "vitl") -> Graph:
    """The graph ``pipelines/<name>.yaml``, or the one at ``name`` if it is a path to a ``.yaml`` file."""
    path = Path(name).expanduser() if name.endswith((".yaml", ".yml")) else PIPELINES_DIR / f"{name}.yaml"
    if not path.is_file():
        raise ConfigError(f"run.pipeline: {name!r}: no file {path}")
    raw = yaml.safe_load(path.read_text())
    try:
        nodes = tuple(GraphNode(n["name"], n["role"], n["built_from"], tuple(n.get("writes", ())),
                                tuple(n.get("runs_as", ()))) for n in raw["nodes"])
        roles = {r: Role(r, **spec) for r, spec in raw["roles"].items()}
    except (KeyError, TypeError) as exc:
        raise ConfigError(f"pipeline {name}: malformed entry ({type(exc).__name__}: {exc}) in {path}") from None
    graph = Graph(raw["name"], roles, dict(raw["topics"]), nodes)
    for r in roles.values():
        for what, value, allowed in (("runs", r.runs, RUNS), ("ticked_by", r.ticked_by, TICKED_BY),
                                     ("machine", r.machine, MACHINES)):
            if value not in allowed:
                raise ConfigError(f"pipeline {name}: role {r.name!r} has {what} {value!r}; one of {', '.join(allowed)}")
    for r in roles.values():
        if not (isinstance(r.nice, int) and 0 <= r.nice <= 19):
            raise ConfigError(f"pipeline {name}: role {r.name!r} has nice {r.nice!r}; an integer from 0 to 19")
        if not (isinstance(r.rt_priority, int) and 0 <= r.rt_priority <= 99):
            raise ConfigError(f"pipeline {name}: role {r.name!r} has rt_priority {r.rt_priority!r}; an integer from "
                              f"0 (normal scheduling) to 99")
    if len({r.process for r in roles.values()}) != len(roles):
        raise ConfigError(f"pipeline {name}: two roles name the same process")
    for n in graph.nodes:
        for role in (n.role, *n.runs_as):
            if role not in graph.roles:
                raise ConfigError(f"pipeline {name}: node {n.name!r} has unknown role {role!r}")
    for topic, type_name in graph.topics.items():
        if type_name not in messages.MESSAGE_TYPES:
            raise ConfigError(f"pipeline {name}: topic {topic!r} has unknown message type {type_name!r}")
    return graph


def graph_name(cfg) -> str:
    """The flight graph ``cfg`` flies: ``run.pipeline``, else its hardware option's (the class's ``pipeline``;
    ``vitl`` where it names none)."""
    return cfg.run.pipeline or getattr(target_of(cfg.hardware), "pipeline", "vitl")


def flight_graph(cfg) -> Graph:
    """``load_graph(graph_name(cfg))``."""
    return load_graph(graph_name(cfg))


def check_graph(graph: Graph, built: dict[str, Node]) -> list[Node]:
    """Nodes in graph order, after checking names and that every input has a producer."""
    names = [n.name for n in graph.nodes]
    missing = [n for n in names if n not in built]
    if missing:
        raise ConfigError(f"pipeline {graph.name}: nodes {missing} were not built by the config")
    ordered = [built[n] for n in names]
    for g, n in zip(graph.nodes, ordered):
        extra = sorted(set(n.publishes) - set(g.writes))
        if extra:
            raise ConfigError(f"pipeline {graph.name}: node {n.name!r} publishes {extra}, which the graph does not "
                              f"list in its writes {list(g.writes)}")
    produced = {t for n in ordered for t in n.publishes}
    for n in ordered:
        for t in n.subscribes:
            if t not in graph.topics:
                raise ConfigError(f"pipeline {graph.name}: node {n.name!r} reads undeclared topic {t!r}")
            if t not in produced and t not in n.optional:
                raise ConfigError(f"pipeline {graph.name}: nothing publishes {t!r}, which {n.name!r} reads")
    return ordered


def ship_pose(cfg: VitlConfig) -> Pose:
    """T_WS from the ship config."""
    return Pose.from_xyz_rpy_deg(cfg.ship.position_in_world_m, [0.0, 0.0, cfg.ship.yaw_in_world_deg])


def build_nodes(cfg: VitlConfig, graph: Graph, dt_s: float, names: list[str] | None = None, substeps: int = 1,
                faults=None) -> tuple[Quadrotor, Trajectory, dict[str, Node]]:
    """The graph's nodes named in ``names`` (all when ``None``), in graph order, each from its config group.

    The one place nodes are built: simulated time builds them all, each
    real-time process the nodes of its role.  Returns the vehicle and the
    planned trajectory too (both runtimes need them).  ``faults`` (a
    ``vitlctl.faults.FaultPlan``; default: the config's, emulating process
    faults as simulated time does) wraps each node whose output the fault touches.
    """
    from vitlctl.faults import wrap
    vehicle: Quadrotor = build(cfg.vehicle)
    if cfg.mission.altitude_m <= vehicle.gear_height:
        raise ConfigError(
            f"mission.altitude_m: {cfg.mission.altitude_m} m is not above the resting height {vehicle.gear_height} m"
        )
    trajectory = plan(cfg.mission, vehicle.gear_height)
    ship = ship_pose(cfg)
    camera = Camera.from_config(cfg.camera)
    wanted = [n for n in graph.nodes if names is None or n.name in names]
    if faults is None:
        faults = make_faults(cfg, emulate_processes=True)
    hardware = None
    if any(n.built_from == "hardware" for n in wanted):
        start = np.array([cfg.mission.start_xy_m[0], cfg.mission.start_xy_m[1], vehicle.gear_height])
        hardware = build(cfg.hardware, vehicle=vehicle, ship=ship, dt_s=dt_s, substeps=substeps, start_xyz=start,
                         yaw_rad=trajectory.yaw_rad, seed=cfg.seed).nodes()
    makers = {
        "mission": lambda: MissionNode(cfg.mission, trajectory, dt_s, vehicle.gear_height,
                                       wait_for_fix="dkf" in getattr(target_of(cfg.estimator), "publishes", ()),
                                       failsafe_hover_s=cfg.failsafe.hover_s,
                                       return_speed_mps=cfg.failsafe.return_speed_mps),
        "perception": lambda: build(cfg.perception, scheduling=cfg.scheduling, vehicle=vehicle, camera=camera,
                                    renderer=cfg.renderer, rng=component_rng(cfg.seed, "perception"), period_s=dt_s),
        "estimator": lambda: build(cfg.estimator, vehicle=vehicle, ship=ship, period_s=dt_s, camera=camera,
                                   failsafe=cfg.failsafe),
        "failsafe": lambda: build(cfg.failsafe, period_s=dt_s, ship=ship, marker_offset=vehicle.marker_offset,
                                  landing_xyz=np.asarray(trajectory.segments[-1].end, float),
                                  instances=cfg.scheduling.instances),
        "controller": lambda: build(cfg.controller, vehicle=vehicle),
        "run": lambda: SafetyNode(cfg.run.abort_tracking_error_m, period_s=SAFETY_PERIOD_S),
        "recorder": lambda: RecorderNode(faults),
    }
    built: dict[str, Node] = {}
    for n in wanted:
        if n.built_from == "hardware":
            if n.name not in hardware:
                raise ConfigError(f"pipeline {graph.name}: the hardware option builds no node {n.name!r} "
                                  f"(it builds {', '.join(sorted(hardware))})")
            built[n.name] = hardware[n.name]
        elif n.built_from in makers:
            built[n.name] = makers[n.built_from]()
        elif n.built_from.startswith("nodes."):  # an added node (a plugin's): its option is cfg.nodes[<key>]
            key = n.built_from.removeprefix("nodes.")
            if key not in cfg.nodes:
                raise ConfigError(f"pipeline {graph.name}: node {n.name!r} is built from {n.built_from}, which the "
                                  f"config does not have (add its option: +nodes={key})")
            built[n.name] = build(cfg.nodes[key], dt_s=dt_s, vehicle=vehicle, ship=ship, camera=camera,
                                  rng=component_rng(cfg.seed, n.name))
        else:
            raise ConfigError(f"pipeline {graph.name}: node {n.name!r} is built from {n.built_from!r}, which is no "
                              f"group of nodes (one of hardware, {', '.join(makers)}, nodes.<name>)")
    return vehicle, trajectory, wrap(built, faults)


def make_faults(cfg: VitlConfig, emulate_processes: bool):
    """The config's fault plan (``faults``); ``emulate_processes``: simulated time's stand-in for a process fault."""
    return build(cfg.faults, emulate_processes=emulate_processes,
                 inference_s=float(getattr(cfg.perception, "inference_s", 0.0)))


def role_nodes(graph: Graph, role: str) -> list[str]:
    """Names of the nodes a real-time process of ``role`` runs, in graph order (a node that ``runs_as`` other
    roles is theirs: the perception node's work is the ground's and the instances')."""
    return [n.name for n in graph.nodes if n.role == role and not n.runs_as]


def _config_value(cfg, key: str):
    obj = cfg
    for part in key.split("."):
        if not hasattr(obj, part):
            raise ConfigError(f"pipeline: count {key!r} names no config value")
        obj = getattr(obj, part)
    if isinstance(obj, bool) or not isinstance(obj, int) or obj < 0:
        raise ConfigError(f"pipeline: count {key!r} is {obj!r}, not a number of processes")
    return obj


def processes(graph: Graph, cfg: VitlConfig) -> list[Process]:
    """The real-time processes the graph names for this config, in graph order (a role with a ``count``
    gives that many: ``instance-0``, ``instance-1``, ...).  A flight needs one ground, one recorder and
    a process that runs the mission."""
    out: list[Process] = []
    for r in graph.roles.values():
        if r.count:
            out += [Process(f"{r.process}-{k}", r, k) for k in range(_config_value(cfg, r.count))]
        else:
            out.append(Process(r.process, r))
    for runs in ("ground", "recorder"):
        if sum(p.role.runs == runs for p in out) != 1:
            raise ConfigError(f"pipeline {graph.name}: real time needs exactly one {runs} process "
                              f"(a role with runs: {runs}); it has {sum(p.role.runs == runs for p in out)}")
    mission = [n for n in graph.nodes if n.built_from == "mission"]
    if mission and graph.roles[mission[0].role].runs != "nodes":
        raise ConfigError(f"pipeline {graph.name}: the mission's role {mission[0].role!r} runs no nodes")
    return out


def writers(graph: Graph, procs: list[Process], node: str) -> list[str]:
    """The processes that publish what graph node ``node`` writes (a node that ``runs_as`` other roles: the
    processes of the last of them, the ones that produce its output)."""
    n = next(g for g in graph.nodes if g.name == node)
    role = n.runs_as[-1] if n.runs_as else n.role
    return [p.name for p in procs if p.role.name == role]


def inputs(graph: Graph, here: dict[str, Node]) -> dict[str, list[str]]:
    """The topics that cross into a process that runs the nodes ``here``: topic -> the graph's nodes elsewhere
    that write it (from the graph's declarations, so no other process's nodes need building)."""
    read = {t for n in here.values() for t in n.subscribes}
    local = {t for n in here.values() for t in n.publishes}
    return {t: [n.name for n in graph.nodes if n.name not in here and t in n.writes] for t in sorted(read - local)}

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
from vitlctl.config import ConfigError, build
from vitlctl.config.schema import VitlConfig
from vitlctl.core.trajectory import Trajectory
from vitlctl.frames import Pose
from vitlctl.nodes.base import Node
from vitlctl.nodes.mission import MissionNode, plan
from vitlctl.nodes.safety import SafetyNode
from vitlctl.scene.camera import Camera
from vitlctl.seeding import component_rng
from vitlctl.vehicle import Quadrotor

PIPELINES_DIR = Path(__file__).resolve().parents[1] / "pipelines"
SAFETY_PERIOD_S = 0.1  # the safety checks' rate: 10 Hz


@dataclass(frozen=True)
class GraphNode:
    name: str
    role: str
    built_from: str
    writes: tuple[str, ...] = ()  # the topics it may publish: what other roles subscribe to it for


@dataclass(frozen=True)
class Graph:
    name: str
    roles: dict[str, str]
    topics: dict[str, str]
    nodes: tuple[GraphNode, ...]


def load_graph(name: str = "vitl") -> Graph:
    """The graph ``pipelines/<name>.yaml``, or the one at ``name`` if it is a path to a ``.yaml`` file."""
    path = Path(name).expanduser() if name.endswith((".yaml", ".yml")) else PIPELINES_DIR / f"{name}.yaml"
    if not path.is_file():
        raise ConfigError(f"run.pipeline: {name!r}: no file {path}")
    raw = yaml.safe_load(path.read_text())
    nodes = tuple(GraphNode(n["name"], n["role"], n["built_from"], tuple(n.get("writes", ()))) for n in raw["nodes"])
    graph = Graph(raw["name"], dict(raw["roles"]), dict(raw["topics"]), nodes)
    for n in graph.nodes:
        if n.role not in graph.roles:
            raise ConfigError(f"pipeline {name}: node {n.name!r} has unknown role {n.role!r}")
    for topic, type_name in graph.topics.items():
        if type_name not in messages.MESSAGE_TYPES:
            raise ConfigError(f"pipeline {name}: topic {topic!r} has unknown message type {type_name!r}")
    return graph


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


def build_nodes(cfg: VitlConfig, graph: Graph, dt_s: float, names: list[str] | None = None, substeps: int = 1
                ) -> tuple[Quadrotor, Trajectory, dict[str, Node]]:
    """The graph's nodes named in ``names`` (all when ``None``), in graph order, each from its config group.

    The one place nodes are built: simulated time builds them all, each
    real-time process the nodes of its role.  Returns the vehicle and the
    planned trajectory too (both runtimes need them).
    """
    vehicle: Quadrotor = build(cfg.vehicle)
    if cfg.mission.altitude_m <= vehicle.gear_height:
        raise ConfigError(
            f"mission.altitude_m: {cfg.mission.altitude_m} m is not above the resting height {vehicle.gear_height} m"
        )
    trajectory = plan(cfg.mission, vehicle.gear_height)
    ship = ship_pose(cfg)
    camera = Camera.from_config(cfg.camera)
    wanted = [n for n in graph.nodes if names is None or n.name in names]
    hardware = None
    if any(n.built_from == "hardware" for n in wanted):
        start = np.array([cfg.mission.start_xy_m[0], cfg.mission.start_xy_m[1], vehicle.gear_height])
        hardware = build(cfg.hardware, vehicle=vehicle, ship=ship, dt_s=dt_s, substeps=substeps, start_xyz=start,
                         yaw_rad=trajectory.yaw_rad, seed=cfg.seed).nodes()
    makers = {
        "mission": lambda: MissionNode(cfg.mission, trajectory, dt_s, vehicle.gear_height),
        "perception": lambda: build(cfg.perception, scheduling=cfg.scheduling, vehicle=vehicle, camera=camera,
                                    renderer=cfg.renderer, rng=component_rng(cfg.seed, "perception"), period_s=dt_s),
        "estimator": lambda: build(cfg.estimator, vehicle=vehicle, ship=ship, period_s=dt_s, camera=camera),
        "failsafe": lambda: build(cfg.failsafe, period_s=dt_s),
        "controller": lambda: build(cfg.controller, vehicle=vehicle),
        "run": lambda: SafetyNode(cfg.run.abort_tracking_error_m, period_s=SAFETY_PERIOD_S),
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
        else:
            raise ConfigError(f"pipeline {graph.name}: node {n.name!r} is built from {n.built_from!r}, which is no "
                              f"group of nodes (one of hardware, {', '.join(makers)})")
    return vehicle, trajectory, built


def role_nodes(graph: Graph, role: str, exclude: tuple[str, ...] = ()) -> list[str]:
    """Names of the nodes of ``role``, in graph order."""
    return [n.name for n in graph.nodes if n.role == role and n.name not in exclude]


def inputs(graph: Graph, here: dict[str, Node]) -> dict[str, list[str]]:
    """The topics that cross into a process that runs the nodes ``here``: topic -> the graph's nodes elsewhere
    that write it (from the graph's declarations, so no other process's nodes need building)."""
    read = {t for n in here.values() for t in n.subscribes}
    local = {t for n in here.values() for t in n.publishes}
    return {t: [n.name for n in graph.nodes if n.name not in here and t in n.writes] for t in sorted(read - local)}

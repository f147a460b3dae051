"""The flight graph (``pipelines/<name>.yaml``): which nodes exist, their role and order, the topics.

Both runtimes read it: simulated time ticks the nodes in this order; the
real-time runtime runs each role's nodes in its own process.  Also the small
pieces of wiring both runtimes share (where the ship is, the safety checks' rate).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import yaml

from vitlctl import messages
from vitlctl.config import ConfigError
from vitlctl.config.schema import VitlConfig
from vitlctl.frames import Pose
from vitlctl.nodes.base import Node

PIPELINES_DIR = Path(__file__).resolve().parents[1] / "pipelines"
SAFETY_PERIOD_S = 0.1  # the safety checks' rate: 10 Hz


@dataclass(frozen=True)
class GraphNode:
    name: str
    role: str
    built_from: str


@dataclass(frozen=True)
class Graph:
    name: str
    roles: dict[str, str]
    topics: dict[str, str]
    nodes: tuple[GraphNode, ...]


def load_graph(name: str = "vitl") -> Graph:
    path = PIPELINES_DIR / f"{name}.yaml"
    if not path.is_file():
        raise ConfigError(f"pipeline {name!r}: no file {path}")
    raw = yaml.safe_load(path.read_text())
    nodes = tuple(GraphNode(**n) for n in raw["nodes"])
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

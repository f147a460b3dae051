"""The flight graph: one camera for every component, the renderer the config names, one safety node."""

import numpy as np
import pytest

from vitlctl.config import compose, validate
from vitlctl.pipeline import build_flight


def _nodes(overrides):
    flight = build_flight(validate(compose(overrides)))
    return {n.name: n for n in flight.nodes}


@pytest.mark.parametrize("renderer, cls", [("mesh", "MeshRenderer"), ("gaussian", "GaussianRenderer")])
def test_the_renderer_the_config_names_renders_the_fixes_with_the_flights_camera(renderer, cls):
    """``renderer=gaussian`` is what the TNN-MO sees in simulated time (it used to be the mesh whatever the
    config said); ``camera.*`` reaches the renderer, the PnP and the filter alike."""
    small = ["renderer.procedural_gaussians=2000"] if renderer == "gaussian" else []
    nodes = _nodes([f"renderer={renderer}", *small, "camera.fx_px=400", "camera.pitch_down_deg=12"])
    perception = nodes["perception"]
    assert type(perception.renderer).__name__ == cls
    cam = perception.renderer.camera
    net = perception.estimator.estimator  # the TNN-MO inside the frame estimator that both runtimes run
    assert cam.fx == 400.0 and net.K[0, 0] == 400.0
    # splatted frames get the weights fine-tuned on them, mesh frames the mesh-trained ones
    assert str(net.checkpoint).endswith("tnnmo_splat_cpu.pt" if renderer == "gaussian" else "tnnmo_cpu.pt")
    for T_BC in (net.T_CB.inverse(), nodes["estimator"].T_BC):
        np.testing.assert_allclose(T_BC.R, cam.T_BC.R, atol=1e-12)
        np.testing.assert_allclose(T_BC.p, cam.T_BC.p, atol=1e-12)
    # 12 deg down: the optical axis (camera z) in the body is (cos 12, 0, -sin 12)
    np.testing.assert_allclose(cam.T_BC.R[:, 2], [np.cos(np.deg2rad(12)), 0.0, -np.sin(np.deg2rad(12))], atol=1e-12)


def test_the_renderer_has_no_camera_of_its_own():
    """The camera lives in one group: a renderer key ``camera`` is an unknown key, named in one line."""
    from vitlctl.config import ConfigError, explain

    with pytest.raises(Exception) as exc:
        validate(compose(["renderer.camera.fx_px=400"]))
    msg = explain(exc.value) if not isinstance(exc.value, ConfigError) else str(exc.value)
    assert "renderer.camera" in msg and "\n" not in msg


def test_one_safety_node_in_the_graph_of_both_runtimes():
    """The graph names the safety node; the simulated flight builds it; the real-time ends include its reasons."""
    from vitlctl.nodes.safety import FLIGHT_ENDS, STOP_REASONS, SafetyNode
    from vitlctl.graph import load_graph

    graph = load_graph("vitl")
    assert [n.name for n in graph.nodes if n.role == "onboard"][-1] == "safety"
    safety = _nodes(["perception=oracle", "run.abort_tracking_error_m=2.5"])["safety"]
    assert isinstance(safety, SafetyNode) and safety.abort_m == 2.5 and safety.period_s == pytest.approx(0.1)
    assert set(STOP_REASONS) <= set(FLIGHT_ENDS)


def test_safety_check_known_answers():
    from vitlctl.messages import State
    from vitlctl.nodes.safety import unsafe

    def state(x, v=(0.0, 0.0, 0.0)):
        return State(0.0, np.asarray(x, float), np.asarray(v, float), np.eye(3), np.zeros(3), np.zeros(4),
                     np.zeros(3), False)

    assert unsafe(state([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 1.0]), 3.0) is None
    assert unsafe(state([2.9, 0.0, 1.0]), np.array([0.0, 0.0, 1.0]), 3.0) is None
    assert unsafe(state([3.1, 0.0, 1.0]), np.array([0.0, 0.0, 1.0]), 3.0)[0] == "tracking_lost"
    assert unsafe(state([3.1, 0.0, 1.0]), np.array([0.0, 0.0, 1.0]), 0.0) is None  # 0: never
    assert unsafe(state([0.0, 0.0, 1.0], [0.0, 0.0, 1e4]), None, 3.0)[0] == "diverged"
    assert unsafe(state([np.nan, 0.0, 1.0]), None, 0.0)[0] == "diverged"


def test_the_config_package_loads_no_implementation():
    """Reading and checking a config (composition, validation) loads none of the heavy libraries."""
    import subprocess
    import sys

    code = ("import sys; from vitlctl.config import compose, validate; import vitlctl.config.schema; "
            "validate(compose(['renderer=gaussian', 'runtime=realtime'])); "
            "print(','.join(m for m in ('torch', 'zmq', 'numba', 'viser', 'cv2') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == ""


def _import_graph():
    """Every vitlctl module -> the vitlctl modules it imports, at any level (function bodies too)."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    mods = {}
    for p in (root / "vitlctl").rglob("*.py"):
        name = ".".join(p.relative_to(root).with_suffix("").parts).removesuffix(".__init__")
        mods[name] = p

    def resolve(name):
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    edges = {m: set() for m in mods}
    for m, p in mods.items():
        for n in ast.walk(ast.parse(p.read_text())):
            targets = []
            if isinstance(n, ast.ImportFrom) and n.level == 0 and (n.module or "").startswith("vitlctl"):
                targets = [f"{n.module}.{a.name}" for a in n.names]
            elif isinstance(n, ast.Import):
                targets = [a.name for a in n.names if a.name.startswith("vitlctl")]
            edges[m] |= {t for t in map(resolve, targets) if t and t != m}
    return edges


def _cycles(edges):
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in edges:
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles_in_the_package():
    """Over every import, function bodies included: an import pushed into a function hides a cycle, it does
    not remove it.  The config package imports nothing outside itself."""
    edges = _import_graph()
    assert _cycles(edges) == []
    config = {m for m in edges if m == "vitlctl.config" or m.startswith("vitlctl.config.")}
    assert {t for m in config for t in edges[m]} <= config | {"vitlctl.plugins"}
    # the check can fail: a cycle added to the graph is found
    assert _cycles({**edges, "vitlctl.config": edges["vitlctl.config"] | {"vitlctl.pipeline"}})


def _graph_copy(tmp_path, edit, name="edited.yaml"):
    from pathlib import Path

    import yaml

    raw = yaml.safe_load((Path(__file__).resolve().parents[1] / "pipelines" / "vitl.yaml").read_text())
    edit(raw)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(raw))
    return str(path)


def test_the_graphs_roles_are_the_real_time_processes(tmp_path):
    """The processes come from the graph: one per role, ``count`` of them where it names a config key, each on the
    port after the supervisor's in graph order and on its machine's host; change a role and they change."""
    from vitlctl.config import ConfigError
    from vitlctl.graph import load_graph, processes
    from vitlctl.runtime.wall import endpoints

    typed = validate(compose(["runtime=realtime", "scheduling.instances=3", "runtime.base_port=7000",
                              "runtime.onboard_host=198.18.0.2", "runtime.curve.keys_dir=/k"]))
    procs = processes(load_graph("vitl"), typed)
    assert [p.name for p in procs] == ["plant", "ground", "instance-0", "instance-1", "instance-2", "fc", "recorder"]
    assert [p.role.runs for p in procs] == ["nodes", "ground", "instance", "instance", "instance", "nodes", "recorder"]
    eps = endpoints(typed.runtime, procs)
    assert eps["supervisor"] == "tcp://127.0.0.1:7000" and eps["plant"] == "tcp://127.0.0.1:7001"
    assert eps["instance-2"] == "tcp://198.18.0.2:7005" and eps["fc"] == "tcp://198.18.0.2:7006"

    def two_flight_computers(raw):  # the onboard role split: the estimator on a process of its own
        raw["roles"]["filter"] = dict(raw["roles"]["onboard"], process="filter")
        next(n for n in raw["nodes"] if n["name"] == "estimator")["role"] = "filter"

    edited = load_graph(_graph_copy(tmp_path, two_flight_computers))
    assert "filter" in [p.name for p in processes(edited, typed)]
    for edit, needle in (
        (lambda raw: (raw["roles"].pop("recorder"),  # and its node, which would name a role that is gone
                      raw.update(nodes=[n for n in raw["nodes"] if n["role"] != "recorder"])),
         "exactly one recorder process"),
        (lambda raw: raw["roles"]["instance"].update(count="scheduling.nothing"), "names no config value"),
        (lambda raw: raw["roles"]["plant"].update(runs="dance"), "runs 'dance'"),
        (lambda raw: raw["roles"]["plant"].update(colour="red"), "malformed entry"),
        (lambda raw: raw["roles"]["ground"].update(nice=-5), "nice -5; an integer from 0 to 19"),
        (lambda raw: raw["roles"]["onboard"].update(rt_priority=120), "rt_priority 120; an integer from 0"),
    ):
        with pytest.raises(ConfigError) as exc:
            processes(load_graph(_graph_copy(tmp_path, edit)), typed)
        assert needle in str(exc.value) and "\n" not in str(exc.value), str(exc.value)


def test_a_plugins_node_is_built_from_its_option_and_needs_it():
    """``+nodes=imu_watch`` (the mock plugin's, through its entry point) builds the node a graph places with
    ``built_from: nodes.imu_watch``; a graph that places it without the option is a one-line error."""
    from vitlctl.config import ConfigError
    from vitlctl.graph import GraphNode, build_nodes, load_graph
    from vitlctl.plugins import discover

    assert "mock" in discover()
    graph = load_graph("vitl")
    graph = type(graph)(graph.name, graph.roles, graph.topics,
                        graph.nodes + (GraphNode("imu_watch", "onboard", "nodes.imu_watch", ("events",)),))
    typed = validate(compose(["+nodes=imu_watch", "nodes.imu_watch.max_gap_s=0.01"]))
    _v, _t, built = build_nodes(typed, graph, 0.005, ["imu_watch"])
    assert type(built["imu_watch"]).__name__ == "ImuWatch" and built["imu_watch"].cfg.max_gap_s == 0.01
    with pytest.raises(ConfigError, match=r"add its option: \+nodes=imu_watch"):
        build_nodes(validate(compose([])), graph, 0.005, ["imu_watch"])


def test_imu_watch_counts_the_gaps_known_answer():
    from vitlctl_mock.config import ImuWatchConfig
    from vitlctl_mock.nodes import ImuWatch

    class Bus:
        def __init__(self):
            self.sent = []

        def publish(self, topic, msg, delay_s=0.0):
            self.sent.append((topic, msg))

    class Sample:
        def __init__(self, t):
            self.t = t

    w, bus = ImuWatch(ImuWatchConfig(max_gap_s=0.02)), Bus()
    for t in [0.005 * k for k in range(10)] + [0.1, 0.105]:  # one 55 ms hole after 45 ms
        w.on_message("imu", Sample(t), t)
    w.tick(0.105, bus)
    assert w.summary()["samples"] == 12 and w.summary()["gaps"] == 1
    assert w.summary()["max_gap_s"] == pytest.approx(0.055)
    assert [(t, m.kind) for t, m in bus.sent] == [("events", "imu_gap")] and "55.0 ms" in bus.sent[0][1].detail


def test_warming_up_a_node_leaves_it_as_it_was():
    """The real-time processes warm their nodes up before the clock starts (loading compiled code on a throwaway
    copy): the nodes themselves are untouched, so a flight starts exactly as it would have."""
    from vitlctl.graph import build_nodes, load_graph

    _v, _t, built = build_nodes(validate(compose([])), load_graph("vitl"), 0.005,
                                ["plant", "imu", "vicon", "estimator", "controller"])
    before = {name: n.summary() if hasattr(n, "summary") else None for name, n in built.items()}
    state = built["plant"].s.copy()
    for n in built.values():
        n.warm_up()
    assert built["estimator"].filter is None and built["estimator"].summary() == before["estimator"]
    assert built["imu"].truth is None and built["controller"].estimate is None
    np.testing.assert_array_equal(built["plant"].s, state)

"""The ``runtime`` group: simulated time, or real time as processes (``vitlctl.runtime.realtime``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from vitlctl.config.fields import fld


@dataclass
class SimRuntimeConfig:
    """Deterministic simulated-time executor (faster than real time)."""

    _target_: str = "vitlctl.runtime.sim.SimRuntime"
    dt_s: float = fld(0.005, "base tick: IMU, Vicon and control period", unit="s", gt=0, le=0.1)
    plant_substeps: int = fld(1, "integration steps of the plant per tick", ge=1)
    max_duration_s: float = fld(1800.0, "stop the run after this much simulated time at the latest", unit="s", gt=0)
    pace: float = fld(0.0, "0: as fast as possible; 1: paced to the wall clock (watching in the GUI); 2: twice as fast",
                      ge=0)


@dataclass
class LinkConfig:
    """The emulated ground -> onboard link (the paper's WiFi)."""

    latency_s: float = fld(0.075, "mean one-way latency", unit="s", ge=0)
    jitter_s: float = fld(0.01, "std of the latency", unit="s", ge=0)
    loss: float = fld(0.0, "probability that a frame is lost", ge=0, lt=1)


@dataclass
class CurveConfig:
    """CURVE encryption and authentication of the ZeroMQ endpoints (``docs/security.md``; keys never in the repo)."""

    keys_dir: str = fld("", "folder made by `vitlctl keys generate DIR`: a key pair per process (<process>.key "
                            "public, <process>.key_secret secret, mode 0600), its *.key files the publishers' "
                            "allow-list; set, every socket uses CURVE (loopback too); empty: loopback endpoints only")


@dataclass
class RealtimeRuntimeConfig:
    """Separate processes on the wall clock over ZeroMQ (see ``vitlctl.runtime.realtime``)."""

    _target_: str = "vitlctl.runtime.realtime.RealtimeRuntime"
    dt_s: float = fld(0.005, "plant, IMU, Vicon and control period", unit="s", gt=0, le=0.1)
    ground_host: str = fld("127.0.0.1", "address of this machine the supervisor and the ground roles' processes bind; "
                           "not loopback: runtime.curve.keys_dir is required")
    onboard_host: str = fld("127.0.0.1", "address of this machine the onboard roles' processes bind; not loopback: "
                            "runtime.curve.keys_dir is required")
    base_port: int = fld(5600, "first TCP port; each process binds base_port + its slot", ge=1024, le=65000)
    link: LinkConfig = field(default_factory=LinkConfig)
    curve: CurveConfig = field(default_factory=CurveConfig)
    start_delay_s: float = fld(0.5, "lead time from the start signal to t = 0 (after every process said hello)", unit="s", gt=0)
    status_rate_hz: float = fld(2.0, "rate of the live status", unit="Hz", gt=0)
    max_restarts: int = fld(3, "restarts of a dead estimator instance before it is given up", ge=0)
    show_status: bool = fld(True, "live status table in the terminal")
    max_duration_s: float = fld(1800.0, "stop the run after this much time at the latest", unit="s", gt=0)
    torch_threads: int = fld(1, "intra-op threads of each estimator instance", ge=1)
    roles: list[str] = fld([], "the machines whose processes this command starts: [] both (one machine); [ground] "
                               "on the ground PC (it leads: the start, the stop, the log, the clock service); "
                               "[onboard] on the vehicle (its processes follow the ground's start, on the ground's "
                               "clock)")
    clock_skew_s: float = fld(0.0, "added to this machine's monotonic clock (emulates a machine whose clock is off, "
                                   "as two machines' are; tests and drills)", unit="s", ge=-1e6, le=1e6)
    clock_timeout_s: float = fld(30.0, "how long the onboard side waits for the ground-onboard clock offset to "
                                       "converge before it refuses to start", unit="s", gt=0, le=600)
    clock_drift_max_s: float = fld(0.002, "the onboard side warns (event clock_drift, in its metrics.json) when the "
                                          "offset measured during the flight moves this far from the one its "
                                          "processes fly on", unit="s", gt=0, le=1.0)

    def check(self):
        """The rules across fields, each naming its key."""
        bad = [r for r in self.roles if r not in MACHINES]
        if bad or len(set(self.roles)) != len(self.roles):
            yield f"roles: each of {', '.join(MACHINES)} at most once, got {list(self.roles)}"


MACHINES = ("ground", "onboard")  # the graph's roles' machines (pipelines/*.yaml: roles.<r>.machine)

SCHEMAS: dict[str, type] = {"sim": SimRuntimeConfig, "realtime": RealtimeRuntimeConfig}


def register(cs) -> None:
    """Store this group's schemas in Hydra's ConfigStore under ``schema/runtime/<option>``."""
    for name, node in SCHEMAS.items():
        cs.store(group="schema/runtime", name=name, node=node)

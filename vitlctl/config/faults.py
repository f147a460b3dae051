"""The ``faults`` group: one fault injected into a flight at a configured time (``vitlctl.faults``).

``faults=<scenario>`` picks a scenario (``conf/faults/``); its time and size are
overridable (``faults.at_s=12 faults.duration_s=3``).  ``faults=none`` (the
default) injects nothing.  Both runtimes inject the same fault the same way
(``vitlctl.faults``), except where a fault is a process's (a kill, a stall): real
time signals the process, simulated time emulates what the process's death does
to its outputs.
"""

from __future__ import annotations

from dataclasses import dataclass

from vitlctl.config.fields import fld

# kind -> what it does (the README's fault table is this one)
KINDS: dict[str, str] = {
    "none": "nothing",
    "vision_blackout": "no fix from the frames captured in [at_s, at_s + duration_s) (the estimator sees nothing)",
    "link_blackout": "the ground-onboard link carries nothing in [at_s, at_s + duration_s); what was sent arrives "
                     "when it returns (stale fixes)",
    "ground_kill": "the ground renderer dies at at_s (real time: SIGKILL): no frame after it",
    "instance_kill": "estimator instance `instance` dies at at_s (-1: every one; real time: SIGKILL, no restart)",
    "recorder_kill": "the recorder dies at at_s (real time only: SIGKILL; the supervisor starts a new log segment)",
    "outlier_burst": "`count` fixes from at_s, each offset by offset_m in the ship frame (a consistent outlier)",
    "out_of_order_burst": "`count` fixes from at_s held and delivered together, newest first",
    "bad_first_fix": "the first fix offset by offset_m (the filter starts on an outlier)",
    "nan_first_fix": "the first fix's covariance is NaN",
    "imu_gap": "no IMU sample in [at_s, at_s + duration_s)",
    "imu_nan": "`count` IMU samples from at_s are NaN",
    "plant_stall": "the plant stops for duration_s from at_s (real time: SIGSTOP, SIGCONT): no truth, IMU or mocap "
                   "meanwhile; the vehicle flies on under the commands it gets",
    "clock_jump": "the ground's clock jumps by jump_s at at_s: every later fix is stamped that much off",
    "disk_full": "the log's file cannot grow past its size at at_s (a file-size limit, RLIMIT_FSIZE, on the "
                 "process that writes it): the recorder reports it on /recording and the failsafe lands",
}
PROCESS_KINDS = ("ground_kill", "instance_kill", "recorder_kill", "plant_stall")  # real time signals a process
REALTIME_ONLY = ("recorder_kill",)  # simulated time has no recorder process to kill


@dataclass
class FaultsConfig:
    """One fault at a configured time (``vitlctl.faults``)."""

    _target_: str = "vitlctl.faults.FaultPlan"
    kind: str = fld("none", "the fault (conf/faults/ has one scenario per kind)", choices=tuple(KINDS))
    at_s: float = fld(30.0, "flight time at which it starts (the outback's first leg is under way at 30 s)",
                      unit="s", ge=0)
    duration_s: float = fld(0.0, "how long it lasts (blackouts, gaps, stalls)", unit="s", ge=0)
    instance: int = fld(-1, "instance_kill: which instance (-1: every one)", ge=-1)
    count: int = fld(5, "bursts and imu_nan: how many fixes or samples", ge=1)
    offset_m: list[float] = fld([1.5, 0.0, 0.0], "outliers: the offset added to each fix's position (ship frame)",
                                unit="m", length=3)
    jump_s: float = fld(1.0, "clock_jump: the jump of the ground's clock", unit="s")


SCHEMAS: dict[str, type] = {"default": FaultsConfig}


def register(cs) -> None:
    """Store this group's schemas in Hydra's ConfigStore under ``schema/faults/<option>``."""
    for name, node in SCHEMAS.items():
        cs.store(group="schema/faults", name=name, node=node)

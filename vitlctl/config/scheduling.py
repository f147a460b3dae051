"""The ``scheduling`` group: how frames are shared among the estimator instances."""

from __future__ import annotations

from dataclasses import dataclass

from vitlctl.config.fields import fld

# Each instance is a process of its own in real time (its own network in memory, its own port) and a network
# in this process in simulated time; the paper measures 1-4 on the Jetson, where 4 already saturate it.
MAX_INSTANCES = 16
INSTANCES_WHY = "MAX_INSTANCES: each instance is a process with its own network and port; the paper runs 1-4"
# A frame grid faster than the renderer (60-110 FPS on the paper's laptop) only drops frames; the paper's
# fixes come at 5-11 Hz.
MAX_RATE_HZ = 100.0
RATE_WHY = "no renderer here draws faster; the paper's fixes come at 5-11 Hz"


@dataclass
class GridSchedulingConfig:
    """N estimator instances on staggered frames of a fixed time grid (explicit wait)."""

    rate_hz: float = fld(5.0, "commanded fix rate over all instances (set below sustained throughput)", unit="Hz", gt=0,
                         le=MAX_RATE_HZ, why=RATE_WHY)
    instances: int = fld(2, "parallel estimator instances; instance k takes frames k, k+N, ...", ge=1,
                         le=MAX_INSTANCES, why=INSTANCES_WHY)
    start_s: float = fld(0.0, "time of the grid's first frame", unit="s", ge=0)


SCHEMAS: dict[str, type] = {"grid": GridSchedulingConfig}


def register(cs) -> None:
    """Store this group's schemas in Hydra's ConfigStore under ``schema/scheduling/<option>``."""
    for name, node in SCHEMAS.items():
        cs.store(group="schema/scheduling", name=name, node=node)

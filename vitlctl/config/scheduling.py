"""The ``scheduling`` group: how frames are shared among the estimator instances."""

from __future__ import annotations

from dataclasses import dataclass

from vitlctl.config.fields import fld


@dataclass
class GridSchedulingConfig:
    """N estimator instances on staggered frames of a fixed time grid (explicit wait)."""

    rate_hz: float = fld(5.0, "commanded fix rate over all instances (set below sustained throughput)", unit="Hz", gt=0)
    instances: int = fld(2, "parallel estimator instances; instance k takes frames k, k+N, ...", ge=1)
    start_s: float = fld(0.0, "time of the grid's first frame", unit="s", ge=0)


SCHEMAS: dict[str, type] = {"grid": GridSchedulingConfig}


def register(cs) -> None:
    """Store this group's schemas in Hydra's ConfigStore under ``schema/scheduling/<option>``."""
    for name, node in SCHEMAS.items():
        cs.store(group="schema/scheduling", name=name, node=node)

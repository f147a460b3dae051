"""The ``failsafe`` group: the flight computer's failsafe (``vitlctl.nodes.failsafe``)."""

from __future__ import annotations

from dataclasses import dataclass

from vitlctl.config.fields import fld


@dataclass
class FailsafeConfig:
    """The flight computer's failsafe: stop and land where it is when vision is lost (``vitlctl.nodes.failsafe``)."""

    _target_: str = "vitlctl.nodes.failsafe.FailsafeNode"
    vision_timeout_s: float = fld(2.0, "land when no fix has been accepted for this long while flying (0: never)",
                                  unit="s", ge=0)
    max_position_sigma_m: float = fld(1.0, "land when the estimate's position sigma (largest axis) exceeds this "
                                           "(0: never)", unit="m", ge=0)


SCHEMAS: dict[str, type] = {"default": FailsafeConfig}


def register(cs) -> None:
    """Store this group's schemas in Hydra's ConfigStore under ``schema/failsafe/<option>``."""
    for name, node in SCHEMAS.items():
        cs.store(group="schema/failsafe", name=name, node=node)

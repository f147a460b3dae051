"""The ``controller`` group."""

from __future__ import annotations

from dataclasses import dataclass

from vitlctl.config.fields import fld


@dataclass
class GeometricControllerConfig:
    """Geometric tracking controller on SE(3) (Lee, Leok, McClamroch 2010)."""

    _target_: str = "vitlctl.nodes.controller.GeometricController"
    rate_hz: float = fld(200.0, "control rate", unit="Hz", gt=0)
    kx: list[float] = fld([16.0, 16.0, 20.0], "position gain per axis", unit="N/m", gt=0, length=3)
    kv: list[float] = fld([12.0, 12.0, 12.0], "velocity gain per axis", unit="N s/m", gt=0, length=3)
    kr: list[float] = fld([1.6, 1.6, 0.6], "attitude gain per body axis", unit="N m/rad", gt=0, length=3)
    kw: list[float] = fld([0.4, 0.4, 0.1], "angular-rate gain per body axis", unit="N m s/rad", gt=0, length=3)
    ki_x: float = fld(0.0, "position integral gain (0 disables)", unit="N/(m s)", ge=0)
    ki_x_limit: float = fld(1.0, "saturation of the position integral state", unit="m s", gt=0)
    ki_r: float = fld(0.0, "attitude integral gain (0 disables)", unit="N m/(rad s)", ge=0)
    ki_r_limit: float = fld(0.5, "saturation of the attitude integral state", unit="rad s", gt=0)


SCHEMAS: dict[str, type] = {"geometric": GeometricControllerConfig}


def register(cs) -> None:
    """Store this group's schemas in Hydra's ConfigStore under ``schema/controller/<option>``."""
    for name, node in SCHEMAS.items():
        cs.store(group="schema/controller", name=name, node=node)

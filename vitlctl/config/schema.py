"""The root of the composed config, and the registry of every group's schemas.

Every config dataclass lives in this package, one module per group
(``vitlctl.config.vehicle``, ``.perception``, ``.renderer``, ...); none imports
an implementation module, so reading or checking a config loads neither torch
nor ZeroMQ, numba, viser or OpenCV.  Each YAML option in ``conf/`` starts from
its schema (``defaults: [/schema/<group>/<option>@_here_]``), so Hydra rejects
an unknown key or a wrong type while composing; the ranges in the field
metadata and each schema's ``check()`` are enforced by
``vitlctl.config.validate``.  ``_target_`` names the class that the pipeline
builds from the option.

Each group's module registers its schemas (``register(cs)``); the built-in
options reach Hydra's ConfigStore through the same ``vitlctl.plugins`` entry
point that a plugin uses (``register_builtin``, entry point ``builtin``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from omegaconf import MISSING

from vitlctl.config import camera, controller, estimator, failsafe, faults, perception, renderer, runtime, scheduling, vehicle
from vitlctl.config.camera import CameraConfig
from vitlctl.config.controller import GeometricControllerConfig
from vitlctl.config.estimator import DkfEstimatorConfig, MocapEstimatorConfig, TruthEstimatorConfig
from vitlctl.config.failsafe import FailsafeConfig
from vitlctl.config.faults import FaultsConfig
from vitlctl.config.fields import fld
from vitlctl.config.mission import FLIGHT_WHY, MAX_FLIGHT_S, LegConfig, MissionConfig
from vitlctl.config.perception import OraclePerceptionConfig, TnnmoPerceptionConfig
from vitlctl.config.renderer import GaussianRendererConfig, MeshRendererConfig
from vitlctl.config.run import RunConfig
from vitlctl.config.runtime import CurveConfig, LinkConfig, RealtimeRuntimeConfig, SimRuntimeConfig
from vitlctl.config.scene import AppearanceConfig, RandomizeConfig, ShipConfig
from vitlctl.config.scheduling import GridSchedulingConfig
from vitlctl.config.vehicle import VehicleConfig
from vitlctl.config.viewer import ViewerConfig

GROUP_MODULES = (vehicle, controller, estimator, runtime, perception, scheduling, renderer, failsafe, faults, camera)


@dataclass
class VitlConfig:
    """The root: one field per config group plus run-wide settings."""

    vehicle: VehicleConfig = MISSING
    controller: Any = MISSING
    estimator: Any = MISSING
    runtime: Any = MISSING
    hardware: Any = MISSING
    perception: Any = MISSING
    scheduling: Any = MISSING
    renderer: Any = MISSING
    camera: CameraConfig = MISSING  # intrinsics and T_BC: the renderer, the perception, the filter and the GUI use it
    failsafe: FailsafeConfig = MISSING
    faults: FaultsConfig = MISSING  # one fault injected at a configured time (faults=none: nothing)
    mission: MissionConfig = field(default_factory=MissionConfig)
    ship: ShipConfig = field(default_factory=ShipConfig)
    run: RunConfig = field(default_factory=RunConfig)
    seed: int = fld(0, "seed of every random generator in the run (each component derives its own stream)", ge=0)
    gui: bool = fld(False, "open the web GUI (viser) beside the flight (a simulated one is paced to the wall clock "
                           "unless runtime.pace is set; a real-time one is watched over its ZeroMQ stream)")
    viewer: ViewerConfig = field(default_factory=ViewerConfig)
    nodes: dict[str, Any] = field(default_factory=dict)  # nodes an option adds (a plugin's: +nodes=<name>), by name;
    # a graph places each one (built_from: nodes.<name>)

    def check(self) -> list[str]:
        """The flight's length: the mission's least duration (it needs the vehicle's gear height) and the run's cap,
        each at most ``MAX_FLIGHT_S``, checked before anything samples the mission on its tick grid."""
        errs = [f"mission.{m}" for m in self.mission.length_errors(getattr(self.vehicle, "gear_height_m", 0.0))]
        # runtime.max_duration_s is the runtime options' field (vitlctl/config/runtime.py); its cap is checked here
        # with the mission's, from the one MAX_FLIGHT_S
        cap = getattr(self.runtime, "max_duration_s", None)
        if isinstance(cap, (int, float)) and cap > MAX_FLIGHT_S:
            errs.append(f"runtime.max_duration_s: must be <= {MAX_FLIGHT_S} ({FLIGHT_WHY}), got {cap:g}")
        return errs


# Schemas that YAML options extend, by group (the built-in ones; plugins add theirs to the ConfigStore).
GROUP_SCHEMAS: dict[str, dict[str, type]] = {m.__name__.rpartition(".")[2]: dict(m.SCHEMAS) for m in GROUP_MODULES}


def register(cs) -> None:
    """Store the root schema and every built-in group's schemas (``schema/<group>/<name>``)."""
    cs.store(name="vitl_schema", node=VitlConfig)
    for m in GROUP_MODULES:
        m.register(cs)


__all__ = [
    "AppearanceConfig", "CameraConfig", "CurveConfig", "DkfEstimatorConfig", "FailsafeConfig",
    "GaussianRendererConfig", "GeometricControllerConfig", "GridSchedulingConfig", "LegConfig", "LinkConfig",
    "MeshRendererConfig", "MissionConfig", "MocapEstimatorConfig", "OraclePerceptionConfig", "RandomizeConfig",
    "RealtimeRuntimeConfig", "RunConfig", "ShipConfig", "SimRuntimeConfig", "TnnmoPerceptionConfig",
    "TruthEstimatorConfig", "VehicleConfig", "ViewerConfig", "VitlConfig", "GROUP_SCHEMAS", "register",
]

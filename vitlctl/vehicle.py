"""The quadrotor model built from ``vehicle`` config: packed parameters and the mixer."""

from __future__ import annotations

import numpy as np

from vitlctl.config.vehicle import VehicleConfig
from vitlctl.core import dynamics
from vitlctl.frames import G


def rotor_layout(frame: str, arm_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Rotor positions (4x3, body frame) and spin signs (+1: reaction torque along +b3)."""
    base = 0.0 if frame == "plus" else np.pi / 4.0
    ang = base + np.arange(4) * np.pi / 2.0
    pos = np.stack([arm_m * np.cos(ang), arm_m * np.sin(ang), np.zeros(4)], axis=1)
    spin = np.array([1.0, -1.0, 1.0, -1.0])
    return pos, spin


class Quadrotor:
    """Vehicle parameters in the forms the dynamics, controller and mixer use."""

    def __init__(self, cfg: VehicleConfig):
        self.cfg = cfg
        self.mass = float(cfg.mass_kg)
        self.inertia = np.diag(np.asarray(cfg.inertia_kgm2, dtype=float))
        self.inertia_inv = np.linalg.inv(self.inertia)
        self.rotor_pos, self.rotor_spin = rotor_layout(cfg.frame, cfg.arm_length_m)
        self.kf = float(cfg.thrust_coeff)
        self.km = float(cfg.torque_to_thrust_m * cfg.thrust_coeff)
        self.w_min = float(cfg.rotor_speed_min_rad_s)
        self.w_max = float(cfg.rotor_speed_max_rad_s)
        self.t_min = self.kf * self.w_min**2
        self.t_max = self.kf * self.w_max**2
        self.gear_height = float(cfg.gear_height_m)
        self.marker_offset = np.asarray(cfg.marker_offset_m, dtype=float)
        self.alloc = dynamics.allocation_matrix(self.rotor_pos, self.rotor_spin, cfg.torque_to_thrust_m)
        self.alloc_inv = np.ascontiguousarray(np.linalg.inv(self.alloc))
        self.packed = dynamics.pack_params(
            self.mass,
            self.inertia,
            self.rotor_pos,
            self.rotor_spin,
            self.kf,
            self.km,
            cfg.motor_tau_s,
            self.w_min,
            self.w_max,
            cfg.drag_coeff_ns_per_m,
            G,
            self.gear_height,
        )

    @property
    def hover_rotor_speed(self) -> float:
        return dynamics.hover_rotor_speed(self.mass, self.kf, G)

    def rotor_speeds_for(self, thrusts: np.ndarray) -> np.ndarray:
        """Rotor speed commands [rad/s] that give the thrusts [N] in steady state."""
        return np.sqrt(np.clip(thrusts, 0.0, None) / self.kf)

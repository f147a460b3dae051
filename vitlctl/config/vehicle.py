"""The ``vehicle`` group: the airframe."""

from __future__ import annotations

from dataclasses import dataclass

from vitlctl.config.fields import fld


@dataclass
class VehicleConfig:
    """The airframe.  Figures for FDCL's (GWU) ~2 kg lab quadrotor, see conf/vehicle/fdcl_quad.yaml."""

    _target_: str = "vitlctl.vehicle.Quadrotor"
    name: str = fld("quad", "vehicle name")
    mass_kg: float = fld(1.95, "total mass", unit="kg", gt=0)
    inertia_kgm2: list[float] = fld([0.02, 0.02, 0.04], "principal inertia Jxx, Jyy, Jzz", unit="kg m^2", gt=0, length=3)
    frame: str = fld("plus", "rotor layout: 'plus' (rotor 1 on +x) or 'x' (rotor 1 at +45 deg)", choices=("plus", "x"))
    arm_length_m: float = fld(0.23, "CoM to rotor axis distance", unit="m", gt=0)
    thrust_coeff: float = fld(1.48e-5, "rotor thrust = thrust_coeff * w^2", unit="N s^2/rad^2", gt=0)
    torque_to_thrust_m: float = fld(0.0135, "rotor reaction torque per newton of thrust", unit="m", gt=0)
    motor_tau_s: float = fld(0.03, "first-order motor speed time constant", unit="s", gt=0)
    rotor_speed_min_rad_s: float = fld(0.0, "lowest rotor speed while armed", unit="rad/s", ge=0)
    rotor_speed_max_rad_s: float = fld(920.0, "highest rotor speed (loaded, full throttle)", unit="rad/s", gt=0)
    drag_coeff_ns_per_m: float = fld(0.0, "linear translational drag coefficient", unit="N s/m", ge=0)
    gear_height_m: float = fld(0.1, "CoM height above the deck when resting on the gear", unit="m", ge=0)
    marker_offset_m: list[float] = fld([0.0, 0.0, 0.08], "Vicon marker-frame origin in the body frame", unit="m", length=3)

    def check(self) -> list[str]:
        errs = []
        if self.rotor_speed_max_rad_s <= self.rotor_speed_min_rad_s:
            errs.append(f"rotor_speed_max_rad_s: must exceed rotor_speed_min_rad_s ({self.rotor_speed_min_rad_s})")
        lift = 4.0 * self.thrust_coeff * self.rotor_speed_max_rad_s**2
        weight = self.mass_kg * 9.81
        if lift <= weight:
            errs.append(f"thrust_coeff: the rotors cannot lift the vehicle ({lift:.1f} N max < {weight:.1f} N weight)")
        return errs


SCHEMAS: dict[str, type] = {"quadrotor": VehicleConfig}


def register(cs) -> None:
    """Store this group's schemas in Hydra's ConfigStore under ``schema/vehicle/<option>``."""
    for name, node in SCHEMAS.items():
        cs.store(group="schema/vehicle", name=name, node=node)

"""Quadrotor rigid-body dynamics on SE(3) with a rotor model.  Pure and compiled.

State layout (one flat float64 array, so that numba kernels and the filter can
share it without allocation):

====== ======= ==============================================
slice  symbol  meaning
====== ======= ==============================================
0:3    x       position of the CoM in S [m]
3:6    v       velocity in S [m/s]
6:15   R       attitude R_SB, row-major 3x3
15:18  omega   body angular velocity [rad/s]
18:22  w_rot   rotor speeds [rad/s]
====== ======= ==============================================

Forces: rotor i produces thrust ``kf * w_i^2`` along +b3 at position ``r_i``
and a reaction torque ``spin_i * km * w_i^2`` about b3; motor speeds follow
their commands with a first-order lag ``tau_motor`` and stay within
``[w_min, w_max]``.  Linear drag ``-c_drag * v`` and a constant external force
are optional.  Gravity is ``-G e3``.

The integrator is the Runge-Kutta-Munthe-Kaas method of order 4 (RKMK4): the
attitude stages live in the Lie algebra and every rotation is an exact
exponential, so R stays on SO(3) to round-off.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from vitlctl.core import so3

STATE_DIM = 22
X = slice(0, 3)
V = slice(3, 6)
R_SLICE = slice(6, 15)
OMEGA = slice(15, 18)
ROTORS = slice(18, 22)

# Packed vehicle parameters (see ``pack_params``).
P_MASS, P_KF, P_KM, P_TAU, P_WMIN, P_WMAX, P_DRAG, P_GRAV, P_GEAR = range(9)
N_SCALAR = 9


def pack_params(
    mass_kg: float,
    inertia_kgm2: np.ndarray,
    rotor_positions_m: np.ndarray,
    rotor_spin: np.ndarray,
    thrust_coeff: float,
    torque_coeff: float,
    motor_tau_s: float,
    rotor_speed_min: float,
    rotor_speed_max: float,
    drag_coeff: float,
    gravity: float,
    gear_height_m: float,
):
    """Pack parameters into the arrays the compiled kernels take.

    Returns ``(scalars, inertia 3x3, rotor positions 4x3, rotor spin 4)``.
    """
    scalars = np.array(
        [
            mass_kg,
            thrust_coeff,
            torque_coeff,
            motor_tau_s,
            rotor_speed_min,
            rotor_speed_max,
            drag_coeff,
            gravity,
            gear_height_m,
        ],
        dtype=np.float64,
    )
    inertia = np.ascontiguousarray(np.asarray(inertia_kgm2, dtype=np.float64).reshape(3, 3))
    pos = np.ascontiguousarray(np.asarray(rotor_positions_m, dtype=np.float64).reshape(4, 3))
    spin = np.ascontiguousarray(np.asarray(rotor_spin, dtype=np.float64).reshape(4))
    return scalars, inertia, pos, spin


def allocation_matrix(rotor_positions_m: np.ndarray, rotor_spin: np.ndarray, torque_to_thrust_m: float):
    """4x4 matrix A with ``[f, M1, M2, M3] = A @ thrusts`` for thrust along +b3."""
    a = np.zeros((4, 4))
    e3 = np.array([0.0, 0.0, 1.0])
    for i in range(4):
        a[0, i] = 1.0
        a[1:, i] = np.cross(rotor_positions_m[i], e3) + rotor_spin[i] * torque_to_thrust_m * e3
    return a


@njit(cache=True)
def rotor_wrench(w_rot, kf, km, pos, spin):
    """Total thrust [N] along b3 and body moment [N m] from rotor speeds."""
    f = 0.0
    m = np.zeros(3)
    for i in range(4):
        t = kf * w_rot[i] * w_rot[i]
        f += t
        # r_i x (t e3) = t * (r_y, -r_x, 0)
        m[0] += t * pos[i, 1]
        m[1] -= t * pos[i, 0]
        m[2] += spin[i] * km * w_rot[i] * w_rot[i]
    return f, m


@njit(cache=True)
def _derivative(s, rot, w_cmd, scalars, inertia, inertia_inv, pos, spin, f_ext):
    """Time derivative of (v, v_dot, omega_dot, rotor_dot) at state ``s`` with attitude ``rot``."""
    mass = scalars[P_MASS]
    kf = scalars[P_KF]
    km = scalars[P_KM]
    tau = scalars[P_TAU]
    drag = scalars[P_DRAG]
    g = scalars[P_GRAV]
    v = s[3:6]
    om = s[15:18]
    w_rot = s[18:22]
    f, m = rotor_wrench(w_rot, kf, km, pos, spin)
    acc = np.empty(3)
    for k in range(3):
        acc[k] = (f * rot[k, 2] - drag * v[k] + f_ext[k]) / mass
    acc[2] -= g
    j_om = inertia @ om
    om_dot = inertia_inv @ (m - so3.cross(om, j_om))
    w_dot = (w_cmd - w_rot) / tau
    return v.copy(), acc, om_dot, w_dot


@njit(cache=True)
def _clip_rotors(s, wmin, wmax):
    for i in range(18, 22):
        if s[i] < wmin:
            s[i] = wmin
        elif s[i] > wmax:
            s[i] = wmax


@njit(cache=True)
def step_free(s, w_cmd, dt, scalars, inertia, inertia_inv, pos, spin, f_ext):
    """One RK4 step of the free-flight dynamics (no ground).  Returns the new state."""
    wmin = scalars[P_WMIN]
    wmax = scalars[P_WMAX]
    wc = w_cmd.copy()
    for i in range(4):
        wc[i] = min(max(wc[i], wmin), wmax)
    r0 = s[6:15].copy().reshape(3, 3)

    # RKMK4: R(t) = R0 exp(theta(t)) with theta' = Jr(theta)^-1 omega, so the
    # stages live in the Lie algebra and every rotation is an exact exponential.
    k1x, k1v, k1o, k1w = _derivative(s, r0, wc, scalars, inertia, inertia_inv, pos, spin, f_ext)
    k1r = s[15:18].copy()

    s2 = s.copy()
    s2[0:3] += 0.5 * dt * k1x
    s2[3:6] += 0.5 * dt * k1v
    s2[15:18] += 0.5 * dt * k1o
    s2[18:22] += 0.5 * dt * k1w
    th2 = 0.5 * dt * k1r
    k2x, k2v, k2o, k2w = _derivative(s2, r0 @ so3.exp(th2), wc, scalars, inertia, inertia_inv, pos, spin, f_ext)
    k2r = so3.right_jacobian_inv(th2) @ s2[15:18]

    s3 = s.copy()
    s3[0:3] += 0.5 * dt * k2x
    s3[3:6] += 0.5 * dt * k2v
    s3[15:18] += 0.5 * dt * k2o
    s3[18:22] += 0.5 * dt * k2w
    th3 = 0.5 * dt * k2r
    k3x, k3v, k3o, k3w = _derivative(s3, r0 @ so3.exp(th3), wc, scalars, inertia, inertia_inv, pos, spin, f_ext)
    k3r = so3.right_jacobian_inv(th3) @ s3[15:18]

    s4 = s.copy()
    s4[0:3] += dt * k3x
    s4[3:6] += dt * k3v
    s4[15:18] += dt * k3o
    s4[18:22] += dt * k3w
    th4 = dt * k3r
    k4x, k4v, k4o, k4w = _derivative(s4, r0 @ so3.exp(th4), wc, scalars, inertia, inertia_inv, pos, spin, f_ext)
    k4r = so3.right_jacobian_inv(th4) @ s4[15:18]

    out = s.copy()
    out[0:3] += dt / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
    out[3:6] += dt / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    out[15:18] += dt / 6.0 * (k1o + 2.0 * k2o + 2.0 * k3o + k4o)
    out[18:22] += dt / 6.0 * (k1w + 2.0 * k2w + 2.0 * k3w + k4w)
    inc = dt / 6.0 * (k1r + 2.0 * k2r + 2.0 * k3r + k4r)
    r_new = r0 @ so3.exp(inc)
    out[6:15] = r_new.reshape(9)
    _clip_rotors(out, wmin, wmax)
    return out


@njit(cache=True)
def step(s, w_cmd, dt, scalars, inertia, inertia_inv, pos, spin, f_ext, ground_z):
    """One step with unilateral ground contact at height ``ground_z`` (of the deck).

    The contact is active only while the rotors cannot lift the vehicle: it
    holds the gear on the ground and stops sliding and rocking.  As soon as thrust exceeds weight the vehicle leaves the ground
    with the acceleration the free dynamics give - nothing sticks.
    Returns ``(new_state, on_ground)``.
    """
    gear = scalars[P_GEAR]
    out = step_free(s, w_cmd, dt, scalars, inertia, inertia_inv, pos, spin, f_ext)
    z_floor = ground_z + gear
    if out[2] <= z_floor:
        f, _ = rotor_wrench(out[18:22], scalars[P_KF], scalars[P_KM], pos, spin)
        r = out[6:15].copy().reshape(3, 3)
        lift = f * r[2, 2] + f_ext[2] - scalars[P_MASS] * scalars[P_GRAV]
        out[2] = z_floor
        if out[5] < 0.0:
            out[5] = 0.0
        if lift <= 0.0:
            # Resting on the gear: no sliding, no rocking.  The gear's reaction brings the
            # vehicle to rest within the step, decelerating it evenly: it slides and turns
            # half of what its rates at the start of the step would give, and then holds
            # that pose (a vehicle already at rest does not move at all).  The free step's
            # turn and slide under the rotors' moment did not happen: keeping them would be
            # motion that no gyro or accelerometer sees (and a snap to level would be one too).
            # With rates sampled at the step's ends, what the gyro says (the trapezoid
            # (omega + 0) / 2 * dt) is then exactly what the vehicle did.
            out[0] = s[0] + 0.5 * dt * s[3]
            out[1] = s[1] + 0.5 * dt * s[4]
            r_rest = s[6:15].copy().reshape(3, 3) @ so3.exp(0.5 * dt * s[15:18])
            out[6:15] = r_rest.reshape(9)
            out[3] = 0.0
            out[4] = 0.0
            out[5] = 0.0
            out[15] = 0.0
            out[16] = 0.0
            out[17] = 0.0
        return out, True  # in contact (resting, or touching while the rotors spin up or down)
    return out, False


@njit(cache=True)
def specific_force(s, on_ground, scalars, pos, spin, f_ext):
    """What an accelerometer at the CoM reads [m/s^2, body frame]: (a - g) in B."""
    r = s[6:15].copy().reshape(3, 3)
    g = scalars[P_GRAV]
    if on_ground:
        # a = 0, so the reading is R^T (0, 0, g).
        return np.array([r[2, 0] * g, r[2, 1] * g, r[2, 2] * g])
    f, _ = rotor_wrench(s[18:22], scalars[P_KF], scalars[P_KM], pos, spin)
    mass = scalars[P_MASS]
    drag = scalars[P_DRAG]
    world = np.empty(3)
    for k in range(3):
        world[k] = (-drag * s[3 + k] + f_ext[k]) / mass
    body = r.T @ world
    body[2] += f / mass
    return body


def hover_rotor_speed(mass_kg: float, thrust_coeff: float, gravity: float) -> float:
    """Rotor speed [rad/s] at which four rotors carry the weight."""
    return math.sqrt(mass_kg * gravity / (4.0 * thrust_coeff))


def make_state(x=None, v=None, rot=None, omega=None, rotors=None) -> np.ndarray:
    """Assemble a flat state vector (defaults: at rest at the origin, level)."""
    s = np.zeros(STATE_DIM)
    if x is not None:
        s[X] = x
    if v is not None:
        s[V] = v
    s[R_SLICE] = (np.eye(3) if rot is None else np.asarray(rot, dtype=float)).reshape(9)
    if omega is not None:
        s[OMEGA] = omega
    if rotors is not None:
        s[ROTORS] = rotors
    return s


@njit(cache=True)
def advance(s, on_ground, w_cmd, h, n, scalars, inertia, inertia_inv, pos, spin, f_ext, ground_z):
    """``n`` steps of ``h`` seconds with ground contact (``on_ground``: the contact state now).

    Returns ``(state, on_ground, specific_force)`` at the end.  In a tick that
    touched the ground the specific force is the tick's average, from the
    velocity change, so the accelerometer also feels the (otherwise
    instantaneous) impact of a touchdown, as a real one does.
    """
    v0 = s[3:6].copy()
    touched = False
    for _ in range(n):
        s, on_ground = step(s, w_cmd, h, scalars, inertia, inertia_inv, pos, spin, f_ext, ground_z)
        touched = touched or on_ground
    if touched:
        a = (s[3:6] - v0) / (n * h)
        a[2] += scalars[P_GRAV]
        r = s[6:15].copy().reshape(3, 3)
        return s, on_ground, r.T @ a
    return s, on_ground, specific_force(s, on_ground, scalars, pos, spin, f_ext)

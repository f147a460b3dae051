"""Geometric tracking control on SE(3) (Lee, Leok & McClamroch, CDC 2010).  Pure and compiled.

Written for vitlctl's z-up frames (``vitlctl.frames``): thrust acts along +b3,
gravity is ``-g e3``, so the desired force is

    A = -kx ex - kv ev - ki eI + m g e3 + m xd''      (eq. 15 of Lee et al. with e3 flipped)
    f = A . R e3,   b3c = A / |A|

and the moment is Lee et al.'s eq. (16)

    M = -kR eR - kW eW + W x J W - J (hat(W) R^T Rc Wc - R^T Rc Wc')

The commanded attitude's rate and acceleration (Wc, Wc') are computed
analytically from the trajectory's jerk and snap and the model acceleration
(no numerical differentiation), as in FDCL's flight software.

Mixing to rotor thrusts keeps attitude authority first: if the thrust request
cannot be met together with the moment, the collective is moved as little as
possible to keep the moment; only if the moment alone exceeds what the rotors
can give is the moment scaled down (keeping its direction).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from vitlctl.core import so3

# Packed gains (see ``pack_gains``).
N_GAINS = 16


def pack_gains(kx, kv, kr, kw, ki_x: float, ki_limit: float, ki_r: float, ki_r_limit: float) -> np.ndarray:
    """Flatten gains: kx(3), kv(3), kR(3), kW(3), ki_x, ki_limit, ki_R, ki_R_limit."""
    g = np.zeros(N_GAINS)
    g[0:3] = kx
    g[3:6] = kv
    g[6:9] = kr
    g[9:12] = kw
    g[12] = ki_x
    g[13] = ki_limit
    g[14] = ki_r
    g[15] = ki_r_limit
    return g


@njit(cache=True)
def _unit_derivs(q, q1, q2):
    """u = q/|q| and its first two time derivatives."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2])
    u = q / n
    qq1 = q[0] * q1[0] + q[1] * q1[1] + q[2] * q1[2]
    q1q1 = q1[0] * q1[0] + q1[1] * q1[1] + q1[2] * q1[2]
    qq2 = q[0] * q2[0] + q[1] * q2[1] + q[2] * q2[2]
    n3 = n * n * n
    u1 = q1 / n - q * (qq1 / n3)
    u2 = q2 / n - q1 * (2.0 * qq1 / n3) - q * ((q1q1 + qq2) / n3) + q * (3.0 * qq1 * qq1 / (n3 * n * n))
    return u, u1, u2


@njit(cache=True)
def geometric_control(x, v, rot, om, xd, vd, ad, jd, sd, b1d, b1d1, b1d2, gains, mass, inertia, g, e_int, e_int_r, dt):
    """Thrust and moment that track the desired trajectory from the given state.

    Arguments are the (estimated) state ``x, v, R_SB, omega``, the desired
    position and its four derivatives, the heading direction b1d and its two
    derivatives, the packed gains, the vehicle's mass and inertia, gravity, the
    position and attitude integral states and the step [s] for integrating them.

    Returns ``(f, M, Rc, Wc, Wc_dot, e_int_new, e_int_r_new, ex, ev, eR, eW)``.
    """
    kx = gains[0:3]
    kv = gains[3:6]
    kr = gains[6:9]
    kw = gains[9:12]
    ki = gains[12]
    ki_lim = gains[13]
    ki_r = gains[14]
    ki_r_lim = gains[15]
    e3 = np.array([0.0, 0.0, 1.0])

    ex = x - xd
    ev = v - vd
    e_int_new = e_int + ex * dt if ki > 0.0 else e_int * 0.0
    for k in range(3):
        e_int_new[k] = min(max(e_int_new[k], -ki_lim), ki_lim)

    a_cmd = -kx * ex - kv * ev - ki * e_int_new + mass * g * e3 + mass * ad
    b3 = rot[:, 2].copy()
    b3_dot = rot @ so3.cross(om, e3)
    f = a_cmd[0] * b3[0] + a_cmd[1] * b3[1] + a_cmd[2] * b3[2]

    # Acceleration errors from the model (no accelerometer in the loop).  The
    # rotors cannot pull, so the model uses the thrust they can give (>= 0):
    # with the unclipped (negative) request an inverted vehicle would get a
    # feed-forward rate that turns it further over.
    f_m = f if f > 0.0 else 0.0
    ea = (f_m / mass) * b3 - g * e3 - ad
    a_dot = -kx * ev - kv * ea + mass * jd
    f_dot = 0.0
    if f > 0.0:
        f_dot = (a_dot[0] * b3[0] + a_dot[1] * b3[1] + a_dot[2] * b3[2]) + (
            a_cmd[0] * b3_dot[0] + a_cmd[1] * b3_dot[1] + a_cmd[2] * b3_dot[2]
        )
    eb = (f_dot / mass) * b3 + (f_m / mass) * b3_dot - jd
    a_2dot = -kx * ea - kv * eb + mass * sd

    b3c, b3c1, b3c2 = _unit_derivs(a_cmd, a_dot, a_2dot)
    c = so3.cross(b3c, b1d)
    c1 = so3.cross(b3c1, b1d) + so3.cross(b3c, b1d1)
    c2 = so3.cross(b3c2, b1d) + 2.0 * so3.cross(b3c1, b1d1) + so3.cross(b3c, b1d2)
    b2c, b2c1, b2c2 = _unit_derivs(c, c1, c2)
    b1c = so3.cross(b2c, b3c)
    b1c1 = so3.cross(b2c1, b3c) + so3.cross(b2c, b3c1)
    b1c2 = so3.cross(b2c2, b3c) + 2.0 * so3.cross(b2c1, b3c1) + so3.cross(b2c, b3c2)

    rc = np.empty((3, 3))
    rc1 = np.empty((3, 3))
    rc2 = np.empty((3, 3))
    for k in range(3):
        rc[k, 0] = b1c[k]
        rc[k, 1] = b2c[k]
        rc[k, 2] = b3c[k]
        rc1[k, 0] = b1c1[k]
        rc1[k, 1] = b2c1[k]
        rc1[k, 2] = b3c1[k]
        rc2[k, 0] = b1c2[k]
        rc2[k, 1] = b2c2[k]
        rc2[k, 2] = b3c2[k]
    wc = so3.vee(rc.T @ rc1)
    hwc = so3.hat(wc)
    wc_dot = so3.vee(rc.T @ rc2 - hwc @ hwc)

    rtrc = rot.T @ rc
    e_r = so3.vee(rc.T @ rot)  # = 0.5 (Rc^T R - R^T Rc)^v, since vee takes the skew half
    e_w = om - rtrc @ wc
    e_int_r_new = e_int_r + e_r * dt if ki_r > 0.0 else e_int_r * 0.0
    for k in range(3):
        e_int_r_new[k] = min(max(e_int_r_new[k], -ki_r_lim), ki_r_lim)

    j_om = inertia @ om
    m = (
        -kr * e_r
        - kw * e_w
        - ki_r * e_int_r_new
        + so3.cross(om, j_om)
        - inertia @ (so3.hat(om) @ rtrc @ wc - rtrc @ wc_dot)
    )
    return f, m, rc, wc, wc_dot, e_int_new, e_int_r_new, ex, ev, e_r, e_w


@njit(cache=True)
def _collective_range(dm, alloc_inv, t_min, t_max):
    """Collective thrusts f' for which every rotor stays in [t_min, t_max] given the moment part ``dm``.

    Rotor i gets ``a_i f' + dm_i`` with ``a_i = alloc_inv[i, 0] > 0``.  Returns (lo, hi); empty if lo > hi.
    """
    lo = -1e300
    hi = 1e300
    for i in range(4):
        a_i = alloc_inv[i, 0]
        lo = max(lo, (t_min - dm[i]) / a_i)
        hi = min(hi, (t_max - dm[i]) / a_i)
    return lo, hi


@njit(cache=True)
def mix(f, m, alloc_inv, t_min, t_max):
    """Rotor thrusts [N] for a thrust/moment request, attitude first (see module doc).

    ``alloc_inv`` is the inverse of ``dynamics.allocation_matrix``.  Returns
    ``(thrusts, f_achieved, m_achieved_scale)``.
    """
    # Split into the collective part (equal on all rotors for a symmetric frame) and the moment part.
    dm = np.ascontiguousarray(alloc_inv[:, 1:]) @ m
    lo, hi = _collective_range(dm, alloc_inv, t_min, t_max)
    scale = 1.0
    if lo <= hi:
        f_new = min(max(f, lo), hi)
    else:
        # The moment alone needs more spread than the rotors have: scale it, keeping its direction.
        spread = dm.max() - dm.min()
        scale = (t_max - t_min) / spread if spread > 0.0 else 0.0
        dm = dm * scale
        lo, hi = _collective_range(dm, alloc_inv, t_min, t_max)
        f_new = min(max(f, lo), hi) if lo <= hi else 0.5 * (lo + hi)
    thrusts = alloc_inv[:, 0] * f_new + dm
    for i in range(4):
        thrusts[i] = min(max(thrusts[i], t_min), t_max)
    return thrusts, f_new, scale


@njit(cache=True)
def control_step(x, v, rot, om, xd, vd, ad, jd, sd, b1d, gains, mass, inertia, g, integ, dt, alloc_inv, t_min, t_max, kf):
    """Controller + mixer in one call (the 200 Hz path).

    ``integ`` holds the position and attitude integral states (6) and is
    updated in place.  Returns ``(out, Rc)`` with ``out = [f, M1, M2, M3,
    w1..w4]``: achieved collective thrust [N], the moment request [N m] and the
    rotor speed commands [rad/s].
    """
    zero = np.zeros(3)
    f, m, rc, _wc, _wcd, e_i, e_ir, _ex, _ev, _er, _ew = geometric_control(
        x, v, rot, om, xd, vd, ad, jd, sd, b1d, zero, zero, gains, mass, inertia, g, integ[0:3], integ[3:6], dt
    )
    integ[0:3] = e_i
    integ[3:6] = e_ir
    thrusts, f_out, _scale = mix(f, m, alloc_inv, t_min, t_max)
    out = np.empty(8)
    out[0] = f_out
    out[1:4] = m
    for i in range(4):
        out[4 + i] = math.sqrt(max(thrusts[i], 0.0) / kf)
    return out, rc

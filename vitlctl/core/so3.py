"""SO(3): the rotation group, as plain arrays.

Conventions (see ``vitlctl.frames``): a rotation matrix ``R_ab`` maps vectors
expressed in frame *b* into frame *a* (``v_a = R_ab @ v_b``).  Tangent vectors
are body-side (right) perturbations: ``R = R_hat @ exp(xi)``.  Quaternions are
scalar-first ``(w, x, y, z)`` everywhere in vitlctl; convert only at library
boundaries.

Every function here is pure and compiled with numba so that the 200 Hz loops
(dynamics, controller, filter) can call them at C speed.  They take and return
float64 numpy arrays.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_SMALL_ANGLE = 1e-8


@njit(cache=True)
def hat(w: np.ndarray) -> np.ndarray:
    """3-vector -> skew-symmetric matrix with hat(a) @ b == cross(a, b)."""
    out = np.zeros((3, 3))
    out[0, 1] = -w[2]
    out[0, 2] = w[1]
    out[1, 0] = w[2]
    out[1, 2] = -w[0]
    out[2, 0] = -w[1]
    out[2, 1] = w[0]
    return out


@njit(cache=True)
def vee(m: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix -> 3-vector (inverse of ``hat``; uses the skew part)."""
    out = np.empty(3)
    out[0] = 0.5 * (m[2, 1] - m[1, 2])
    out[1] = 0.5 * (m[0, 2] - m[2, 0])
    out[2] = 0.5 * (m[1, 0] - m[0, 1])
    return out


@njit(cache=True)
def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@njit(cache=True)
def exp(w: np.ndarray) -> np.ndarray:
    """Exponential map (Rodrigues): rotation vector [rad] -> rotation matrix."""
    theta2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    theta = math.sqrt(theta2)
    if theta < 1e-4:
        # Taylor series; the truncation error is below 1e-17 here.
        a = 1.0 - theta2 / 6.0
        b = 0.5 - theta2 / 24.0
    else:
        a = math.sin(theta) / theta
        b = (1.0 - math.cos(theta)) / theta2
    k = hat(w)
    out = np.eye(3) + a * k + b * (k @ k)
    return out


@njit(cache=True)
def log(r: np.ndarray) -> np.ndarray:
    """Logarithm map: rotation matrix -> rotation vector with norm in [0, pi]."""
    cos_theta = 0.5 * (r[0, 0] + r[1, 1] + r[2, 2] - 1.0)
    if cos_theta > 1.0:
        cos_theta = 1.0
    elif cos_theta < -1.0:
        cos_theta = -1.0
    theta = math.acos(cos_theta)
    skew = vee(r)  # = sin(theta) * axis
    if theta < 1e-4:
        # sin(theta)/theta ~ 1 - theta^2/6
        return skew * (1.0 + theta * theta / 6.0)
    if math.pi - theta < 1e-3:
        # Near pi the skew part vanishes: take the axis from the symmetric part,
        # (R + R^T)/2 - cos(theta) I = (1 - cos(theta)) a a^T.
        sym = 0.5 * (r + r.T)
        d = np.array([sym[0, 0], sym[1, 1], sym[2, 2]])
        i = int(np.argmax(d))
        col = sym[:, i].copy()
        col[i] -= cos_theta
        axis = col / math.sqrt(max(col[i] * (1.0 - cos_theta), 1e-300))
        axis = axis / math.sqrt(axis[0] ** 2 + axis[1] ** 2 + axis[2] ** 2)
        if axis[0] * skew[0] + axis[1] * skew[1] + axis[2] * skew[2] < 0.0:
            axis = -axis
        # Refine theta from both parts for accuracy right up to pi.
        s = axis[0] * skew[0] + axis[1] * skew[1] + axis[2] * skew[2]
        theta = math.atan2(s, cos_theta)
        return axis * theta
    return skew * (theta / math.sin(theta))


@njit(cache=True)
def angle(r: np.ndarray) -> float:
    """Rotation angle [rad] of R, i.e. ||log(R)||, robust over [0, pi]."""
    w = log(r)
    return math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])


@njit(cache=True)
def right_jacobian(w: np.ndarray) -> np.ndarray:
    """Right Jacobian Jr(w): exp(w + dw) ~= exp(w) exp(Jr(w) dw)."""
    theta2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    theta = math.sqrt(theta2)
    k = hat(w)
    if theta < 1e-4:
        a = 0.5 - theta2 / 24.0
        b = 1.0 / 6.0 - theta2 / 120.0
    else:
        a = (1.0 - math.cos(theta)) / theta2
        b = (theta - math.sin(theta)) / (theta2 * theta)
    return np.eye(3) - a * k + b * (k @ k)


@njit(cache=True)
def right_jacobian_inv(w: np.ndarray) -> np.ndarray:
    """Inverse of the right Jacobian: log(exp(w) exp(dw)) ~= w + Jr^-1(w) dw."""
    theta2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    theta = math.sqrt(theta2)
    k = hat(w)
    if theta < 1e-4:
        c = 1.0 / 12.0 + theta2 / 720.0
    else:
        c = 1.0 / theta2 - (1.0 + math.cos(theta)) / (2.0 * theta * math.sin(theta))
    return np.eye(3) + 0.5 * k + c * (k @ k)


@njit(cache=True)
def left_jacobian(w: np.ndarray) -> np.ndarray:
    """Left Jacobian Jl(w) = Jr(-w): exp(w + dw) ~= exp(Jl(w) dw) exp(w)."""
    return right_jacobian(-w)


@njit(cache=True)
def project(m: np.ndarray) -> np.ndarray:
    """Nearest rotation to a 3x3 matrix (Frobenius): U diag(1, 1, det(U V^T)) V^T."""
    u, _, vt = np.linalg.svd(m)
    d = np.linalg.det(u @ vt)
    corr = np.eye(3)
    corr[2, 2] = 1.0 if d >= 0.0 else -1.0
    return u @ corr @ vt


@njit(cache=True)
def from_quat(q: np.ndarray) -> np.ndarray:
    """Scalar-first unit quaternion (w, x, y, z) -> rotation matrix."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    w = q[0] / n
    x = q[1] / n
    y = q[2] / n
    z = q[3] / n
    out = np.empty((3, 3))
    out[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    out[0, 1] = 2.0 * (x * y - w * z)
    out[0, 2] = 2.0 * (x * z + w * y)
    out[1, 0] = 2.0 * (x * y + w * z)
    out[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    out[1, 2] = 2.0 * (y * z - w * x)
    out[2, 0] = 2.0 * (x * z - w * y)
    out[2, 1] = 2.0 * (y * z + w * x)
    out[2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return out


@njit(cache=True)
def to_quat(r: np.ndarray) -> np.ndarray:
    """Rotation matrix -> scalar-first unit quaternion (w, x, y, z) with w >= 0."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    q = np.empty(4)
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q[0] = 0.25 * s
        q[1] = (r[2, 1] - r[1, 2]) / s
        q[2] = (r[0, 2] - r[2, 0]) / s
        q[3] = (r[1, 0] - r[0, 1]) / s
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2.0
        q[0] = (r[2, 1] - r[1, 2]) / s
        q[1] = 0.25 * s
        q[2] = (r[0, 1] + r[1, 0]) / s
        q[3] = (r[0, 2] + r[2, 0]) / s
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2.0
        q[0] = (r[0, 2] - r[2, 0]) / s
        q[1] = (r[0, 1] + r[1, 0]) / s
        q[2] = 0.25 * s
        q[3] = (r[1, 2] + r[2, 1]) / s
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2.0
        q[0] = (r[1, 0] - r[0, 1]) / s
        q[1] = (r[0, 2] + r[2, 0]) / s
        q[2] = (r[1, 2] + r[2, 1]) / s
        q[3] = 0.25 * s
    if q[0] < 0.0:
        q = -q
    return q / math.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)


@njit(cache=True)
def from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Z-Y-X (yaw, then pitch, then roll) Euler angles [rad] -> R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    out = np.empty((3, 3))
    out[0, 0] = cy * cp
    out[0, 1] = cy * sp * sr - sy * cr
    out[0, 2] = cy * sp * cr + sy * sr
    out[1, 0] = sy * cp
    out[1, 1] = sy * sp * sr + cy * cr
    out[1, 2] = sy * sp * cr - cy * sr
    out[2, 0] = -sp
    out[2, 1] = cp * sr
    out[2, 2] = cp * cr
    return out


@njit(cache=True)
def to_rpy(r: np.ndarray) -> np.ndarray:
    """Rotation matrix -> Z-Y-X Euler angles (roll, pitch, yaw) [rad]."""
    out = np.empty(3)
    sp = -r[2, 0]
    if sp > 1.0:
        sp = 1.0
    elif sp < -1.0:
        sp = -1.0
    out[1] = math.asin(sp)
    out[0] = math.atan2(r[2, 1], r[2, 2])
    out[2] = math.atan2(r[1, 0], r[0, 0])
    return out


def rpy_batch(rs: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations -> (N, 3) roll, pitch, yaw [rad] (for plots and tables)."""
    rs = np.asarray(rs, dtype=float)
    pitch = np.arcsin(np.clip(-rs[:, 2, 0], -1.0, 1.0))
    roll = np.arctan2(rs[:, 2, 1], rs[:, 2, 2])
    yaw = np.arctan2(rs[:, 1, 0], rs[:, 0, 0])
    return np.stack([roll, pitch, yaw], axis=1)


def angle_batch(ra: np.ndarray, rb: np.ndarray) -> np.ndarray:
    """||log(Ra^T Rb)|| [rad] for two (N, 3, 3) stacks, vectorised."""
    rel = np.einsum("nji,njk->nik", ra, rb)
    cos_theta = np.clip(0.5 * (np.trace(rel, axis1=1, axis2=2) - 1.0), -1.0, 1.0)
    skew = 0.5 * np.stack(
        [rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]], axis=1
    )
    # atan2 of (sin, cos) is accurate at both ends of [0, pi], unlike arccos alone.
    return np.arctan2(np.linalg.norm(skew, axis=1), cos_theta)

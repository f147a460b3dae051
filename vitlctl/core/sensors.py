"""Sensor error models (IMU, motion capture).  Pure: the caller passes the Generator.

Continuous-time noise densities are turned into per-sample standard
deviations with ``sigma_d = density * sqrt(rate)``; bias random walks advance
by ``density * sqrt(dt)`` per sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from vitlctl.core import so3


@dataclass(frozen=True)
class ImuNoise:
    """IMU error model, densities in continuous time."""

    gyro_noise_density: float  # rad/s/sqrt(Hz)
    accel_noise_density: float  # m/s^2/sqrt(Hz)
    gyro_bias_walk: float  # rad/s^2/sqrt(Hz)
    accel_bias_walk: float  # m/s^3/sqrt(Hz)

    def per_sample(self, rate_hz: float) -> tuple[float, float, float, float]:
        """(gyro std, accel std, gyro-bias step std, accel-bias step std) per sample."""
        sq = np.sqrt(rate_hz)
        dt = 1.0 / rate_hz
        return (
            self.gyro_noise_density * sq,
            self.accel_noise_density * sq,
            self.gyro_bias_walk * np.sqrt(dt),
            self.accel_bias_walk * np.sqrt(dt),
        )


def imu_sample(omega_b, specific_force_b, bias_gyro, bias_accel, sigma_gyro, sigma_accel, rng: np.random.Generator):
    """One IMU reading: truth + bias + white noise.  Returns (gyro, accel)."""
    n = rng.standard_normal(6)
    gyro = omega_b + bias_gyro + sigma_gyro * n[:3]
    accel = specific_force_b + bias_accel + sigma_accel * n[3:]
    return gyro, accel


def bias_walk(bias, step_std: float, rng: np.random.Generator):
    """Advance a bias random walk by one sample."""
    return bias + step_std * rng.standard_normal(3)


def mocap_sample(p_marker, r_marker, sigma_pos_m: float, sigma_rot_rad: float, rng: np.random.Generator):
    """One motion-capture reading of the marker frame: position and attitude noise.

    The attitude noise is a right perturbation ``R exp(n)``, ``n ~ N(0, sigma^2 I)``.
    """
    n = rng.standard_normal(6)
    return p_marker + sigma_pos_m * n[:3], r_marker @ so3.exp(sigma_rot_rad * n[3:])


@njit(cache=True)
def imu_step(omega_b, specific_force_b, bias_gyro, bias_accel, noise, sigma_gyro, sigma_accel, step_gyro, step_accel):
    """IMU reading from 12 standard normals, then the biases advance in place (200 Hz path).

    Equivalent to ``imu_sample`` followed by two ``bias_walk`` calls.
    """
    gyro = np.empty(3)
    accel = np.empty(3)
    for k in range(3):
        gyro[k] = omega_b[k] + bias_gyro[k] + sigma_gyro * noise[k]
        accel[k] = specific_force_b[k] + bias_accel[k] + sigma_accel * noise[3 + k]
        bias_gyro[k] += step_gyro * noise[6 + k]
        bias_accel[k] += step_accel * noise[9 + k]
    return gyro, accel


@njit(cache=True)
def mocap_step(r_ws, p_ws, x_s, r_sb, marker_offset_b, noise, sigma_pos_m, sigma_rot_rad):
    """Noisy Vicon pose of the marker frame in W from the body pose in S (200 Hz path)."""
    r_wb = r_ws @ r_sb
    p_wm = r_ws @ x_s + p_ws + r_wb @ marker_offset_b
    for k in range(3):
        p_wm[k] += sigma_pos_m * noise[k]
    return p_wm, r_wb @ so3.exp(sigma_rot_rad * noise[3:6])


@njit(cache=True)
def ls_slope(ts, xs, n):
    """Least-squares slope of the first ``n`` rows of xs (n, 3) against ts: a velocity fit."""
    tm = 0.0
    for i in range(n):
        tm += ts[i]
    tm /= n
    xm = np.zeros(3)
    for i in range(n):
        for k in range(3):
            xm[k] += xs[i, k]
    xm /= n
    num = np.zeros(3)
    den = 0.0
    for i in range(n):
        dt = ts[i] - tm
        den += dt * dt
        for k in range(3):
            num[k] += dt * (xs[i, k] - xm[k])
    if den <= 0.0:
        return np.zeros(3)
    return num / den


def oracle_fix_noise(p_sc, r_sc, reference_s, depth_frac: float, lateral_frac, sigma_rot_rad,
                     rng: np.random.Generator, lateral_rotation_corr: float = 0.0):
    """A camera pose fix with the error statistics of a monocular pose estimator.

    Position error is drawn in the camera frame: ``depth_frac * range`` along the
    optical axis (z), ``lateral_frac * range`` across it (x right, y down; one
    value for both or one each), where range is the distance from the camera to
    ``reference_s`` (a point of the ship); attitude error is a right perturbation
    in the camera frame with ``sigma_rot_rad`` (one value, or one per camera axis).
    ``lateral_rotation_corr`` couples each lateral error with the rotation that
    moves the image the same way, as a monocular camera confuses them (a shift to
    the right with a turn to the left about the camera's down axis y, a shift
    down with a turn about its right axis x): correlation ``-corr`` between
    (x, theta_y) and ``+corr`` between (y, theta_x).  Returns ``(p, R, cov)`` with
    ``cov`` the 6x6 covariance of ``[dp in S, dtheta in C]`` those draws have.
    """
    rng_m = float(np.linalg.norm(np.asarray(reference_s) - p_sc))
    sig_x, sig_y = np.broadcast_to(np.asarray(lateral_frac, dtype=float), 2) * rng_m
    sig_r = np.broadcast_to(np.asarray(sigma_rot_rad, dtype=float), 3)
    sig = np.array([sig_x, sig_y, depth_frac * rng_m, *sig_r])
    c = np.diag(sig**2)
    c[0, 4] = c[4, 0] = -lateral_rotation_corr * sig[0] * sig[4]
    c[1, 3] = c[3, 1] = lateral_rotation_corr * sig[1] * sig[3]
    n = rng.standard_normal(6)
    if np.all(sig > 0.0):
        v = np.linalg.cholesky(c) @ n
    else:  # a noise-free axis: no correlation to draw (and no Cholesky of a singular matrix)
        v = sig * n
    p = p_sc + r_sc @ v[:3]
    r = r_sc @ so3.exp(v[3:])
    t = np.zeros((6, 6))
    t[:3, :3] = r_sc
    t[3:, 3:] = np.eye(3)
    cov = t @ c @ t.T
    return p, r, 0.5 * (cov + cov.T)


def imu_sample_ok(gyro, accel, max_accel: float, max_rate: float) -> bool:
    """A finite IMU sample within the sensor's range: every |accel| <= ``max_accel`` [m/s^2], every |gyro| <=
    ``max_rate`` [rad/s] (a NaN fails every comparison).  Pure and cheap: it runs on every 200 Hz sample, on plain
    floats (comparing numpy scalars one by one costs 7 us a sample)."""
    a = accel.tolist() if isinstance(accel, np.ndarray) else list(accel)
    g = gyro.tolist() if isinstance(gyro, np.ndarray) else list(gyro)
    if len(a) != 3 or len(g) != 3:
        return False
    for v in a:
        if not -max_accel <= v <= max_accel:
            return False
    for v in g:
        if not -max_rate <= v <= max_rate:
            return False
    return True

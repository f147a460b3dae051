"""Evaluation metrics of the paper's Table II.  Pure.

For a vector error e_k the figures are MSE = mean ||e_k||^2, RMSE = sqrt(MSE)
and MAE = mean ||e_k||; the attitude error is ||log(Ra^T Rb)^v|| in degrees.
(The paper's numbers are consistent with this: its RMSE is sqrt(MSE) and its
MAE lies below its RMSE.)
"""

from __future__ import annotations

import numpy as np

from vitlctl.core import so3


def error_stats(err_norm: np.ndarray) -> dict[str, float]:
    """MSE, RMSE and MAE of a sequence of error magnitudes."""
    e = np.asarray(err_norm, dtype=float)
    if e.size == 0:
        raise ValueError("error_stats needs at least one sample")
    mse = float(np.mean(e * e))
    return {"mse": mse, "rmse": float(np.sqrt(mse)), "mae": float(np.mean(np.abs(e)))}


def vector_error_stats(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    """Stats of ||a_k - b_k|| for two (N, 3) sequences."""
    return error_stats(np.linalg.norm(np.asarray(a) - np.asarray(b), axis=1))


def attitude_error_stats_deg(ra: np.ndarray, rb: np.ndarray) -> dict[str, float]:
    """Stats of ||log(Ra^T Rb)|| in degrees for two (N, 3, 3) sequences."""
    return error_stats(np.rad2deg(so3.angle_batch(ra, rb)))


def pose_twist_table(x_a, v_a, r_a, x_b, v_b, r_b) -> dict[str, dict[str, float]]:
    """Position, velocity and attitude error stats between two state histories."""
    return {
        "position": vector_error_stats(x_a, x_b),
        "velocity": vector_error_stats(v_a, v_b),
        "attitude_deg": attitude_error_stats_deg(r_a, r_b),
    }

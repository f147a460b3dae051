"""Keypoints of one ship component -> camera pose ``T_SC`` with covariance (EPnP, then Levenberg-Marquardt).

Frames as in ``vitlctl.frames``: model points are in the ship frame S, pixels
(u, v) have (0, 0) at the centre of the top-left pixel, C is the OpenCV camera
frame.  OpenCV returns ``(rvec, tvec)`` with ``p_C = R_CS p_S + t``; the pose
returned here is ``T_SC = (R_CS^T, -R_CS^T t)``.

Covariance
----------
The error state is the one ``PoseMeasurement`` uses: ``[dp (in S), dtheta
(right perturbation, in C)]`` with ``R_SC_true = R_SC exp(dtheta)``.  For a
point ``p_S`` the camera-frame point is ``p_C = R_SC^T (p_S - p_SC)``; to first
order ``d p_C = -R_SC^T dp + hat(p_C) dtheta``, and the pixel Jacobian is that
times the pinhole derivative.  With per-keypoint pixel sigmas the Gauss-Newton
information is ``J^T W J``; its inverse is scaled by the reduced chi-square
of the weighted residuals when that exceeds 1 (the sigmas were optimistic).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vitlctl.frames import Pose

MIN_POINTS = 6
"""Fewest keypoints a component needs for a pose (EPnP takes 4; 6 keeps it well posed on box keypoints)."""


@dataclass(frozen=True)
class PnpResult:
    """One component's pose fix."""

    T_SC: Pose
    cov: np.ndarray  # 6x6, [dp in S, dtheta in C]
    rms_px: float  # root of the median squared reprojection error over the points used
    n_points: int


def camera_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def project(T_SC: Pose, points_S: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (N, 2) and camera points (N, 3) of ship-frame points seen from ``T_SC``."""
    p_C = (np.asarray(points_S, float) - T_SC.p) @ T_SC.R  # R_SC^T (p_S - p_SC), row-wise
    uv = np.stack([K[0, 0] * p_C[:, 0] / p_C[:, 2] + K[0, 2], K[1, 1] * p_C[:, 1] / p_C[:, 2] + K[1, 2]], axis=1)
    return uv, p_C


def pose_jacobian(T_SC: Pose, points_S: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(2N, 6) derivative of the pixels w.r.t. ``[dp (S), dtheta (C, right)]`` at ``T_SC``."""
    _, p_C = project(T_SC, points_S, K)
    x, y, z = p_C[:, 0], p_C[:, 1], p_C[:, 2]
    fx, fy = K[0, 0], K[1, 1]
    n = len(p_C)
    d_pi = np.zeros((n, 2, 3))
    d_pi[:, 0, 0] = fx / z
    d_pi[:, 0, 2] = -fx * x / z**2
    d_pi[:, 1, 1] = fy / z
    d_pi[:, 1, 2] = -fy * y / z**2
    d_pc = np.zeros((n, 3, 6))
    d_pc[:, :, :3] = -T_SC.R.T
    hat = np.zeros((n, 3, 3))
    hat[:, 0, 1], hat[:, 0, 2], hat[:, 1, 2] = -p_C[:, 2], p_C[:, 1], -p_C[:, 0]
    hat[:, 1, 0], hat[:, 2, 0], hat[:, 2, 1] = p_C[:, 2], -p_C[:, 1], p_C[:, 0]
    d_pc[:, :, 3:] = hat
    return np.einsum("nij,njk->nik", d_pi, d_pc).reshape(2 * n, 6)


def pose_covariance(T_SC: Pose, points_S: np.ndarray, uv: np.ndarray, sigma_px: np.ndarray,
                    K: np.ndarray) -> tuple[np.ndarray, float]:
    """6x6 covariance of the fix (see module docstring) and the reduced chi-square of the residuals."""
    J = pose_jacobian(T_SC, points_S, K)
    w = np.repeat(1.0 / np.square(sigma_px), 2)
    info = J.T @ (J * w[:, None])
    pred, _ = project(T_SC, points_S, K)
    res = (pred - uv).reshape(-1)
    dof = max(res.size - 6, 1)
    chi2_red = float(res @ (w * res)) / dof
    cov = np.linalg.inv(info + 1e-12 * np.eye(6)) * max(1.0, chi2_red)
    return 0.5 * (cov + cov.T), chi2_red


def weighted_refine(T_SC: Pose, points_S: np.ndarray, uv: np.ndarray, sigma_px: np.ndarray, K: np.ndarray,
                    iters: int = 6, huber_k: float = 2.5) -> Pose:
    """Gauss-Newton on the sigma-weighted reprojection error with Huber weights (OpenCV's LM is unweighted).

    Steps in the error state of the module docstring: ``p += dp``, ``R = R exp(dtheta)``.
    """
    from vitlctl.core import so3

    T = T_SC
    for _ in range(iters):
        pred, p_C = project(T, points_S, K)
        if np.any(p_C[:, 2] <= 0.05):
            return T
        r = (pred - uv) / sigma_px[:, None]  # whitened residuals (N, 2)
        norm = np.linalg.norm(r, axis=1)
        w = np.where(norm <= huber_k, 1.0, huber_k / np.maximum(norm, 1e-12))  # Huber, per point
        J = pose_jacobian(T, points_S, K) / np.repeat(sigma_px, 2)[:, None]
        wv = np.repeat(w, 2)
        H = J.T @ (J * wv[:, None]) + 1e-9 * np.eye(6)
        step = -np.linalg.solve(H, J.T @ (wv * r.reshape(-1)))
        T = Pose(T.R @ so3.exp(np.ascontiguousarray(step[3:])), T.p + step[:3])
        if np.linalg.norm(step) < 1e-9:
            break
    return T


def solve_component(points_S: np.ndarray, uv: np.ndarray, sigma_px: np.ndarray, K: np.ndarray, *,
                    refine: bool = True, max_rms_px: float = 8.0, weighted: bool = True) -> PnpResult | None:
    """EPnP (+ LM refinement) of one component's selected keypoints; ``None`` when it fails.

    ``points_S`` (N, 3), ``uv`` (N, 2) pixels and ``sigma_px`` (N,) their 1-sigma
    error.  With ``weighted`` the LM result is refined on the sigma-weighted,
    Huber-robust reprojection error (``weighted_refine``).  Fails (``None``) with fewer than ``MIN_POINTS`` points, a non-finite
    input or result, a point behind the camera, or a reprojection RMS above
    ``max_rms_px``.
    """
    points_S = np.asarray(points_S, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64)
    sigma_px = np.asarray(sigma_px, dtype=np.float64)
    n = len(points_S)
    if n < MIN_POINTS or not (np.all(np.isfinite(points_S)) and np.all(np.isfinite(uv))
                              and np.all(np.isfinite(sigma_px)) and np.all(sigma_px > 0)):
        return None
    try:
        ok, rvec, tvec = cv2.solvePnP(points_S, uv, K, None, flags=cv2.SOLVEPNP_EPNP)
        if not ok:
            return None
        if refine:
            rvec, tvec = cv2.solvePnPRefineLM(points_S, uv, K, None, rvec, tvec)
    except cv2.error:
        return None
    if not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
        return None
    R_CS, _ = cv2.Rodrigues(rvec)
    t = tvec.reshape(3)
    T_SC = Pose(R_CS.T, -R_CS.T @ t)
    if weighted:
        T_SC = weighted_refine(T_SC, points_S, uv, sigma_px, K)
        if not (np.all(np.isfinite(T_SC.R)) and np.all(np.isfinite(T_SC.p))):
            return None
    pred, p_C = project(T_SC, points_S, K)
    if np.any(p_C[:, 2] <= 0.05):
        return None
    # Robust "RMS": the median squared residual, so one wild keypoint (down-weighted above) does not
    # reject a component that the rest pin down.
    rms = float(np.sqrt(np.median(np.sum((pred - uv) ** 2, axis=1))))
    if not np.isfinite(rms) or rms > max_rms_px:
        return None
    cov, _ = pose_covariance(T_SC, points_S, uv, sigma_px, K)
    if not np.all(np.isfinite(cov)):
        return None
    return PnpResult(T_SC, cov, rms, n)

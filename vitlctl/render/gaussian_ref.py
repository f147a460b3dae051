"""A plain reference 3DGS forward rasteriser (numpy, float64): the rules, written out, no speed tricks.

Used to check ``vitlctl.render.gaussian_cpu`` (tests/test_render_gaussian.py).
Every Gaussian is evaluated at every pixel of every tile its radius square
touches, in depth order, exactly as the INRIA CUDA rasteriser does.  Slow;
meant for small images and a few thousand Gaussians.
"""

from __future__ import annotations

import numpy as np

from vitlctl.render.gaussian_cpu import ALPHA_MAX, ALPHA_MIN, DILATION, NEAR_Z, SH_C0, SH_C1, SH_C2, SH_C3, T_MIN, TILE
from vitlctl.render.ply import GaussianModel


def sh_to_rgb(sh: np.ndarray, dirs: np.ndarray, degree: int) -> np.ndarray:
    """(N, K, 3) coefficients seen along unit directions (N, 3) -> (N, 3) colour (+0.5, clamped at 0)."""
    x, y, z = dirs[:, 0:1], dirs[:, 1:2], dirs[:, 2:3]
    r = SH_C0 * sh[:, 0]
    if degree > 0:
        r = r - SH_C1 * y * sh[:, 1] + SH_C1 * z * sh[:, 2] - SH_C1 * x * sh[:, 3]
    if degree > 1:
        xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
        r = (r + SH_C2[0] * xy * sh[:, 4] + SH_C2[1] * yz * sh[:, 5] + SH_C2[2] * (2 * zz - xx - yy) * sh[:, 6]
             + SH_C2[3] * xz * sh[:, 7] + SH_C2[4] * (xx - yy) * sh[:, 8])
    if degree > 2:
        r = (r + SH_C3[0] * y * (3 * xx - yy) * sh[:, 9] + SH_C3[1] * xy * z * sh[:, 10]
             + SH_C3[2] * y * (4 * zz - xx - yy) * sh[:, 11] + SH_C3[3] * z * (2 * zz - 3 * xx - 3 * yy) * sh[:, 12]
             + SH_C3[4] * x * (4 * zz - xx - yy) * sh[:, 13] + SH_C3[5] * z * (xx - yy) * sh[:, 14]
             + SH_C3[6] * x * (xx - 3 * yy) * sh[:, 15])
    return np.maximum(r + 0.5, 0.0)


def project(model: GaussianModel, R_CM: np.ndarray, p_CM: np.ndarray, K: np.ndarray, width: int, height: int,
            max_degree: int = 3):
    """Per-Gaussian screen quantities (float64): dict of arrays, ``valid`` marks the kept ones."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    tan_x, tan_y = width / (2 * fx), height / (2 * fy)
    p = model.means.astype(np.float64) @ R_CM.T + p_CM
    z = p[:, 2]
    valid = z > NEAR_Z
    zs = np.where(valid, z, 1.0)
    tx = np.clip(p[:, 0] / zs, -1.3 * tan_x, 1.3 * tan_x) * zs
    ty = np.clip(p[:, 1] / zs, -1.3 * tan_y, 1.3 * tan_y) * zs
    n = len(model)
    J = np.zeros((n, 2, 3))
    J[:, 0, 0] = fx / zs
    J[:, 0, 2] = -fx * tx / zs**2
    J[:, 1, 1] = fy / zs
    J[:, 1, 2] = -fy * ty / zs**2
    M = J @ R_CM
    cov2 = M @ model.covariances() @ np.transpose(M, (0, 2, 1))
    cov2[:, 0, 0] += DILATION
    cov2[:, 1, 1] += DILATION
    det = cov2[:, 0, 0] * cov2[:, 1, 1] - cov2[:, 0, 1] ** 2
    valid &= det != 0
    dets = np.where(det != 0, det, 1.0)
    conic = np.stack([cov2[:, 1, 1] / dets, -cov2[:, 0, 1] / dets, cov2[:, 0, 0] / dets], axis=1)
    mid = 0.5 * (cov2[:, 0, 0] + cov2[:, 1, 1])
    lam = mid + np.sqrt(np.maximum(0.1, mid**2 - det))
    radius = np.ceil(3.0 * np.sqrt(lam))
    uv = np.stack([fx * p[:, 0] / zs + cx, fy * p[:, 1] / zs + cy], axis=1)
    gx, gy = (width + TILE - 1) // TILE, (height + TILE - 1) // TILE
    trunc = np.trunc  # C-style (int) cast
    rect = np.stack([
        np.clip(trunc((uv[:, 0] - radius) / TILE), 0, gx), np.clip(trunc((uv[:, 0] + radius + TILE - 1) / TILE), 0, gx),
        np.clip(trunc((uv[:, 1] - radius) / TILE), 0, gy), np.clip(trunc((uv[:, 1] + radius + TILE - 1) / TILE), 0, gy),
    ], axis=1).astype(int)
    valid &= (rect[:, 1] - rect[:, 0]) * (rect[:, 3] - rect[:, 2]) > 0
    cam = -R_CM.T @ p_CM
    d = model.means.astype(np.float64) - cam
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    deg = min(model.sh_degree, max_degree)
    rgb = sh_to_rgb(model.sh.astype(np.float64), d, deg)
    return {"uv": uv, "depth": z, "conic": conic, "cov2": cov2, "radius": radius, "rect": rect, "rgb": rgb,
            "opacity": model.opacities.astype(np.float64), "valid": valid}


def render_reference(model: GaussianModel, R_CM: np.ndarray, p_CM: np.ndarray, K: np.ndarray, width: int,
                     height: int, background: np.ndarray, max_degree: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) image ``C + T * background`` and (H, W) transmittance T, for the camera ``p_C = R_CM p + p_CM``."""
    g = project(model, R_CM, p_CM, K, width, height, max_degree)
    order = np.flatnonzero(g["valid"])
    order = order[np.argsort(g["depth"][order], kind="stable")]
    ys, xs = np.mgrid[0:height, 0:width]
    tile_x, tile_y = xs // TILE, ys // TILE
    C = np.zeros((height, width, 3))
    T = np.ones((height, width))
    done = np.zeros((height, width), dtype=bool)
    for i in order:
        r = g["rect"][i]
        live = (tile_x >= r[0]) & (tile_x < r[1]) & (tile_y >= r[2]) & (tile_y < r[3]) & ~done
        if not live.any():
            continue
        dx = g["uv"][i, 0] - xs[live]
        dy = g["uv"][i, 1] - ys[live]
        a, b, c = g["conic"][i]
        power = -0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy
        alpha = np.minimum(ALPHA_MAX, g["opacity"][i] * np.exp(power))
        use = (power <= 0) & (alpha >= ALPHA_MIN)
        t_old = T[live]
        test_T = t_old * (1 - alpha)
        stop = use & (test_T < T_MIN)
        add = use & ~stop
        idx = np.flatnonzero(live.ravel())
        flat_done = done.ravel()
        flat_done[idx[stop]] = True
        Cf = C.reshape(-1, 3)
        Cf[idx[add]] += g["rgb"][i] * (alpha[add] * t_old[add])[:, None]
        Tf = T.ravel()
        Tf[idx[add]] = test_T[add]
    image = C + T[..., None] * np.asarray(background, dtype=np.float64)
    return image, T


def gaussian_footprint(model: GaussianModel, i: int, R_CM, p_CM, K, width, height) -> tuple[np.ndarray, np.ndarray]:
    """Analytic screen centre (2,) and dilated 2D covariance (2, 2) of Gaussian ``i``."""
    g = project(model, R_CM, p_CM, K, width, height)
    return g["uv"][i], g["cov2"][i]


__all__ = ["render_reference", "project", "sh_to_rgb", "gaussian_footprint"]

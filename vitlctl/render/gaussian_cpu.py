"""3D Gaussian Splatting on the CPU (numba): the INRIA forward rasteriser's rules, organised for a CPU.

Rules kept exactly as in the reference CUDA rasteriser (Kerbl et al. 2023,
``diff-gaussian-rasterization``):

* cull a Gaussian whose view-space depth z <= 0.2;
* EWA projection: Sigma' = J W Sigma W^T J^T with the Jacobian's x/z and y/z
  clamped to 1.3 tan(fov / 2), plus 0.3 px^2 on the diagonal (the dilation);
* radius = ceil(3 sqrt(lambda_max)) with lambda_max = mid + sqrt(max(0.1,
  mid^2 - det)); the Gaussian goes to every 16x16 tile its radius square
  touches; colour from SH (degree <= 3, C0 = 0.28209479177387814) + 0.5,
  clamped at 0;
* per pixel, front to back in depth order: power = -0.5 d^T conic d; skip if
  power > 0; alpha = min(0.99, opacity exp(power)); skip if alpha < 1/255;
  stop the pixel (without this Gaussian) once T (1 - alpha) < 1e-4; colour
  C += rgb alpha T; the image is C + T background.

What is organised differently, and why it changes no pixel:

* the alpha < 1/255 test is done on ``power`` against ln(1 / (255 opacity))
  before the exp (the same test, most of the exp calls saved);
* a Gaussian is binned only to the tiles (of its radius square) that meet the
  box where its alpha can reach 1/255 (half-widths sqrt(2 ln(255 opacity)
  Sigma'_xx) and ..._yy, plus a pixel): elsewhere the 1/255 test rejects it;
* a Gaussian visits, per pixel row of a tile, only the chord of the ellipse where
  its alpha can reach 1/255 (plus 1e-3 px), skipping rows whose chord has
  stopped entirely; a tile stops as soon as all its pixels have stopped.

``tests/test_render_gaussian.py`` checks this path against the plain reference
(``vitlctl.render.gaussian_ref``) pixel for pixel.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

TILE = 16
NEAR_Z = 0.2
DILATION = 0.3
ALPHA_MIN = 1.0 / 255.0
ALPHA_MAX = 0.99
T_MIN = 1e-4
SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
SH_C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154, -0.4570457994644658,
         1.445305721320277, -0.5900435899266435)


@njit(cache=True, fastmath=True, inline="always")
def _sh_rgb(sh, i, deg, x, y, z, c):
    """Colour channel ``c`` of Gaussian ``i`` seen along the unit direction (x, y, z) (INRIA basis and signs)."""
    r = SH_C0 * sh[i, 0, c]
    if deg > 0:
        r += -SH_C1 * y * sh[i, 1, c] + SH_C1 * z * sh[i, 2, c] - SH_C1 * x * sh[i, 3, c]
        if deg > 1:
            xx = x * x
            yy = y * y
            zz = z * z
            xy = x * y
            yz = y * z
            xz = x * z
            r += (SH_C2[0] * xy * sh[i, 4, c] + SH_C2[1] * yz * sh[i, 5, c]
                  + SH_C2[2] * (2.0 * zz - xx - yy) * sh[i, 6, c] + SH_C2[3] * xz * sh[i, 7, c]
                  + SH_C2[4] * (xx - yy) * sh[i, 8, c])
            if deg > 2:
                r += (SH_C3[0] * y * (3.0 * xx - yy) * sh[i, 9, c] + SH_C3[1] * xy * z * sh[i, 10, c]
                      + SH_C3[2] * y * (4.0 * zz - xx - yy) * sh[i, 11, c]
                      + SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * sh[i, 12, c]
                      + SH_C3[4] * x * (4.0 * zz - xx - yy) * sh[i, 13, c] + SH_C3[5] * z * (xx - yy) * sh[i, 14, c]
                      + SH_C3[6] * x * (xx - 3.0 * yy) * sh[i, 15, c])
    return max(r + 0.5, 0.0)


@njit(parallel=True, cache=True, fastmath=True, error_model="numpy")
def preprocess(means, cov3, opac, sh, deg, R, t, campos, fx, fy, cx, cy, W, H, tan_fovx, tan_fovy,
               xy, depth, conic, rgb, thr, bbox, rect, ntiles):
    """Project every Gaussian (camera ``p_C = R p + t``); fill the per-Gaussian arrays, ``ntiles = 0`` if culled.

    ``cov3`` is the upper triangle (xx, xy, xz, yy, yz, zz) of each 3D covariance in the model frame.
    ``bbox`` = (x0, x1, y0, y1) inclusive pixel box to visit, ``rect`` = (tx0, tx1, ty0, ty1) tiles (end exclusive).
    """
    n = means.shape[0]
    tiles_x = (W + TILE - 1) // TILE
    tiles_y = (H + TILE - 1) // TILE
    limx = 1.3 * tan_fovx
    limy = 1.3 * tan_fovy
    for i in prange(n):
        ntiles[i] = 0
        px = means[i, 0]
        py = means[i, 1]
        pz = means[i, 2]
        vz = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz + t[2]
        if vz <= NEAR_Z:
            continue
        op = opac[i]
        if op < ALPHA_MIN:
            continue  # alpha = min(0.99, op exp(power)) < 1/255 everywhere
        vx = R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz + t[0]
        vy = R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz + t[1]
        inv_z = 1.0 / vz
        txc = min(limx, max(-limx, vx * inv_z)) * vz
        tyc = min(limy, max(-limy, vy * inv_z)) * vz
        j00 = fx * inv_z
        j02 = -fx * txc * inv_z * inv_z
        j11 = fy * inv_z
        j12 = -fy * tyc * inv_z * inv_z
        # M = J W (2x3), W = R.
        m00 = j00 * R[0, 0] + j02 * R[2, 0]
        m01 = j00 * R[0, 1] + j02 * R[2, 1]
        m02 = j00 * R[0, 2] + j02 * R[2, 2]
        m10 = j11 * R[1, 0] + j12 * R[2, 0]
        m11 = j11 * R[1, 1] + j12 * R[2, 1]
        m12 = j11 * R[1, 2] + j12 * R[2, 2]
        sxx = cov3[i, 0]
        sxy = cov3[i, 1]
        sxz = cov3[i, 2]
        syy = cov3[i, 3]
        syz = cov3[i, 4]
        szz = cov3[i, 5]
        # rows of M Sigma
        a0 = m00 * sxx + m01 * sxy + m02 * sxz
        a1 = m00 * sxy + m01 * syy + m02 * syz
        a2 = m00 * sxz + m01 * syz + m02 * szz
        b0 = m10 * sxx + m11 * sxy + m12 * sxz
        b1 = m10 * sxy + m11 * syy + m12 * syz
        b2 = m10 * sxz + m11 * syz + m12 * szz
        ca = a0 * m00 + a1 * m01 + a2 * m02 + DILATION
        cb = a0 * m10 + a1 * m11 + a2 * m12
        cc = b0 * m10 + b1 * m11 + b2 * m12 + DILATION
        det = ca * cc - cb * cb
        if det == 0.0:
            continue
        det_inv = 1.0 / det
        mid = 0.5 * (ca + cc)
        lam = mid + math.sqrt(max(0.1, mid * mid - det))
        radius = math.ceil(3.0 * math.sqrt(lam))
        u = fx * vx * inv_z + cx
        v = fy * vy * inv_z + cy
        # Tiles the radius square touches (C-style truncation toward zero, as getRect).
        rx0 = min(tiles_x, max(0, int((u - radius) / TILE)))
        rx1 = min(tiles_x, max(0, int((u + radius + TILE - 1) / TILE)))
        ry0 = min(tiles_y, max(0, int((v - radius) / TILE)))
        ry1 = min(tiles_y, max(0, int((v + radius + TILE - 1) / TILE)))
        if (rx1 - rx0) * (ry1 - ry0) == 0:
            continue
        # Pixels where alpha can reach 1/255: d^T conic d <= q.
        q = 2.0 * math.log(255.0 * op)
        ex = math.sqrt(q * ca) + 1.0
        ey = math.sqrt(q * cc) + 1.0
        x0 = max(int(math.ceil(u - ex)), rx0 * TILE)
        x1 = min(int(math.floor(u + ex)), rx1 * TILE - 1, W - 1)
        y0 = max(int(math.ceil(v - ey)), ry0 * TILE)
        y1 = min(int(math.floor(v + ey)), ry1 * TILE - 1, H - 1)
        x0 = max(x0, 0)
        y0 = max(y0, 0)
        if x0 > x1 or y0 > y1:
            continue
        tx0 = x0 // TILE
        tx1 = x1 // TILE + 1
        ty0 = y0 // TILE
        ty1 = y1 // TILE + 1
        xy[i, 0] = u
        xy[i, 1] = v
        depth[i] = vz
        conic[i, 0] = cc * det_inv
        conic[i, 1] = -cb * det_inv
        conic[i, 2] = ca * det_inv
        thr[i] = -math.log(255.0 * op) - 1e-5  # margin over float32 rounding: never rejects what 1/255 keeps
        bbox[i, 0] = x0
        bbox[i, 1] = x1
        bbox[i, 2] = y0
        bbox[i, 3] = y1
        rect[i, 0] = tx0
        rect[i, 1] = tx1
        rect[i, 2] = ty0
        rect[i, 3] = ty1
        ntiles[i] = (tx1 - tx0) * (ty1 - ty0)
        dx = px - campos[0]
        dy = py - campos[1]
        dz = pz - campos[2]
        inv_len = 1.0 / math.sqrt(dx * dx + dy * dy + dz * dz)
        for c in range(3):
            rgb[i, c] = _sh_rgb(sh, i, deg, dx * inv_len, dy * inv_len, dz * inv_len, c)


@njit(cache=True)
def bin_tiles(order, rect, n_tiles, tiles_x):
    """Per-tile lists of Gaussian indices in depth order: (offsets (n_tiles + 1,), ids)."""
    counts = np.zeros(n_tiles + 1, dtype=np.int64)
    for k in range(order.shape[0]):
        g = order[k]
        for ty in range(rect[g, 2], rect[g, 3]):
            for tx in range(rect[g, 0], rect[g, 1]):
                counts[ty * tiles_x + tx + 1] += 1
    for k in range(n_tiles):
        counts[k + 1] += counts[k]
    ids = np.empty(counts[n_tiles], dtype=np.int32)
    cursor = counts[:n_tiles].copy()
    for k in range(order.shape[0]):
        g = order[k]
        for ty in range(rect[g, 2], rect[g, 3]):
            for tx in range(rect[g, 0], rect[g, 1]):
                tile = ty * tiles_x + tx
                ids[cursor[tile]] = g
                cursor[tile] += 1
    return counts, ids


@njit(parallel=True, cache=True, fastmath=True, error_model="numpy")
def raster_tiles(offsets, ids, xy, conic, rgb, opac, thr, bbox, W, H, stride, out_colour, out_T):
    """Front-to-back compositing of each tile's Gaussians; writes colour C and transmittance T per pixel."""
    tiles_x = (W + TILE - 1) // TILE
    tiles_y = (H + TILE - 1) // TILE
    n_tiles = tiles_x * tiles_y
    for k in prange(n_tiles):
        tile = (k * stride) % n_tiles  # interleave: sky tiles are cheap, ship tiles dear
        X0 = (tile % tiles_x) * TILE
        Y0 = (tile // tiles_x) * TILE
        X1 = min(W, X0 + TILE)
        Y1 = min(H, Y0 + TILE)
        n_px = (X1 - X0) * (Y1 - Y0)
        T = np.ones((TILE, TILE), dtype=np.float32)
        C = np.zeros((TILE, TILE, 3), dtype=np.float32)
        done = np.zeros((TILE, TILE), dtype=np.bool_)
        row_done = np.zeros(TILE, dtype=np.int64)  # bit x set: pixel (x, row) has stopped
        n_done = 0
        for j in range(offsets[tile], offsets[tile + 1]):
            g = ids[j]
            gx0 = max(bbox[g, 0], X0)
            gx1 = min(bbox[g, 1], X1 - 1)
            gy0 = max(bbox[g, 2], Y0)
            gy1 = min(bbox[g, 3], Y1 - 1)
            ux = xy[g, 0]
            uy = xy[g, 1]
            ca = conic[g, 0]
            cb = conic[g, 1]
            cc = conic[g, 2]
            op = opac[g]
            th = thr[g]
            cr = rgb[g, 0]
            cg = rgb[g, 1]
            cbl = rgb[g, 2]
            # alpha >= 1/255 inside the ellipse a dx^2 + 2 b dx dy + c dy^2 <= q, q = -2 th; per row its chord is
            # x = ux + (b / a) dy -+ sqrt(a q - (a c - b^2) dy^2) / a  (dx = ux - x).
            inv_a = 1.0 / ca
            aq = -2.0 * ca * th
            det_c = ca * cc - cb * cb
            b_over_a = cb * inv_a
            for y in range(gy0, gy1 + 1):
                ly = y - Y0
                dy = uy - np.float32(y)
                h2 = aq - det_c * dy * dy
                if h2 < 0.0:
                    continue
                half = math.sqrt(h2) * inv_a + 1e-3  # a thousandth of a pixel over float rounding
                centre = ux + b_over_a * dy
                xa = max(gx0, int(math.ceil(centre - half)))
                xb = min(gx1, int(math.floor(centre + half)))
                if xa > xb:
                    continue
                span = ((1 << (xb - xa + 1)) - 1) << (xa - X0)
                if row_done[ly] & span == span:
                    continue  # every pixel of this chord has stopped
                for x in range(xa, xb + 1):
                    lx = x - X0
                    if done[ly, lx]:
                        continue
                    dx = ux - np.float32(x)
                    power = np.float32(-0.5) * (ca * dx * dx + cc * dy * dy) - cb * dx * dy
                    if power > 0.0 or power < th:
                        continue  # power < ln(1/(255 op))  <=>  op exp(power) < 1/255: no exp needed
                    alpha = min(np.float32(ALPHA_MAX), op * np.float32(math.exp(power)))
                    if alpha < np.float32(ALPHA_MIN):
                        continue
                    t_old = T[ly, lx]
                    test_T = t_old * (np.float32(1.0) - alpha)
                    if test_T < np.float32(T_MIN):
                        done[ly, lx] = True
                        row_done[ly] |= 1 << lx
                        n_done += 1
                        continue
                    w = alpha * t_old
                    C[ly, lx, 0] += cr * w
                    C[ly, lx, 1] += cg * w
                    C[ly, lx, 2] += cbl * w
                    T[ly, lx] = test_T
            if n_done == n_px:
                break
        for y in range(Y0, Y1):
            for x in range(X0, X1):
                out_T[y, x] = T[y - Y0, x - X0]
                for c in range(3):
                    out_colour[y, x, c] = C[y - Y0, x - X0, c]


_LOW32 = np.uint64(0xFFFFFFFF)


def depth_order(depth: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``idx`` (ascending int64) sorted by ``depth[idx]`` front to back, ties by index: the order of
    ``idx[argsort(depth[idx], kind="stable")]``, as one sort of 64-bit keys (the float32 depth's bits above the
    index: positive floats order as their bits), 8x faster on 160k Gaussians.  Depths are positive (behind the
    near plane nothing is kept) and fewer than 2^32 Gaussians."""
    key = depth[idx].view(np.uint32).astype(np.uint64) << np.uint64(32)
    key |= idx.astype(np.uint64)
    key.sort()
    return (key & _LOW32).astype(np.int64)


def upper_covariances(cov: np.ndarray) -> np.ndarray:
    """(N, 3, 3) -> (N, 6) float32 upper triangles (xx, xy, xz, yy, yz, zz)."""
    return np.stack([cov[:, 0, 0], cov[:, 0, 1], cov[:, 0, 2], cov[:, 1, 1], cov[:, 1, 2], cov[:, 2, 2]],
                    axis=1).astype(np.float32)

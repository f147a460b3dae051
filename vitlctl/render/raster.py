"""Z-buffered triangle rasteriser (numba): near-plane clipping, exact row spans, flat colours.

Pixel centres sit at integer (u, v), as in OpenCV.  Depth is tested on 1/z,
which is linear in screen space, so no divisions run per pixel.  Rows are cut
into bands; threads take interleaved bands so the sky and the deck share out.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

_SPAN_EPS = 1e-4  # px: pixels on a shared edge go to both triangles (the z-test decides), never to neither


@njit(cache=True, fastmath=True)
def clip_and_project(tri_C, colours, owner, near, fx, fy, cx, cy, W, H, out_xy, out_iz, out_col, out_owner):
    """Clip camera-frame triangles at z = near, project, drop the off-screen ones; returns the count kept."""
    m = 0
    poly = np.empty((4, 3))
    for k in range(tri_C.shape[0]):
        n_in = 0
        for j in range(3):
            if tri_C[k, j, 2] >= near:
                n_in += 1
        if n_in == 0:
            continue
        nv = 0
        if n_in == 3:
            for j in range(3):
                for c in range(3):
                    poly[j, c] = tri_C[k, j, c]
            nv = 3
        else:
            # Sutherland-Hodgman against the plane z = near.
            for j in range(3):
                a = tri_C[k, j]
                b = tri_C[k, (j + 1) % 3]
                a_in = a[2] >= near
                b_in = b[2] >= near
                if a_in:
                    for c in range(3):
                        poly[nv, c] = a[c]
                    nv += 1
                if a_in != b_in:
                    s = (near - a[2]) / (b[2] - a[2])
                    for c in range(3):
                        poly[nv, c] = a[c] + s * (b[c] - a[c])
                    nv += 1
        for t in range(nv - 2):
            idx0, idx1, idx2 = 0, t + 1, t + 2
            xmin = 1e30
            xmax = -1e30
            ymin = 1e30
            ymax = -1e30
            for j, vi in enumerate((idx0, idx1, idx2)):
                iz = 1.0 / poly[vi, 2]
                u = fx * poly[vi, 0] * iz + cx
                v = fy * poly[vi, 1] * iz + cy
                out_xy[m, j, 0] = u
                out_xy[m, j, 1] = v
                out_iz[m, j] = iz
                xmin = min(xmin, u)
                xmax = max(xmax, u)
                ymin = min(ymin, v)
                ymax = max(ymax, v)
            if xmax < -0.5 or ymax < -0.5 or xmin > W - 0.5 or ymin > H - 0.5:
                continue
            for c in range(3):
                out_col[m, c] = colours[k, c]
            out_owner[m] = owner[k]
            m += 1
    return m


@njit(parallel=True, cache=True, fastmath=True)
def rasterize(xy, iz, col, owner, m, colour, inv_depth, part_id, band_px, stride):
    """Draw ``m`` screen triangles into the colour, 1/z and part-id buffers (z-test on 1/z)."""
    H, W = inv_depth.shape
    n_bands = (H + band_px - 1) // band_px
    for i in prange(n_bands):
        band = (i * stride) % n_bands
        ylo = band * band_px
        yhi = min(H, ylo + band_px) - 1
        for k in range(m):
            x0 = xy[k, 0, 0]
            y0 = xy[k, 0, 1]
            x1 = xy[k, 1, 0]
            y1 = xy[k, 1, 1]
            x2 = xy[k, 2, 0]
            y2 = xy[k, 2, 1]
            row0 = max(ylo, int(math.ceil(min(y0, min(y1, y2)))))
            row1 = min(yhi, int(math.floor(max(y0, max(y1, y2)))))
            if row0 > row1:
                continue
            colx0 = max(0, int(math.ceil(min(x0, min(x1, x2)))))
            colx1 = min(W - 1, int(math.floor(max(x0, max(x1, x2)))))
            if colx0 > colx1:
                continue
            area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
            if abs(area) < 1e-10:
                continue
            inv = 1.0 / area
            # Barycentrics b_j(x, y) = a_j x + c_j y + d_j; inside where all three are >= 0.
            a0 = -(y2 - y1) * inv
            c0 = (x2 - x1) * inv
            d0 = ((y2 - y1) * x1 - (x2 - x1) * y1) * inv
            a1 = -(y0 - y2) * inv
            c1 = (x0 - x2) * inv
            d1 = ((y0 - y2) * x2 - (x0 - x2) * y2) * inv
            a2 = -(y1 - y0) * inv
            c2 = (x1 - x0) * inv
            d2 = ((y1 - y0) * x0 - (x1 - x0) * y0) * inv
            z0 = iz[k, 0]
            z1 = iz[k, 1]
            z2 = iz[k, 2]
            za = a0 * z0 + a1 * z1 + a2 * z2
            zc = c0 * z0 + c1 * z1 + c2 * z2
            zd = d0 * z0 + d1 * z1 + d2 * z2
            r = col[k, 0]
            g = col[k, 1]
            b = col[k, 2]
            pid = owner[k]
            for y in range(row0, row1 + 1):
                lo = float(colx0)
                hi = float(colx1)
                ok = True
                for a, c, d in ((a0, c0, d0), (a1, c1, d1), (a2, c2, d2)):
                    e = c * y + d  # b_j = a x + e >= 0
                    if a > 0.0:
                        lo = max(lo, (-e - _SPAN_EPS) / a)
                    elif a < 0.0:
                        hi = min(hi, (-e - _SPAN_EPS) / a)
                    elif e < -_SPAN_EPS:
                        ok = False
                if not ok:
                    continue
                xs = int(math.ceil(lo))
                xe = int(math.floor(hi))
                zrow = zc * y + zd
                for x in range(xs, xe + 1):
                    z = za * x + zrow
                    if z > inv_depth[y, x]:
                        inv_depth[y, x] = z
                        colour[y, x, 0] = r
                        colour[y, x, 1] = g
                        colour[y, x, 2] = b
                        part_id[y, x] = pid

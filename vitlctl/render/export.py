"""The procedural ship as 3D Gaussians (so the 3DGS path runs end to end without outside data).

Every visible face of the mesh model (decals included) is covered by a regular
grid of flat Gaussians: in-plane standard deviations ``k_sigma`` times the grid
spacing (0.75: neighbours overlap so a face is opaque between samples), a thin
one along the normal, colour = the face colour with the nominal sun's Lambert
shading baked in (SH degree 0 term; the higher bands are written as zeros so
the file has the full degree-3 layout).  Faces under the waterline and samples
inside another solid part (hidden contact faces) are dropped.  The grid spacing
is chosen so the count lands on ``n_gaussians`` exactly (a few surplus samples
are removed at random, by seed).
"""

from __future__ import annotations

import numpy as np

from vitlctl.render.ply import GaussianModel
from vitlctl.scene.randomize import Appearance
from vitlctl.scene.ship import ShipModel, build_ship


def rotmat_to_quat(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices -> (N, 4) unit quaternions (w, x, y, z), w >= 0.

    Shepperd's method: build from the largest of |w|, |x|, |y|, |z| so half-turns (w = 0) come out right.
    """
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R, axis1=1, axis2=2)
    diag = np.stack([tr, R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], axis=1)
    k = np.argmax(diag, axis=1)
    q = np.empty((len(R), 4))
    for case in range(4):
        sel = k == case
        if not sel.any():
            continue
        r = R[sel]
        if case == 0:
            s = 2.0 * np.sqrt(1.0 + tr[sel])
            q[sel] = np.stack([0.25 * s, (r[:, 2, 1] - r[:, 1, 2]) / s, (r[:, 0, 2] - r[:, 2, 0]) / s,
                               (r[:, 1, 0] - r[:, 0, 1]) / s], axis=1)
        else:
            i = case - 1
            j, m = (i + 1) % 3, (i + 2) % 3
            s = 2.0 * np.sqrt(np.maximum(1e-300, 1.0 + r[:, i, i] - r[:, j, j] - r[:, m, m]))
            out = np.empty((len(r), 4))
            out[:, 0] = (r[:, m, j] - r[:, j, m]) / s
            out[:, 1 + i] = 0.25 * s
            out[:, 1 + j] = (r[:, j, i] + r[:, i, j]) / s
            out[:, 1 + m] = (r[:, m, i] + r[:, i, m]) / s
            q[sel] = out
    q[q[:, 0] < 0] *= -1.0
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _faces(model: ShipModel, look: Appearance):
    """Every face to cover: (polygon, normal, shaded rgb, part index)."""
    out = []
    for pi, part in enumerate(model.parts):
        shaded = look.shade(part.normals, part.colours)
        for poly, n, rgb in zip(part.polygons, part.normals, shaded):
            if np.all(poly[:, 2] <= model.sea_level_m + 1e-6):
                continue  # under water
            out.append((poly, n, rgb, pi))
    return out


def _face_frame(poly: np.ndarray, n: np.ndarray):
    edges = np.roll(poly, -1, axis=0) - poly
    u = edges[np.argmax(np.linalg.norm(edges, axis=1))]
    u = u / np.linalg.norm(u)
    v = np.cross(n, u)
    return u, v


def _inside_convex_2d(pts: np.ndarray, poly2: np.ndarray) -> np.ndarray:
    """Points (M, 2) inside or on a counter-clockwise convex polygon (n, 2)."""
    a = poly2
    b = np.roll(poly2, -1, axis=0)
    e = b - a
    cross = e[None, :, 0] * (pts[:, None, 1] - a[None, :, 1]) - e[None, :, 1] * (pts[:, None, 0] - a[None, :, 0])
    return np.all(cross >= -1e-9, axis=1)


def _sample(faces, spacing: float, k_sigma: float, flatness: float):
    centres, scales, rots, colours, owner = [], [], [], [], []
    for poly, n, rgb, pi in faces:
        u, v = _face_frame(poly, n)
        o = poly[0]
        p2 = np.stack([(poly - o) @ u, (poly - o) @ v], axis=1)
        lo, hi = p2.min(axis=0), p2.max(axis=0)
        size = hi - lo
        nu = max(1, int(np.ceil(size[0] / spacing - 1e-9)))
        nv = max(1, int(np.ceil(size[1] / spacing - 1e-9)))
        du, dv = size[0] / nu, size[1] / nv
        gu, gv = np.meshgrid(lo[0] + du * (np.arange(nu) + 0.5), lo[1] + dv * (np.arange(nv) + 0.5), indexing="ij")
        pts = np.stack([gu.ravel(), gv.ravel()], axis=1)
        pts = pts[_inside_convex_2d(pts, p2)]
        if len(pts) == 0:
            pts = p2.mean(axis=0, keepdims=True)
        centres.append(o + pts[:, :1] * u + pts[:, 1:] * v)
        su, sv = k_sigma * du, k_sigma * dv
        scales.append(np.tile([su, sv, flatness * min(su, sv)], (len(pts), 1)))
        rots.append(np.repeat(np.stack([u, v, n], axis=1)[None], len(pts), axis=0))
        colours.append(np.tile(rgb, (len(pts), 1)))
        owner.append(np.full(len(pts), pi))
    return (np.concatenate(centres), np.concatenate(scales), np.concatenate(rots), np.concatenate(colours),
            np.concatenate(owner))


def _hidden(model: ShipModel, points: np.ndarray, owner: np.ndarray, tol: float = 1e-3) -> np.ndarray:
    """Points inside or on the surface of a solid part other than their own (contact faces, covered faces)."""
    hidden = np.zeros(len(points), dtype=bool)
    for pi, part in enumerate(model.parts):
        if not part.occluder:
            continue
        lo, hi = part.bounds
        near = np.all((points >= lo - tol) & (points <= hi + tol), axis=1) & (owner != pi)
        if not near.any():
            continue
        pl = part.planes()
        inside = np.all(points[near] @ pl[:, :3].T <= pl[:, 3] + tol, axis=1)
        idx = np.flatnonzero(near)[inside]
        hidden[idx] = True
    return hidden


def ship_gaussians(
    n_gaussians: int,
    look: Appearance,
    model: ShipModel | None = None,
    sh_degree: int = 3,
    k_sigma: float = 0.75,
    opacity: float = 0.99,
    flatness: float = 0.05,
    seed: int = 0,
) -> GaussianModel:
    """The procedural ship as exactly ``n_gaussians`` Gaussians in S (see module doc)."""
    model = model or build_ship()
    faces = _faces(model, look)
    # Own-part contact faces hide inside other solids: sample, drop hidden, count, adjust the spacing.
    area = sum(0.5 * np.linalg.norm(np.sum(np.cross(p, np.roll(p, -1, axis=0)), axis=0)) for p, *_ in faces)
    spacing = float(np.sqrt(area / n_gaussians))
    best = None
    for _ in range(12):
        c, s, r, col, own = _sample(faces, spacing, k_sigma, flatness)
        keep = ~_hidden(model, c, own)
        m = int(keep.sum())
        if m >= n_gaussians:
            best = (c[keep], s[keep], r[keep], col[keep])
            if m <= 1.03 * n_gaussians:
                break
        spacing *= float(np.sqrt(m / n_gaussians)) * (1.0 if m >= n_gaussians else 0.985)
    if best is None:
        raise ValueError(f"ship_gaussians: could not reach {n_gaussians} Gaussians")
    c, s, r, col = best
    rng = np.random.default_rng(seed)
    pick = np.sort(rng.choice(len(c), size=n_gaussians, replace=False))
    return GaussianModel.from_rgb(c[pick], s[pick], rotmat_to_quat(r[pick]), np.full(n_gaussians, opacity),
                                  np.clip(col[pick], 0.0, 1.0), sh_degree=sh_degree)

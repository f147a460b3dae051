"""The procedural research vessel, its six keypoint components and keypoint visibility.  Pure.

A patrol-class vessel of about 30 m (proportions after the USNA YP689: 30 m
long, 7.2 m beam, deck 1.8 m above the water) built from convex parts, in the
ship frame S of ``vitlctl.frames``: origin at the centre of the landing spot on
the aft (flight) deck, x toward the bow, y to port, z up.  The flight deck runs
from the stern (x = -8.95 m) to the superstructure (x = 6 m), so the outback
leg (x = 0 .. -7.5 m at 1 m, facing the bow) stays over the deck with the
superstructure, funnel, bridge and mast ahead of the camera.

Layout along x [m]::

    stern -8.95 .. flight deck (landing circle at 0) .. 6 superstructure 15 .. bow 21
                                     funnel 7..8.8, bridge 9.5..14, mast 11..11.5

Components
----------
Six named components, each with 32 keypoints on the box that bounds its main
part (as the public TNN-MO does): 8 corners, then 2 points on each of the 12
edges at 1/3 and 2/3.  Corner order: bottom face (z low) counter-clockwise seen
from above starting at (x low, y low): (xl, yl), (xh, yl), (xh, yh), (xl, yh);
then the same four at z high.  Edge order: bottom 0-1, 1-2, 2-3, 3-0, top 4-5,
5-6, 6-7, 7-4, verticals 0-4, 1-5, 2-6, 3-7.

Visibility
----------
A keypoint is visible when it lies in front of the camera, on the image, and
the segment from the camera centre to it runs through no solid part for more
than ``OCCLUSION_TOL_M`` (exact ray tests against the convex solids; rails,
whips and the yardarm are see-through).  A keypoint on a face that looks at the
camera is visible; one on a face turned away is occluded by its own part.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit
from scipy.spatial import ConvexHull

from vitlctl.frames import Pose

COMPONENTS = ("hull", "flight_deck", "superstructure", "bridge", "funnel", "mast")
KEYPOINTS_PER_COMPONENT = 32
OCCLUSION_TOL_M = 0.02
DECAL_OFFSET_M = 0.01

# Corner bits (x, y, z) of box corners 0..7 and the 12 edges, in the documented order.
_CORNERS = np.array(
    [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=float
)
_EDGES = ((0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7))

PALETTE = {
    "hull": (0.50, 0.53, 0.56),
    "deck": (0.30, 0.33, 0.32),
    "boot": (0.08, 0.08, 0.09),
    "house": (0.86, 0.87, 0.86),
    "roof": (0.64, 0.66, 0.65),
    "bridge": (0.90, 0.90, 0.89),
    "glass": (0.08, 0.12, 0.18),
    "door": (0.38, 0.40, 0.41),
    "mast": (0.56, 0.58, 0.59),
    "black": (0.10, 0.10, 0.11),
    "rail": (0.84, 0.85, 0.85),
    "yellow": (0.92, 0.76, 0.12),
    "white": (0.93, 0.93, 0.91),
    "raft": (0.93, 0.93, 0.88),
    "dark": (0.16, 0.16, 0.17),
}


@dataclass(frozen=True)
class Part:
    """A convex polyhedron (or a flat decal) with one colour per face."""

    name: str
    polygons: tuple[np.ndarray, ...]  # convex faces, (n_i, 3) vertices in S
    normals: np.ndarray  # (F, 3) outward unit normals
    colours: np.ndarray  # (F, 3) RGB in [0, 1]
    occluder: bool  # solid for keypoint ray tests
    decal: bool = False

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        pts = np.concatenate(self.polygons)
        return pts.min(axis=0), pts.max(axis=0)

    def planes(self) -> np.ndarray:
        """(F, 4) half-spaces ``n . x <= h`` whose intersection is the part."""
        h = np.array([n @ poly[0] for n, poly in zip(self.normals, self.polygons)])
        return np.concatenate([self.normals, h[:, None]], axis=1)


@dataclass(frozen=True)
class Component:
    """A named component: the box its keypoints sit on and the 32 keypoints (in S)."""

    name: str
    lo: np.ndarray
    hi: np.ndarray
    keypoints: np.ndarray  # (32, 3)


@dataclass(frozen=True)
class ShipModel:
    """Every part of the ship plus the triangle soup and occluder tables the renderers use."""

    parts: tuple[Part, ...]
    components: tuple[Component, ...]
    sea_level_m: float
    tri_vertices: np.ndarray  # (T, 3, 3) float32, S
    tri_normals: np.ndarray  # (T, 3) float32
    tri_colours: np.ndarray  # (T, 3) float32
    tri_part: np.ndarray  # (T,) int16 index into parts
    occluder_planes: np.ndarray  # (P, F_max, 4); padding rows are (0, 0, 0, 1): always satisfied

    @property
    def keypoints(self) -> np.ndarray:
        """(6, 32, 3) keypoints in S, components in ``COMPONENTS`` order."""
        return np.stack([c.keypoints for c in self.components])

    @property
    def component_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.components)

    def part_component(self) -> np.ndarray:
        """(n_parts,) index of the component each part belongs to (-1 for none)."""
        names = {c: i for i, c in enumerate(self.component_names)}
        return np.array([names.get(p.name, -1) for p in self.parts], dtype=np.int16)


# --------------------------------------------------------------------------- geometry builders


def box_keypoints(lo, hi) -> np.ndarray:
    """The 32 keypoints of an axis-aligned box, in the documented order."""
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    corners = lo + _CORNERS * (hi - lo)
    pts = [corners]
    for a, b in _EDGES:
        pts.append(np.stack([corners[a] + (corners[b] - corners[a]) * f for f in (1 / 3, 2 / 3)]))
    return np.concatenate(pts)


def _box_faces(lo, hi):
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    v = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                  [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]], dtype=float)
    # Counter-clockwise seen from outside.
    faces = {
        "-z": (0, 3, 2, 1), "+z": (4, 5, 6, 7), "-y": (0, 1, 5, 4),
        "+x": (1, 2, 6, 5), "+y": (2, 3, 7, 6), "-x": (3, 0, 4, 7),
    }
    normals = {"-z": (0, 0, -1), "+z": (0, 0, 1), "-y": (0, -1, 0), "+x": (1, 0, 0), "+y": (0, 1, 0), "-x": (-1, 0, 0)}
    return [(k, v[list(idx)], np.array(normals[k], dtype=float)) for k, idx in faces.items()]


def box(name: str, lo, hi, colour, top=None, occluder=True, sides: dict | None = None) -> Part:
    """An axis-aligned box; ``top`` colours the +z face, ``sides`` maps face keys ("+x", ...) to colours."""
    polys, normals, colours = [], [], []
    for key, poly, n in _box_faces(np.asarray(lo, float), np.asarray(hi, float)):
        c = colour
        if key == "+z" and top is not None:
            c = top
        if sides and key in sides:
            c = sides[key]
        polys.append(poly)
        normals.append(n)
        colours.append(c)
    return Part(name, tuple(polys), np.array(normals), np.array(colours, dtype=float), occluder)


def hull_part(name: str, points, colour, top=None, top_min_nz: float = 0.7, occluder=True) -> Part:
    """The convex hull of ``points``; faces with normal z above ``top_min_nz`` take the ``top`` colour."""
    pts = np.asarray(points, dtype=float)
    hull = ConvexHull(pts)
    groups: dict[tuple, list[int]] = {}
    for k, eq in enumerate(hull.equations):
        groups.setdefault(tuple(np.round(eq, 6)), []).append(k)
    polys, normals, colours = [], [], []
    for key, simplices in groups.items():
        n = np.array(key[:3])
        n = n / np.linalg.norm(n)
        idx = np.unique(hull.simplices[simplices].ravel())
        p = pts[idx]
        c = p.mean(axis=0)
        u = p[0] - c
        u /= np.linalg.norm(u)
        w = np.cross(n, u)
        ang = np.arctan2((p - c) @ w, (p - c) @ u)
        polys.append(p[np.argsort(ang)])  # counter-clockwise about n
        normals.append(n)
        colours.append(top if (top is not None and n[2] > top_min_nz) else colour)
    return Part(name, tuple(polys), np.array(normals), np.array(colours, dtype=float), occluder)


def decal(name: str, polygon, normal, colour) -> Part:
    """A flat one-sided marking, lifted ``DECAL_OFFSET_M`` off its surface along ``normal``."""
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    poly = np.asarray(polygon, dtype=float) + DECAL_OFFSET_M * n
    if np.cross(poly[1] - poly[0], poly[2] - poly[0]) @ n < 0:  # counter-clockwise about the normal
        poly = poly[::-1]
    return Part(name, (poly,), n[None, :], np.array([colour], dtype=float), occluder=False, decal=True)


def _rect_x(x0, x1, y, z0, z1):
    """Rectangle on a plane y = const (spanning x and z)."""
    return [[x0, y, z0], [x1, y, z0], [x1, y, z1], [x0, y, z1]]


def _rect_y(x, y0, y1, z0, z1):
    """Rectangle on a plane x = const (spanning y and z)."""
    return [[x, y0, z0], [x, y1, z0], [x, y1, z1], [x, y0, z1]]


def _rect_z(x0, x1, y0, y1, z):
    """Rectangle on a plane z = const."""
    return [[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]]


def _ring_decals(name, r_in, r_out, segments, z, colour) -> list[Part]:
    out = []
    for k in range(segments):
        a0, a1 = 2 * np.pi * k / segments, 2 * np.pi * (k + 1) / segments
        quad = [[r_in * np.cos(a0), r_in * np.sin(a0), z], [r_out * np.cos(a0), r_out * np.sin(a0), z],
                [r_out * np.cos(a1), r_out * np.sin(a1), z], [r_in * np.cos(a1), r_in * np.sin(a1), z]]
        out.append(decal(name, quad, (0, 0, 1), colour))
    return out


def _rails(x0: float, x1: float, y: float, post_spacing: float, along_x: bool = True) -> list[Part]:
    """A rail run: posts, a mid rail and a top rail, 1.0 m high, 5 cm square (see-through)."""
    c = PALETTE["rail"]
    w = 0.025
    parts = []
    n = max(1, int(round(abs(x1 - x0) / post_spacing)))
    for k in range(n + 1):
        s = x0 + (x1 - x0) * k / n
        if along_x:
            parts.append(box("rail", (s - w, y - w, 0.0), (s + w, y + w, 1.0), c, occluder=False))
        else:
            parts.append(box("rail", (y - w, s - w, 0.0), (y + w, s + w, 1.0), c, occluder=False))
    for z0, z1 in ((0.5, 0.54), (0.95, 1.0)):
        if along_x:
            parts.append(box("rail", (min(x0, x1), y - w, z0), (max(x0, x1), y + w, z1), c, occluder=False))
        else:
            parts.append(box("rail", (y - w, min(x0, x1), z0), (y + w, max(x0, x1), z1), c, occluder=False))
    return parts


# --------------------------------------------------------------------------- the vessel

STERN_X = -8.95
HALF_BEAM = 3.6
RAIL_Y = 3.55
SEA_LEVEL = -1.8

COMPONENT_BOXES = {
    "hull": ((STERN_X, -HALF_BEAM, SEA_LEVEL), (15.0, HALF_BEAM, 0.0)),
    "flight_deck": ((STERN_X, -RAIL_Y, 0.0), (6.0, RAIL_Y, 1.0)),
    "superstructure": ((6.0, -2.9, 0.0), (15.0, 2.9, 2.3)),
    "bridge": ((9.5, -3.0, 2.3), (14.0, 3.0, 4.3)),
    "funnel": ((7.0, -0.9, 2.3), (8.8, 0.9, 3.9)),
    "mast": ((11.0, -0.25, 4.42), (11.5, 0.25, 10.0)),
}


def _vessel_parts() -> list[Part]:
    P = PALETTE
    parts: list[Part] = []
    lo, hi = COMPONENT_BOXES["hull"]
    parts.append(box("hull", lo, hi, P["hull"], top=P["deck"]))
    # The bow: a convex hull from the end of the parallel mid-body (x = 15) to the stem, the deck rising 0.6 m.
    bow_pts = [(15.0, s * HALF_BEAM, z) for s in (-1, 1) for z in (0.0, SEA_LEVEL)]
    bow_pts += [(17.5, s * 3.0, 0.3) for s in (-1, 1)] + [(17.5, s * 2.5, SEA_LEVEL) for s in (-1, 1)]
    bow_pts += [(20.0, s * 1.5, 0.5) for s in (-1, 1)] + [(21.0, 0.0, 0.6), (19.8, 0.0, SEA_LEVEL)]
    parts.append(hull_part("bow", bow_pts, P["hull"], top=P["deck"]))

    lo, hi = COMPONENT_BOXES["superstructure"]
    parts.append(box("superstructure", lo, hi, P["house"], top=P["roof"]))
    lo, hi = COMPONENT_BOXES["bridge"]
    parts.append(box("bridge", lo, hi, P["bridge"], top=P["roof"]))
    parts.append(box("visor", (9.3, -3.15, 4.3), (14.5, 3.15, 4.42), P["roof"], sides={"-z": P["roof"]}))
    (fx0, fy0, fz0), (fx1, fy1, fz1) = COMPONENT_BOXES["funnel"]
    parts.append(box("funnel", (fx0, fy0, fz0), (fx1, fy1, 3.6), P["mast"]))
    parts.append(box("funnel_cap", (fx0, fy0, 3.6), (fx1, fy1, fz1), P["black"]))
    lo, hi = COMPONENT_BOXES["mast"]
    parts.append(box("mast", lo, hi, P["mast"], top=P["black"]))
    parts.append(box("yardarm", (11.1, -1.9, 8.2), (11.4, 1.9, 8.32), P["mast"], occluder=False))
    parts.append(box("radar_mount", (12.4, -0.1, 4.42), (12.6, 0.1, 5.0), P["dark"], occluder=False))
    parts.append(box("radar", (12.35, -1.2, 5.0), (12.65, 1.2, 5.12), P["dark"], occluder=False))
    for s in (-1, 1):
        parts.append(box("whip", (9.38, s * 2.9 - 0.02, 4.42), (9.42, s * 2.9 + 0.02, 7.2), P["dark"], occluder=False))
        y0, y1 = sorted((s * 2.1, s * 2.7))
        parts.append(box("life_raft", (6.4, y0, 2.3), (6.9, y1, 2.8), P["raft"]))
        parts.append(box("bollard", (-8.45, s * 2.9 - 0.15, 0.0), (-8.15, s * 2.9 + 0.15, 0.3), P["dark"]))
        parts.append(box("bollard", (2.0, s * 3.15 - 0.15, 0.0), (2.3, s * 3.15 + 0.15, 0.3), P["dark"]))

    # Rails: both sides of the main deck and across the stern (see-through).
    for s in (-1, 1):
        parts += _rails(STERN_X, 15.0, s * RAIL_Y, 1.5)
    parts += _rails(-RAIL_Y, RAIL_Y, STERN_X, 1.42, along_x=False)
    return parts


def _vessel_decals() -> list[Part]:
    P = PALETTE
    out: list[Part] = []
    # Boot-top (black band at the waterline) on the parallel mid-body and the transom.
    for s in (-1, 1):
        band = _rect_x(STERN_X, 15.0, s * HALF_BEAM, SEA_LEVEL, SEA_LEVEL + 0.25)
        out.append(decal("boot", band, (0, s, 0), P["boot"]))
    out.append(decal("boot", _rect_y(STERN_X, -HALF_BEAM, HALF_BEAM, SEA_LEVEL, SEA_LEVEL + 0.25), (-1, 0, 0),
                     P["boot"]))
    # Flight deck: landing circle, H, safety lines, centre line.
    out += _ring_decals("landing_circle", 1.45, 1.6, 40, 0.0, P["yellow"])
    for y0, y1 in ((-0.6, -0.45), (0.45, 0.6)):
        out.append(decal("landing_h", _rect_z(-0.6, 0.6, y0, y1, 0.0), (0, 0, 1), P["white"]))
    out.append(decal("landing_h", _rect_z(-0.075, 0.075, -0.45, 0.45, 0.0), (0, 0, 1), P["white"]))
    for s in (-1, 1):
        y0, y1 = sorted((s * 3.25, s * 3.35))
        out.append(decal("deck_line", _rect_z(-8.7, 5.8, y0, y1, 0.0), (0, 0, 1), P["white"]))
    out.append(decal("deck_line", _rect_z(-8.7, -8.6, -3.25, 3.25, 0.0), (0, 0, 1), P["white"]))
    for x0, x1 in ((-8.6, -1.9), (1.9, 5.8)):
        out.append(decal("deck_line", _rect_z(x0, x1, -0.04, 0.04, 0.0), (0, 0, 1), P["yellow"]))
    # Superstructure: aft door and windows, side windows.
    out.append(decal("door", _rect_y(6.0, -0.45, 0.45, 0.0, 1.95), (-1, 0, 0), P["door"]))
    for y0, y1 in ((-2.3, -1.4), (1.4, 2.3)):
        out.append(decal("window", _rect_y(6.0, y0, y1, 1.2, 1.75), (-1, 0, 0), P["glass"]))
    for s in (-1, 1):
        for x in (7.5, 9.5, 11.5, 13.5):
            out.append(decal("window", _rect_x(x - 0.4, x + 0.4, s * 2.9, 1.2, 1.7), (0, s, 0), P["glass"]))
    # Bridge: windows all round, aft door.
    for k in range(5):
        y0 = -2.7 + k * 1.1
        out.append(decal("window", _rect_y(14.0, y0 + 0.05, y0 + 1.0, 3.3, 4.0), (1, 0, 0), P["glass"]))
    for s in (-1, 1):
        for x0 in (10.1, 11.3, 12.5):
            out.append(decal("window", _rect_x(x0, x0 + 1.05, s * 3.0, 3.3, 4.0), (0, s, 0), P["glass"]))
    for y0, y1 in ((-2.5, -1.0), (1.0, 2.5)):
        out.append(decal("window", _rect_y(9.5, y0, y1, 3.3, 4.0), (-1, 0, 0), P["glass"]))
    out.append(decal("door", _rect_y(9.5, -0.4, 0.4, 2.3, 4.0), (-1, 0, 0), P["door"]))
    return out


def _triangles(parts: list[Part]):
    verts, normals, colours, owner = [], [], [], []
    for pi, part in enumerate(parts):
        for poly, n, c in zip(part.polygons, part.normals, part.colours):
            for k in range(1, len(poly) - 1):
                verts.append([poly[0], poly[k], poly[k + 1]])
                normals.append(n)
                colours.append(c)
                owner.append(pi)
    return (np.asarray(verts, dtype=np.float32), np.asarray(normals, dtype=np.float32),
            np.asarray(colours, dtype=np.float32), np.asarray(owner, dtype=np.int16))


def _occluder_table(parts: list[Part]) -> np.ndarray:
    solids = [p.planes() for p in parts if p.occluder]
    f_max = max(len(p) for p in solids)
    table = np.zeros((len(solids), f_max, 4))
    table[:, :, 3] = 1.0  # padding: 0 . x <= 1 holds everywhere
    for i, planes in enumerate(solids):
        table[i, : len(planes)] = planes
    return table


@lru_cache(maxsize=1)
def build_ship() -> ShipModel:
    """The procedural vessel (deterministic; built once per process)."""
    parts = _vessel_parts() + _vessel_decals()
    components = tuple(
        Component(name, np.array(lo, float), np.array(hi, float), box_keypoints(lo, hi))
        for name, (lo, hi) in ((n, COMPONENT_BOXES[n]) for n in COMPONENTS)
    )
    tv, tn, tc, tp = _triangles(parts)
    return ShipModel(tuple(parts), components, SEA_LEVEL, tv, tn, tc, tp, _occluder_table(parts))


# --------------------------------------------------------------------------- keypoint visibility


def segment_penetration(origin: np.ndarray, points: np.ndarray, planes: np.ndarray) -> np.ndarray:
    """Length [m] of each segment origin -> point that lies inside each convex solid: (N, P).

    ``planes`` is (P, F, 4) of half-spaces ``n . x <= h`` (slab test per solid).
    """
    d = points - origin  # (N, 3)
    n = planes[..., :3]  # (P, F, 3)
    h = planes[..., 3]  # (P, F)
    denom = np.einsum("pfk,nk->npf", n, d)  # n . d
    num = h[None] - (n @ origin)[None]  # h - n . o
    with np.errstate(divide="ignore", invalid="ignore"):
        t = num / denom
    entering = denom < -1e-12
    exiting = denom > 1e-12
    parallel_out = (~entering) & (~exiting) & (num < 0)
    t0 = np.max(np.where(entering, t, 0.0), axis=2)
    t1 = np.min(np.where(exiting, t, 1.0), axis=2)
    t0 = np.maximum(t0, 0.0)
    t1 = np.minimum(t1, 1.0)
    inside = np.clip(t1 - t0, 0.0, None)
    inside[np.any(parallel_out, axis=2)] = 0.0
    return inside * np.linalg.norm(d, axis=1)[:, None]


@njit(cache=True)
def occluded_mask(origin: np.ndarray, points: np.ndarray, planes: np.ndarray, tol_m: float) -> np.ndarray:
    """(N,) whether the segment origin -> point runs more than ``tol_m`` through any solid (as
    ``segment_penetration(...) > tol_m``, compiled, stopping at the first solid that hides the point)."""
    n_pts = points.shape[0]
    out = np.zeros(n_pts, dtype=np.bool_)
    for i in range(n_pts):
        d0 = points[i, 0] - origin[0]
        d1 = points[i, 1] - origin[1]
        d2 = points[i, 2] - origin[2]
        length = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        for p in range(planes.shape[0]):
            t0 = 0.0
            t1 = 1.0
            hit = True
            for f in range(planes.shape[1]):
                nx = planes[p, f, 0]
                ny = planes[p, f, 1]
                nz = planes[p, f, 2]
                denom = nx * d0 + ny * d1 + nz * d2
                num = planes[p, f, 3] - (nx * origin[0] + ny * origin[1] + nz * origin[2])
                if denom < -1e-12:
                    t0 = max(t0, num / denom)
                elif denom > 1e-12:
                    t1 = min(t1, num / denom)
                elif num < 0.0:
                    hit = False
                    break
                if t1 <= t0:
                    hit = False
                    break
            if hit and (t1 - t0) * length > tol_m:
                out[i] = True
                break
    return out


@dataclass(frozen=True)
class KeypointView:
    """Keypoints of every component seen from one camera pose."""

    uv: np.ndarray  # (6, 32, 2) pixels (NaN behind the camera)
    depth_m: np.ndarray  # (6, 32) camera z
    visible: np.ndarray  # (6, 32) bool: in front, on the image and not occluded
    occluded: np.ndarray  # (6, 32) bool: in front and on the image but hidden by a solid part
    names: tuple[str, ...] = COMPONENTS


def keypoint_view(model: ShipModel, camera, T_SC: Pose, tol_m: float = OCCLUSION_TOL_M) -> KeypointView:
    """Pixels and occlusion-aware visibility of all keypoints from camera pose ``T_SC``."""
    kp = model.keypoints.reshape(-1, 3)
    uv, z = camera.project(T_SC, kp)
    on_image = (z > camera.near_m) & camera.in_image(uv)
    hidden = occluded_mask(np.asarray(T_SC.p, dtype=np.float64), kp, model.occluder_planes, float(tol_m))
    shape = model.keypoints.shape[:2]
    return KeypointView(
        uv.reshape(*shape, 2), z.reshape(shape), (on_image & ~hidden).reshape(shape), (on_image & hidden).reshape(shape)
    )

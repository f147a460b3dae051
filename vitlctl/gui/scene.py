"""The GUI's 3D scene (viser), in the ship frame S (z up, as viser's default).

What it draws: the sea, the procedural ship as one mesh per colour, the 3DGS
splats where a Gaussian renderer is configured, the ship frame (a layer, off at
first), the flight volume, the planned path (thin and dashed, so that the
trails drawn over it stay visible), the true vehicle (a quadrotor glyph: arms,
rotor rings, body axes) and the estimated body frame, trails of the desired /
estimated / true paths, the delayed vision fixes as points, and the camera
frustum on the true body frame at ``T_BC`` (the frame itself is in the GUI's
camera window).  Before a flight the vehicle stands where the plan starts.

The view starts framing the vehicle from ``FOLLOW_OFFSET_M`` and, while
'follow vehicle' is on, moves with it: each client's camera keeps looking at
the vehicle along its own viewing vector, so an operator's orbit and zoom stay.

``ship_mesh_groups``, ``splat_arrays``, ``dashed``, ``quad_glyph`` and
``following_view`` are pure (what is sent); ``SceneView`` sends it.
Quaternions are (w, x, y, z) for us and for viser alike.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from vitlctl.frames import Pose
from vitlctl.gui.telemetry import Snapshot
from vitlctl.render.export import rotmat_to_quat
from vitlctl.render.ply import SH_C0, GaussianModel
from vitlctl.scene.camera import Camera
from vitlctl.scene.ship import ShipModel

COLOURS = {  # RGB 0..255; desired / truth / estimate as in the report's figures (vitlctl.report.COLORS)
    "desired": (44, 160, 44),
    "truth": (31, 119, 180),
    "estimate": (214, 39, 40),
    "fix": (50, 50, 50),
    "plan": (255, 127, 14),
    "volume": (150, 150, 150),
    "rotor": (45, 45, 45),
}
TRAILS = ("desired", "estimate", "truth")  # drawn in this order: the true path last, over the others
TRAIL_PX = {"desired": 2.0, "estimate": 2.0, "truth": 4.0}  # screen-space widths: the true path shows around the others
PLAN_PX = 1.5  # thinner than the trails: the flown path reads over the planned one
PLAN_DASH_M, PLAN_GAP_M = 0.25, 0.15  # the plan is dashed: planned, not flown
FOLLOW_OFFSET_M = np.array([-1.5, -6.0, 2.4])  # the camera from the vehicle in S (6.6 m): abeam to starboard, above
VIEW_FOV_DEG = 50.0  # vertical field of view of the 3D view (viser's default, 75, makes the vehicle small)
AIMS_KEPT = 30  # the follow's last targets kept (3 s at 10 Hz): a slow browser's reports lag this far at most
ARM_M, ROTOR_RADIUS_M = 0.23, 0.11  # the glyph's arm half-length and rotor rings, about the real vehicle's size


def dashed(segments: np.ndarray, dash_m: float = PLAN_DASH_M, gap_m: float = PLAN_GAP_M) -> np.ndarray:
    """The segments of a polyline (N, 2, 3) that fall in its dashes: ``dash_m`` on, ``gap_m`` off.

    The pattern is laid in space, not along the path: a segment is kept when its midpoint's coordinate on the
    segment's main axis falls in a dash, so an out-and-back leg's two passes share their dashes (along the path
    they would fill each other's gaps).  Zero-length segments (a hover) are dropped; a path with no segment in a
    dash is kept whole.
    """
    seg = np.asarray(segments, float).reshape(-1, 2, 3)
    d = seg[:, 1] - seg[:, 0]
    length = np.linalg.norm(d, axis=1)
    axis = np.argmax(np.abs(d), axis=1)
    along = 0.5 * (seg[:, 0] + seg[:, 1])[np.arange(len(seg)), axis]
    keep = (length > 1e-9) & (np.mod(along, dash_m + gap_m) < dash_m)
    if not keep.any():
        keep = length > 1e-9
    return seg[keep] if keep.any() else seg[:1]


def quad_glyph(arm_m: float = ARM_M, rotor_radius_m: float = ROTOR_RADIUS_M, sides: int = 24) -> np.ndarray:
    """Line segments (K, 2, 3) of a '+' quadrotor in its body frame: two arms and a rotor ring at each arm's end."""
    arms = [[[-arm_m, 0, 0], [arm_m, 0, 0]], [[0, -arm_m, 0], [0, arm_m, 0]]]
    a = np.linspace(0.0, 2 * np.pi, sides + 1)
    ring = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1) * rotor_radius_m
    rings = [
        polyline_segments(ring + np.array(c)) for c in ((arm_m, 0, 0), (-arm_m, 0, 0), (0, arm_m, 0), (0, -arm_m, 0))
    ]
    return np.concatenate([np.array(arms, float), *rings])


def ship_mesh_groups(model: ShipModel) -> list[tuple[np.ndarray, np.ndarray, tuple[int, int, int]]]:
    """The ship's triangles grouped by colour: ``[(vertices (3F, 3), faces (F, 3), rgb 0..255), ...]``.

    Each triangle is wound counter-clockwise about its outward normal (three.js's
    front face), so the meshes shade like the renderer's flat Lambert faces.
    """
    tri = model.tri_vertices.astype(np.float64)
    normals = model.tri_normals.astype(np.float64)
    wound = np.einsum("tk,tk->t", np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), normals)
    tri = np.where((wound < 0)[:, None, None], tri[:, [0, 2, 1]], tri)
    rgb = np.clip(np.round(model.tri_colours.astype(np.float64) * 255.0), 0, 255).astype(np.int64)
    groups = []
    keys, inverse = np.unique(rgb, axis=0, return_inverse=True)
    for k, colour in enumerate(keys):
        sel = tri[inverse.reshape(-1) == k]
        verts = sel.reshape(-1, 3)
        faces = np.arange(len(verts)).reshape(-1, 3)
        groups.append((verts, faces, tuple(int(c) for c in colour)))
    return groups


def splat_arrays(model: GaussianModel, max_n: int, seed: int = 0):
    """``(centers, covariances, rgbs, opacities)`` for viser's ``add_gaussian_splats`` (model frame).

    Colour is the view-independent (DC) term ``0.5 + C0 * f_dc``; a model of more
    than ``max_n`` Gaussians is subsampled (seeded, so every client sees the same).
    """
    n = len(model)
    idx = np.arange(n) if n <= max_n else np.sort(np.random.default_rng(seed).choice(n, size=max_n, replace=False))
    sub = GaussianModel(model.means[idx], model.scales[idx], model.quats[idx], model.opacities[idx], model.sh[idx])
    rgbs = np.clip(0.5 + SH_C0 * sub.sh[:, 0].astype(np.float64), 0.0, 1.0)
    return (
        sub.means.astype(np.float32),
        sub.covariances().astype(np.float32),
        rgbs.astype(np.float32),
        sub.opacities.reshape(-1, 1).astype(np.float32),
    )


def box_edges(lo, hi) -> np.ndarray:
    """(12, 2, 3) edges of the axis-aligned box ``[lo, hi]``."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    c = np.array([[x, y, z] for z in (lo[2], hi[2]) for y in (lo[1], hi[1]) for x in (lo[0], hi[0])])
    pairs = [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)]
    return np.array([[c[a], c[b]] for a, b in pairs])


def polyline_segments(points: np.ndarray) -> np.ndarray:
    """(N-1, 2, 3) segments joining consecutive points; one degenerate segment when N < 2."""
    points = np.asarray(points, float).reshape(-1, 3)
    if len(points) < 2:
        p = points[0] if len(points) else np.zeros(3)
        return np.stack([p, p])[None]
    return np.stack([points[:-1], points[1:]], axis=1)


class SceneView:
    """The scene nodes of one GUI server, updated from ``Snapshot``s by the GUI thread."""

    def __init__(
        self,
        server,
        ship: ShipModel,
        camera: Camera,
        volume: tuple[np.ndarray, np.ndarray],
        sea_rgb=(0.06, 0.19, 0.28),
        splats: tuple | None = None,
        splat_pose: tuple | None = None,
        sun_azimuth_deg: float = 140.0,
        sun_elevation_deg: float = 50.0,
    ):
        import viser  # noqa: F401 - the server's package; imported here so the pure parts stay light

        self.server = server
        self.camera = camera
        scene = server.scene
        # Plain lights, no shadow maps, no image-based lighting: a browser without a GPU (software GL) keeps its
        # frame rate.  Sky light plus the renderer's sun, so faces shade as in the rendered frames.
        scene.configure_default_lights(False, cast_shadow=False)
        scene.configure_environment_map(None)
        az, el = np.deg2rad(sun_azimuth_deg), np.deg2rad(sun_elevation_deg)
        sun = 60.0 * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        scene.add_light_ambient("/lights/sky", intensity=1.1)
        scene.add_light_directional("/lights/sun", intensity=1.8, position=tuple(sun))
        s = 120.0
        sea_z = float(ship.sea_level_m)
        self.sea = scene.add_mesh_simple(
            "/sea",
            np.array([[-s, -s, sea_z], [s, -s, sea_z], [s, s, sea_z], [-s, s, sea_z]]),
            np.array([[0, 1, 2], [0, 2, 3]]),
            color=tuple(int(255 * c) for c in sea_rgb),
            flat_shading=True,
            cast_shadow=False,
            receive_shadow=False,
        )
        self.ship_meshes = [
            scene.add_mesh_simple(
                f"/ship/mesh/{k}",
                v,
                f,
                color=c,
                flat_shading=True,
                side="double",
                cast_shadow=False,
                receive_shadow=False,
            )
            for k, (v, f, c) in enumerate(ship_mesh_groups(ship))
        ]
        self.splats = None
        if splats is not None:
            centers, covs, rgbs, opac = splats
            wxyz, position, scale = splat_pose or ((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1.0)
            self.splats = scene.add_gaussian_splats(
                "/ship/splats", centers, covs, rgbs, opac, wxyz=wxyz, position=position, scale=scale
            )
            for m in self.ship_meshes:  # the splats are the ship; the mesh stays one checkbox away
                m.visible = False
        self.ship_frame = scene.add_frame("/ship_frame", axes_length=0.8, axes_radius=0.015, visible=False)
        self.volume = scene.add_line_segments(
            "/volume", box_edges(*volume), COLOURS["volume"], thickness=1.5, thickness_units="screen"
        )
        self.plan = scene.add_line_segments(
            "/plan/path",
            polyline_segments(np.zeros((1, 3))),
            COLOURS["plan"],
            thickness=PLAN_PX,
            thickness_units="screen",
            visible=False,
        )
        self.plan_points = scene.add_point_cloud(
            "/plan/waypoints", np.zeros((1, 3)), COLOURS["plan"], point_size=0.06, point_shape="circle", visible=False
        )
        self.truth = scene.add_frame(
            "/vehicle/truth", axes_length=0.35, axes_radius=0.02, origin_color=COLOURS["truth"], visible=False
        )
        self.glyph = scene.add_line_segments(
            "/vehicle/truth/glyph", quad_glyph(), COLOURS["rotor"], thickness=3.0, thickness_units="screen"
        )
        self.body = scene.add_box(
            "/vehicle/truth/body", COLOURS["truth"], (0.14, 0.14, 0.06), cast_shadow=False, receive_shadow=False
        )
        fov_v = float(np.deg2rad(camera.fov_deg[1]))
        T_BC = camera.T_BC
        self.frustum = scene.add_camera_frustum(
            "/vehicle/truth/camera",
            fov=fov_v,
            aspect=camera.width / camera.height,
            scale=0.2,
            wxyz=rotmat_to_quat(T_BC.R[None])[0],
            position=T_BC.p,
            color=(30, 30, 30),
            thickness=0.01,
        )
        self.estimate = scene.add_frame(
            "/vehicle/estimate", axes_length=0.25, axes_radius=0.012, origin_color=COLOURS["estimate"], visible=False
        )
        self.trails = {
            name: scene.add_line_segments(
                f"/trails/{name}",
                polyline_segments(np.zeros((1, 3))),
                COLOURS[name],
                thickness=TRAIL_PX[name],
                thickness_units="screen",
                visible=False,
            )
            for name in TRAILS
        }
        self.fixes = scene.add_point_cloud(
            "/fixes", np.zeros((1, 3)), COLOURS["fix"], point_size=0.02, point_shape="circle", visible=False
        )
        self.vehicle_at: np.ndarray | None = None  # where the vehicle is drawn (the followed point), in S
        self._aimed_at: deque[np.ndarray] = deque(maxlen=AIMS_KEPT)  # the last targets the cameras were aimed at
        self._views: dict[int, np.ndarray] = {}  # per client: the viewing vector it follows with
        self.layers = {
            "vehicle": [self.truth, self.estimate],  # the true one with its glyph and camera, and the estimate
            "ship mesh": self.ship_meshes,
            "trails": list(self.trails.values()),
            "vision fixes": [self.fixes],
            "planned path": [self.plan, self.plan_points],
            "flight volume": [self.volume],
            "ship frame": [self.ship_frame],  # off at first: at the landing spot it would hide the standing vehicle
            "sea": [self.sea],
        }
        if self.splats is not None:
            self.layers["ship splats"] = [self.splats]
        self._layer_of = {h.name: layer for layer, hs in self.layers.items() for h in hs}
        self._hidden: set[str] = {"ship frame", *(("ship mesh",) if self.splats is not None else ())}
        # Nodes that show only once they have something to show (trails, fixes, the plan).
        self._has_data: dict[str, bool] = {
            h.name: False
            for h in (*self.trails.values(), self.fixes, self.plan, self.plan_points, self.truth, self.estimate)
        }

    # ------------------------------------------------------------------ layers and views

    def set_layer(self, layer: str, visible: bool) -> None:
        """Show or hide one layer (the View tab's checkboxes)."""
        (self._hidden.discard if visible else self._hidden.add)(layer)
        for h in self.layers[layer]:
            h.visible = visible and self._has_data.get(h.name, True)

    def shown(self, layer: str) -> bool:
        return layer not in self._hidden

    def _show_data(self, handle, has_data: bool) -> None:
        self._has_data[handle.name] = has_data
        visible = has_data and self.shown(self._layer_of[handle.name])
        if handle.visible != visible:  # each assignment is a message to every browser: only on change
            handle.visible = visible

    def reset(self) -> None:
        """Forget the vehicle, trails and fixes (a new flight or replay starts)."""
        self._show_data(self.truth, False)
        self._show_data(self.estimate, False)
        for h in (*self.trails.values(), self.fixes):
            self._show_data(h, False)

    def show_plan(self, segments: np.ndarray | None, waypoints: np.ndarray | None = None) -> None:
        """Draw the planned path, dashed (None hides it)."""
        has = segments is not None and len(segments) > 0
        if has:
            self.plan.points = dashed(segments).astype(np.float32)
        self._show_data(self.plan, has)
        has_wp = has and waypoints is not None and len(waypoints) > 0
        if has_wp:
            self.plan_points.points = np.asarray(waypoints, np.float32)
        self._show_data(self.plan_points, has_wp)

    # ------------------------------------------------------------------ per update

    def update_poses(self, snap: Snapshot, parked=None) -> None:
        """Draw the true and estimated vehicle; without a true pose, the vehicle stands at ``parked`` (a
        ``PoseView``: where the plan starts) when given."""
        truth = snap.truth if snap.truth is not None else parked
        for handle, pose in ((self.truth, truth), (self.estimate, snap.estimate)):
            if pose is None:
                self._show_data(handle, False)
                continue
            handle.wxyz = pose.quat
            handle.position = pose.x
            self._show_data(handle, True)
        self.vehicle_at = None if truth is None else np.asarray(truth.x, float)

    def update_trails(self, trails: dict[str, np.ndarray], fixes: np.ndarray) -> None:
        for name, pts in trails.items():
            self.trails[name].points = polyline_segments(pts).astype(np.float32)
            self._show_data(self.trails[name], len(pts) >= 2)
        if len(fixes):
            self.fixes.points = np.asarray(fixes, np.float32)
        self._show_data(self.fixes, len(fixes) > 0)

    def follow_vehicle(self) -> int:
        """Keep every client's view on the vehicle; returns how many cameras were moved.

        A client not yet framed (just connected, or 'follow' was switched on) is placed at ``FOLLOW_OFFSET_M``
        from the vehicle, looking at it.  After that, when the vehicle moves, the camera looks at it again along
        the client's viewing vector (position less look-at point), so the operator's orbit and zoom stay.
        """
        if self.vehicle_at is None:
            return 0
        target = self.vehicle_at
        moved_on = not self._aimed_at or np.any(np.abs(target - self._aimed_at[-1]) > 1e-6)
        moved = 0
        clients = self.server.get_clients()
        for gone in set(self._views) - set(clients):
            del self._views[gone]
        for cid, client in clients.items():
            camera = client.camera
            try:
                position, look_at = np.asarray(camera.position, float), np.asarray(camera.look_at, float)
            except AssertionError:  # viser asserts until the browser has reported its camera: next time
                continue
            if cid not in self._views:
                view = FOLLOW_OFFSET_M.copy()
            else:
                view = following_view(self._views[cid], position, look_at, self._aimed_at)
                if not moved_on:
                    self._views[cid] = view
                    continue
            self._views[cid] = view
            with client.atomic():
                camera.position = target + view
                camera.look_at = target
            moved += 1
        if moved_on:
            self._aimed_at.append(target.copy())
        return moved

    @property
    def following_views(self) -> dict[int, np.ndarray]:
        """Per client id, the viewing vector (camera less look-at point, in S) the follow keeps."""
        return {cid: view.copy() for cid, view in self._views.items()}

    def stop_following(self) -> None:
        """'follow vehicle' switched off: the next switch-on frames every client again."""
        self._views.clear()
        self._aimed_at.clear()


def following_view(commanded, position, look_at, aimed_at, tol_m: float = 0.01) -> np.ndarray:
    """The viewing vector (camera less look-at point, in S) to keep following with.

    ``position`` and ``look_at`` are the browser's last report of its camera.  They are the operator's own (an
    orbit or a zoom: their difference is adopted) unless both are points the follow itself sent for one of the
    recent targets ``aimed_at``: a browser applies a new look-at point at once but shows (and reports) the camera
    position of its last drawn frame, so a slow browser reports a mix of two of our moves.  Taken for the
    operator's, such a mix would shift the view by those moves each time.
    """
    commanded = np.asarray(commanded, float)
    aims = np.asarray(aimed_at, float).reshape(-1, 3)
    ours_look = len(aims) and np.min(np.linalg.norm(aims - np.asarray(look_at, float), axis=1)) < tol_m
    ours_position = len(aims) and np.min(np.linalg.norm(aims + commanded - np.asarray(position, float), axis=1)) < tol_m
    if ours_look and ours_position:
        return commanded
    return np.asarray(position, float) - np.asarray(look_at, float)


def initial_view(target) -> dict:
    """viser's initial camera (new browsers, and its 'reset view') framing the vehicle at ``target`` in S."""
    target = np.asarray(target, float)
    return {
        "position": tuple(target + FOLLOW_OFFSET_M),
        "look_at": tuple(target),
        "up": (0.0, 0.0, 1.0),
        "fov": float(np.deg2rad(VIEW_FOV_DEG)),
    }


def splat_pose(ply_position_in_ship_m, ply_rpy_deg, ply_scale) -> tuple:
    """(wxyz, position, scale) of a .ply's frame in S, as a viser node pose."""
    T_SM = Pose.from_xyz_rpy_deg(ply_position_in_ship_m, ply_rpy_deg)
    return tuple(rotmat_to_quat(T_SM.R[None])[0]), tuple(T_SM.p), float(ply_scale)

"""The GUI's 3D scene (viser), in the ship frame S (z up, as viser's default).

What it draws: the sea, the procedural ship as one mesh per colour, the 3DGS
splats where a Gaussian renderer is configured, the ship frame, the flight
volume, the planned path, the true and estimated vehicle frames, trails of the
desired / estimated / true paths, the delayed vision fixes as points, and the
camera frustum (on the true body frame, at ``T_BC``) with the latest frame in it.

``ship_mesh_groups`` and ``splat_arrays`` are pure (what is sent); ``SceneView``
sends it.  Quaternions are (w, x, y, z) for us and for viser alike.
"""

from __future__ import annotations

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
    "fix": (20, 20, 20),
    "plan": (255, 127, 14),
    "volume": (150, 150, 150),
}
TRAILS = ("desired", "estimate", "truth")
FOLLOW_OFFSET_M = np.array([-3.5, -2.0, 1.5])  # camera position from the vehicle when following, in S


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
        self.ship_frame = scene.add_frame("/ship_frame", axes_length=1.5, axes_radius=0.03)
        self.volume = scene.add_line_segments(
            "/volume", box_edges(*volume), COLOURS["volume"], thickness=1.5, thickness_units="screen"
        )
        self.plan = scene.add_line_segments(
            "/plan/path",
            polyline_segments(np.zeros((1, 3))),
            COLOURS["plan"],
            thickness=3.0,
            thickness_units="screen",
            visible=False,
        )
        self.plan_points = scene.add_point_cloud(
            "/plan/waypoints", np.zeros((1, 3)), COLOURS["plan"], point_size=0.08, point_shape="circle", visible=False
        )
        self.truth = scene.add_frame(
            "/vehicle/truth", axes_length=0.35, axes_radius=0.02, origin_color=COLOURS["truth"], visible=False
        )
        arm = 0.23
        scene.add_line_segments(
            "/vehicle/truth/arms",
            np.array([[[-arm, 0, 0], [arm, 0, 0]], [[0, -arm, 0], [0, arm, 0]]]),
            (40, 40, 40),
            thickness=0.025,
        )
        fov_v = float(np.deg2rad(camera.fov_deg[1]))
        T_BC = camera.T_BC
        self.frustum = scene.add_camera_frustum(
            "/vehicle/truth/camera",
            fov=fov_v,
            aspect=camera.width / camera.height,
            scale=0.35,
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
                thickness=2.5,
                thickness_units="screen",
                visible=False,
            )
            for name in TRAILS
        }
        self.fixes = scene.add_point_cloud(
            "/fixes", np.zeros((1, 3)), COLOURS["fix"], point_size=0.03, point_shape="circle", visible=False
        )
        self.follow = False
        self.layers = {
            "ship mesh": self.ship_meshes,
            "trails": list(self.trails.values()),
            "vision fixes": [self.fixes],
            "planned path": [self.plan, self.plan_points],
            "flight volume": [self.volume],
            "sea": [self.sea],
        }
        if self.splats is not None:
            self.layers["ship splats"] = [self.splats]
        self._layer_of = {h.name: layer for layer, hs in self.layers.items() for h in hs}
        self._hidden: set[str] = {"ship mesh"} if self.splats is not None else set()
        # Nodes that show only once they have something to show (trails, fixes, the plan).
        self._has_data: dict[str, bool] = {
            h.name: False for h in (*self.trails.values(), self.fixes, self.plan, self.plan_points)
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
        handle.visible = has_data and self.shown(self._layer_of[handle.name])

    def reset(self) -> None:
        """Hide the vehicle, trails and fixes (a new flight or replay starts)."""
        self.truth.visible = self.estimate.visible = False
        for h in (*self.trails.values(), self.fixes):
            self._show_data(h, False)

    def show_plan(self, segments: np.ndarray | None, waypoints: np.ndarray | None = None) -> None:
        """Draw the planned path (None hides it)."""
        has = segments is not None and len(segments) > 0
        if has:
            self.plan.points = np.asarray(segments, np.float32)
        self._show_data(self.plan, has)
        has_wp = has and waypoints is not None and len(waypoints) > 0
        if has_wp:
            self.plan_points.points = np.asarray(waypoints, np.float32)
        self._show_data(self.plan_points, has_wp)

    # ------------------------------------------------------------------ per update

    def update_poses(self, snap: Snapshot) -> None:
        for handle, pose in ((self.truth, snap.truth), (self.estimate, snap.estimate)):
            if pose is None:
                handle.visible = False
                continue
            handle.wxyz = pose.quat
            handle.position = pose.x
            handle.visible = True

    def update_trails(self, trails: dict[str, np.ndarray], fixes: np.ndarray) -> None:
        for name, pts in trails.items():
            self.trails[name].points = polyline_segments(pts).astype(np.float32)
            self._show_data(self.trails[name], len(pts) >= 2)
        if len(fixes):
            self.fixes.points = np.asarray(fixes, np.float32)
        self._show_data(self.fixes, len(fixes) > 0)

    def set_image(self, image: np.ndarray) -> None:
        self.frustum.image = image

    def follow_vehicle(self, snap: Snapshot) -> None:
        """Point every client's camera at the true vehicle from behind and above (the 'follow' view)."""
        if snap.truth is None:
            return
        target = np.asarray(snap.truth.x, float)
        for client in self.server.get_clients().values():
            with client.atomic():
                client.camera.position = target + FOLLOW_OFFSET_M
                client.camera.look_at = target


def splat_pose(ply_position_in_ship_m, ply_rpy_deg, ply_scale) -> tuple:
    """(wxyz, position, scale) of a .ply's frame in S, as a viser node pose."""
    T_SM = Pose.from_xyz_rpy_deg(ply_position_in_ship_m, ply_rpy_deg)
    return tuple(rotmat_to_quat(T_SM.R[None])[0]), tuple(T_SM.p), float(ply_scale)

"""renderer=mesh: geometry of the z-buffer, flat colours, sea and sky, config building."""

import numpy as np
import pytest

from vitlctl.config import ConfigError, build
from vitlctl.config.renderer import MeshRendererConfig
from vitlctl.render.load import load_renderer, load_renderer_config
from vitlctl.render.mesh import MeshRenderer
from vitlctl.scene import randomize
from vitlctl.scene.camera import Camera, body_pose
from vitlctl.config.camera import CameraConfig
from vitlctl.config.scene import AppearanceConfig


@pytest.fixture(scope="module")
def mesh():
    return MeshRenderer()


def part_index(ship, name):
    return next(i for i, p in enumerate(ship.parts) if p.name == name)


def test_frame_shape_and_types(mesh):
    f = mesh.render_body(body_pose([-3.0, 0.0, 1.0], 0.0))
    assert f.image.shape == (480, 640, 3) and f.image.dtype == np.uint8
    assert f.keypoints.uv.shape == (6, 32, 2) and f.keypoints.visible.dtype == bool
    assert f.part_id.shape == (480, 640) and f.inv_depth.dtype == np.float32
    assert 0.3 < f.ship_mask.mean() < 0.95  # the deck and superstructure fill much of the view


def test_depth_of_deck_pixels_is_the_ray_plane_distance(mesh):
    """Every bare-deck pixel's depth equals the analytic depth of the plane z = 0 along its ray (rel. 1e-4)."""
    T_SC = mesh.camera.pose_in_ship(body_pose([-6.0, 0.5, 1.5], 0.2, 0.05, 0.3))
    f = mesh.render(T_SC)
    hull = part_index(mesh.ship, "hull")
    v, u = np.nonzero(f.part_id == hull)
    d_C = np.linalg.solve(mesh.camera.K, np.stack([u, v, np.ones_like(u)]).astype(float))
    d_S = T_SC.R @ d_C
    on_deck = d_S[2] < -1e-3
    t = -T_SC.p[2] / d_S[2, on_deck]  # camera z of the hit, since d_C has z = 1
    got = f.depth_m[v[on_deck], u[on_deck]]
    assert on_deck.sum() > 50_000
    assert np.max(np.abs(got - t) / t) < 1e-4


def test_a_face_has_its_shaded_colour(mesh):
    """The middle of the superstructure's aft wall (between door and windows) is the Lambert-shaded wall colour."""
    T_SC = mesh.camera.pose_in_ship(body_pose([-4.0, 0.0, 1.0], 0.0))
    f = mesh.render(T_SC)
    ship = mesh.ship
    ss = ship.parts[part_index(ship, "superstructure")]
    aft = int(np.argmax(-ss.normals[:, 0]))
    expected = f.appearance.shade(ss.normals[aft : aft + 1], ss.colours[aft : aft + 1])[0]
    uv, _ = mesh.camera.project(T_SC, np.array([[6.0, 0.9, 0.6]]))  # between the door and a window
    x, y = np.round(uv[0]).astype(int)
    assert f.part_id[y, x] == part_index(ship, "superstructure")
    assert np.abs(f.image[y, x] / 255.0 - expected).max() <= 0.5 / 255 + 1e-6


def test_sky_above_and_sea_below_the_horizon():
    """A level camera high over the stern looking aft: sky above row cy, sea below.

    The sky brightens toward the horizon and the water reflects more of it at grazing angles (Fresnel), so
    the brightest row is the horizon, row cy = 239.5.
    """
    cfg = MeshRendererConfig(appearance=AppearanceConfig(cloud_amount=0.0, haze_distance_m=1e12))
    r = MeshRenderer(cfg, camera=Camera.from_config(CameraConfig(pitch_down_deg=0.0)))
    f = r.render_body(body_pose([-12.0, 0.0, 20.0], np.pi))
    assert (f.part_id[:240] == -1).all()  # nothing of the ship above the horizon
    sky = f.image[:240].reshape(-1, 3).astype(float)
    sea = f.image[350:].reshape(-1, 3).astype(float)
    assert (sky[:, 2] > sky[:, 0]).all()  # blue sky
    assert sea.mean() < sky.mean() - 40  # darker water looking down
    rows = f.image[:, 100:540].astype(float).mean(axis=(1, 2))
    assert abs(np.argmax(rows) - 239.5) <= 1


def test_supersampling_only_smooths_edges(mesh):
    T_SB = body_pose([-3.0, 0.0, 1.0], 0.0)
    a = mesh.render_body(T_SB)
    b = MeshRenderer(MeshRendererConfig(supersample=2)).render_body(T_SB)
    diff = np.abs(a.image.astype(int) - b.image.astype(int))
    assert diff.mean() < 2.0 and np.percentile(diff, 90) <= 3
    assert np.allclose(a.keypoints.uv, b.keypoints.uv, equal_nan=True)


def test_near_plane_clipping_keeps_the_deck_closed(mesh):
    """Camera 5 cm over the deck (resting on the gear): the deck under the camera still has no holes."""
    f = mesh.render_body(body_pose([-3.0, 0.0, 0.1], 0.0))
    bottom = f.part_id[400:]
    assert (bottom >= 0).all()


def test_renderer_builds_from_its_config():
    cfg, camera = load_renderer_config("mesh", ["camera.fx_px=500"])
    r = build(cfg, camera=Camera.from_config(camera))
    assert isinstance(r, MeshRenderer) and r.camera.fx == 500.0
    assert isinstance(load_renderer("mesh"), MeshRenderer) and load_renderer("mesh", ["camera.fx_px=500"]).camera.fx == 500.0
    with pytest.raises(ConfigError, match=r"^camera\.fx_px: must be > 0, got -1.0$"):
        load_renderer_config("mesh", ["camera.fx_px=-1"])
    with pytest.raises(ConfigError, match=r"renderer\.supersample: must be <= 4"):
        load_renderer_config("mesh", ["supersample=8"])


def test_randomised_frames_differ_in_look_not_in_geometry(mesh):
    T_SB = body_pose([-5.0, 0.0, 1.0], 0.0)
    a = mesh.render_body(T_SB, np.random.default_rng(1))
    b = mesh.render_body(T_SB, np.random.default_rng(2))
    assert np.array_equal(a.part_id, b.part_id) and np.array_equal(a.keypoints.visible, b.keypoints.visible)
    assert a.appearance.exposure_ev != b.appearance.exposure_ev
    assert randomize.nominal(mesh.cfg.appearance).exposure_ev == 0.0

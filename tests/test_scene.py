"""The ship scene: keypoints, camera conventions, visibility along the outback leg, occlusion, randomisation."""

import cv2
import numpy as np
import pytest

from vitlctl.frames import Pose, camera_rotation_forward
from vitlctl.render.mesh import MeshRenderer
from vitlctl.scene import randomize
from vitlctl.scene.camera import Camera, body_pose
from vitlctl.config.camera import CameraConfig
from vitlctl.config.scene import AppearanceConfig, RandomizeConfig
from vitlctl.scene.ship import (COMPONENT_BOXES, COMPONENTS, build_ship, keypoint_view, occluded_mask,
                                segment_penetration)


@pytest.fixture(scope="module")
def mesh():
    return MeshRenderer()


def look_at_ship_pose(rng):
    """A body pose 12-40 m from the ship's middle, 1-15 m up, pointing the camera at it."""
    ang, dist, h = rng.uniform(0, 2 * np.pi), rng.uniform(12, 40), rng.uniform(1, 15)
    c = np.array([5 + dist * np.cos(ang), dist * np.sin(ang), h])
    yaw = np.arctan2(-c[1], 5 - c[0])
    return body_pose(c, yaw, 0.0, np.arctan2(h - 2, dist) - np.deg2rad(8))


def test_six_components_with_32_keypoints_on_their_boxes():
    ship = build_ship()
    assert ship.component_names == COMPONENTS and len(COMPONENTS) == 6
    kp = ship.keypoints
    assert kp.shape == (6, 32, 3)
    for c, name in enumerate(COMPONENTS):
        lo, hi = (np.array(v) for v in COMPONENT_BOXES[name])
        at_bound = np.isclose(kp[c], lo) | np.isclose(kp[c], hi)
        assert np.all(at_bound[:8])  # corners: every coordinate on a bound
        assert np.all(at_bound[8:].sum(axis=1) == 2)  # edge points: two coordinates on bounds
        # edge points sit at 1/3 and 2/3 of their edge
        free = ~at_bound[8:]
        frac = ((kp[c, 8:] - lo) / (hi - lo))[free]
        assert np.allclose(np.sort(frac.reshape(-1, 2), axis=1), [1 / 3, 2 / 3])
        assert len(np.unique(kp[c].round(6), axis=0)) == 32


def test_camera_frame_conventions():
    cam = Camera.from_config(CameraConfig(pitch_down_deg=8.0, position_in_body_m=[0.1, 0.0, -0.05]))
    T_SB = body_pose([-2.0, 0.5, 1.0], np.deg2rad(30))
    T_SC = cam.pose_in_ship(T_SB)
    yaw, tilt = np.deg2rad(30), np.deg2rad(8)
    forward = np.array([np.cos(tilt) * np.cos(yaw), np.cos(tilt) * np.sin(yaw), -np.sin(tilt)])
    assert np.allclose(T_SC.R[:, 2], forward)  # optical axis: along the heading, 8 deg down
    assert np.allclose(T_SC.R[:, 0], [np.sin(yaw), -np.cos(yaw), 0.0])  # image x: to starboard
    assert np.allclose(T_SC.p, T_SB.p + T_SB.R @ [0.1, 0.0, -0.05])
    assert np.allclose(cam.T_BC.R, camera_rotation_forward(8.0))
    assert cam.K[0, 0] == 420.0 and (cam.width, cam.height) == (640, 480)


def test_keypoint_pixels_match_the_pinhole_projection(mesh):
    """Keypoint pixels equal K [R_CS | p_CS] X, and OpenCV's projectPoints, to 1e-6 px."""
    rng = np.random.default_rng(1)
    ship, cam = mesh.ship, mesh.camera
    worst_k = worst_cv = 0.0
    for _ in range(10):
        T_SC = cam.pose_in_ship(look_at_ship_pose(rng))
        kv = keypoint_view(ship, cam, T_SC)
        X = ship.keypoints.reshape(-1, 3)
        R_CS, p_CS = T_SC.R.T, -T_SC.R.T @ T_SC.p
        h = (cam.K @ (X @ R_CS.T + p_CS).T).T
        uv = h[:, :2] / h[:, 2:]
        worst_k = max(worst_k, np.abs(uv - kv.uv.reshape(-1, 2)).max())
        rvec, _ = cv2.Rodrigues(R_CS)
        uv_cv, _ = cv2.projectPoints(X, rvec, p_CS, cam.K, None)
        worst_cv = max(worst_cv, np.abs(uv_cv[:, 0] - kv.uv.reshape(-1, 2)).max())
        assert np.allclose(kv.depth_m.ravel(), (X @ R_CS.T + p_CS)[:, 2])
    assert worst_k < 1e-9 and worst_cv < 1e-6


def test_outback_leg_keeps_four_components_in_view(mesh):
    """Along the whole leg (x = 0 .. -7.5 m at 1.0 m, facing the bow) four components show >= 4 keypoints."""
    counts = []
    for x in np.linspace(0.0, -7.5, 31):
        kv = keypoint_view(mesh.ship, mesh.camera, mesh.camera.pose_in_ship(body_pose([x, 0.0, 1.0], 0.0)))
        counts.append(kv.visible.sum(axis=1))
    counts = np.array(counts)
    at_least_4 = dict(zip(COMPONENTS, (counts >= 4).all(axis=0)))
    assert at_least_4 == {"hull": False, "flight_deck": True, "superstructure": True, "bridge": True, "funnel": True,
                          "mast": False}
    assert counts[:, COMPONENTS.index("flight_deck")].min() >= 12
    assert counts[:, COMPONENTS.index("superstructure")].min() >= 12
    assert counts[-1, COMPONENTS.index("mast")] >= 4  # the far end of the leg sees the mast too


def test_occluded_keypoints_are_flagged():
    ship = build_ship()
    cam = Camera.from_config(CameraConfig())
    ss = COMPONENTS.index("superstructure")
    front_corners = [1, 2, 5, 6]  # x = 15 (forward face)
    aft_corners = [0, 3, 4, 7]  # x = 6, facing the flight deck
    from_aft = keypoint_view(ship, cam, cam.pose_in_ship(body_pose([-7.5, 0.0, 1.0], 0.0)))
    assert from_aft.occluded[ss, front_corners[:2]].all()  # the forward bottom corners: behind the house
    assert from_aft.visible[ss, aft_corners].all()
    from_bow = keypoint_view(ship, cam, cam.pose_in_ship(body_pose([35.0, 0.0, 6.0], np.pi, 0.0, 0.05)))
    assert from_bow.visible[ss, front_corners].all()
    assert from_bow.occluded[ss, aft_corners[:2]].all()
    assert not (from_aft.visible & from_aft.occluded).any()


def test_visibility_agrees_with_the_depth_buffer(mesh):
    """Ray-test visibility vs the rasteriser's z-buffer (an independent method) over 40 poses.

    Visible: some pixel of the keypoint's 3x3 neighbourhood shows nothing nearer than it; occluded: one
    shows a surface clearly nearer (tolerance 0.5 % of range + 2 cm).  Agreement: 3112/3113 visible and
    3542/3556 occluded keypoints (the misses are rays grazing a face edge-on).
    """
    ship = mesh.ship
    see_through = np.array([not (p.occluder or p.decal) for p in ship.parts])
    rng = np.random.default_rng(0)
    agree = {True: [0, 0], False: [0, 0]}
    for k in range(40):
        T_SB = body_pose([-7.5 * k / 15, 0, 1.0], 0.0) if k < 16 else look_at_ship_pose(rng)
        f = mesh.render_body(T_SB)
        kp, depth = f.keypoints, f.depth_m
        H, W = depth.shape
        for c, j in zip(*np.nonzero(kp.visible | kp.occluded)):
            u, v = kp.uv[c, j]
            if not (2 <= u <= W - 3 and 2 <= v <= H - 3):
                continue
            x0, y0 = int(round(u)), int(round(v))
            ids = f.part_id[y0 - 1 : y0 + 2, x0 - 1 : x0 + 2]
            solid = (ids < 0) | ~see_through[ids]
            if not solid.any():
                continue
            z = np.where(solid, depth[y0 - 1 : y0 + 2, x0 - 1 : x0 + 2], np.inf)
            tol = 0.005 * kp.depth_m[c, j] + 0.02
            vis = bool(kp.visible[c, j])
            ok = z.max() >= kp.depth_m[c, j] - tol if vis else z.min() < kp.depth_m[c, j] - tol
            agree[vis][0 if ok else 1] += 1
    (v_ok, v_bad), (o_ok, o_bad) = agree[True], agree[False]
    assert v_ok > 2000 and o_ok > 2000
    assert v_bad / (v_ok + v_bad) < 0.005 and o_bad / (o_ok + o_bad) < 0.01


def test_compiled_occlusion_test_equals_the_slab_test():
    """``occluded_mask`` (numba, early exit) agrees with ``segment_penetration`` (numpy) from 300 random points."""
    ship = build_ship()
    kp = ship.keypoints.reshape(-1, 3)
    rng = np.random.default_rng(0)
    hidden_total = 0
    for _ in range(300):
        origin = rng.uniform([-40, -40, -1], [50, 40, 20])
        fast = occluded_mask(origin, kp, ship.occluder_planes, 0.02)
        slow = (segment_penetration(origin, kp, ship.occluder_planes) > 0.02).any(axis=1)
        assert np.array_equal(fast, slow)
        hidden_total += fast.sum()
    assert 0.2 < hidden_total / (300 * len(kp)) < 0.8


def test_randomisation_is_reproducible_by_seed(mesh):
    T_SB = body_pose([-4.0, 0.0, 1.0], 0.0)
    a = mesh.render_body(T_SB, np.random.default_rng(7)).image
    b = mesh.render_body(T_SB, np.random.default_rng(7)).image
    c = mesh.render_body(T_SB, np.random.default_rng(8)).image
    assert np.array_equal(a, b)
    assert np.abs(a.astype(int) - c.astype(int)).mean() > 2.0
    nominal1, nominal2 = mesh.render_body(T_SB).image, mesh.render_body(T_SB).image
    assert np.array_equal(nominal1, nominal2)
    la = randomize.sample(AppearanceConfig(), RandomizeConfig(), np.random.default_rng(3))
    lb = randomize.sample(AppearanceConfig(), RandomizeConfig(), np.random.default_rng(3))
    assert np.array_equal(la.params(), lb.params()) and la.jpeg_quality == lb.jpeg_quality


def test_randomised_looks_stay_in_their_ranges():
    rnd = RandomizeConfig()
    rng = np.random.default_rng(0)
    looks = [randomize.sample(AppearanceConfig(), rnd, rng) for _ in range(300)]
    ev = np.array([lk.exposure_ev for lk in looks])
    el = np.degrees(np.arcsin([lk.sun_dir_S[2] for lk in looks]))
    blur = np.array([lk.blur_sigma_px for lk in looks])
    jpeg = np.array([lk.jpeg_quality for lk in looks])
    assert rnd.exposure_ev[0] <= ev.min() and ev.max() <= rnd.exposure_ev[1] and np.ptp(ev) > 1.0
    assert rnd.sun_elevation_deg[0] - 1e-9 <= el.min() and el.max() <= rnd.sun_elevation_deg[1] + 1e-9
    assert 0.0 <= blur.min() and blur.max() <= rnd.blur_sigma_px[1]
    assert 0.4 < np.mean(jpeg > 0) < 0.6  # jpeg_probability 0.5
    assert jpeg[jpeg > 0].min() >= rnd.jpeg_quality[0] and jpeg.max() <= rnd.jpeg_quality[1]


def test_sensor_noise_has_the_drawn_sigma():
    look = randomize.nominal(AppearanceConfig())
    from dataclasses import replace

    noisy = replace(look, noise_sigma=0.02)
    flat = np.full((200, 200, 3), 128, np.uint8)
    out = randomize.sensor_effects(flat, noisy, np.random.default_rng(0))
    assert abs(out.astype(float).std() - 0.02 * 255) < 0.1
    blurred = randomize.sensor_effects(np.tile(np.arange(200, dtype=np.uint8)[None, :, None] % 2 * 255, (50, 1, 3)),
                                       replace(look, blur_sigma_px=1.0), None)
    assert blurred.std() < 40  # a 1-px checker is smoothed out
    jpg = randomize.sensor_effects(flat, replace(look, jpeg_quality=50), None)
    assert np.abs(jpg.astype(int) - 128).max() <= 2  # a flat image survives JPEG


def test_appearance_shading_follows_the_sun():
    look = randomize.nominal(AppearanceConfig(sun_azimuth_deg=180.0, sun_elevation_deg=0.0, ambient=0.5))
    normals = np.array([[-1.0, 0, 0], [1.0, 0, 0], [0, 0, 1.0]])
    shaded = look.shade(normals, np.ones((3, 3)))
    assert np.allclose(shaded[:, 0], [1.0, 0.5, 0.5], atol=1e-6)  # lit aft face; the rest ambient only


def test_body_pose_helper_matches_pose_from_rpy():
    T = body_pose([1, 2, 3], 0.3, 0.1, -0.2)
    ref = Pose.from_xyz_rpy_deg([1, 2, 3], np.rad2deg([0.1, -0.2, 0.3]))
    assert np.allclose(T.R, ref.R) and np.allclose(T.p, ref.p)

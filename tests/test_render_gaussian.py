"""renderer=gaussian: .ply I/O, the splat of one Gaussian, the fast CPU path vs the reference, the exported ship."""

from dataclasses import replace

import cv2
import numpy as np
import pytest

from vitlctl.config import ConfigError
from vitlctl.frames import Pose
from vitlctl.config.renderer import GaussianRendererConfig, MeshRendererConfig
from vitlctl.render.export import ship_gaussians
from vitlctl.render.gaussian import GaussianRenderer, gsplat_status
from vitlctl.render.gaussian_ref import render_reference
from vitlctl.render.mesh import MeshRenderer
from vitlctl.render.ply import GaussianModel, PlyFormatError, read_ply, write_ply
from vitlctl.scene import randomize
from vitlctl.scene.camera import Camera, body_pose
from vitlctl.config.camera import CameraConfig
from vitlctl.config.scene import AppearanceConfig

SMALL = CameraConfig(width_px=160, height_px=120, fx_px=105.0, fy_px=105.0, cx_px=79.5, cy_px=59.5)
HALF = CameraConfig(width_px=320, height_px=240, fx_px=210.0, fy_px=210.0, cx_px=159.5, cy_px=119.5)
NOMINAL = randomize.nominal(AppearanceConfig())


def random_model(n: int, degree: int, rng) -> GaussianModel:
    q = rng.normal(size=(n, 4))
    sh = rng.normal(0, 0.4, size=(n, (degree + 1) ** 2, 3)).astype(np.float32)
    return GaussianModel(rng.normal(size=(n, 3)).astype(np.float32), rng.uniform(0.01, 0.3, (n, 3)).astype(np.float32),
                         (q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32),
                         rng.uniform(0.01, 0.99, n).astype(np.float32), sh)


# --------------------------------------------------------------------------- .ply I/O


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_ply_write_read_round_trip(tmp_path, degree):
    m = random_model(500, degree, np.random.default_rng(degree))
    back = read_ply(write_ply(tmp_path / "m.ply", m))
    assert back.sh_degree == degree
    assert np.array_equal(back.means, m.means) and np.array_equal(back.sh, m.sh)
    assert np.allclose(back.scales, m.scales, rtol=1e-6)
    assert np.allclose(back.opacities, m.opacities, atol=1e-6)
    assert np.allclose(back.quats, m.quats, atol=1e-7)


def test_ply_layout_is_inria(tmp_path):
    """Property order, f_rest channel-major, opacity as a logit, scales as logs, rot_0 = w."""
    n = 3
    sh = np.zeros((n, 16, 3), np.float32)
    for k in range(16):
        for c in range(3):
            sh[:, k, c] = 100 * c + k
    m = GaussianModel(np.zeros((n, 3), np.float32), np.full((n, 3), 0.5, np.float32),
                      np.tile(np.float32([0.6, 0.8, 0.0, 0.0]), (n, 1)), np.full(n, 0.25, np.float32), sh)
    path = write_ply(tmp_path / "m.ply", m)
    raw = path.read_bytes()
    header, data = raw.split(b"end_header\n")
    names = [ln.split()[-1].decode() for ln in header.splitlines() if ln.startswith(b"property")]
    assert names[:9] == ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    assert names[9:54] == [f"f_rest_{i}" for i in range(45)]
    assert names[54:] == ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    row = np.frombuffer(data, dtype="<f4").reshape(n, 62)[0]
    assert row[9 + 0] == 1 and row[9 + 14] == 15 and row[9 + 15] == 101 and row[9 + 44] == 215  # channel-major
    assert np.isclose(row[54], np.log(0.25 / 0.75)) and np.isclose(row[55], np.log(0.5))
    assert np.allclose(row[58:62], [0.6, 0.8, 0.0, 0.0])


def ply_bytes(props: list[str], data: np.ndarray, fmt: str = "binary_little_endian") -> bytes:
    header = ["ply", f"format {fmt} 1.0", f"element vertex {len(data)}"] + [f"property float {p}" for p in props]
    return ("\n".join(header + ["end_header"]) + "\n").encode() + np.asarray(data, "<f4").tobytes()


FULL = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
        "rot_0", "rot_1", "rot_2", "rot_3"]


def good_rows(n=4):
    d = np.zeros((n, len(FULL)), np.float32)
    d[:, FULL.index("rot_0")] = 1.0
    return d


@pytest.mark.parametrize("case,needle", [
    ("missing", "no such file"),
    ("text", "not a PLY file"),
    ("no_opacity", "missing vertex properties opacity"),
    ("rest10", "10 f_rest_* properties; a 3DGS .ply has 0, 9, 24 or 45"),
    ("nan", "1 of 4 Gaussians have NaN or infinite values (first: vertex 2, scale_1)"),
    ("truncated", "file ends after 2 of 4 vertices"),
    ("zero_quat", "vertex 1 has a zero rotation quaternion"),
    ("no_header_end", "no end_header"),
])
def test_malformed_ply_fails_with_one_line_naming_the_file(tmp_path, case, needle):
    path = tmp_path / f"{case}.ply"
    d = good_rows()
    if case == "text":
        path.write_text("hello\n")
    elif case == "no_opacity":
        keep = [i for i, p in enumerate(FULL) if p != "opacity"]
        path.write_bytes(ply_bytes([FULL[i] for i in keep], d[:, keep]))
    elif case == "rest10":
        props = FULL[:6] + [f"f_rest_{i}" for i in range(10)] + FULL[6:]
        path.write_bytes(ply_bytes(props, np.concatenate([d[:, :6], np.zeros((4, 10)), d[:, 6:]], axis=1)))
    elif case == "nan":
        d[2, FULL.index("scale_1")] = np.nan
        path.write_bytes(ply_bytes(FULL, d))
    elif case == "truncated":
        path.write_bytes(ply_bytes(FULL, d)[: -(4 * len(FULL) + 3)])  # 2 whole vertices and a bit
    elif case == "zero_quat":
        d[1, FULL.index("rot_0")] = 0.0
        path.write_bytes(ply_bytes(FULL, d))
    elif case == "no_header_end":
        path.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 4\n")
    with pytest.raises(PlyFormatError) as info:
        read_ply(path)
    msg = str(info.value)
    assert msg.startswith(str(path)) and needle in msg and "\n" not in msg
    assert isinstance(info.value, ConfigError)


def test_ascii_ply_reads_like_binary(tmp_path):
    d = good_rows(3)
    d[:, 0] = [1, 2, 3]
    header = ["ply", "format ascii 1.0", "element vertex 3"] + [f"property float {p}" for p in FULL] + ["end_header"]
    path = tmp_path / "a.ply"
    path.write_text("\n".join(header) + "\n" + "\n".join(" ".join(map(str, r)) for r in d) + "\n")
    m = read_ply(path)
    assert np.array_equal(m.means[:, 0], [1, 2, 3]) and m.sh_degree == 0
    assert np.allclose(m.opacities, 0.5) and np.allclose(m.scales, 1.0)


def test_renderer_reports_a_missing_ply_in_one_line(tmp_path):
    with pytest.raises(PlyFormatError, match=r"nope\.ply: no such file$"):
        GaussianRenderer(GaussianRendererConfig(ply_path=str(tmp_path / "nope.ply")), camera=Camera.from_config(SMALL))


# --------------------------------------------------------------------------- rasteriser


def fit_log_quadratic(img: np.ndarray, min_value: float = 0.02):
    """Centre, 2D covariance and peak of an image that is peak * exp(-0.5 d^T Sigma^-1 d) (least squares on log)."""
    v, u = np.nonzero(img > min_value)
    A = np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], axis=1).astype(float)
    c = np.linalg.lstsq(A, np.log(img[v, u].astype(float)), rcond=None)[0]
    prec = -2.0 * np.array([[c[3], c[4] / 2], [c[4] / 2, c[5]]])
    centre = np.linalg.solve(prec, c[1:3])
    peak = np.exp(c[0] + 0.5 * centre @ prec @ centre)
    return centre, np.linalg.inv(prec), peak


def test_one_gaussian_splats_to_its_analytic_footprint():
    """Centre = pinhole projection; covariance = J W Sigma W^T J^T + 0.3 I; peak alpha = opacity; 1/255 cut."""
    cam = CameraConfig(width_px=128, height_px=96, fx_px=100.0, fy_px=110.0, cx_px=63.5, cy_px=47.5)
    mean = np.array([0.11, -0.07, 2.0])
    s = np.array([0.06, 0.02, 0.03])
    q = np.array([0.9, 0.2, -0.3, 0.25])
    q /= np.linalg.norm(q)
    m = GaussianModel.from_rgb(mean[None], s[None], q[None], [0.8], [[1.0, 1.0, 1.0]])
    r = GaussianRenderer(GaussianRendererConfig(background="black", backend="cpu"), model=m, camera=Camera.from_config(cam))
    img, T = r.render_linear(Pose.identity(), NOMINAL)  # camera frame = model frame
    alpha = img[..., 0]
    assert np.allclose(img[..., 0], img[..., 2]) and np.allclose(alpha, 1.0 - T, atol=1e-6)
    centre, cov, peak = fit_log_quadratic(alpha)
    fx, fy, cx, cy = 100.0, 110.0, 63.5, 47.5
    x, y, z = mean
    J = np.array([[fx / z, 0, -fx * x / z**2], [0, fy / z, -fy * y / z**2]])
    cov_expected = J @ m.covariances()[0] @ J.T + 0.3 * np.eye(2)
    assert np.abs(centre - [fx * x / z + cx, fy * y / z + cy]).max() < 1e-3
    assert np.abs(cov - cov_expected).max() / np.abs(cov_expected).max() < 1e-3
    assert abs(peak - 0.8) < 1e-4
    # Footprint: exactly the pixels where 0.8 exp(power) >= 1/255.
    vv, uu = np.mgrid[0:96, 0:128]
    d = np.stack([uu - centre[0], vv - centre[1]], -1)
    power = -0.5 * np.einsum("...i,ij,...j->...", d, np.linalg.inv(cov_expected), d)
    inside = 0.8 * np.exp(power) >= 1 / 255
    assert abs(int((alpha > 0).sum()) - int(inside.sum())) <= 2 and inside.sum() > 100


def test_fast_cpu_path_matches_the_reference():
    """numba tile rasteriser vs the plain reference, degree-3 SH, 3000 Gaussians, 4 poses: max |diff| < 1e-4.

    Measured: about 3e-6 (float32 vs float64 arithmetic), on images in [0, 1].
    """
    rng = np.random.default_rng(3)
    m = ship_gaussians(3000, NOMINAL)
    sh = m.sh.copy()
    sh[:, 1:] = rng.normal(0, 0.3, sh[:, 1:].shape)
    m = replace(m, sh=sh, opacities=rng.uniform(0.05, 1.0, len(m)).astype(np.float32))
    r = GaussianRenderer(GaussianRendererConfig(background="black", backend="cpu"), model=m, camera=Camera.from_config(SMALL))
    worst = 0.0
    for T_SB in (body_pose([-3.75, 0, 1.0], 0.0), body_pose([0.0, 0.5, 1.0], 0.1),
                 body_pose([30.0, 12.0, 8.0], -2.7, 0.0, 0.2), body_pose([-20.0, -10.0, 4.0], 0.45)):
        T_SC = r.camera.pose_in_ship(T_SB)
        img, T = r.render_linear(T_SC, NOMINAL)
        R_CM, p_CM = r.camera_in_model(T_SC)
        ref, T_ref = render_reference(m, R_CM, p_CM, r.camera.K, 160, 120, np.zeros(3))
        assert (T < 0.5).mean() > 0.05  # the ship is in view
        worst = max(worst, np.abs(img - ref).max(), np.abs(T - T_ref).max())
    assert worst < 1e-4


def test_placing_the_ply_by_a_similarity_changes_nothing(tmp_path):
    """A model stored at half size with ply_scale 2, shifted and yawed, renders as the original (<= 1 level).

    The pose keeps every Gaussian beyond 0.4 m: the 0.2 near cull is in .ply units, as in 3DGS.
    """
    m = ship_gaussians(4000, NOMINAL)
    yaw = np.deg2rad(30.0)
    Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    shift = np.array([5.0, -2.0, 1.0])
    means = 0.5 * (m.means.astype(float) - shift) @ Rz  # p_S = 2 Rz p_M + shift
    from vitlctl.render.export import rotmat_to_quat
    from vitlctl.render.ply import GaussianModel as GM

    Rq = np.stack([Rz.T @ r for r in _quat_to_rot(m.quats)])
    moved = GM(means.astype(np.float32), (0.5 * m.scales).astype(np.float32), rotmat_to_quat(Rq).astype(np.float32),
               m.opacities, m.sh)
    path = write_ply(tmp_path / "moved.ply", moved)
    cfg = GaussianRendererConfig(ply_path=str(path), ply_scale=2.0, ply_position_in_ship_m=shift.tolist(),
                                 ply_rpy_deg=[0.0, 0.0, 30.0], backend="cpu")
    pose = body_pose([-12.0, 2.0, 3.0], -0.1, 0.0, 0.1)
    a = GaussianRenderer(cfg, camera=Camera.from_config(SMALL)).render_body(pose)
    b = GaussianRenderer(replace(cfg, ply_path="", ply_scale=1.0, ply_position_in_ship_m=[0.0, 0.0, 0.0],
                                 ply_rpy_deg=[0.0, 0.0, 0.0]), model=m, camera=Camera.from_config(SMALL)).render_body(pose)
    assert np.abs(a.image.astype(int) - b.image.astype(int)).max() <= 1


def _quat_to_rot(q):
    from vitlctl.core import so3

    return np.stack([so3.from_quat(x.astype(float)) for x in q])


def test_exported_ship_renders_close_to_the_mesh():
    """Same pose, same nominal look, 320x240: PSNR on the ship's pixels (mask eroded 2 px) >= 20 dB.

    Measured with 100k Gaussians: 21.3, 22.9 and 25.4 dB at x = 0, -3.75, -7.5 m (the near deck is
    blurrier as splats); mean absolute difference 9, 7 and 4 grey levels; ship-mask IoU 0.97, 0.95, 0.95.
    """
    mesh = MeshRenderer(MeshRendererConfig(supersample=2), camera=Camera.from_config(HALF))
    gs = GaussianRenderer(GaussianRendererConfig(backend="cpu"), model=ship_gaussians(100_000, NOMINAL), camera=Camera.from_config(HALF))
    for x, floor_db in ((0.0, 20.0), (-3.75, 21.0), (-7.5, 23.0)):
        a, b = mesh.render_body(body_pose([x, 0, 1.0], 0.0)), gs.render_body(body_pose([x, 0, 1.0], 0.0))
        mask = cv2.erode(a.ship_mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
        d = (a.image.astype(float) - b.image.astype(float)) / 255.0
        psnr = 10 * np.log10(1.0 / np.mean(d[mask] ** 2))
        assert psnr >= floor_db, (x, psnr)
        assert np.array_equal(a.keypoints.visible, b.keypoints.visible)
        iou = (a.ship_mask & b.ship_mask).sum() / (a.ship_mask | b.ship_mask).sum()
        assert iou > 0.9  # the splats (alpha >= 0.5) cover what the mesh covers


def test_gsplat_backend_is_refused_without_cuda():
    ok, why = gsplat_status()
    if ok:
        pytest.skip("CUDA and gsplat present")
    with pytest.raises(ConfigError) as info:
        GaussianRenderer(GaussianRendererConfig(backend="gsplat"), model=ship_gaussians(500, NOMINAL), camera=Camera.from_config(SMALL))
    assert str(info.value).startswith("renderer.backend: gsplat cannot run here") and why in str(info.value)
    r = GaussianRenderer(GaussianRendererConfig(backend="auto"), model=ship_gaussians(500, NOMINAL), camera=Camera.from_config(SMALL))
    assert r.backend.name == "cpu"


def test_gaussian_randomisation_is_reproducible():
    r = GaussianRenderer(GaussianRendererConfig(backend="cpu"), model=ship_gaussians(5000, NOMINAL), camera=Camera.from_config(SMALL))
    T_SB = body_pose([-2.0, 0.0, 1.0], 0.0)
    a, b = r.render_body(T_SB, np.random.default_rng(5)), r.render_body(T_SB, np.random.default_rng(5))
    c = r.render_body(T_SB, np.random.default_rng(6))
    assert np.array_equal(a.image, b.image) and not np.array_equal(a.image, c.image)


def test_depth_order_is_the_stable_argsort_ties_included():
    from vitlctl.render.gaussian_cpu import depth_order

    rng = np.random.default_rng(7)
    depth = (rng.random(50_000) * 40 + 0.2).astype(np.float32)
    depth[rng.integers(0, 50_000, 5_000)] = np.float32(3.25)  # ties: the index decides, as in a stable sort
    depth[:10] = np.float32(0.2000001)
    idx = np.flatnonzero(rng.random(50_000) < 0.7)
    want = idx[np.argsort(depth[idx], kind="stable")]
    got = depth_order(depth, idx)
    assert got.dtype == np.int64 and np.array_equal(got, want)
    assert np.array_equal(depth_order(depth, idx[:0]), idx[:0])

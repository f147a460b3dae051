"""Keypoints -> pose: EPnP per component, its covariance, and the fusion across components (no network)."""

import numpy as np
import pytest

from vitlctl.core import so3
from vitlctl.frames import Pose
from vitlctl.perception.fusion import ComponentFix, fuse
from vitlctl.perception.pnp import camera_matrix, pose_covariance, pose_jacobian, project, solve_component
from vitlctl.scene.camera import Camera
from vitlctl.scene.ship import COMPONENTS, build_ship

K = camera_matrix(420.0, 420.0, 319.5, 239.5)
KP = build_ship().keypoints  # (6, 32, 3) in S
CAM = Camera.default()
REF = np.array([8.0, 0.0, 2.5])
SUPER = COMPONENTS.index("superstructure")


def outback_pose(x=-3.0, z=1.0, yaw_deg=2.0) -> Pose:
    """Camera pose T_SC of the vehicle on the outback leg."""
    return Pose.from_xyz_rpy_deg([x, 0.1, z], [1.0, -2.0, yaw_deg]).compose(CAM.T_BC)


def rot_err(Ra, Rb) -> float:
    return float(so3.angle(np.ascontiguousarray(Ra.T @ Rb)))


@pytest.mark.parametrize("x", [0.0, -3.0, -7.5])
def test_epnp_recovers_the_pose_from_exact_keypoints(x):
    T = outback_pose(x)
    for k in (SUPER, COMPONENTS.index("bridge"), COMPONENTS.index("funnel")):
        uv, p_C = project(T, KP[k], K)
        assert np.all(p_C[:, 2] > 0)
        r = solve_component(KP[k], uv, np.full(32, 1.0), K)
        assert r is not None and r.n_points == 32
        assert np.linalg.norm(r.T_SC.p - T.p) < 1e-6
        assert rot_err(r.T_SC.R, T.R) < 1e-6
        assert r.rms_px < 1e-6


def test_pnp_degrades_gracefully_with_pixel_noise():
    """Median error of the superstructure's own PnP (32 points, ~14 m range) grows about linearly with noise.

    Bound: below 0.5 % of range and 0.3 deg per pixel of noise (1 sigma per axis).
    """
    T = outback_pose(-5.0)
    rng_m = np.linalg.norm(T.p - REF)
    uv0, _ = project(T, KP[SUPER], K)
    rng = np.random.default_rng(0)
    med = {}
    for sigma in (0.5, 1.0, 2.0, 4.0):
        pos, rot = [], []
        for _ in range(60):
            r = solve_component(KP[SUPER], uv0 + rng.normal(0, sigma, uv0.shape), np.full(32, sigma), K)
            assert r is not None
            pos.append(100 * np.linalg.norm(r.T_SC.p - T.p) / rng_m)
            rot.append(np.degrees(rot_err(r.T_SC.R, T.R)))
        med[sigma] = (np.median(pos), np.median(rot))
        assert med[sigma][0] < 0.5 * sigma and med[sigma][1] < 0.3 * sigma, (sigma, med[sigma])
    assert med[0.5][0] < med[1.0][0] < med[2.0][0] < med[4.0][0]
    assert 4.0 < med[4.0][0] / med[0.5][0] < 16.0  # about linear (8x)


def test_pnp_rejects_too_few_or_bad_points():
    T = outback_pose()
    uv, _ = project(T, KP[SUPER], K)
    assert solve_component(KP[SUPER][:5], uv[:5], np.ones(5), K) is None
    bad = uv.copy()
    bad[3, 0] = np.nan
    assert solve_component(KP[SUPER], bad, np.ones(32), K) is None
    scrambled = uv[np.random.default_rng(1).permutation(32)]
    assert solve_component(KP[SUPER], scrambled, np.ones(32), K, max_rms_px=8.0) is None


def test_pose_jacobian_matches_finite_differences():
    T = outback_pose()
    J = pose_jacobian(T, KP[SUPER], K)
    base, _ = project(T, KP[SUPER], K)
    h = 1e-6
    for i in range(6):
        d = np.zeros(6)
        d[i] = h
        Tp = Pose(T.R @ so3.exp(d[3:]), T.p + d[:3])
        num = (project(Tp, KP[SUPER], K)[0] - base).reshape(-1) / h
        assert np.allclose(num, J[:, i], rtol=1e-4, atol=1e-3)


def test_pnp_covariance_is_consistent_nees():
    """With Gaussian pixel noise of the stated sigma, the mean NEES of the 6x6 covariance is ~6."""
    T = outback_pose(-4.0)
    uv0, _ = project(T, KP[SUPER], K)
    rng = np.random.default_rng(2)
    nees = []
    for _ in range(300):
        r = solve_component(KP[SUPER], uv0 + rng.normal(0, 1.5, uv0.shape), np.full(32, 1.5), K)
        # true = est (+) error:  p_true = p + dp, R_true = R exp(dtheta)
        e = np.concatenate([T.p - r.T_SC.p, so3.log(np.ascontiguousarray(r.T_SC.R.T @ T.R))])
        nees.append(e @ np.linalg.solve(r.cov, e))
    assert 5.0 < np.mean(nees) < 7.5, np.mean(nees)


def test_covariance_inflates_with_residuals_beyond_the_stated_sigma():
    T = outback_pose()
    uv0, _ = project(T, KP[SUPER], K)
    noisy = uv0 + np.random.default_rng(3).normal(0, 3.0, uv0.shape)
    c_small, chi_small = pose_covariance(T, KP[SUPER], noisy, np.full(32, 0.5), K)
    c_true, chi_true = pose_covariance(T, KP[SUPER], noisy, np.full(32, 3.0), K)
    assert chi_small > 20 and chi_true < 2
    assert np.trace(c_small) == pytest.approx(np.trace(c_true), rel=0.5)  # inflated to about the honest size


def _noisy_component_fixes(T, rng, sigma=2.0):
    fixes = []
    for k in (SUPER, COMPONENTS.index("bridge"), COMPONENTS.index("funnel"), COMPONENTS.index("flight_deck")):
        uv, p_C = project(T, KP[k], K)
        ok = p_C[:, 2] > 0.5
        ok &= (uv[:, 0] > 0) & (uv[:, 0] < 639) & (uv[:, 1] > 0) & (uv[:, 1] < 479)
        r = solve_component(KP[k][ok], uv[ok] + rng.normal(0, sigma, (ok.sum(), 2)), np.full(ok.sum(), sigma), K)
        if r is not None:
            fixes.append(ComponentFix(r.T_SC.R, r.T_SC.p, r.cov, 0.9, k))
    return fixes


def test_fusion_returns_a_rotation_and_beats_the_single_components():
    rng = np.random.default_rng(4)
    T = outback_pose(-6.0)
    fused_pos, fused_rot = [], []
    single_pos = {}
    single_rot = {}
    for _ in range(40):
        fixes = _noisy_component_fixes(T, rng)
        assert len(fixes) >= 3
        f = fuse(fixes)
        assert np.allclose(f.R.T @ f.R, np.eye(3), atol=1e-12) and np.linalg.det(f.R) == pytest.approx(1.0, abs=1e-12)
        assert np.all(np.linalg.eigvalsh(f.cov) > 0)
        fused_pos.append(np.linalg.norm(f.p - T.p))
        fused_rot.append(rot_err(f.R, T.R))
        for c in fixes:
            single_pos.setdefault(c.component, []).append(np.linalg.norm(c.p - T.p))
            single_rot.setdefault(c.component, []).append(rot_err(c.R, T.R))
    for k in single_pos:
        assert np.mean(fused_pos) < np.mean(single_pos[k]), COMPONENTS[k]
        assert np.mean(fused_rot) < np.mean(single_rot[k]), COMPONENTS[k]


def test_fusion_projects_a_mean_that_is_not_a_rotation():
    """Two rotations 170 deg apart: their plain mean is far from SO(3); the fused R is still a rotation."""
    R1 = so3.exp(np.array([0.0, 0.0, 1.48]))
    R2 = so3.exp(np.array([0.0, 0.0, -1.48]))
    cov = np.eye(6) * 1e-4
    f = fuse([ComponentFix(R1, np.zeros(3), cov, 1.0), ComponentFix(R2, np.zeros(3), cov, 1.0)], gate=False)
    assert abs(np.linalg.det(0.5 * (R1 + R2)) - 1) > 0.5
    assert np.allclose(f.R.T @ f.R, np.eye(3), atol=1e-12) and np.linalg.det(f.R) == pytest.approx(1.0)
    assert rot_err(f.R, np.eye(3)) < 1e-9  # the chordal mean of +-85 deg about z is the identity
    assert f.cov[5, 5] > 1.0  # the spread (85 deg each way) shows in the covariance


def test_fusion_drops_an_outlier_component():
    rng = np.random.default_rng(5)
    T = outback_pose(-2.0)
    fixes = _noisy_component_fixes(T, rng, sigma=1.0)
    bad = fixes[1]
    fixes[1] = ComponentFix(bad.R @ so3.exp(np.array([0.0, 0.2, 0.0])), bad.p + np.array([1.5, 0.0, 0.0]), bad.cov, 0.9,
                            bad.component)
    f = fuse(fixes)
    assert 1 not in f.used and len(f.used) == len(fixes) - 1
    assert np.linalg.norm(f.p - T.p) < 0.1


def test_the_evaluation_measures_errors_in_the_covariance_convention():
    """``eval.fix_error`` is true (-) estimate for position and rotation alike, as the PnP covariance is: the
    NEES of PnP fixes under pixel noise is ~6.  The evaluation's earlier error (estimate - true for position,
    true (-) estimate for rotation) flips the strong position-rotation correlation and reads far from 6."""
    from vitlctl.perception.eval import fix_error, nees

    T = outback_pose(-4.0)
    uv0, _ = project(T, KP[SUPER], K)
    rng = np.random.default_rng(7)
    right, mixed = [], []
    for _ in range(300):
        r = solve_component(KP[SUPER], uv0 + rng.normal(0, 1.5, uv0.shape), np.full(32, 1.5), K)
        e = fix_error(T, r.T_SC.R, r.T_SC.p)
        right.append(nees(e, r.cov))
        mixed.append(nees(np.concatenate([-e[:3], e[3:]]), r.cov))
    assert 5.0 < np.mean(right) < 7.5, np.mean(right)
    assert np.median(mixed) > 5 * np.median(right), (np.median(mixed), np.median(right))

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from vitlctl.core import so3

vec = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).map(np.array)
angle = st.floats(0.0, np.pi - 1e-9)


def rot_from(axis, theta):
    n = np.linalg.norm(axis)
    axis = np.array([1.0, 0.0, 0.0]) if n < 1e-6 else axis / n
    return so3.exp(axis * theta)


@settings(max_examples=300, deadline=None)
@given(vec, angle)
def test_log_exp_round_trip(axis, theta):
    n = np.linalg.norm(axis)
    w = (np.array([1.0, 0.0, 0.0]) if n < 1e-6 else axis / n) * theta
    assert np.allclose(so3.log(so3.exp(w)), w, atol=1e-9)


@settings(max_examples=300, deadline=None)
@given(vec, angle)
def test_exp_of_log_is_identity_map(axis, theta):
    r = rot_from(axis, theta)
    assert np.allclose(so3.exp(so3.log(r)), r, atol=1e-10)


def test_log_right_at_pi_and_tiny_angles():
    for axis in (np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([1.0, 2.0, -3.0]) / np.sqrt(14)):
        for theta in (np.pi, np.pi - 1e-7, 1e-12, 0.0):
            r = so3.exp(axis * theta)
            w = so3.log(r)
            assert np.allclose(so3.exp(w), r, atol=1e-12)
            assert abs(np.linalg.norm(w) - theta) < 1e-7


@settings(max_examples=200, deadline=None)
@given(vec, angle, vec, angle, vec, angle)
def test_group_axioms(a1, t1, a2, t2, a3, t3):
    ra, rb, rc = rot_from(a1, t1), rot_from(a2, t2), rot_from(a3, t3)
    ab = ra @ rb
    # closure: orthonormal with det +1
    assert np.allclose(ab.T @ ab, np.eye(3), atol=1e-12)
    assert abs(np.linalg.det(ab) - 1.0) < 1e-12
    # associativity, identity, inverse
    assert np.allclose((ra @ rb) @ rc, ra @ (rb @ rc), atol=1e-12)
    assert np.allclose(so3.exp(np.zeros(3)) @ ra, ra)
    assert np.allclose(ra @ so3.exp(-so3.log(ra)), np.eye(3), atol=1e-10)
    # adjoint: R exp(w) R^T = exp(R w)
    w = so3.log(rb)
    assert np.allclose(ra @ so3.exp(w) @ ra.T, so3.exp(ra @ w), atol=1e-10)


@settings(max_examples=200, deadline=None)
@given(vec, st.floats(0.0, 3.0), vec)
def test_right_jacobian_first_order(axis, theta, d):
    n = np.linalg.norm(axis)
    w = (np.array([0.0, 0.0, 1.0]) if n < 1e-6 else axis / n) * theta
    dw = 1e-6 * d
    lhs = so3.exp(w + dw)
    rhs = so3.exp(w) @ so3.exp(so3.right_jacobian(w) @ dw)
    assert np.abs(lhs - rhs).max() < 1e-11
    lhs_l = so3.exp(so3.left_jacobian(w) @ dw) @ so3.exp(w)
    assert np.abs(lhs - lhs_l).max() < 1e-11
    assert np.allclose(so3.right_jacobian_inv(w) @ so3.right_jacobian(w), np.eye(3), atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(vec, angle)
def test_quaternion_round_trip_scalar_first(axis, theta):
    r = rot_from(axis, theta)
    q = so3.to_quat(r)
    assert q[0] >= 0.0 and abs(np.linalg.norm(q) - 1.0) < 1e-12
    assert np.allclose(so3.from_quat(q), r, atol=1e-12)


def test_quaternion_known_answer():
    # 90 deg about z: (w, x, y, z) = (cos 45, 0, 0, sin 45)
    q = so3.to_quat(so3.exp(np.array([0.0, 0.0, np.pi / 2])))
    assert np.allclose(q, [np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)])


@settings(max_examples=100, deadline=None)
@given(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1))
def test_rpy_round_trip(roll, pitch, yaw):
    r = so3.from_rpy(roll, pitch, yaw)
    assert np.allclose(so3.to_rpy(r), [roll, pitch, yaw], atol=1e-9)
    assert np.allclose(so3.rpy_batch(r[None])[0], [roll, pitch, yaw], atol=1e-9)


def test_project_returns_a_rotation_even_for_reflections():
    rng = np.random.default_rng(1)
    for _ in range(50):
        m = rng.normal(size=(3, 3))
        r = so3.project(m)
        assert np.allclose(r.T @ r, np.eye(3), atol=1e-12)
        assert abs(np.linalg.det(r) - 1.0) < 1e-12
    r0 = so3.exp(np.array([0.3, -0.2, 0.1]))
    assert np.allclose(so3.project(r0 + 1e-9), r0, atol=1e-8)


def test_angle_batch_matches_scalar_and_known_answer():
    rng = np.random.default_rng(2)
    ra = np.stack([so3.exp(rng.normal(size=3)) for _ in range(20)])
    rb = np.stack([so3.exp(rng.normal(size=3)) for _ in range(20)])
    batch = so3.angle_batch(ra, rb)
    scalar = [so3.angle(a.T @ b) for a, b in zip(ra, rb)]
    assert np.allclose(batch, scalar, atol=1e-9)
    assert np.isclose(so3.angle_batch(np.eye(3)[None], so3.exp(np.array([0, 0, 0.5]))[None])[0], 0.5)

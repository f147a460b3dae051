import numpy as np
import pytest

from vitlctl.config import build, compose, validate
from vitlctl.core import control, dynamics, so3
from vitlctl.frames import G


@pytest.fixture(scope="module")
def setup():
    cfg = validate(compose([]))
    quad = build(cfg.vehicle)
    c = cfg.controller
    gains = control.pack_gains(c.kx, c.kv, c.kr, c.kw, 0.0, 1.0, 0.0, 1.0)
    return quad, gains


def fly(quad, gains, s, xd, t_end, dt=0.005):
    """Closed loop on the true state toward a fixed point; returns the state history."""
    sc, j, pos, spin = quad.packed
    integ = np.zeros(6)
    z = np.zeros(3)
    hist = []
    for _ in range(int(t_end / dt)):
        r = s[6:15].reshape(3, 3).copy()
        out, _rc = control.control_step(
            s[0:3].copy(), s[3:6].copy(), r, s[15:18].copy(), xd, z, z, z, z, np.array([1.0, 0, 0]),
            gains, quad.mass, quad.inertia, G, integ, dt, quad.alloc_inv, quad.t_min, quad.t_max, quad.kf,
        )
        s, _ = dynamics.step(s, out[4:8], dt, sc, j, quad.inertia_inv, pos, spin, np.zeros(3), -100.0)
        hist.append(s)
    return np.array(hist)


def test_recovers_from_150_deg_roll(setup):
    quad, gains = setup
    xd = np.array([0.0, 0.0, 10.0])
    s = dynamics.make_state(x=xd, rot=so3.from_rpy(np.deg2rad(150), 0.0, 0.0), rotors=np.full(4, quad.hover_rotor_speed))
    h = fly(quad, gains, s, xd, 10.0)
    tilt = [np.rad2deg(np.arccos(np.clip(r[8], -1, 1))) for r in h[:, 6:15]]
    assert tilt[0] > 140
    assert max(tilt[int(3.0 / 0.005):]) < 5.0  # upright within 3 s
    assert max(tilt[int(6.0 / 0.005):]) < 1.0
    assert np.linalg.norm(h[-1, 0:3] - xd) < 0.02
    assert h[:, 2].min() > 5.0  # it does not fall out of the sky while turning over


@pytest.mark.parametrize("offset", [[1.0, 0.0, 0.0], [0.0, -1.5, 0.5], [0.8, 0.8, -0.8]])
def test_recovers_from_position_offsets(setup, offset):
    quad, gains = setup
    xd = np.array([0.0, 0.0, 3.0])
    s = dynamics.make_state(x=xd + offset, rotors=np.full(4, quad.hover_rotor_speed))
    h = fly(quad, gains, s, xd, 8.0)
    err = np.linalg.norm(h[:, 0:3] - xd, axis=1)
    assert err[-1] < 5e-3
    assert err.max() < np.linalg.norm(offset) * 1.2  # no large overshoot


def test_mix_keeps_the_moment_and_bounds():
    a = dynamics.allocation_matrix(
        np.array([[0.23, 0, 0], [0, 0.23, 0], [-0.23, 0, 0], [0, -0.23, 0]]), np.array([1, -1, 1, -1.0]), 0.0135
    )
    ainv = np.linalg.inv(a)
    t_max = 12.5
    # feasible request: reproduced exactly
    t, f, scale = control.mix(20.0, np.array([0.3, -0.2, 0.01]), ainv, 0.0, t_max)
    assert np.allclose(a @ t, [20.0, 0.3, -0.2, 0.01]) and scale == 1.0
    # zero thrust request with a moment: collective raised so the moment survives
    t, f, scale = control.mix(0.0, np.array([0.5, 0.0, 0.0]), ainv, 0.0, t_max)
    assert np.all(t >= 0) and np.allclose((a @ t)[1:], [0.5, 0, 0]) and f > 0
    # impossible moment: scaled down keeping direction, within limits
    t, f, scale = control.mix(25.0, np.array([5.0, 5.0, 0.0]), ainv, 0.0, t_max)
    m = (a @ t)[1:]
    assert 0 < scale < 1 and np.all(t >= -1e-12) and np.all(t <= t_max + 1e-12)
    assert np.allclose(m / np.linalg.norm(m), np.array([1, 1, 0]) / np.sqrt(2), atol=1e-9)


def test_attitude_error_matches_lee_definition(setup):
    quad, gains = setup
    r = so3.from_rpy(0.2, -0.1, 0.3)
    out = control.geometric_control(
        np.zeros(3), np.zeros(3), r, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3),
        np.array([1.0, 0, 0]), np.zeros(3), np.zeros(3), gains, quad.mass, quad.inertia, G, np.zeros(3), np.zeros(3),
        0.005,
    )
    rc, e_r = out[2], out[9]
    m = rc.T @ r - r.T @ rc
    assert np.allclose(e_r, 0.5 * np.array([m[2, 1], m[0, 2], m[1, 0]]))
    assert np.isclose(out[0], (quad.mass * G) * r[2, 2])  # f = A . R e3 with A = m g e3

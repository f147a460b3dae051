import numpy as np
import pytest

from vitlctl.config import build, compose, validate
from vitlctl.core import dynamics, so3
from vitlctl.frames import G


@pytest.fixture(scope="module")
def quad():
    return build(validate(compose([])).vehicle)


def free_body_params(inertia):
    scalars, j, pos, spin = dynamics.pack_params(
        1.0, inertia, np.zeros((4, 3)), np.ones(4), 1e-5, 1e-7, 0.03, 0.0, 1000.0, 0.0, 0.0, 0.0
    )
    return scalars, j, np.linalg.inv(j), pos, spin


def simulate_free(omega0, dt, t_end, inertia):
    sc, j, jinv, pos, spin = free_body_params(inertia)
    s = dynamics.make_state(omega=omega0)
    for _ in range(int(round(t_end / dt))):
        s = dynamics.step_free(s, np.zeros(4), dt, sc, j, jinv, pos, spin, np.zeros(3))
    return s


def test_torque_free_body_conserves_energy_and_angular_momentum():
    inertia = np.diag([0.02, 0.03, 0.05])
    om0 = np.array([1.0, 0.2, 2.0])
    s = simulate_free(om0, 0.005, 20.0, inertia)
    r = s[6:15].reshape(3, 3)
    om = s[15:18]
    e0 = 0.5 * om0 @ inertia @ om0
    e1 = 0.5 * om @ inertia @ om
    h0 = inertia @ om0  # R(0) = I
    h1 = r @ inertia @ om
    assert abs(e1 - e0) / e0 < 1e-8
    assert np.linalg.norm(h1 - h0) / np.linalg.norm(h0) < 1e-7
    assert np.allclose(r.T @ r, np.eye(3), atol=1e-12)


def test_integrator_is_fourth_order():
    inertia = np.diag([0.02, 0.03, 0.05])
    om0 = np.array([3.0, 0.5, 4.0])
    ref = simulate_free(om0, 0.0005, 2.0, inertia)
    errs = []
    for dt in (0.02, 0.01):
        s = simulate_free(om0, dt, 2.0, inertia)
        errs.append(so3.angle(ref[6:15].reshape(3, 3).T @ s[6:15].reshape(3, 3)))
    ratio = errs[0] / errs[1]
    assert 12.0 < ratio < 20.0, ratio  # 2^4 = 16


def test_hover_equilibrium_holds(quad):
    w = quad.hover_rotor_speed
    s = dynamics.make_state(x=[0, 0, 2.0], rotors=np.full(4, w))
    sc, j, pos, spin = quad.packed
    for _ in range(400):  # 2 s
        s, ground = dynamics.step(s, np.full(4, w), 0.005, sc, j, quad.inertia_inv, pos, spin, np.zeros(3), 0.0)
    assert not ground
    assert np.abs(s[0:3] - [0, 0, 2.0]).max() < 1e-9
    assert np.abs(s[3:6]).max() < 1e-9
    assert np.abs(s[15:18]).max() < 1e-12


def test_ground_holds_a_resting_vehicle_and_releases_it_on_take_off(quad):
    sc, j, pos, spin = quad.packed
    rest = quad.gear_height
    s = dynamics.make_state(x=[0, 0, rest], rot=so3.from_rpy(0.0, 0.0, 0.7))
    for _ in range(200):
        s, ground = dynamics.step(s, np.zeros(4), 0.005, sc, j, quad.inertia_inv, pos, spin, np.zeros(3), 0.0)
    assert ground and abs(s[2] - rest) < 1e-12 and np.abs(s[3:6]).max() == 0.0
    fs = dynamics.specific_force(s, ground, sc, pos, spin, np.zeros(3))
    assert np.allclose(fs, [0, 0, G])
    assert np.isclose(so3.to_rpy(s[6:15].reshape(3, 3))[2], 0.7)
    # 20 % more thrust than weight: it leaves the ground and accelerates at ~0.2 g.
    w = quad.hover_rotor_speed * np.sqrt(1.2)
    for _ in range(200):  # 1 s
        s, ground = dynamics.step(s, np.full(4, w), 0.005, sc, j, quad.inertia_inv, pos, spin, np.zeros(3), 0.0)
    assert not ground
    lift = s[2] - rest
    assert 0.5 * 0.2 * G * 0.8**2 < lift < 0.5 * 0.2 * G * 1.0**2


def test_rotor_lag_and_limits(quad):
    sc, j, pos, spin = quad.packed
    s = dynamics.make_state(x=[0, 0, 5.0])
    target = np.full(4, 2 * quad.w_max)  # beyond the limit
    tau = quad.cfg.motor_tau_s
    s1, _ = dynamics.step(s, target, tau, sc, j, quad.inertia_inv, pos, spin, np.zeros(3), 0.0)
    # one time constant toward the clipped command: 1 - e^-1 of the way (RK4, one step)
    assert np.allclose(s1[18:22], quad.w_max * (1 - np.exp(-1.0)), rtol=2e-2)
    for _ in range(50):
        s1, _ = dynamics.step(s1, target, 0.01, sc, j, quad.inertia_inv, pos, spin, np.zeros(3), 0.0)
    assert np.all(s1[18:22] <= quad.w_max + 1e-9)


def test_allocation_matches_rotor_wrench(quad):
    rng = np.random.default_rng(0)
    w = rng.uniform(300, 800, size=4)
    f, m = dynamics.rotor_wrench(w, quad.kf, quad.km, quad.rotor_pos, quad.rotor_spin)
    fm = quad.alloc @ (quad.kf * w**2)
    assert np.allclose([f, *m], fm)


def test_a_vehicle_resting_on_its_gear_does_not_turn_under_a_moment(quad):
    """Spin-up on the deck: 95 % of hover thrust and +0.2 N m of roll.  The gear holds the pose, so the
    attitude stays as it was and the gyro (the state's omega) reads 0 - the two agree.  (Before the gear
    held the attitude, the free step turned the vehicle 1.43 deg in this second while omega read 0.)"""
    sc, j, pos, spin = quad.packed
    rest = quad.gear_height
    r0 = so3.from_rpy(0.01, -0.02, 0.7)
    s = dynamics.make_state(x=[0.3, -0.2, rest], rot=r0, rotors=np.full(4, quad.hover_rotor_speed))
    thrusts = np.linalg.solve(quad.alloc, [0.95 * quad.cfg.mass_kg * G, 0.2, 0.0, 0.0])
    w = quad.rotor_speeds_for(thrusts)
    for _ in range(200):  # 1 s
        s, ground = dynamics.step(s, w, 0.005, sc, j, quad.inertia_inv, pos, spin, np.zeros(3), 0.0)
        assert ground and np.abs(s[15:18]).max() == 0.0
    assert so3.angle(r0.T @ s[6:15].reshape(3, 3)) < 1e-12
    assert np.abs(s[0:2] - [0.3, -0.2]).max() < 1e-12 and abs(s[2] - rest) < 1e-12


def _integrate_gyro(t, gyro, i0, i1):
    """R(t_i0)^T R(t_i1) from the gyro samples, trapezoid per step (as the filter integrates them)."""
    r = np.eye(3)
    for i in range(i0, i1):
        r = r @ so3.exp(0.5 * (gyro[i] + gyro[i + 1]) * (t[i + 1] - t[i]))
    return r


@pytest.mark.parametrize("seed", [1])
def test_the_gyro_sees_every_turn_of_the_plant_through_take_off_and_touchdown(seed, tmp_path):
    """A flight with a noise-free IMU: the gyro integrated over spin-up and take-off, and over the approach,
    touchdown and the rest on the deck, gives the plant's own rotation within 0.01 deg.  (Seed 1 turned
    about 2 deg unseen on the deck before the gear held the attitude, and was lost after take-off.)"""
    from vitlctl.pipeline import run_flight

    cfg = compose(["+mission=hover", "mission.hover_s=2", "perception=oracle", "run.record=false", f"seed={seed}",
                   "hardware.imu.gyro_noise_density=0", "hardware.imu.gyro_bias_walk=0",
                   "hardware.imu.gyro_bias_init_std=0",
                   # 20 deg off the mission's heading: the climb turns it (0.07 deg in the window below; with the
                   # filter's resting update the estimate no longer drifts on the deck, and a vehicle that starts
                   # on its heading climbs turning only 0.016 deg, too little to check against)
                   "hardware.plant.initial_rpy_deg=[0,0,20]"])
    rows = {"truth": [], "imu": []}
    res = run_flight(cfg, tmp_path, extra_taps=(lambda topic, msg, t: rows[topic].append(msg) if topic in rows else None,))
    assert res.metrics["stop_reason"] == "mission_complete"
    truth = {m.t: m for m in rows["truth"]}
    imu = [m for m in rows["imu"] if m.t in truth]
    t = np.array([m.t for m in imu])
    gyro = np.array([m.gyro for m in imu])
    R = np.array([truth[m.t].R for m in imu])
    grounded = np.array([truth[m.t].on_ground for m in imu])
    lift = int(np.argmax(~grounded))
    touch = len(grounded) - int(np.argmax(~grounded[::-1]))  # first sample of the final rest
    assert 100 < lift < touch < len(t) - 50
    windows = [(0, lift + 200), (touch - 200, len(t) - 1)]  # spin-up + 1 s of climb; 1 s of descent + touchdown + rest
    for i0, i1 in windows:
        plant = R[i0].T @ R[i1]
        turned = np.degrees(so3.angle(plant))
        unseen = np.degrees(so3.angle(_integrate_gyro(t, gyro, i0, i1).T @ plant))
        assert turned > 0.05 and unseen < 0.01, (t[i0], t[i1], turned, unseen)

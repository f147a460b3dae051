"""The delayed Kalman filter: equivalences, consistency and rejections, with numbers.

Test data come from a small simulator here: a smooth trajectory in S with
exact IMU readings at 200 Hz plus the noise and bias walks the filter assumes
(VN-100 class figures), and camera pose fixes with the stated covariance.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

from vitlctl.core import dkf, so3
from vitlctl.core.sensors import ImuNoise
from vitlctl.estimation import REJECTION_CLASSES, DelayedKalmanFilter
from vitlctl.summaries import FilterSummary
from vitlctl.estimation.bench import numpy_delayed_update
from vitlctl.frames import E3, G, Pose, camera_rotation_forward
from vitlctl.messages import ImuSample, PoseMeasurement

RATE_HZ = 200.0
H = 1.0 / RATE_HZ
NOISE = ImuNoise(gyro_noise_density=6.1e-5, accel_noise_density=1.37e-3, gyro_bias_walk=1e-5, accel_bias_walk=1e-4)
T_BC = Pose(camera_rotation_forward(20.0), np.array([0.12, 0.02, -0.05]))
FIX_COV = np.diag([0.03**2] * 3 + [np.deg2rad(1.5) ** 2] * 3)
P0_DIAG = np.array([np.deg2rad(2.0) ** 2] * 3 + [0.1**2] * 3 + [0.1**2] * 3 + [0.02**2] * 3 + [1e-3**2] * 3)


# ---------------------------------------------------------------- simulator


def truth(t, moving=True):
    """R_SB, x, v, a (in S), omega_B and the specific force in B at times t (vectorised)."""
    t = np.atleast_1d(np.asarray(t, dtype=float))[:, None]
    if not moving:
        n = t.shape[0]
        R = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        zero = np.zeros((n, 3))
        x = zero + np.array([0.0, 0.0, 1.0])
        return R, x, zero, zero, zero, zero + G * E3
    amp, om, ph = np.array([1.0, 0.6, 0.3]), np.array([0.7, 0.5, 0.9]), np.array([0.0, 0.5, 1.0])
    x = amp * np.sin(om * t + ph) + np.array([0.0, 0.0, 1.5])
    v = amp * om * np.cos(om * t + ph)
    a = -amp * om**2 * np.sin(om * t + ph)
    e_amp, e_om, e_ph = np.array([0.15, 0.1, 0.4]), np.array([1.3, 0.9, 0.5]), np.array([0.0, 0.4, 0.2])
    eul = e_amp * np.sin(e_om * t + e_ph)
    eul_d = e_amp * e_om * np.cos(e_om * t + e_ph)
    r, p, y = eul.T
    rd, pd, yd = eul_d.T
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    R = np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            np.stack([-sp, cp * sr, cp * cr], -1),
        ],
        1,
    )
    omega = np.stack([rd - yd * sp, pd * cr + yd * sr * cp, -pd * sr + yd * cr * cp], -1)  # Z-Y-X body rates
    f_b = np.einsum("nji,nj->ni", R, a + G * E3)
    return R, x, v, a, omega, f_b


class Run:
    """One simulated flight: IMU samples at k*H and the true state at those times."""

    def __init__(self, rng, t_end, moving=True, gyro_bias=False, noise=NOISE, bias_accel0=None):
        n = int(round(t_end * RATE_HZ)) + 1
        self.moving = moving
        self.t = np.arange(n) * H
        R, x, v, _, omega, f_b = truth(self.t, moving)
        sg, sa, sbg, sba = noise.per_sample(RATE_HZ)
        ba0 = np.zeros(3) if bias_accel0 is None else bias_accel0
        self.ba = ba0 + np.vstack([np.zeros(3), np.cumsum(sba * rng.standard_normal((n - 1, 3)), axis=0)])
        self.bg = np.zeros((n, 3))
        if gyro_bias:
            self.bg[1:] = np.cumsum(sbg * rng.standard_normal((n - 1, 3)), axis=0)
        self.gyro = omega + self.bg + sg * rng.standard_normal((n, 3))
        self.accel = f_b + self.ba + sa * rng.standard_normal((n, 3))
        self.R, self.x, self.v = R, x, v

    def state(self, k):
        return dkf.make_state(self.R[k], self.x[k], self.v[k], self.ba[k], self.bg[k])

    def imu(self, k):
        return ImuSample(self.t[k], self.gyro[k], self.accel[k])


def make_fix(rng, t, moving=True, cov=FIX_COV, instance=0):
    """A camera pose fix at capture time t with noise drawn from cov (R_SC_true = R exp(dtheta))."""
    R, x, *_ = truth(t, moving)
    p_sc = x[0] + R[0] @ T_BC.p
    r_sc = R[0] @ T_BC.R
    n = np.linalg.cholesky(cov) @ rng.standard_normal(6)
    return PoseMeasurement(float(t), p_sc + n[:3], r_sc @ so3.exp(-n[3:]), cov, "test", instance)


def make_filter(run=None, *, mode="delayed", tau_max_s=1.0, gyro_bias=False, state0=None, P0=None, gate=0.9999):
    n = 15 if gyro_bias else 12
    return DelayedKalmanFilter(
        imu_noise=NOISE, T_BC=T_BC, default_fix_cov=FIX_COV,
        state0=run.state(0) if state0 is None else state0, P0=P0_DIAG[:n] if P0 is None else P0,
        estimate_gyro_bias=gyro_bias, mode=mode, tau_max_s=tau_max_s, imu_rate_hz=RATE_HZ, gate_probability=gate,
    )


def fly(f, run, deliveries=None, until=None):
    """Feed the IMU; ``deliveries[k]`` are the fixes fused right after sample k.  Returns all fix outcomes."""
    outcomes = []
    deliveries = deliveries or {}
    for k in range(len(run.t) if until is None else until):
        outcomes.extend(f.predict(run.imu(k)))
        for fix in deliveries.get(k, ()):
            outcomes.append(f.fuse(fix))
    return outcomes


def imu_only_state(run, gyro_bias=False):
    """The final state of a filter that got no fixes."""
    f = make_filter(run, gyro_bias=gyro_bias)
    fly(f, run)
    return f.state


def boxplus(s, d):
    out = s.copy()
    out[dkf.R_SLICE] = (s[dkf.R_SLICE].reshape(3, 3) @ so3.exp(d[0:3])).reshape(9)
    out[9:18] += d[3:12]
    if len(d) == 15:
        out[18:21] += d[12:15]
    return out


def step_input(run, k, a, b):
    """The input the filter uses over [a, b] inside the IMU interval [t_k, t_k+1]."""
    u = dkf.interval_input(
        np.concatenate([run.gyro[k], run.accel[k]]), np.concatenate([run.gyro[k + 1], run.accel[k + 1]]),
        run.t[k], run.t[k + 1], a, b,
    )
    return u[0:3], u[3:6]


def max_diff(fa, fb):
    return max(np.abs(fa.state - fb.state).max(), np.abs(fa.P - fb.P).max())


# ---------------------------------------------------------------- the model's derivatives


@pytest.mark.parametrize("n", [12, 15])
def test_transition_and_measurement_jacobians_match_finite_differences(n):
    rng = np.random.default_rng(3)
    s = dkf.make_state(so3.exp(rng.normal(size=3)), rng.normal(size=3), rng.normal(size=3), 0.1 * rng.normal(size=3),
                       0.05 * rng.normal(size=3))
    gyro, accel = rng.normal(size=3), rng.normal(size=3) + G * E3
    zero_p, zero_q, eps = np.zeros((n, n)), np.zeros(4), 1e-6
    s1, _ = dkf.predict(s, zero_p, gyro, accel, H, zero_q)
    F_num = np.empty((n, n))
    for j in range(n):
        d = np.zeros(n)
        d[j] = eps
        sp, _ = dkf.predict(boxplus(s, d), zero_p, gyro, accel, H, zero_q)
        sm, _ = dkf.predict(boxplus(s, -d), zero_p, gyro, accel, H, zero_q)
        F_num[:, j] = (dkf.state_error(sp, s1, n) - dkf.state_error(sm, s1, n)) / (2 * eps)
    assert np.abs(dkf.transition(s, gyro, accel, H, n) - F_num).max() < 1e-8

    # residual r(d) ~ r - H d for a fix some 20 degrees and decimetres off
    P = np.eye(n) * 0.01
    z_p = rng.normal(size=3)
    z_R = so3.exp(0.3 * rng.normal(size=3)) @ s[dkf.R_SLICE].reshape(3, 3) @ T_BC.R
    r0, Hm, S, nis_val = dkf.innovation(s, P, z_p, z_R, FIX_COV, T_BC.R, T_BC.p)
    H_num = np.empty((6, n))
    for j in range(n):
        d = np.zeros(n)
        d[j] = eps
        rp = dkf.innovation(boxplus(s, d), P, z_p, z_R, FIX_COV, T_BC.R, T_BC.p)[0]
        rm = dkf.innovation(boxplus(s, -d), P, z_p, z_R, FIX_COV, T_BC.R, T_BC.p)[0]
        H_num[:, j] = -(rp - rm) / (2 * eps)
    assert np.abs(Hm - H_num).max() < 1e-8
    assert abs(nis_val - dkf.nis(r0, S)) < 1e-9 * nis_val


def test_joseph_update_matches_textbook_gain_and_keeps_p_symmetric_pd():
    rng = np.random.default_rng(4)
    a = rng.normal(size=(12, 12))
    P = a @ a.T * 0.01 + 1e-3 * np.eye(12)
    s = dkf.make_state(so3.exp(rng.normal(size=3)), rng.normal(size=3))
    z_p = s[9:12] + 0.05 * rng.normal(size=3)
    z_R = s[dkf.R_SLICE].reshape(3, 3) @ T_BC.R @ so3.exp(np.array([0.01, -0.02, 0.0]))
    r, Hm, S, _ = dkf.innovation(s, P, z_p, z_R, FIX_COV, T_BC.R, T_BC.p)
    K = P @ Hm.T @ np.linalg.inv(S)
    A = np.eye(12) - K @ Hm
    s2, P2, _ = dkf.update(s, P, z_p, z_R, FIX_COV, T_BC.R, T_BC.p)
    assert np.abs(P2 - (A @ P @ A.T + K @ FIX_COV @ K.T)).max() < 1e-14
    assert np.abs(s2[9:18] - s[9:18] - (K @ r)[3:12]).max() < 1e-14
    assert np.array_equal(P2, P2.T) and np.linalg.eigvalsh(P2).min() > 0


def test_nees_and_nis_known_answers():
    P = np.diag([4.0, 1.0, 0.25])
    assert dkf.nees(np.array([2.0, 1.0, 0.5]), P) == pytest.approx(3.0, abs=1e-14)
    assert dkf.nis(np.array([0.0, 3.0, 0.0]), P) == pytest.approx(9.0, abs=1e-14)
    s = dkf.make_state(so3.exp(np.array([0.1, 0.0, 0.0])), [1.0, 2.0, 3.0])
    e = dkf.state_error(s, dkf.make_state())
    assert np.allclose(e[:6], [0.1, 0, 0, 1, 2, 3], atol=1e-14)


# ---------------------------------------------------------------- equivalences


@pytest.mark.parametrize("mode", ["delayed", "naive"])
def test_zero_delay_equals_plain_ekf_step_for_step(mode):
    rng = np.random.default_rng(10)
    run = Run(rng, 2.0)
    fix_steps = set(range(20, len(run.t), 40))
    fixes = {k: make_fix(rng, run.t[k]) for k in fix_steps}
    f = make_filter(run, mode=mode)
    s, P = run.state(0), np.diag(P0_DIAG[:12])
    worst = 0.0
    for k in range(len(run.t)):
        f.predict(run.imu(k))
        if k:
            g, a = step_input(run, k - 1, run.t[k - 1], run.t[k])
            s, P = dkf.predict(s, P, g, a, run.t[k] - run.t[k - 1], f.q)
        if k in fix_steps:
            out = f.fuse(fixes[k])
            fx = fixes[k]
            s, P, nis_val = dkf.update(s, P, fx.p, fx.R, fx.cov, T_BC.R, T_BC.p)
            assert out.applied and out.nis == pytest.approx(nis_val, rel=1e-12)
        worst = max(worst, np.abs(f.state - s).max(), np.abs(f.P - P).max())
    assert f.applied == len(fix_steps)
    assert worst < 1e-9


def test_class_matches_pure_functions_for_a_late_fix_between_samples():
    rng = np.random.default_rng(11)
    run = Run(rng, 1.5)
    k_c = 100
    t_c = run.t[k_c] + 0.3 * H  # between samples 100 and 101
    fix = make_fix(rng, t_c)
    f = make_filter(run)
    fly(f, run, {k_c + 60: [fix]})  # delivered 0.3 s late

    s, P = run.state(0), np.diag(P0_DIAG[:12])
    for k in range(len(run.t) - 1):
        if k == k_c:
            s, P = dkf.predict(s, P, *step_input(run, k, run.t[k], t_c), t_c - run.t[k], f.q)
            s, P, _ = dkf.update(s, P, fix.p, fix.R, fix.cov, T_BC.R, T_BC.p)
            s, P = dkf.predict(s, P, *step_input(run, k, t_c, run.t[k + 1]), run.t[k + 1] - t_c, f.q)
        else:
            s, P = dkf.predict(s, P, *step_input(run, k, run.t[k], run.t[k + 1]), H, f.q)
    assert np.abs(f.state - s).max() < 1e-12
    assert np.abs(f.P - P).max() < 1e-12


@pytest.mark.parametrize("gyro_bias", [False, True])
@pytest.mark.parametrize("offset", [0.0, 0.6], ids=["on_sample", "between_samples"])
def test_late_fix_equals_on_time_fix(gyro_bias, offset):
    rng = np.random.default_rng(12)
    run = Run(rng, 1.5, gyro_bias=gyro_bias)
    k_c = 80
    fix = make_fix(rng, run.t[k_c] + offset * H)
    on_time, late = make_filter(run, gyro_bias=gyro_bias), make_filter(run, gyro_bias=gyro_bias)
    out_on = fly(on_time, run, {k_c: [fix]})
    out_late = fly(late, run, {k_c + 90: [fix]})  # 0.45 s later
    # between samples, the on-time fix waits (deferred) for the sample after it and is applied then
    assert [o.status for o in out_on] == (["deferred", "applied"] if offset else ["applied"])
    assert [o.status for o in out_late] == ["applied"]
    assert out_on[-1].nis == pytest.approx(out_late[0].nis, rel=1e-9)
    assert max_diff(on_time, late) < 1e-9
    # the history the late fix rewrote is the on-time one, for later out-of-sequence fixes
    t_a, _, s_a, P_a = on_time.history()
    t_b, _, s_b, P_b = late.history()
    assert np.array_equal(t_a, t_b)
    assert np.abs(s_a - s_b).max() < 1e-9 and np.abs(P_a - P_b).max() < 1e-9
    # and the fix did something
    assert np.abs(on_time.state - imu_only_state(run, gyro_bias)).max() > 1e-4


def test_shuffled_arrival_equals_in_order_arrival():
    rng = np.random.default_rng(13)
    run = Run(rng, 3.5)
    t_caps = 0.5 + np.arange(8) * 0.19 + 0.37 * H  # between samples
    fixes = [make_fix(rng, t, instance=i % 2) for i, t in enumerate(t_caps)]
    in_order = make_filter(run, tau_max_s=2.0)
    fly(in_order, run, {int(math.floor(fx.t / H)): [fx] for fx in fixes})

    shuffled = make_filter(run, tau_max_s=2.0)
    arrivals = t_caps + rng.uniform(0.02, 1.2, t_caps.size)  # late by up to 1.2 s, interleaved with captures
    arrivals[-3:] = arrivals[-3:].max()  # and a burst of three, delivered newest first
    order = np.lexsort((-t_caps, arrivals))
    assert np.sum(np.diff(order) < 0) >= 3  # several arrive out of sequence
    deliveries: dict[int, list] = {}
    for i in order:
        deliveries.setdefault(int(math.ceil(arrivals[i] / H)), []).append(fixes[i])
    outs = fly(shuffled, run, deliveries)
    assert arrivals.max() < run.t[-1] and [o.status for o in outs] == ["applied"] * len(fixes)
    assert shuffled.applied == in_order.applied == len(fixes)
    assert max_diff(in_order, shuffled) < 1e-9
    s_a, s_b = in_order.history()[2], shuffled.history()[2]
    assert np.abs(s_a - s_b).max() < 1e-9


def test_numpy_baseline_reproduces_the_kernel():
    rng = np.random.default_rng(14)
    run = Run(rng, 1.2)
    f = make_filter(run)
    fly(f, run)
    fix = make_fix(rng, run.t[-1] - 0.5 - 0.4 * H)
    t_h, u_h, s_h, P_h = f.history()
    s_np, P_np, nis_np = numpy_delayed_update(t_h, u_h, s_h, P_h, fix.t, fix.p, fix.R, fix.cov, T_BC.R, T_BC.p, f.q)
    out = f.fuse(fix)
    assert out.applied and out.nis == pytest.approx(nis_np, rel=1e-9)
    assert np.abs(f.state - s_np).max() < 1e-9 and np.abs(f.P - P_np).max() < 1e-9


# ---------------------------------------------------------------- consistency


def test_nees_over_monte_carlo_lies_within_chi2_bounds():
    """40 runs of 3 s; fixes at 5 Hz, 0.15-0.45 s late (so some arrive out of sequence)."""
    n_runs, n = 40, 12
    nees_final, nis_all, oos = [], [], 0
    for seed in range(n_runs):
        rng = np.random.default_rng(100 + seed)
        P0 = np.diag(P0_DIAG[:n])
        e0 = np.linalg.cholesky(P0) @ rng.standard_normal(n)
        run = Run(rng, 3.0, bias_accel0=e0[9:12])
        state0 = boxplus(run.state(0), -e0)  # the truth is the estimate plus an error drawn from P0
        f = make_filter(state0=state0, P0=P0)
        deliveries: dict[int, list] = {}
        t_caps = np.arange(0.1, 2.8, 0.2) + rng.uniform(0, H, 14)
        arrivals = t_caps + rng.uniform(0.15, 0.45, t_caps.size)
        oos += int(np.sum(np.diff(arrivals) < 0))
        for t_c, t_a in zip(t_caps, arrivals):
            deliveries.setdefault(int(math.ceil(t_a / H)), []).append(make_fix(rng, t_c))
        outs = fly(f, run, deliveries)
        applied = [o for o in outs if o.applied]
        assert len(applied) >= len(outs) - 1  # the 0.9999 gate may drop one consistent fix in 10^4
        nis_all.extend(o.nis for o in applied)
        nees_final.append(dkf.nees(dkf.state_error(run.state(len(run.t) - 1), f.state, n), f.P))
    lo, hi = chi2.ppf([0.025, 0.975], n * n_runs) / n_runs
    assert oos > 20
    assert lo < np.mean(nees_final) < hi, (lo, np.mean(nees_final), hi)
    m = len(nis_all)
    lo6, hi6 = chi2.ppf([0.025, 0.975], 6 * m) / m
    assert lo6 < np.mean(nis_all) < hi6, (lo6, np.mean(nis_all), hi6)


def test_imu_dead_reckoning_drifts_as_the_noise_model_predicts():
    """Hover with no fixes, 15-state, zero initial error: covariance vs analytic growth and vs Monte-Carlo."""
    n_runs, t_end, n = 150, 2.0, 15
    P0 = np.eye(n) * 1e-14
    errs = []
    for seed in range(n_runs):
        rng = np.random.default_rng(seed)
        run = Run(rng, t_end, moving=False, gyro_bias=True)
        f = make_filter(run, gyro_bias=True, P0=P0, tau_max_s=0.05)
        fly(f, run)
        errs.append(dkf.state_error(run.state(len(run.t) - 1), f.state, n))
        if seed == 0:
            P = f.P
    sa2, sg2, sba2, sbg2 = (NOISE.accel_noise_density**2, NOISE.gyro_noise_density**2, NOISE.accel_bias_walk**2,
                            NOISE.gyro_bias_walk**2)
    T = t_end
    # velocity random walk plus bias walk; horizontally also gravity through the tilt random walk
    var_vz = sa2 * T + sba2 * T**3 / 3
    var_vx = var_vz + G**2 * (sg2 * T**3 / 3 + sbg2 * T**5 / 20)
    var_xz = sa2 * T**3 / 3 + sba2 * T**5 / 20
    assert P[8, 8] == pytest.approx(var_vz, rel=0.01)
    assert P[6, 6] == pytest.approx(var_vx, rel=0.01) and P[7, 7] == pytest.approx(var_vx, rel=0.01)
    assert P[5, 5] == pytest.approx(var_xz, rel=0.01)
    assert P[0, 0] == pytest.approx(sg2 * T + sbg2 * T**3 / 3, rel=0.01)
    errs = np.array(errs)
    # the Monte-Carlo spread matches the filter's covariance: NEES of the whole state and of v alone
    nees_all = np.mean([dkf.nees(e, P) for e in errs])
    lo, hi = chi2.ppf([0.025, 0.975], n * n_runs) / n_runs
    assert lo < nees_all < hi, (lo, nees_all, hi)
    nees_v = np.mean([dkf.nees(e[6:9], P[6:9, 6:9]) for e in errs])
    lo3, hi3 = chi2.ppf([0.025, 0.975], 3 * n_runs) / n_runs
    assert lo3 < nees_v < hi3, (lo3, nees_v, hi3)


def test_delayed_beats_naive_under_delay():
    """0.3 s late fixes at 5 Hz: the delayed filter's error matches its covariance; naive is off and overconfident."""
    rng = np.random.default_rng(20)
    run = Run(rng, 6.0)
    t_caps = np.arange(0.2, 5.7, 0.2) + 0.5 * H
    deliveries: dict[int, list] = {}
    for t_c in t_caps:
        deliveries.setdefault(int(math.ceil((t_c + 0.3) / H)), []).append(make_fix(rng, t_c))
    rms_err, rms_sigma = {}, {}
    for mode in ("delayed", "naive"):
        f = make_filter(run, mode=mode, gate=None)
        err2, var = [], []
        for k in range(len(run.t)):
            f.predict(run.imu(k))
            for fx in deliveries.get(k, ()):
                assert f.fuse(fx).applied
            if run.t[k] > 1.0:
                err2.append(np.sum((f.x - run.x[k]) ** 2))
                var.append(np.trace(f.P[3:6, 3:6]))
        rms_err[mode], rms_sigma[mode] = np.sqrt(np.mean(err2)), np.sqrt(np.mean(var))
    assert rms_err["delayed"] < 0.06 and rms_err["delayed"] < 1.2 * rms_sigma["delayed"], (rms_err, rms_sigma)
    assert rms_err["naive"] > 4.0 * rms_err["delayed"], rms_err
    assert rms_err["naive"] > 4.0 * rms_sigma["naive"], (rms_err, rms_sigma)


# ---------------------------------------------------------------- rejections


def test_each_rejection_class_is_counted_and_changes_nothing():
    rng = np.random.default_rng(30)
    run = Run(rng, 1.0)
    f = make_filter(run, tau_max_s=0.5)
    good = make_fix(rng, 0.1)
    assert f.fuse(good).reason == "not_started"
    fly(f, run)
    t_now = f.t
    state, P, hist = f.state, f.P, f.history()

    def variant(**kw):
        """A good fix (or at t, if finite and inside the flight) with some fields replaced."""
        t = kw.get("t", t_now - 0.2)
        base = make_fix(rng, t if 0.0 <= t <= t_now else t_now)
        return PoseMeasurement(t, kw.get("p", base.p), kw.get("R", base.R), kw.get("cov", base.cov), "test", 0)

    bad_cov = FIX_COV.copy()
    bad_cov[0, 0] = -1.0
    nan_cov = FIX_COV.copy()
    nan_cov[3, 4] = np.nan
    cases = {
        "stale": [variant(t=t_now - 0.51)],
        "future": [variant(t=t_now + 0.05)],
        "nonfinite": [variant(p=np.array([0.0, np.nan, 1.0])), variant(cov=nan_cov), variant(t=math.inf)],
        "bad_rotation": [variant(R=np.diag([1.0, 1.0, -1.0])), variant(R=1.01 * np.eye(3))],
        "bad_covariance": [variant(cov=bad_cov)],
        "malformed": [variant(p=np.zeros(2))],
        "gate": [variant(p=make_fix(rng, t_now - 0.2).p + np.array([3.0, 0.0, 0.0]))],
    }
    for reason, fixes in cases.items():
        for fx in fixes:
            out = f.fuse(fx)
            assert (out.status, out.reason) == ("rejected", reason)
    expected = {k: 0 for k in REJECTION_CLASSES} | {k: len(v) for k, v in cases.items()} | {"not_started": 1}
    assert f.rejected == expected and set(f.rejected) == set(REJECTION_CLASSES)
    assert f.applied == 0
    assert np.array_equal(f.state, state) and np.array_equal(f.P, P)
    for a, b in zip(f.history(), hist):
        assert np.array_equal(a, b)
    # the gate fix had a huge NIS, the same fix with the right position passes
    ok = f.fuse(variant(t=t_now - 0.49))
    assert ok.applied and ok.nis < chi2.ppf(0.9999, 6)


def test_deferred_fix_that_fails_the_gate_is_counted_when_it_is_resolved():
    rng = np.random.default_rng(31)
    run = Run(rng, 0.5)
    f = make_filter(run)
    fly(f, run, until=50)
    fx = make_fix(rng, f.t + 0.5 * H)
    bad = PoseMeasurement(fx.t, fx.p + 1.0, fx.R, fx.cov, "test", 0)
    assert f.fuse(bad).status == "deferred" and f.counts()["deferred"] == 1
    reference = make_filter(run)
    fly(reference, run, until=51)
    outs = f.predict(run.imu(50))
    assert [(o.status, o.reason) for o in outs] == [("rejected", "gate")]
    assert f.counts()["deferred"] == 0 and f.rejected["gate"] == 1
    assert np.array_equal(f.state, reference.state) and np.array_equal(f.P, reference.P)


def test_default_covariance_used_for_fixes_without_one_and_imu_out_of_order_ignored():
    rng = np.random.default_rng(32)
    run = Run(rng, 0.6)
    a, b = make_filter(run), make_filter(run)
    fly(a, run)
    fly(b, run)
    fx = make_fix(rng, run.t[-1] - 0.2)
    a.fuse(fx)
    b.fuse(PoseMeasurement(fx.t, fx.p, fx.R, np.zeros((6, 6)), "test", 0))
    assert np.array_equal(a.state, b.state)
    c = make_filter(run)
    fly(c, run)
    c.fuse(PoseMeasurement(fx.t, fx.p, fx.R, None, "test", 0))
    assert np.array_equal(a.state, c.state)
    state = a.state
    assert a.predict(ImuSample(a.t, run.gyro[0], run.accel[0])) == ()
    assert a.counts()["imu_out_of_order"] == 1 and np.array_equal(a.state, state)


def test_estimate_message_and_window_edge():
    rng = np.random.default_rng(33)
    run = Run(rng, 1.0)
    f = make_filter(run, tau_max_s=0.5)
    fly(f, run)
    est = f.estimate()
    assert est.t == run.t[-1] and np.array_equal(est.x, f.x) and est.cov_diag.shape == (12,)
    assert np.allclose(est.omega, run.gyro[-1])
    # a fix just inside tau_max is applied; the buffer holds at least tau_max of history
    assert f.fuse(make_fix(rng, f.t - 0.499)).applied
    t_hist = f.history()[0]
    assert t_hist[-1] - t_hist[0] >= 0.5


# ---------------------------------------------------------------- reset after a gate lock-out


def knock(f, d):
    """Displace the filter's estimate (now and in its whole history) by the error-state vector ``d``, as a fault would."""
    f._cur_s[:] = boxplus(f._cur_s, d)
    for i in range(f._buf_s.shape[0]):
        f._buf_s[i] = boxplus(f._buf_s[i], d)


def knocked_flight(reset_gated_fixes, seed=40, bad_fixes=False, stop_after_reset=False):
    """12 s moving, 5 Hz fixes 0.3 s late; at 4 s the filter is knocked 1 m off and 20 deg in heading.

    With ``bad_fixes`` the fixes after the knock are instead wrong by 1-4 m and 2-12 deg at random (an
    estimator outside what it knows), and the filter is not knocked.
    """
    rng = np.random.default_rng(seed)
    run = Run(rng, 12.0, gyro_bias=True)
    f = DelayedKalmanFilter(imu_noise=NOISE, T_BC=T_BC, default_fix_cov=FIX_COV, state0=run.state(0), P0=P0_DIAG,
                            estimate_gyro_bias=True, tau_max_s=0.6, imu_rate_hz=RATE_HZ,
                            reset_gated_fixes=reset_gated_fixes, reset_gated_s=1.0)
    deliveries: dict[int, list] = {}
    for t_c in np.arange(0.2, 11.5, 0.2) + 0.5 * H:
        fx = make_fix(rng, t_c)
        if bad_fixes and t_c > 4.0:
            wrong = rng.uniform(1.0, 4.0) * rng.choice([-1.0, 1.0], 3)
            fx = PoseMeasurement(fx.t, fx.p + wrong, fx.R @ so3.exp(np.radians(rng.uniform(2, 12, 3))), fx.cov, "test", 0)
        deliveries.setdefault(int(math.ceil((t_c + 0.3) / H)), []).append(fx)
    k_knock = int(4.0 * RATE_HZ)
    d = np.zeros(15)
    d[2] = np.radians(20.0)  # heading
    d[3:6] = [0.6, -0.6, 0.53]  # 1 m
    outcomes, errors = [], []
    for k in range(len(run.t)):
        outcomes.extend((run.t[k], o) for o in f.predict(run.imu(k)))
        if k == k_knock and not bad_fixes:
            knock(f, d)
        for fx in deliveries.get(k, ()):
            outcomes.append((run.t[k], f.fuse(fx)))
        if stop_after_reset and f.resets:
            break
        e = dkf.state_error(run.state(k), f.state, 15)
        errors.append((run.t[k], np.linalg.norm(e[3:6]), np.degrees(np.linalg.norm(e[0:3]))))
    return f, outcomes, np.array(errors)


def test_a_knocked_filter_is_locked_out_without_the_reset():
    f, outcomes, err = knocked_flight(reset_gated_fixes=0)
    after = [o for t, o in outcomes if o.t > 4.0]
    assert len(after) > 30 and all(o.reason == "gate" for o in after)  # every fix gated, to the end
    assert f.resets == 0 and err[-1, 1] > 0.9 and err[-1, 2] > 15.0  # still 1 m / 20 deg off


def test_a_knocked_filter_resets_to_the_fix_and_recovers():
    f, outcomes, err = knocked_flight(reset_gated_fixes=5)
    resets = [(t, o) for t, o in outcomes if o.status == "reset"]
    assert f.resets == 1 and len(resets) == 1
    t_reset, o = resets[0]
    gated = [x for t, x in outcomes if x.reason == "gate" and 4.0 < x.t < o.t]
    assert len(gated) >= 4 and o.t - gated[0].t >= 1.0  # 5 consecutive gated fixes over >= 1 s, the last resets
    assert 5.0 < t_reset < 6.5
    # right after the reset: near the truth; then the filter converges and takes fixes again
    at = err[np.searchsorted(err[:, 0], t_reset)]
    assert at[1] < 0.5 and at[2] < 8.0, at  # from 1 m / 20 deg off to the fix (3 cm, 1.5 deg per axis) and its dead-reckoned 0.3 s
    late = err[err[:, 0] > t_reset + 3.0]
    assert late[:, 1].max() < 0.12 and late[:, 2].max() < 1.5, (late[:, 1].max(), late[:, 2].max())
    assert all(x.applied for t, x in outcomes if x.t > t_reset + 0.5 and x.status != "deferred")
    assert f.rejected["before_reset"] == 0 and f.counts()["resets"] == 1


def test_scattered_wrong_fixes_never_reset_the_filter():
    """Fixes 1-4 m and 2-12 deg wrong at random are all gated, but they never agree: no reset, the filter stays right."""
    f, outcomes, err = knocked_flight(reset_gated_fixes=5, bad_fixes=True)
    after = [o for t, o in outcomes if o.t > 4.0]
    assert len(after) > 30 and all(o.reason == "gate" for o in after)
    assert f.resets == 0
    # 7.5 s of dead reckoning on the IMU (drifting as the filter's covariance says), not a jump to a wrong fix
    assert err[-1, 1] < 1.0
    e = dkf.state_error(Run(np.random.default_rng(40), 12.0, gyro_bias=True).state(-1), f.state, 15)
    assert dkf.nees(e[3:6], f.P[3:6, 3:6]) < chi2.ppf(0.999, 3)


def test_a_fix_captured_before_the_reset_is_rejected():
    """A late fix from before the reset would be fused into the history the reset discarded: rejected."""
    f, outcomes, err = knocked_flight(reset_gated_fixes=5, stop_after_reset=True)
    t_reset = next(o.t for t, o in outcomes if o.status == "reset")
    assert f.t - t_reset < 0.4  # still inside the window
    fx = make_fix(np.random.default_rng(1), t_reset - 0.05)
    state = f.state
    out = f.fuse(PoseMeasurement(fx.t, fx.p, fx.R, fx.cov, "test", 0))
    assert (out.status, out.reason) == ("rejected", "before_reset")
    assert np.array_equal(f.state, state) and f.rejected["before_reset"] == 1
    assert f.fuse(make_fix(np.random.default_rng(2), f.t - 0.01)).applied  # a fix after it goes in


def test_the_first_fix_gets_the_checks_every_fix_gets():
    """Before the filter has started, a fix with a NaN or non-positive-definite covariance (or a bad rotation)
    is a counted rejection, not a crash; the next good fix starts the filter."""
    from vitlctl.config import build, compose, validate
    from vitlctl.graph import ship_pose
    from vitlctl.scene.camera import Camera
    from vitlctl.vehicle import Quadrotor

    cfg = validate(compose(["+mission=hover"]))
    node = build(cfg.estimator, vehicle=Quadrotor(cfg.vehicle), ship=ship_pose(cfg), period_s=0.005,
                 camera=Camera.from_config(cfg.camera))
    rng = np.random.default_rng(5)
    good = make_fix(rng, 0.0)
    nan_cov = FIX_COV.copy()
    nan_cov[2, 2] = np.nan
    not_pd = FIX_COV.copy()
    not_pd[0, 0] = -1e-4
    bad = [(nan_cov, good.R, "nonfinite"), (not_pd, good.R, "bad_covariance"),
           (FIX_COV, np.diag([1.0, 1.0, -1.0]), "bad_rotation")]
    for cov, R, _ in bad:
        node.on_message("fix", PoseMeasurement(0.0, good.p, R, cov, "test", 0), 0.55)
        assert node.filter is None
    assert node.summary() == FilterSummary(started=False,
                                           rejected={"nonfinite": 1, "bad_covariance": 1, "bad_rotation": 1})
    assert [(o.status, o.reason) for o in node._pending] == [("rejected", r) for _, _, r in bad]
    node.on_message("fix", good, 0.6)
    assert node.filter is not None
    node.on_message("imu", ImuSample(0.6, np.zeros(3), np.array([0.0, 0.0, G])), 0.6)
    summary = node.summary()
    assert summary.started and summary.rejected["nonfinite"] == 1 and summary.rejected["bad_covariance"] == 1


def test_a_fix_ahead_of_a_lagging_filter_is_held_not_rejected():
    """In real time the flight computer can run behind its IMU stream: a fix stamped up to ``hold_future_s``
    ahead of the filter waits for the IMU to reach it and is then fused; one further ahead is a counted
    ``future`` rejection, as before."""
    from vitlctl.config import build, compose, validate
    from vitlctl.graph import ship_pose
    from vitlctl.scene.camera import Camera
    from vitlctl.vehicle import Quadrotor

    cfg = validate(compose(["+mission=hover"]))
    node = build(cfg.estimator, vehicle=Quadrotor(cfg.vehicle), ship=ship_pose(cfg), period_s=0.005,
                 camera=Camera.from_config(cfg.camera))
    rng = np.random.default_rng(6)
    first = make_fix(rng, 0.0, moving=False)
    node.on_message("fix", first, 0.0)
    r_sb = first.R @ node.T_BC.R.T
    rest = r_sb.T @ np.array([0.0, 0.0, G])  # the specific force of a body at rest in that attitude

    def again(t):  # the same pose later: the vehicle rests, the IMU says so
        return PoseMeasurement(t, first.p, first.R, first.cov, "test", 0)

    def imu_until(t_end):
        for k in range(int(round(node.filter.t / 0.005)) + 1, int(round(t_end / 0.005)) + 1):
            node.on_message("imu", ImuSample(k * 0.005, np.zeros(3), rest), k * 0.005)

    node.on_message("imu", ImuSample(0.0, np.zeros(3), rest), 0.0)
    imu_until(1.0)
    applied = node.filter.counts()["applied"]
    node.on_message("fix", again(1.3), 1.31)  # arrives (wall clock) 0.31 s ahead of the filter's IMU time
    assert node.filter.counts()["applied"] == applied and node.summary().held == 1
    imu_until(1.295)
    assert node.filter.counts()["applied"] == applied  # not yet: the IMU has not reached its capture time
    imu_until(1.3)
    assert node.filter.counts()["applied"] == applied + 1
    node.on_message("fix", again(2.5), 2.6)  # 1.2 s ahead of the filter: past the hold, a future fix
    assert node.summary().rejected["future"] == 1 and node.summary().held == 1
    node.on_message("fix", again(1.5), 1.4)  # stamped after it arrived (the sender's clock jumped): never captured
    assert node.summary().rejected["future"] == 2 and node.summary().held == 1


def test_a_summary_crosses_a_process_as_json_and_comes_back_typed():
    """The filter's summary goes through a real-time status message (orjson) and is read back as the same record;
    a field it does not have is an error naming it."""
    import orjson

    from vitlctl.messages import Status
    from vitlctl.transport import decode, encode

    s = FilterSummary(started=True, rejected={"stale": 2}, fixes_applied=40, mode="delayed", resets=1, held=3)
    _topic, status = decode(encode("status.fc", Status(1.0, "fc", {"estimator": s})))
    assert FilterSummary.from_dict(status.values["estimator"]) == s
    assert orjson.loads(orjson.dumps(s)) == s.as_dict()
    with pytest.raises(ValueError, match=r"FilterSummary: unknown fields \['bogus'\]"):
        FilterSummary.from_dict({**s.as_dict(), "bogus": 1})


def test_the_zero_velocity_update_is_the_textbook_gain_on_the_velocity_block():
    P = np.diag(P0_DIAG).copy()
    P[3, 6] = P[6, 3] = 0.004  # position x correlated with velocity x
    s = dkf.make_state(x=[1.0, 2.0, 3.0], v=[0.2, 0.0, -0.1])
    s2, P2, nis_v = dkf.zero_velocity_update(s, P, 0.01)
    pv, r = P0_DIAG[6], 0.01**2
    k = pv / (pv + r)
    np.testing.assert_allclose(s2[dkf.V_SLICE], [0.2 * (1 - k), 0.0, -0.1 * (1 - k)], rtol=1e-12)
    assert s2[9] == pytest.approx(1.0 - 0.004 / (pv + r) * 0.2, rel=1e-12)  # the correlated position moves too
    assert P2[6, 6] == pytest.approx(pv * r / (pv + r), rel=1e-9) and np.allclose(P2, P2.T)
    assert nis_v == pytest.approx((0.2**2 + 0.1**2) / (pv + r), rel=1e-12)
    assert np.all(np.linalg.eigvalsh(P2) > 0)


def _resting_node(rest: bool):
    from vitlctl.config import build, compose, validate
    from vitlctl.graph import ship_pose
    from vitlctl.messages import Command
    from vitlctl.scene.camera import Camera
    from vitlctl.vehicle import Quadrotor

    cfg = validate(compose(["+mission=hover", f"estimator.rest_update={str(rest).lower()}"]))
    node = build(cfg.estimator, vehicle=Quadrotor(cfg.vehicle), ship=ship_pose(cfg), period_s=0.005,
                 camera=Camera.from_config(cfg.camera))
    first = make_fix(np.random.default_rng(7), 0.0, moving=False)
    node.on_message("fix", first, 0.0)
    node.on_message("command", Command(0.0, 0.0, np.zeros(3), np.zeros(4), np.eye(3), False), 0.0)
    r_sb = first.R @ node.T_BC.R.T
    # a resting vehicle's IMU, 0.05 m/s^2 off in x (a bias the filter has not learnt yet), with noise
    rest_f = r_sb.T @ np.array([0.0, 0.0, G]) + np.array([0.05, 0.0, 0.0])
    rng = np.random.default_rng(8)
    bus = _Sink()
    for k in range(0, 401):  # 2 s on the deck
        t = k * 0.005
        node.on_message("imu", ImuSample(t, rng.normal(0, 1e-3, 3), rest_f + rng.normal(0, 0.02, 3)), t)
        node.tick(t, bus)
    return node


class _Sink:
    def publish(self, topic, msg, delay_s=0.0):
        pass


def test_a_vehicle_resting_disarmed_keeps_its_estimate_still():
    drift = _resting_node(False)
    still = _resting_node(True)
    v_drift, v_still = np.linalg.norm(drift.filter.v), np.linalg.norm(still.filter.v)
    assert v_drift > 0.05 and v_still < 0.005, (v_drift, v_still)  # 2 s on a 0.05 m/s^2 error: ~0.1 m/s without it
    x0 = still.filter.x  # and the position holds where it came to rest
    assert np.linalg.norm(drift.filter.x - x0) > 0.03
    s = still.summary()
    assert s.rest_updates == 401 and s.rest_gated == 0 and s.fixes_applied == drift.summary().fixes_applied
    # armed again: no more resting updates
    from vitlctl.messages import Command

    still.on_message("command", Command(2.0, 15.0, np.zeros(3), np.zeros(4), np.eye(3), True), 2.0)
    still.tick(2.005, _Sink())
    assert still.summary().rest_updates == 401


def test_a_resting_update_that_contradicts_the_motion_is_refused():
    P0 = P0_DIAG[:12].copy()
    P0[6:9] = 0.01**2  # the filter is sure it moves at 1 m/s: not at rest
    f = make_filter(state0=dkf.make_state(v=[1.0, 0.0, 0.0]), P0=P0)
    f.predict(ImuSample(0.0, np.zeros(3), np.array([0.0, 0.0, G])))
    before = f.state.copy()
    assert not f.rest(0.01) and np.array_equal(f.state, before)

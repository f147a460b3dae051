"""``bench_dkf``: cost of the delayed Kalman filter per IMU step and per delayed update.

A hovering vehicle with VN-100 class IMU noise (``hardware=mock`` figures)
gets 200 Hz IMU samples and pose fixes at ``fix_rate_hz``, each stamped
``delay_s`` before the newest IMU sample (and between two samples, so the
partial-step interpolation is exercised).  Fixes arrive in order, as from one
estimator instance with a fixed delay, so an update re-propagates
``delay_s * rate_hz`` IMU steps and re-applies no other fix.

The baseline is the same exact update written the straightforward way in pure
numpy (dense 12x12 or 15x15 F, ``F @ P @ F.T + Q`` per step, ``np.linalg.inv``
for the gain), fed the filter's own history and timed in the same run; the
test suite checks that it reproduces the compiled kernel.  ``speedup`` is the
baseline's median over the mode's median update cost.
"""

from __future__ import annotations

import math
import time

import numpy as np

from vitlctl.core import dkf
from vitlctl.core.sensors import ImuNoise
from vitlctl.frames import E3, G, Pose, camera_rotation_forward
from vitlctl.messages import ImuSample, PoseMeasurement

VN100 = ImuNoise(gyro_noise_density=6.1e-5, accel_noise_density=1.37e-3, gyro_bias_walk=1e-5, accel_bias_walk=1e-4)
TARGETS_US = {0.55: 1000.0, 5.5: 5000.0}  # issue 3: 0.55 s update under 1 ms, 5.5 s inside one 5 ms IMU period


# ---------------------------------------------------------------- the numpy baseline


def _np_hat(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _np_exp(w):
    th = np.linalg.norm(w)
    k = _np_hat(w)
    if th < 1e-4:
        a, b = 1.0 - th * th / 6.0, 0.5 - th * th / 24.0
    else:
        a, b = np.sin(th) / th, (1.0 - np.cos(th)) / (th * th)
    return np.eye(3) + a * k + b * (k @ k)


def _np_log(r):
    c = np.clip(0.5 * (np.trace(r) - 1.0), -1.0, 1.0)
    th = np.arccos(c)
    skew = 0.5 * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return skew * (1.0 + th * th / 6.0) if th < 1e-4 else skew * (th / np.sin(th))  # fixes are far from pi


def _np_jr(w):
    th = np.linalg.norm(w)
    k = _np_hat(w)
    if th < 1e-4:
        a, b = 0.5 - th * th / 24.0, 1.0 / 6.0 - th * th / 120.0
    else:
        a, b = (1.0 - np.cos(th)) / (th * th), (th - np.sin(th)) / th**3
    return np.eye(3) - a * k + b * (k @ k)


def _np_jr_inv(w):
    th = np.linalg.norm(w)
    k = _np_hat(w)
    c = 1.0 / 12.0 + th * th / 720.0 if th < 1e-4 else 1.0 / (th * th) - (1.0 + np.cos(th)) / (2.0 * th * np.sin(th))
    return np.eye(3) + 0.5 * k + c * (k @ k)


def numpy_predict(s, P, gyro, accel, h, q):
    """One propagation step, dense numpy (same discretisation as ``vitlctl.core.dkf.predict``)."""
    n = P.shape[0]
    r = s[0:9].reshape(3, 3)
    wb, ab = gyro - s[18:21], accel - s[15:18]
    e = _np_exp(0.5 * h * wb)
    a_s = r @ e @ ab - G * E3
    out = s.copy()
    out[0:9] = (r @ e @ e).reshape(9)
    out[9:12] = s[9:12] + h * s[12:15] + 0.5 * h * h * a_s
    out[12:15] = s[12:15] + h * a_s
    m_th, m_a = -r @ _np_hat(e @ ab), -r @ e
    F = np.eye(n)
    F[0:3, 0:3] = (e @ e).T
    F[3:6, 0:3] = 0.5 * h * h * m_th
    F[3:6, 6:9] = h * np.eye(3)
    F[3:6, 9:12] = 0.5 * h * h * m_a
    F[6:9, 0:3] = h * m_th
    F[6:9, 9:12] = h * m_a
    Q = np.zeros((n, n))
    i3 = np.eye(3)
    Q[0:3, 0:3] = q[0] * h * i3
    Q[3:6, 3:6] = 0.25 * h**3 * q[1] * i3
    Q[3:6, 6:9] = Q[6:9, 3:6] = 0.5 * h * h * q[1] * i3
    Q[6:9, 6:9] = q[1] * h * i3
    Q[9:12, 9:12] = q[3] * h * i3
    if n == 15:
        m_g = 0.5 * h * r @ e @ _np_hat(ab) @ _np_jr(0.5 * h * wb)
        F[0:3, 12:15] = -h * _np_jr(h * wb)
        F[3:6, 12:15] = 0.5 * h * h * m_g
        F[6:9, 12:15] = h * m_g
        Q[12:15, 12:15] = q[2] * h * i3
    P = F @ P @ F.T + Q
    return out, 0.5 * (P + P.T)


def numpy_update(s, P, z_p, z_R, cov, R_BC, p_BC):
    """EKF pose update, dense numpy with an explicit inverse and the Joseph form."""
    n = P.shape[0]
    r = s[0:9].reshape(3, 3)
    rc = r @ R_BC
    rth = _np_log(rc.T @ z_R)
    res = np.concatenate([z_p - (s[9:12] + r @ p_BC), rth])
    H = np.zeros((6, n))
    H[0:3, 0:3] = -r @ _np_hat(p_BC)
    H[0:3, 3:6] = np.eye(3)
    H[3:6, 0:3] = _np_jr_inv(-rth) @ R_BC.T
    S = H @ P @ H.T + cov
    S_inv = np.linalg.inv(S)
    K = P @ H.T @ S_inv
    d = K @ res
    A = np.eye(n) - K @ H
    P = A @ P @ A.T + K @ cov @ K.T
    out = s.copy()
    out[0:9] = (r @ _np_exp(d[0:3])).reshape(9)
    out[9:18] += d[3:12]
    if n == 15:
        out[18:21] += d[12:15]
    return out, 0.5 * (P + P.T), float(res @ S_inv @ res)


def numpy_delayed_update(t_hist, u_hist, s_hist, P_hist, t_m, z_p, z_R, cov, R_BC, p_BC, q):
    """Exact delayed update the straightforward way: restore, partial step, update, re-propagate to now.

    ``*_hist`` is the filter's history, oldest first (``DelayedKalmanFilter.history``).
    Assumes no other accepted fix lies after t_m.  Returns ``(state, P, nis)`` at the newest time.
    """
    k = int(np.searchsorted(t_hist, t_m, side="right")) - 1
    s, P = s_hist[k].copy(), P_hist[k].copy()
    last = len(t_hist) - 1

    def seg(i, a, b):
        alpha = (0.5 * (a + b) - t_hist[i]) / (t_hist[i + 1] - t_hist[i])
        u = u_hist[i] + alpha * (u_hist[i + 1] - u_hist[i])
        return u[0:3], u[3:6], b - a

    if t_m > t_hist[k]:
        s, P = numpy_predict(s, P, *seg(k, t_hist[k], t_m), q)
    s, P, nis_val = numpy_update(s, P, z_p, z_R, cov, R_BC, p_BC)
    if k < last:
        s, P = numpy_predict(s, P, *seg(k, t_m, t_hist[k + 1]), q)
    for i in range(k + 1, last):
        s, P = numpy_predict(s, P, *seg(i, t_hist[i], t_hist[i + 1]), q)
    return s, P, nis_val


# ---------------------------------------------------------------- the benchmark


def _pct(xs_ns, p):
    return float(np.percentile(np.asarray(xs_ns, dtype=float), p) / 1e3)


def bench_dkf(
    delays_s=(0.05, 0.55, 5.5),
    rate_hz: float = 200.0,
    repeats: int = 100,
    seed: int = 0,
    fix_rate_hz: float = 5.0,
    baseline_repeats: int = 10,
    modes=("delayed", "naive"),
    estimate_gyro_bias: bool = False,
    progress=None,
) -> dict:
    """Time the filter's IMU step and fix update for each delay and mode, beside the numpy baseline.

    ``progress(done, total, line)`` after each timed round (outside what is timed).

    Returns ``{"rows": [...], ...}``; each row has ``delay_s, mode,
    imu_step_us_median/_p99, update_us_median/_p99,
    baseline_update_us_median/_p99, speedup_vs_baseline`` and the number of
    re-propagated IMU steps.  Times are wall-clock microseconds per call from
    Python (what the flight loop pays: validation, dispatch and kernel).
    """
    from vitlctl.estimation.dkf import DelayedKalmanFilter

    h = 1.0 / rate_hz
    rng = np.random.default_rng(seed)
    T_BC = Pose(camera_rotation_forward(20.0), np.array([0.1, 0.0, -0.05]))
    fix_cov = np.diag([0.05**2] * 3 + [np.deg2rad(2.0) ** 2] * 3)
    x_true = np.array([0.0, 0.0, 1.0])
    p_cam = x_true + T_BC.p  # level hover: R_SB = I
    n = dkf.N_ERR_GYRO_BIAS if estimate_gyro_bias else dkf.N_ERR
    P0 = np.diag(([0.03**2] * 3 + [0.1**2] * 6 + [0.02**2] * 3 + [1e-3**2] * 3)[:n])
    sg, sa, _, _ = VN100.per_sample(rate_hz)
    steps_between = max(1, int(round(rate_hz / fix_rate_hz)))

    def imu_at(t):
        return ImuSample(t, sg * rng.standard_normal(3), G * E3 + sa * rng.standard_normal(3))

    def fix_at(t):
        p = p_cam + 0.05 * rng.standard_normal(3)
        return PoseMeasurement(t, p, T_BC.R, fix_cov, "bench", 0)

    rows = []
    rounds, done = len(delays_s) * len(modes) * (repeats + 1), 0
    for delay in delays_s:
        tau = float(delay) + 3.0 * h
        baseline_ns: list[int] = []
        mode_rows = []
        for mode in modes:
            f = DelayedKalmanFilter(
                imu_noise=VN100, T_BC=T_BC, default_fix_cov=fix_cov, state0=dkf.make_state(x=x_true), P0=P0,
                estimate_gyro_bias=estimate_gyro_bias, mode=mode, tau_max_s=tau, imu_rate_hz=rate_hz,
                gate_probability=None,
            )
            k = 0
            for _ in range(int(math.ceil(tau * rate_hz)) + 2):  # fill the window
                f.predict(imu_at(k * h))
                k += 1
            step_ns, update_ns = [], []
            for rep in range(repeats + 1):  # the first round warms caches and is not counted
                for _ in range(steps_between):
                    imu = imu_at(k * h)
                    t0 = time.perf_counter_ns()
                    f.predict(imu)
                    dt_ns = time.perf_counter_ns() - t0
                    if rep:
                        step_ns.append(dt_ns)
                    k += 1
                t_m = f.t - delay - 0.37 * h  # between two IMU samples
                fix = fix_at(t_m)
                snap = f.history() if mode == "delayed" and rep and len(baseline_ns) < baseline_repeats else None
                t0 = time.perf_counter_ns()
                out = f.fuse(fix)
                dt_ns = time.perf_counter_ns() - t0
                if not out.applied:
                    raise RuntimeError(f"bench fix not applied: {out}")
                if rep:
                    update_ns.append(dt_ns)
                if snap is not None:
                    t_hist, u_hist, s_hist, P_hist = snap
                    t0 = time.perf_counter_ns()
                    numpy_delayed_update(
                        t_hist, u_hist, s_hist, P_hist, t_m, fix.p, fix.R, fix.cov, f.R_BC, f.p_BC, f.q
                    )
                    baseline_ns.append(time.perf_counter_ns() - t0)
                done += 1
                if progress is not None:
                    progress(done, rounds, f"delay {delay:g} s, {mode}: round {rep}/{repeats}")
            mode_rows.append((mode, step_ns, update_ns))
        if not baseline_ns:  # no delayed mode asked for: time the baseline on a fresh history
            raise ValueError("bench_dkf needs 'delayed' among the modes for its baseline")
        base_med = _pct(baseline_ns, 50)
        for mode, step_ns, update_ns in mode_rows:
            upd_med = _pct(update_ns, 50)
            rows.append(
                {
                    "delay_s": float(delay),
                    "mode": mode,
                    "imu_step_us_median": _pct(step_ns, 50),
                    "imu_step_us_p99": _pct(step_ns, 99),
                    "update_us_median": upd_med,
                    "update_us_p99": _pct(update_ns, 99),
                    "baseline_update_us_median": base_med,
                    "baseline_update_us_p99": _pct(baseline_ns, 99),
                    "speedup_vs_baseline": base_med / upd_med,
                    "repropagated_steps": int(math.ceil(delay * rate_hz)) if mode == "delayed" else 0,
                    "target_update_us": TARGETS_US.get(float(delay)),
                }
            )
    return {
        "rate_hz": rate_hz,
        "fix_rate_hz": fix_rate_hz,
        "error_state_dim": n,
        "repeats": repeats,
        "baseline_repeats": baseline_repeats,
        "seed": seed,
        "rows": rows,
    }


def bench_table(result: dict):
    """A rich Table of ``bench_dkf``'s result."""
    from rich.table import Table

    t = Table(title=f"DKF cost at {result['rate_hz']:g} Hz IMU, {result['error_state_dim']}-state (us per call)")
    for col in ("delay [s]", "mode", "IMU step med", "p99", "update med", "p99", "numpy med", "p99", "speedup",
                "target"):
        t.add_column(col, justify="right")
    for r in result["rows"]:
        tgt = r["target_update_us"]
        ok = "" if tgt is None else ("ok" if r["update_us_p99"] < tgt else "MISSED") + f" <{tgt:g}"
        t.add_row(
            f"{r['delay_s']:g}", r["mode"], f"{r['imu_step_us_median']:.1f}", f"{r['imu_step_us_p99']:.1f}",
            f"{r['update_us_median']:.1f}", f"{r['update_us_p99']:.1f}", f"{r['baseline_update_us_median']:.0f}",
            f"{r['baseline_update_us_p99']:.0f}", f"{r['speedup_vs_baseline']:.1f}x", ok,
        )
    return t


def print_bench_table(result: dict, console=None) -> None:
    """Print ``bench_table(result)`` to a rich Console (a new one by default)."""
    from rich.console import Console

    (console or Console()).print(bench_table(result))

"""Delayed Kalman filter (DKF) core: an error-state EKF on SO(3) x R^9 (x R^3).  Pure and compiled.

Nominal state
-------------
One flat float64 array of length ``STATE_DIM = 21`` (see ``make_state``):

====== ====== ======================================================
slice  symbol meaning
====== ====== ======================================================
0:9    R      attitude R_SB (body to ship), row-major 3x3
9:12   x      p_SB, position of the body in S [m]
12:15  v      velocity in S [m/s]
15:18  b_a    accelerometer bias, body frame [m/s^2]
18:21  b_g    gyro bias, body frame [rad/s]
====== ====== ======================================================

The gyro bias slots are always present; they are *estimated* only when the
covariance is 15x15, otherwise they hold a fixed (calibrated, usually zero)
value.

Error state
-----------
``n = P.shape[0]`` is 12 or 15: ``[dtheta, dx, dv, db_a (, db_g)]`` with
``R = R_hat exp(dtheta)`` (right, body-side perturbation, ``vitlctl.frames``),
``x = x_hat + dx`` and so on.

Discretisation (one step of length h with held inputs w, a)
-----------------------------------------------------------
With ``w_b = w - b_g``, ``a_b = a - b_a`` and the half-step rotation
``E = exp(w_b h / 2)``::

    R+ = R E E                        (= R exp(w_b h))
    a_S = R E a_b - G e3              (specific force rotated at mid-step)
    v+ = v + a_S h
    x+ = x + v h + a_S h^2 / 2
    b+ = b

Rotating the specific force with the mid-step attitude makes the scheme second
order; rotating it with R alone leaves an O(|w| h |a|) error per step, which is
about 1 cm/s^2 at 0.5 rad/s and 200 Hz - larger than the accelerometer noise.

Which input a step uses is the caller's choice; the ring-buffer kernels here
interpolate the IMU linearly between samples and give each (sub-)step the
interpolant's mean over it (``interval_input``), i.e. its mid-step value.

Process noise: continuous white-noise densities (gyro, accel) and bias
random-walk densities, turned into a step of length h as the sample-and-hold
IMU model produces them: ``Q_thth = s_g^2 h I``, ``Q_vv = s_a^2 h I``,
``Q_xv = s_a^2 h^2/2 I``, ``Q_xx = s_a^2 h^3/4 I``, ``Q_ba = s_ba^2 h I``,
``Q_bg = s_bg^2 h I``.  Terms of higher order in h (gyro noise into velocity
through the mid-step attitude, bias walk into velocity) are dropped.

Measurement: a camera pose fix ``(z_p = p_SC, z_R = R_SC)`` with covariance of
``[dp (S), dtheta (right perturbation, camera frame)]``, modelled as
``h(state) = (x + R p_BC, R R_BC)`` with the residual
``r = [z_p - (x + R p_BC), log((R R_BC)^T z_R)]``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from vitlctl.core import so3
from vitlctl.frames import G

STATE_DIM = 21
R_SLICE = slice(0, 9)
X_SLICE = slice(9, 12)
V_SLICE = slice(12, 15)
BA_SLICE = slice(15, 18)
BG_SLICE = slice(18, 21)

# Error-state offsets.
ERR_THETA, ERR_X, ERR_V, ERR_BA, ERR_BG = 0, 3, 6, 9, 12
N_ERR = 12
N_ERR_GYRO_BIAS = 15

# Status codes returned by the fusion kernels.
APPLIED = 0
GATED = 1
OUT_OF_BUFFER = 2
AHEAD_OF_BUFFER = 3


def make_state(R=None, x=None, v=None, bias_accel=None, bias_gyro=None) -> np.ndarray:
    """Assemble a flat nominal state (defaults: identity attitude, zeros)."""
    s = np.zeros(STATE_DIM)
    s[R_SLICE] = (np.eye(3) if R is None else np.asarray(R, dtype=float)).reshape(9)
    for sl, val in ((X_SLICE, x), (V_SLICE, v), (BA_SLICE, bias_accel), (BG_SLICE, bias_gyro)):
        if val is not None:
            s[sl] = val
    return s


def pack_noise(gyro_noise_density, accel_noise_density, gyro_bias_walk, accel_bias_walk) -> np.ndarray:
    """Continuous-time IMU densities -> the ``q`` array the kernels take (squared densities).

    Units: rad/s/sqrt(Hz), m/s^2/sqrt(Hz), rad/s^2/sqrt(Hz), m/s^3/sqrt(Hz).
    """
    return np.array(
        [gyro_noise_density**2, accel_noise_density**2, gyro_bias_walk**2, accel_bias_walk**2], dtype=np.float64
    )


# ---------------------------------------------------------------- small helpers


@njit(cache=True)
def _mm3(a, b, out):
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]


@njit(cache=True)
def _rot_of(s, out):
    for i in range(3):
        for j in range(3):
            out[i, j] = s[3 * i + j]


@njit(cache=True)
def _symmetrize(P):
    n = P.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            m = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = m
            P[j, i] = m


@njit(cache=True)
def interval_input(u0, u1, t0, t1, a, b):
    """Mean over [a, b] of the IMU signal interpolated linearly between ``u0`` at t0 and ``u1`` at t1.

    ``t0 <= a < b <= t1``; ``u`` is any vector (here ``[gyro, accel]``).  For a
    full step ``a = t0, b = t1`` this is the trapezoid ``(u0 + u1) / 2``.
    """
    out = np.empty(u0.shape[0])
    _interval_input_into(u0, u1, t0, t1, a, b, out)
    return out


@njit(cache=True)
def _interval_input_into(u0, u1, t0, t1, a, b, out):
    alpha = (0.5 * (a + b) - t0) / (t1 - t0)
    for i in range(u0.shape[0]):
        out[i] = u0[i] + alpha * (u1[i] - u0[i])


# ---------------------------------------------------------------- propagation


@njit(cache=True)
def _apply_f(X, out, phi, b_th, m_th, m_a, m_g, h, n):
    """out = F @ X for the block-sparse transition F of one step (X may be a transposed view).

    Rows of F:  dtheta+ = phi dtheta + b_th db_g;  b = m_th dtheta + m_a db_a + m_g db_g;
    dv+ = dv + h b;  dx+ = dx + h dv + h^2/2 b;  biases unchanged.
    """
    hh = 0.5 * h * h
    for c in range(n):
        t0 = X[0, c]
        t1 = X[1, c]
        t2 = X[2, c]
        a0 = X[9, c]
        a1 = X[10, c]
        a2 = X[11, c]
        if n == 15:
            g0 = X[12, c]
            g1 = X[13, c]
            g2 = X[14, c]
        else:
            g0 = 0.0
            g1 = 0.0
            g2 = 0.0
        for i in range(3):
            yth = phi[i, 0] * t0 + phi[i, 1] * t1 + phi[i, 2] * t2
            bb = m_th[i, 0] * t0 + m_th[i, 1] * t1 + m_th[i, 2] * t2 + m_a[i, 0] * a0 + m_a[i, 1] * a1 + m_a[i, 2] * a2
            if n == 15:
                yth += b_th[i, 0] * g0 + b_th[i, 1] * g1 + b_th[i, 2] * g2
                bb += m_g[i, 0] * g0 + m_g[i, 1] * g1 + m_g[i, 2] * g2
                out[12 + i, c] = X[12 + i, c]
            xv = X[6 + i, c]
            out[i, c] = yth
            out[3 + i, c] = X[3 + i, c] + h * xv + hh * bb
            out[6 + i, c] = xv + h * bb
            out[9 + i, c] = X[9 + i, c]


@njit(cache=True)
def _mm_hat(a, c, out):
    """out = a @ hat(c) without forming hat(c)."""
    for i in range(3):
        out[i, 0] = a[i, 1] * c[2] - a[i, 2] * c[1]
        out[i, 1] = a[i, 2] * c[0] - a[i, 0] * c[2]
        out[i, 2] = a[i, 0] * c[1] - a[i, 1] * c[0]


# Scratch layout of the (W_MATS, 3, 3) workspace the step kernels share (no allocation per step).
_W_R, _W_RE, _W_E2, _W_PHI, _W_MTH, _W_MA, _W_BTH, _W_MG, _W_TMP = range(9)
W_MATS = 9


@njit(cache=True)
def _step_into(s, gyro, accel, h, n, s_out, w):
    """Nominal-state step into ``s_out``; the Jacobian blocks land in the workspace ``w`` (W_MATS x 3 x 3)."""
    half = 0.5 * h
    wh = np.empty(3)
    ab = np.empty(3)
    for i in range(3):
        wh[i] = (gyro[i] - s[18 + i]) * half
        ab[i] = accel[i] - s[15 + i]
    e = so3.exp(wh)  # exp(w_b h / 2)
    r = w[_W_R]
    re = w[_W_RE]
    e2 = w[_W_E2]
    _rot_of(s, r)
    _mm3(r, e, re)
    _mm3(e, e, e2)
    ea0 = e[0, 0] * ab[0] + e[0, 1] * ab[1] + e[0, 2] * ab[2]
    ea1 = e[1, 0] * ab[0] + e[1, 1] * ab[1] + e[1, 2] * ab[2]
    ea2 = e[2, 0] * ab[0] + e[2, 1] * ab[1] + e[2, 2] * ab[2]
    hh = 0.5 * h * h
    for i in range(3):
        a_s = r[i, 0] * ea0 + r[i, 1] * ea1 + r[i, 2] * ea2
        if i == 2:
            a_s -= G
        for j in range(3):
            s_out[3 * i + j] = re[i, 0] * e[0, j] + re[i, 1] * e[1, j] + re[i, 2] * e[2, j]  # R E E
        s_out[9 + i] = s[9 + i] + h * s[12 + i] + hh * a_s
        s_out[12 + i] = s[12 + i] + h * a_s
    for i in range(15, STATE_DIM):
        s_out[i] = s[i]

    # phi = exp(w_b h)^T; m_th = -R E [a_b]x E^T = -R [E a_b]x; m_a = -R E.
    phi = w[_W_PHI]
    m_th = w[_W_MTH]
    m_a = w[_W_MA]
    ea = np.empty(3)
    ea[0] = -ea0
    ea[1] = -ea1
    ea[2] = -ea2
    _mm_hat(r, ea, m_th)
    for i in range(3):
        for j in range(3):
            phi[i, j] = e2[j, i]
            m_a[i, j] = -re[i, j]
    if n == 15:
        # exp((w_b - db_g) h) ~ exp(w_b h) exp(-Jr(w_b h) h db_g), and likewise at the half step.
        b_th = w[_W_BTH]
        m_g = w[_W_MG]
        tmp = w[_W_TMP]
        jr = so3.right_jacobian(2.0 * wh)
        jr_half = so3.right_jacobian(wh)
        _mm_hat(re, ab, tmp)
        _mm3(tmp, jr_half, m_g)
        for i in range(3):
            for j in range(3):
                b_th[i, j] = -h * jr[i, j]
                m_g[i, j] *= half


@njit(cache=True)
def _propagate_into(s, P, gyro, accel, h, q, s_out, P_out, Y, w):
    """One step of length ``h`` with held inputs: writes ``s_out`` and ``P_out``.

    ``Y`` (n x n) and ``w`` (W_MATS x 3 x 3) are scratch; ``s_out``/``P_out`` must not alias ``s``/``P``.
    """
    n = P.shape[0]
    _step_into(s, gyro, accel, h, n, s_out, w)
    phi, b_th, m_th, m_a, m_g = w[_W_PHI], w[_W_BTH], w[_W_MTH], w[_W_MA], w[_W_MG]
    _apply_f(P, Y, phi, b_th, m_th, m_a, m_g, h, n)
    _apply_f(Y.T, P_out, phi, b_th, m_th, m_a, m_g, h, n)  # F (F P)^T = F P F^T
    _symmetrize(P_out)
    qa = q[1] * h
    for i in range(3):
        P_out[i, i] += q[0] * h
        P_out[3 + i, 3 + i] += 0.25 * h * h * qa
        P_out[3 + i, 6 + i] += 0.5 * h * qa
        P_out[6 + i, 3 + i] += 0.5 * h * qa
        P_out[6 + i, 6 + i] += qa
        P_out[9 + i, 9 + i] += q[3] * h
        if n == 15:
            P_out[12 + i, 12 + i] += q[2] * h


@njit(cache=True)
def predict(s, P, gyro, accel, dt, q):
    """Propagate ``(state, P)`` by ``dt`` seconds with gyro [rad/s] and accel [m/s^2] held over the step.

    ``q`` is ``pack_noise(...)``.  Returns new ``(state, P)``; the inputs are not modified.
    """
    s_out = np.empty(STATE_DIM)
    P_out = np.empty_like(P)
    Y = np.empty_like(P)
    w = np.zeros((W_MATS, 3, 3))
    _propagate_into(s, P, gyro, accel, dt, q, s_out, P_out, Y, w)
    return s_out, P_out


@njit(cache=True)
def transition(s, gyro, accel, dt, n):
    """The dense n x n error-state transition F of one ``predict`` step (for tests and baselines)."""
    s_out = np.empty(STATE_DIM)
    w = np.zeros((W_MATS, 3, 3))
    _step_into(s, gyro, accel, dt, n, s_out, w)
    F = np.empty((n, n))
    _apply_f(np.eye(n), F, w[_W_PHI], w[_W_BTH], w[_W_MTH], w[_W_MA], w[_W_MG], dt, n)
    return F


# ---------------------------------------------------------------- measurement


@njit(cache=True)
def _chol6(S, L):
    """Cholesky of a 6x6 SPD matrix into L (lower).  Returns False if S is not positive definite."""
    for i in range(6):
        for j in range(i + 1):
            acc = S[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            if i == j:
                if not acc > 0.0:
                    return False
                L[i, i] = math.sqrt(acc)
            else:
                L[i, j] = acc / L[j, j]
        for j in range(i + 1, 6):
            L[i, j] = 0.0
    return True


@njit(cache=True)
def _chol_solve6(L, b, out):
    """Solve (L L^T) out = b for a 6-vector."""
    y = np.empty(6)
    for i in range(6):
        acc = b[i]
        for k in range(i):
            acc -= L[i, k] * y[k]
        y[i] = acc / L[i, i]
    for i in range(5, -1, -1):
        acc = y[i]
        for k in range(i + 1, 6):
            acc -= L[k, i] * out[k]
        out[i] = acc / L[i, i]


@njit(cache=True)
def measurement_model(s, R_BC, p_BC):
    """Predicted camera pose ``(p_SC, R_SC) = (x + R p_BC, R R_BC)``: the one place the extrinsic enters."""
    r = np.empty((3, 3))
    _rot_of(s, r)
    p = np.empty(3)
    for i in range(3):
        p[i] = s[9 + i] + r[i, 0] * p_BC[0] + r[i, 1] * p_BC[1] + r[i, 2] * p_BC[2]
    rc = np.empty((3, 3))
    _mm3(r, R_BC, rc)
    return p, rc


@njit(cache=True)
def _innovation_into(s, P, z_p, z_R, cov, R_BC, p_BC, r, H, L):
    """Residual r (6), Jacobian H (6 x n) with r(d) ~ r - H d, and chol(S) into L.  Returns NIS (inf if S is not PD)."""
    n = P.shape[0]
    rot = np.empty((3, 3))
    _rot_of(s, rot)
    p_pred, rc = measurement_model(s, R_BC, p_BC)
    for i in range(3):
        r[i] = z_p[i] - p_pred[i]
    rel = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            rel[i, j] = rc[0, i] * z_R[0, j] + rc[1, i] * z_R[1, j] + rc[2, i] * z_R[2, j]
    rth = so3.log(rel)
    for i in range(3):
        r[3 + i] = rth[i]
    for i in range(6):
        for j in range(n):
            H[i, j] = 0.0
    # position: x + R exp(dth) p_BC ~ x + R p_BC - R [p_BC]x dth
    a = np.empty((3, 3))
    _mm3(rot, so3.hat(p_BC), a)
    # attitude: log(exp(-R_BC^T dth) exp(r)) ~ r - Jl^-1(r) R_BC^T dth, and Jl^-1(r) = Jr^-1(-r)
    jli = so3.right_jacobian_inv(-rth)
    b = np.empty((3, 3))
    _mm3(jli, R_BC.T, b)
    for i in range(3):
        H[i, 3 + i] = 1.0
        for j in range(3):
            H[i, j] = -a[i, j]
            H[3 + i, j] = b[i, j]
    # S = H P H^T + cov, with H zero outside columns 0:6
    hp = np.zeros((6, n))
    for i in range(6):
        for k in range(6):
            hik = H[i, k]
            if hik != 0.0:
                for j in range(n):
                    hp[i, j] += hik * P[k, j]
    S = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            acc = cov[i, j]
            for k in range(6):
                acc += hp[i, k] * H[j, k]
            S[i, j] = acc
    for i in range(6):
        for j in range(i + 1, 6):
            m = 0.5 * (S[i, j] + S[j, i])
            S[i, j] = m
            S[j, i] = m
    if not _chol6(S, L):
        return np.inf
    x = np.empty(6)
    _chol_solve6(L, r, x)
    nis_val = 0.0
    for i in range(6):
        nis_val += r[i] * x[i]
    return nis_val


@njit(cache=True)
def _apply_update_into(s, P, r, H, L, cov, s_out, P_out):
    """Kalman gain from chol(S), Joseph-form covariance, and injection of the correction on the manifold."""
    n = P.shape[0]
    pht = np.zeros((n, 6))
    for i in range(n):
        for j in range(6):
            acc = 0.0
            for k in range(6):
                acc += P[i, k] * H[j, k]
            pht[i, j] = acc
    K = np.empty((n, 6))
    row = np.empty(6)
    kr = np.empty(6)
    for i in range(n):
        for j in range(6):
            row[j] = pht[i, j]
        _chol_solve6(L, row, kr)  # K = P H^T S^-1, one row at a time (S symmetric)
        for j in range(6):
            K[i, j] = kr[j]
    d = np.zeros(n)
    for i in range(n):
        for j in range(6):
            d[i] += K[i, j] * r[j]
    # Joseph form, P+ = (I - K H) P (I - K H)^T + K cov K^T: it stays symmetric positive
    # semi-definite under round-off and for any gain, unlike (I - K H) P.  With H zero
    # outside columns 0:6 it is computed as B = P - K (H P), C = B H^T, P+ = B + (K cov - C) K^T.
    hp = np.zeros((6, n))
    for i in range(6):
        for k in range(6):
            hik = H[i, k]
            if hik != 0.0:
                for j in range(n):
                    hp[i, j] += hik * P[k, j]
    for i in range(n):
        for j in range(n):
            acc = P[i, j]
            for k in range(6):
                acc -= K[i, k] * hp[k, j]
            P_out[i, j] = acc  # B
    dm = np.empty((n, 6))
    for i in range(n):
        for j in range(6):
            acc = 0.0
            for k in range(6):
                acc += K[i, k] * cov[k, j] - P_out[i, k] * H[j, k]
            dm[i, j] = acc  # K cov - B H^T
    for i in range(n):
        for j in range(n):
            acc = P_out[i, j]
            for k in range(6):
                acc += dm[i, k] * K[j, k]
            P_out[i, j] = acc
    _symmetrize(P_out)
    rot = np.empty((3, 3))
    _rot_of(s, rot)
    rn = np.empty((3, 3))
    _mm3(rot, so3.exp(d[0:3]), rn)
    for i in range(3):
        for j in range(3):
            s_out[3 * i + j] = rn[i, j]
        s_out[9 + i] = s[9 + i] + d[3 + i]
        s_out[12 + i] = s[12 + i] + d[6 + i]
        s_out[15 + i] = s[15 + i] + d[9 + i]
        s_out[18 + i] = s[18 + i] + (d[12 + i] if n == 15 else 0.0)


@njit(cache=True)
def innovation(s, P, z_p, z_R, cov, R_BC, p_BC):
    """Residual r (6), its Jacobian H (6 x n) w.r.t. the error state, S = H P H^T + cov, and NIS = r^T S^-1 r."""
    n = P.shape[0]
    r = np.empty(6)
    H = np.empty((6, n))
    L = np.zeros((6, 6))
    nis_val = _innovation_into(s, P, z_p, z_R, cov, R_BC, p_BC, r, H, L)
    return r, H, H @ P @ H.T + cov, nis_val


@njit(cache=True)
def update(s, P, z_p, z_R, cov, R_BC, p_BC):
    """EKF update with a camera pose fix ``(z_p = p_SC, z_R = R_SC, cov 6x6)``.

    Returns new ``(state, P, nis)``; the inputs are not modified.
    """
    n = P.shape[0]
    r = np.empty(6)
    H = np.empty((6, n))
    L = np.zeros((6, 6))
    nis_val = _innovation_into(s, P, z_p, z_R, cov, R_BC, p_BC, r, H, L)
    s_out = s.copy()
    P_out = P.copy()
    if np.isfinite(nis_val):
        _apply_update_into(s, P, r, H, L, cov, s_out, P_out)
    return s_out, P_out, nis_val


def zero_velocity_update(s, P, sigma_v):
    """The resting update: a measurement that the velocity (in S) is zero, with sigma ``sigma_v`` [m/s] per axis.

    Returns ``(state, P, nis)`` (3 dof NIS of the innovation ``0 - v``); the inputs are not modified.  Linear in
    the error state (``H`` picks its velocity block, columns 6:9), Joseph-form covariance, and the correction
    injected as a fix's is (attitude on the manifold, the rest added).
    """
    n = P.shape[0]
    H = np.zeros((3, n))
    H[:, 6:9] = np.eye(3)
    Rv = np.eye(3) * float(sigma_v) ** 2
    r = -np.asarray(s[V_SLICE], dtype=float)
    S = H @ P @ H.T + Rv
    K = np.linalg.solve(S, H @ P).T  # P H^T S^-1 (S and P symmetric)
    nis_val = float(r @ np.linalg.solve(S, r))
    d = K @ r
    A = np.eye(n) - K @ H
    P_out = A @ P @ A.T + K @ Rv @ K.T
    P_out = 0.5 * (P_out + P_out.T)
    s_out = np.array(s, dtype=float, copy=True)
    s_out[R_SLICE] = (s[R_SLICE].reshape(3, 3) @ so3.exp(np.ascontiguousarray(d[0:3]))).reshape(9)
    s_out[X_SLICE] = s[X_SLICE] + d[3:6]
    s_out[V_SLICE] = s[V_SLICE] + d[6:9]
    s_out[15:18] = s[15:18] + d[9:12]
    if n == 15:
        s_out[18:21] = s[18:21] + d[12:15]
    return s_out, P_out, nis_val


FIX_OK, FIX_NONFINITE, FIX_BAD_ROTATION, FIX_BAD_COVARIANCE, FIX_NO_COVARIANCE = range(5)


@njit(cache=True)
def check_fix(z_p, z_R, cov, rotation_tol):
    """Validate a fix: ``FIX_OK``, ``FIX_NONFINITE`` (NaN/inf anywhere), ``FIX_BAD_ROTATION``
    (``|R^T R - I| > rotation_tol`` or det < 0), ``FIX_BAD_COVARIANCE`` (not symmetric positive
    definite) or ``FIX_NO_COVARIANCE`` (all zeros: the caller substitutes its default)."""
    for i in range(3):
        if not np.isfinite(z_p[i]):
            return FIX_NONFINITE
        for j in range(3):
            if not np.isfinite(z_R[i, j]):
                return FIX_NONFINITE
    zero = True
    big = 0.0
    for i in range(6):
        for j in range(6):
            c = cov[i, j]
            if not np.isfinite(c):
                return FIX_NONFINITE
            if c != 0.0:
                zero = False
            big = max(big, abs(c))
    for i in range(3):
        for j in range(3):
            g = z_R[0, i] * z_R[0, j] + z_R[1, i] * z_R[1, j] + z_R[2, i] * z_R[2, j]
            if abs(g - (1.0 if i == j else 0.0)) > rotation_tol:
                return FIX_BAD_ROTATION
    det = (
        z_R[0, 0] * (z_R[1, 1] * z_R[2, 2] - z_R[1, 2] * z_R[2, 1])
        - z_R[0, 1] * (z_R[1, 0] * z_R[2, 2] - z_R[1, 2] * z_R[2, 0])
        + z_R[0, 2] * (z_R[1, 0] * z_R[2, 1] - z_R[1, 1] * z_R[2, 0])
    )
    if det <= 0.0:
        return FIX_BAD_ROTATION
    if zero:
        return FIX_NO_COVARIANCE
    for i in range(6):
        for j in range(i + 1, 6):
            if abs(cov[i, j] - cov[j, i]) > 1e-9 * big:
                return FIX_BAD_COVARIANCE
    L = np.zeros((6, 6))
    if not _chol6(cov, L):
        return FIX_BAD_COVARIANCE
    return FIX_OK


# ---------------------------------------------------------------- consistency


def state_error(s_true: np.ndarray, s_est: np.ndarray, n: int = N_ERR) -> np.ndarray:
    """Error-state vector ``true (-) estimate``: ``[log(R_est^T R_true), dx, dv, db_a (, db_g)]``."""
    e = np.empty(n)
    e[0:3] = so3.log(s_est[R_SLICE].reshape(3, 3).T @ s_true[R_SLICE].reshape(3, 3))
    e[3:12] = s_true[9:18] - s_est[9:18]
    if n == N_ERR_GYRO_BIAS:
        e[12:15] = s_true[BG_SLICE] - s_est[BG_SLICE]
    return e


def nees(error: np.ndarray, P: np.ndarray) -> float:
    """Normalised estimation error squared ``e^T P^-1 e`` (chi-square with len(e) dof if consistent)."""
    e = np.asarray(error, dtype=float)
    return float(e @ np.linalg.solve(P, e))


def nis(residual: np.ndarray, S: np.ndarray) -> float:
    """Normalised innovation squared ``r^T S^-1 r`` (chi-square with len(r) dof if consistent)."""
    r = np.asarray(residual, dtype=float)
    return float(r @ np.linalg.solve(S, r))


# ---------------------------------------------------------------- history ring buffer
#
# The stateful wrapper keeps, per IMU sample k (ring index), the time t_k, the
# sample u_k = [gyro, accel], and the estimate at t_k *before* any fix stamped in
# [t_k, t_{k+1}) ("pre-fix").  ``meta = [head, count]``: ring index of the newest
# entry and number of valid entries.  ``cur_s, cur_P`` is the current estimate at
# t_head, i.e. the head's pre-fix estimate with the fixes stamped exactly t_head
# applied.  Accepted fixes live in arrays sorted by capture time so that an older
# fix arriving late re-applies the newer ones during re-propagation.


@njit(cache=True)
def push_imu(buf_t, buf_u, buf_s, buf_P, meta, cur_s, cur_P, t, gyro, accel, q):
    """Append an IMU sample at ``t`` and propagate the current estimate to it.  Returns False if t is not newer."""
    cap = buf_t.shape[0]
    head = meta[0]
    count = meta[1]
    if count == 0:
        new = 0
    else:
        if not t > buf_t[head]:
            return False
        new = (head + 1) % cap
    buf_t[new] = t
    for i in range(3):
        buf_u[new, i] = gyro[i]
        buf_u[new, 3 + i] = accel[i]
    if count == 0:
        buf_s[new, :] = cur_s
        buf_P[new, :, :] = cur_P
    else:
        t0 = buf_t[head]
        u = np.empty(6)
        _interval_input_into(buf_u[head], buf_u[new], t0, t, t0, t, u)
        Y = np.empty_like(cur_P)
        w = np.zeros((W_MATS, 3, 3))
        _propagate_into(cur_s, cur_P, u[0:3], u[3:6], t - t0, q, buf_s[new], buf_P[new], Y, w)
        cur_s[:] = buf_s[new]
        cur_P[:, :] = buf_P[new]
    meta[0] = new
    meta[1] = min(count + 1, cap)
    return True


@njit(cache=True)
def _ring_find(buf_t, first, count, cap, t):
    """Largest logical index i with t_i <= t (the caller checks t >= oldest)."""
    lo = 0
    hi = count - 1
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if buf_t[(first + mid) % cap] <= t:
            lo = mid
        else:
            hi = mid - 1
    return lo


@njit(cache=True)
def fuse_delayed(
    buf_t, buf_u, buf_s, buf_P, meta, cur_s, cur_P, fix_t, fix_p, fix_R, fix_cov, n_fix,
    t_m, z_p, z_R, cov, R_BC, p_BC, q, gate_nis,
):
    """Apply a fix at its capture time ``t_m`` and re-propagate through the buffer to now (exact).

    Restores the pre-fix estimate at the last IMU time t_k <= t_m, propagates
    it by the partial step to t_m with the interpolated IMU input, updates, and
    re-propagates at the IMU's own steps (partial step to t_{k+1} first) through
    every later sample, rewriting the buffer.  The already accepted fixes
    (``fix_*[:n_fix]``, sorted by time) later than t_k are re-applied at their
    own times, each with its gain from the re-propagated covariance; a fix with
    the same stamp as an accepted one goes after it.

    The gate (``NIS > gate_nis``) is tested before anything is written, so a
    gated fix leaves the filter untouched.  Returns ``(status, nis)`` with
    status ``APPLIED``, ``GATED``, ``OUT_OF_BUFFER`` or ``AHEAD_OF_BUFFER``.
    """
    cap = buf_t.shape[0]
    head = meta[0]
    count = meta[1]
    if count == 0:
        return OUT_OF_BUFFER, np.nan
    first = (head - count + 1) % cap
    if t_m < buf_t[first]:
        return OUT_OF_BUFFER, np.nan
    if t_m > buf_t[head]:
        return AHEAD_OF_BUFFER, np.nan
    ik = _ring_find(buf_t, first, count, cap, t_m)
    pk = (first + ik) % cap
    t_k = buf_t[pk]
    j0 = np.searchsorted(fix_t[:n_fix], t_k, side="left")
    ins = np.searchsorted(fix_t[:n_fix], t_m, side="right")
    total = n_fix + 1

    n = cur_P.shape[0]
    s = buf_s[pk].copy()
    P = buf_P[pk].copy()
    s2 = np.empty(STATE_DIM)
    P2 = np.empty((n, n))
    Y = np.empty((n, n))
    w = np.zeros((W_MATS, 3, 3))
    r = np.empty(6)
    H = np.empty((6, n))
    L = np.zeros((6, 6))
    u = np.empty(6)
    tc = t_k
    m = j0
    nis_new = np.nan
    last = count - 1
    for i in range(ik, count):
        p_i = (first + i) % cap
        t_i = buf_t[p_i]
        if i > ik:
            buf_s[p_i, :] = s
            buf_P[p_i, :, :] = P
        if i < last:
            p_n = (first + i + 1) % cap
            t_n = buf_t[p_n]
        else:
            p_n = p_i
            t_n = np.inf
        while m < total:
            if m < ins:
                tf = fix_t[m]
                zp = fix_p[m]
                zr = fix_R[m]
                cv = fix_cov[m]
            elif m == ins:
                tf = t_m
                zp = z_p
                zr = z_R
                cv = cov
            else:
                tf = fix_t[m - 1]
                zp = fix_p[m - 1]
                zr = fix_R[m - 1]
                cv = fix_cov[m - 1]
            if tf >= t_n:
                break
            if tf > tc:
                _interval_input_into(buf_u[p_i], buf_u[p_n], t_i, t_n, tc, tf, u)
                _propagate_into(s, P, u[0:3], u[3:6], tf - tc, q, s2, P2, Y, w)
                s, s2 = s2, s
                P, P2 = P2, P
                tc = tf
            nis_val = _innovation_into(s, P, zp, zr, cv, R_BC, p_BC, r, H, L)
            if m == ins:
                nis_new = nis_val
                if not (nis_val <= gate_nis and np.isfinite(nis_val)):
                    return GATED, nis_val
            if np.isfinite(nis_val):
                _apply_update_into(s, P, r, H, L, cv, s2, P2)
                s, s2 = s2, s
                P, P2 = P2, P
            m += 1
        if i < last:
            _interval_input_into(buf_u[p_i], buf_u[p_n], t_i, t_n, tc, t_n, u)
            _propagate_into(s, P, u[0:3], u[3:6], t_n - tc, q, s2, P2, Y, w)
            s, s2 = s2, s
            P, P2 = P2, P
            tc = t_n
    cur_s[:] = s
    cur_P[:, :] = P
    return APPLIED, nis_new


@njit(cache=True)
def fuse_current(cur_s, cur_P, z_p, z_R, cov, R_BC, p_BC, gate_nis):
    """Apply a fix to the current estimate as if it were current (the naive ablation).  Returns (status, nis)."""
    n = cur_P.shape[0]
    r = np.empty(6)
    H = np.empty((6, n))
    L = np.zeros((6, 6))
    nis_val = _innovation_into(cur_s, cur_P, z_p, z_R, cov, R_BC, p_BC, r, H, L)
    if not (nis_val <= gate_nis and np.isfinite(nis_val)):
        return GATED, nis_val
    s2 = np.empty(STATE_DIM)
    P2 = np.empty((n, n))
    _apply_update_into(cur_s, cur_P, r, H, L, cov, s2, P2)
    cur_s[:] = s2
    cur_P[:, :] = P2
    return APPLIED, nis_val

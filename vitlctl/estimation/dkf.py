"""``DelayedKalmanFilter``: the thin stateful wrapper around ``vitlctl.core.dkf``.

It owns the history ring buffer (state, covariance and IMU sample per IMU
step, sized from ``tau_max_s``), the time-sorted list of accepted fixes, the
mode, and the rejection counters.  All maths is in the compiled core; this
module only validates inputs and calls one kernel per IMU sample and one per
fix.  No I/O, no clock: time comes in with the messages.

Modes
-----
``delayed``  exact: a fix stamped t_m is applied at t_m (IMU interpolated
             linearly between samples) and the filter re-propagates at the IMU's
             own steps to now, rewriting the history; accepted fixes newer than
             t_m are re-applied, so any arrival order of fixes inside the window
             gives the in-order result.
``naive``    the ablation: a fix is applied to the current estimate as if it
             had been captured now.

Reset after a gate lock-out
---------------------------
An over-confident filter that has drifted off gates every fix and never
recovers.  As PX4's EKF2 does for its aiding sources, after ``reset_gated_fixes``
consecutive gated fixes spanning at least ``reset_gated_s`` of capture time that
tell one story (their innovations follow a smooth trend in time within their
noise, as the error of a dead-reckoning filter does; wrong fixes scatter and
never make such a run), the filter is reset to the last of them: attitude and position become the fix's
body pose at its capture time (the dead-reckoned motion since then is carried
over rigidly), their covariance the fix's, inflated by ``reset_inflation``, with
the cross-covariances cleared; the velocity's variance is raised to at least
``reset_velocity_sigma_mps`` squared.  The reset is counted (``resets``) and
reported as a ``"reset"`` outcome; fixes captured before it are rejected as
``before_reset``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import chdtri  # chi2's quantile without importing scipy.stats (0.4 s a process)

from vitlctl.core import dkf
from vitlctl.core.sensors import ImuNoise
from vitlctl.frames import Pose
from vitlctl.messages import Estimate, ImuSample, PoseMeasurement

MODES = ("delayed", "naive")
REJECTION_CLASSES = (
    "not_started",  # no IMU sample yet: no time base to place the fix on
    "malformed",  # wrong shapes
    "nonfinite",  # NaN/inf in t, p, R or cov
    "bad_rotation",  # R not orthonormal with det +1 (within rotation_tol)
    "bad_covariance",  # cov not symmetric positive definite
    "stale",  # older than tau_max_s or than the oldest buffered IMU sample
    "future",  # stamped later than now + future_tolerance_s
    "gate",  # chi-square innovation gate
    "before_reset",  # captured before the last reset: the history it would be fused into was discarded
)


def chi2_quantile(p: float, dof: int) -> float:
    """The ``p`` quantile of chi-squared with ``dof`` degrees of freedom (``scipy.stats.chi2.ppf``)."""
    return float(chdtri(dof, 1.0 - p))


CHECK_REASON = {dkf.FIX_NONFINITE: "nonfinite", dkf.FIX_BAD_ROTATION: "bad_rotation",
                 dkf.FIX_BAD_COVARIANCE: "bad_covariance"}


@dataclass(frozen=True, slots=True)
class FuseOutcome:
    """What became of one pose fix."""

    status: str  # "applied", "rejected", "deferred" (stamped after the newest IMU sample: held for it) or "reset"
    reason: str  # rejection class (see REJECTION_CLASSES), "" unless rejected
    nis: float  # normalised innovation squared (6 dof); nan when not computed
    t: float  # capture time of the fix [s]
    delay_s: float  # filter time minus capture time when it was handled [s]

    @property
    def applied(self) -> bool:
        return self.status == "applied"


class DelayedKalmanFilter:
    """Error-state EKF of R_SB, p_SB, v (in S) and IMU biases with delayed, out-of-sequence pose fixes.

    The initial estimate ``(state0, P0)`` is taken to hold at the time of the
    first IMU sample.  ``state0`` is a flat state (``vitlctl.core.dkf.make_state``),
    ``P0`` the n x n error covariance (n = 15 with ``estimate_gyro_bias``, else 12;
    a length-n vector is read as its diagonal).  ``T_BC`` is the body-from-camera
    extrinsic, ``default_fix_cov`` (6x6, ``[dp (S), dtheta (C)]``) is used for fixes
    whose covariance is missing or all zeros.  ``gate_probability`` (None: no
    gate) sets the chi-square gate on the 6-dof NIS.  The history holds
    ``tau_max_s`` of samples at ``imu_rate_hz`` (plus 10 %); a faster IMU shortens
    it, and fixes older than what it holds are rejected as stale.
    """

    def __init__(
        self,
        *,
        imu_noise: ImuNoise,
        T_BC: Pose,
        default_fix_cov: np.ndarray,
        state0: np.ndarray,
        P0: np.ndarray,
        estimate_gyro_bias: bool = False,
        mode: str = "delayed",
        tau_max_s: float = 0.55,
        imu_rate_hz: float = 200.0,
        gate_probability: float | None = 0.9999,
        future_tolerance_s: float = 0.01,
        rotation_tol: float = 1e-6,
        reset_gated_fixes: int = 0,
        reset_gated_s: float = 1.0,
        reset_inflation: float = 4.0,
        reset_velocity_sigma_mps: float = 0.1,
    ):
        if mode not in MODES:
            raise ValueError(f"dkf mode must be one of {MODES}, got {mode!r}")
        if not (tau_max_s > 0 and imu_rate_hz > 0 and future_tolerance_s >= 0):
            raise ValueError("tau_max_s and imu_rate_hz must be > 0 and future_tolerance_s >= 0")
        if gate_probability is not None and not 0.0 < gate_probability < 1.0:
            raise ValueError(f"gate_probability must be in (0, 1) or None, got {gate_probability}")
        if reset_gated_fixes < 0 or reset_gated_s < 0 or reset_inflation < 1.0 or reset_velocity_sigma_mps < 0:
            raise ValueError("reset_gated_fixes and reset_gated_s must be >= 0, reset_inflation >= 1, "
                             "reset_velocity_sigma_mps >= 0")
        self.reset_gated_fixes = int(reset_gated_fixes)
        self.reset_gated_s = float(reset_gated_s)
        self.reset_inflation = float(reset_inflation)
        self.reset_velocity_var = float(reset_velocity_sigma_mps) ** 2
        self.n = dkf.N_ERR_GYRO_BIAS if estimate_gyro_bias else dkf.N_ERR
        self.mode = mode
        self.tau_max_s = float(tau_max_s)
        self.future_tolerance_s = float(future_tolerance_s)
        self.rotation_tol = float(rotation_tol)
        self.gate_nis = math.inf if gate_probability is None else chi2_quantile(gate_probability, 6)
        self._gate_probability = 0.9999 if gate_probability is None else float(gate_probability)
        self.q = dkf.pack_noise(
            imu_noise.gyro_noise_density, imu_noise.accel_noise_density, imu_noise.gyro_bias_walk,
            imu_noise.accel_bias_walk,
        )
        self.R_BC = np.ascontiguousarray(T_BC.R, dtype=np.float64)
        self.p_BC = np.ascontiguousarray(T_BC.p, dtype=np.float64)
        default_fix_cov = np.ascontiguousarray(default_fix_cov, dtype=np.float64)
        if default_fix_cov.shape != (6, 6) or not _is_spd(default_fix_cov):
            raise ValueError("default_fix_cov must be a 6x6 symmetric positive-definite matrix")
        self.default_fix_cov = default_fix_cov
        self._zero_cov = np.zeros((6, 6))

        state0 = np.ascontiguousarray(state0, dtype=np.float64)
        if state0.shape != (dkf.STATE_DIM,):
            raise ValueError(f"state0 must be a flat state of length {dkf.STATE_DIM}")
        P0 = np.asarray(P0, dtype=np.float64)
        P0 = np.diag(P0) if P0.ndim == 1 else P0
        if P0.shape != (self.n, self.n) or not _is_spd(P0):
            raise ValueError(f"P0 must be {self.n}x{self.n} symmetric positive definite (or its diagonal)")
        self._cur_s = state0.copy()
        self._cur_P = np.ascontiguousarray(P0).copy()

        # The window must hold tau_max_s of samples plus jitter slack and the sample before t - tau_max.
        cap = int(math.ceil(self.tau_max_s * imu_rate_hz * 1.1)) + 4
        self._buf_t = np.zeros(cap)
        self._buf_u = np.zeros((cap, 6))
        self._buf_s = np.zeros((cap, dkf.STATE_DIM))
        self._buf_P = np.zeros((cap, self.n, self.n))
        self._meta = np.zeros(2, dtype=np.int64)  # [head, count]

        # Accepted fixes still inside the window, sorted by capture time (re-applied by older late fixes).
        fcap = max(16, int(math.ceil(self.tau_max_s * 100.0)))  # room for 100 Hz fixes
        self._fix_t = np.zeros(fcap)
        self._fix_p = np.zeros((fcap, 3))
        self._fix_R = np.zeros((fcap, 3, 3))
        self._fix_cov = np.zeros((fcap, 6, 6))
        self._n_fix = 0
        self._deferred: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = []

        self.applied = 0
        self.rejected = {k: 0 for k in REJECTION_CLASSES}
        self.imu_out_of_order = 0
        self.resets = 0
        self._gated: list[tuple[float, np.ndarray, np.ndarray]] = []  # the run of gated fixes: (t, innovation, var)
        self._reset_t = -math.inf  # capture time of the fix the filter was last reset to

    # ------------------------------------------------------------ inputs

    def predict(self, imu: ImuSample) -> tuple[FuseOutcome, ...]:
        """Propagate to the IMU sample's time with it (one compiled call).

        Returns the outcomes of deferred fixes that this sample brought inside
        the history (usually none).  A sample not newer than the last one is
        counted in ``imu_out_of_order`` and ignored.
        """
        ok = dkf.push_imu(
            self._buf_t, self._buf_u, self._buf_s, self._buf_P, self._meta, self._cur_s, self._cur_P,
            float(imu.t), imu.gyro, imu.accel, self.q,
        )
        if not ok:
            self.imu_out_of_order += 1
            return ()
        if not self._deferred:
            return ()
        t_now = self.t
        ready = sorted((d for d in self._deferred if d[0] <= t_now), key=lambda d: d[0])
        if not ready:
            return ()
        self._deferred = [d for d in self._deferred if d[0] > t_now]
        return tuple(self._fuse_valid(*d) for d in ready)

    def fuse(self, fix: PoseMeasurement) -> FuseOutcome:
        """Fuse a camera pose fix stamped at its capture time; a rejected fix changes nothing but a counter."""
        t_m = float(fix.t)
        count = self._meta[1]
        if count == 0:
            return self._reject("not_started", t_m)
        try:
            z_p = np.ascontiguousarray(fix.p, dtype=np.float64).reshape(3)
            z_R = np.ascontiguousarray(fix.R, dtype=np.float64).reshape(3, 3)
            cov = self._zero_cov if fix.cov is None else np.ascontiguousarray(fix.cov, dtype=np.float64).reshape(6, 6)
        except (ValueError, TypeError):
            return self._reject("malformed", t_m)
        if not math.isfinite(t_m):
            return self._reject("nonfinite", t_m)
        check = dkf.check_fix(z_p, z_R, cov, self.rotation_tol)
        if check == dkf.FIX_NO_COVARIANCE:
            cov = self.default_fix_cov
        elif check != dkf.FIX_OK:
            return self._reject(CHECK_REASON[check], t_m)
        head = self._meta[0]
        t_now = self._buf_t[head]
        if t_m > t_now + self.future_tolerance_s:
            return self._reject("future", t_m)
        oldest = self._buf_t[(head - count + 1) % self._buf_t.shape[0]]
        if t_m < t_now - self.tau_max_s or t_m < oldest:
            return self._reject("stale", t_m)
        if t_m < self._reset_t:
            return self._reject("before_reset", t_m)
        if t_m > t_now and self.mode == "delayed":
            # Stamped after the newest IMU sample: it is applied, exactly, once the next sample brackets it.
            self._deferred.append((t_m, z_p, z_R, cov))
            return FuseOutcome("deferred", "", math.nan, t_m, t_now - t_m)
        return self._fuse_valid(t_m, z_p, z_R, cov)

    def rest(self, sigma_v: float, gate_nis: float = chdtri(3, 1e-4)) -> bool:
        """The resting update (``dkf.zero_velocity_update``) at the newest IMU sample's time: the vehicle sits still.

        Applied to the current estimate and to the history's newest entry, so that a fix captured after this
        sample is fused on top of it; a late fix captured before it re-propagates without it (at most
        ``tau_max_s`` of dead reckoning, which the next resting update corrects).  Refused (``False``, nothing
        changed) when the velocity's innovation fails the gate: the vehicle was not at rest after all."""
        if self._meta[1] == 0:
            return False
        s, P, nis_val = dkf.zero_velocity_update(self._cur_s, self._cur_P, sigma_v)
        if not nis_val <= gate_nis:
            return False
        head = self._meta[0]
        self._cur_s[:] = s
        self._cur_P[:, :] = P
        self._buf_s[head] = s
        self._buf_P[head] = P
        return True

    # ------------------------------------------------------------ outputs

    @property
    def t(self) -> float:
        """Time of the current estimate (the newest IMU sample) [s]; nan before the first sample."""
        return float(self._buf_t[self._meta[0]]) if self._meta[1] else math.nan

    @property
    def state(self) -> np.ndarray:
        """Current flat nominal state (a copy; layout in ``vitlctl.core.dkf``)."""
        return self._cur_s.copy()

    @property
    def P(self) -> np.ndarray:
        """Current n x n error covariance (a copy)."""
        return self._cur_P.copy()

    @property
    def R(self) -> np.ndarray:
        return self._cur_s[dkf.R_SLICE].reshape(3, 3).copy()

    @property
    def x(self) -> np.ndarray:
        return self._cur_s[dkf.X_SLICE].copy()

    @property
    def v(self) -> np.ndarray:
        return self._cur_s[dkf.V_SLICE].copy()

    @property
    def bias_accel(self) -> np.ndarray:
        return self._cur_s[dkf.BA_SLICE].copy()

    @property
    def bias_gyro(self) -> np.ndarray:
        return self._cur_s[dkf.BG_SLICE].copy()

    def estimate(self) -> Estimate:
        """The current estimate as a message; omega is the newest gyro sample less the gyro bias."""
        s = self._cur_s
        omega = self._buf_u[self._meta[0], 0:3] - s[dkf.BG_SLICE]
        return Estimate(
            self.t, s[dkf.X_SLICE].copy(), s[dkf.V_SLICE].copy(), s[dkf.R_SLICE].reshape(3, 3).copy(), omega,
            s[dkf.BA_SLICE].copy(), np.diag(self._cur_P).copy(),
        )

    def counts(self) -> dict:
        """Applied and rejected fixes (per class), fixes held for the next IMU sample, ignored IMU samples."""
        return {
            "applied": self.applied,
            "rejected": dict(self.rejected),
            "deferred": len(self._deferred),
            "imu_out_of_order": self.imu_out_of_order,
            "resets": self.resets,
        }

    def history(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The buffer, oldest first: ``(t, imu [gyro, accel], states, covariances)`` (copies).

        States and covariances are the estimates at each IMU time before the
        fixes stamped from that time up to the next sample.
        """
        head, count = int(self._meta[0]), int(self._meta[1])
        idx = (np.arange(count) + head - count + 1) % self._buf_t.shape[0]
        return self._buf_t[idx], self._buf_u[idx], self._buf_s[idx], self._buf_P[idx]  # fancy indexing copies

    # ------------------------------------------------------------ internals

    @property
    def _oldest(self) -> int:
        head, count = int(self._meta[0]), int(self._meta[1])
        return (head - count + 1) % self._buf_t.shape[0]

    def _reject(self, reason: str, t_m: float, nis: float = math.nan) -> FuseOutcome:
        self.rejected[reason] += 1
        return FuseOutcome("rejected", reason, nis, t_m, self.t - t_m)

    def _fuse_valid(self, t_m: float, z_p: np.ndarray, z_R: np.ndarray, cov: np.ndarray) -> FuseOutcome:
        if self.mode == "naive":
            status, nis = dkf.fuse_current(self._cur_s, self._cur_P, z_p, z_R, cov, self.R_BC, self.p_BC, self.gate_nis)
        else:
            status, nis = dkf.fuse_delayed(
                self._buf_t, self._buf_u, self._buf_s, self._buf_P, self._meta, self._cur_s, self._cur_P,
                self._fix_t, self._fix_p, self._fix_R, self._fix_cov, self._n_fix,
                t_m, z_p, z_R, cov, self.R_BC, self.p_BC, self.q, self.gate_nis,
            )
        if status == dkf.GATED:
            if self.reset_gated_fixes and self._extend_gated_run(t_m, z_p, z_R, cov):
                self._reset_to(t_m, z_p, z_R, cov)
                return FuseOutcome("reset", "", float(nis), t_m, self.t - t_m)
            return self._reject("gate", t_m, nis)
        if status != dkf.APPLIED:  # the caller checked the window; kept for safety
            return self._reject("stale" if status == dkf.OUT_OF_BUFFER else "future", t_m)
        if self.mode == "delayed":
            self._remember_fix(t_m, z_p, z_R, cov)
        self.applied += 1
        self._gated = []
        return FuseOutcome("applied", "", float(nis), t_m, self.t - t_m)

    def _extend_gated_run(self, t_m: float, z_p: np.ndarray, z_R: np.ndarray, cov: np.ndarray) -> bool:
        """Add a gated fix to the run of consecutive gated fixes; True when the run calls for a reset.

        A filter that is off dead-reckons: its error, and so every fix's
        innovation, changes smoothly in time.  Wrong fixes (an estimator outside
        what it knows) scatter.  So the run resets only when the innovations of
        its last fixes (at least ``reset_gated_fixes``, spanning at least
        ``reset_gated_s``) follow a quadratic in time within their own noise: a
        chi-square test of the weighted least-squares residuals at the gate's
        probability.
        """
        s_m = self._state_at(t_m) if self.mode == "delayed" else self._cur_s
        r, _, _, _ = dkf.innovation(s_m, self._cur_P, z_p, z_R, cov, self.R_BC, self.p_BC)
        self._gated.append((t_m, r, np.diag(cov).copy()))
        ts = np.array([g[0] for g in self._gated])
        window = max(int(np.sum(ts >= t_m - self.reset_gated_s)), self.reset_gated_fixes)
        del self._gated[:-window]  # older fixes of the run are no longer looked at
        if len(self._gated) < max(self.reset_gated_fixes, 4) or t_m - self._gated[0][0] < self.reset_gated_s - 1e-9:
            return False
        t = np.array([g[0] for g in self._gated]) - t_m
        res = np.array([g[1] for g in self._gated])
        var = np.array([g[2] for g in self._gated])
        basis = np.stack([np.ones_like(t), t, 0.5 * t * t], axis=1)
        chi2_sum = 0.0
        for j in range(6):
            w = 1.0 / var[:, j]
            coef, *_ = np.linalg.lstsq(basis * np.sqrt(w)[:, None], res[:, j] * np.sqrt(w), rcond=None)
            chi2_sum += float(np.sum(w * (res[:, j] - basis @ coef) ** 2))
        dof = 6 * (len(t) - 3)
        return chi2_sum <= chi2_quantile(self._gate_probability, dof)

    def _state_at(self, t_m: float) -> np.ndarray:
        """The filter's nominal state at ``t_m`` inside the window (buffered pre-fix state, propagated)."""
        head, count = int(self._meta[0]), int(self._meta[1])
        cap = self._buf_t.shape[0]
        i = head
        for back in range(count):
            i = (head - back) % cap
            if self._buf_t[i] <= t_m:
                break
        s = self._buf_s[i].copy() if i != head else self._cur_s.copy()
        dt = t_m - self._buf_t[i]
        if dt > 0.0 and i != head:
            j = (i + 1) % cap
            u = dkf.interval_input(self._buf_u[i], self._buf_u[j], self._buf_t[i], self._buf_t[j],
                                   self._buf_t[i], t_m)
            s, _ = dkf.predict(s, self._buf_P[i], u[0:3], u[3:6], dt, self.q)
        return s

    def _reset_to(self, t_m: float, z_p: np.ndarray, z_R: np.ndarray, cov: np.ndarray) -> None:
        """Reset attitude and position to the fix captured at ``t_m`` (see the module docstring)."""
        s_m = self._state_at(t_m) if self.mode == "delayed" else self._cur_s.copy()
        r_est = s_m[dkf.R_SLICE].reshape(3, 3)
        x_est = s_m[dkf.X_SLICE]
        r_fix = z_R @ self.R_BC.T  # R_SB of the fix
        p_fix = z_p - r_fix @ self.p_BC  # p_SB of the fix
        d_r = r_fix @ r_est.T  # the rigid correction, in S, about the body at t_m

        def move(s: np.ndarray) -> None:
            s[dkf.R_SLICE] = (d_r @ s[dkf.R_SLICE].reshape(3, 3)).reshape(9)
            s[dkf.X_SLICE] = p_fix + d_r @ (s[dkf.X_SLICE] - x_est)
            s[dkf.V_SLICE] = d_r @ s[dkf.V_SLICE]

        p_new = self._cur_P.copy()
        k = self.reset_inflation
        vv = np.diag(p_new)[6:9].copy()
        p_new[0:9, :] = 0.0
        p_new[:, 0:9] = 0.0
        p_new[0:3, 0:3] = k * (self.R_BC @ cov[3:, 3:] @ self.R_BC.T)  # attitude error is body-side
        p_new[3:6, 3:6] = k * cov[:3, :3]
        p_new[6:9, 6:9] = np.diag(np.maximum(k * vv, self.reset_velocity_var))
        p_new = 0.5 * (p_new + p_new.T)
        move(self._cur_s)
        self._cur_P[:] = p_new
        if self.mode == "delayed":
            head, count = int(self._meta[0]), int(self._meta[1])
            cap = self._buf_t.shape[0]
            for back in range(count):
                i = (head - back) % cap
                move(self._buf_s[i])  # down to the sample at or before t_m, which later fixes restart from
                self._buf_P[i] = p_new
                if self._buf_t[i] <= t_m:
                    break
        self._n_fix = 0  # the fixes fused before the reset belong to the history it discarded
        self._reset_t = t_m
        self._gated = []
        self.resets += 1

    def _remember_fix(self, t_m, z_p, z_R, cov) -> None:
        n = self._n_fix
        t_old = self._buf_t[self._oldest]
        drop = int(np.searchsorted(self._fix_t[:n], t_old, side="left"))  # fixes before the window are done with
        if drop == 0 and n == self._fix_t.shape[0]:
            drop = 1  # full (fixes faster than 100 Hz): forget the oldest
        arrays = (self._fix_t, self._fix_p, self._fix_R, self._fix_cov)
        if drop:
            for a in arrays:
                a[: n - drop] = a[drop:n]
            n -= drop
        i = int(np.searchsorted(self._fix_t[:n], t_m, side="right"))  # after equal stamps, as the kernel assumes
        for a in arrays:
            a[i + 1 : n + 1] = a[i:n]
        self._fix_t[i] = t_m
        self._fix_p[i] = z_p
        self._fix_R[i] = z_R
        self._fix_cov[i] = cov
        self._n_fix = n + 1


def _is_spd(m: np.ndarray) -> bool:
    if not np.isfinite(m).all() or np.abs(m - m.T).max() > 1e-9 * max(1.0, np.abs(m).max()):
        return False
    try:
        np.linalg.cholesky(m)
    except np.linalg.LinAlgError:
        return False
    return True

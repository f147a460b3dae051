"""Confidence-weighted fusion of per-component pose fixes into one ``T_SC`` with a 6x6 covariance.  Pure.

Given component fixes ``(R_i, p_i, Sigma_i)`` (``Sigma`` in the
``PoseMeasurement`` convention: ``[dp in S, dtheta right-perturbation in C]``)
and confidences ``c_i`` (the network's presence probability), with
information ``A_i = c_i Sigma_i^-1``:

* **pose**: the joint 6-dof information-weighted mean on SE(3), i.e. the
  minimiser of ``sum r_i^T A_i r_i`` with ``r_i = [p_i - p, log(R^T R_i)]``, by
  Gauss-Newton from the chordal mean (the weighted mean of the rotation
  matrices projected onto SO(3), ``R = U diag(1, 1, det(U V^T)) V^T``) and the
  position-block weighted mean.  A monocular fix's position and rotation
  errors are strongly correlated (a sideways shift looks like a turn), so
  weighting the two blocks apart would let a component that is poor along that
  shared direction pull the fused pose along it.
* **covariance**: the information sum ``(sum A_i)^-1`` plus the weighted
  scatter of the components about the fused pose divided by the effective
  number of components ``n_eff = (sum w)^2 / sum w^2`` (``w_i = c_i /
  tr(Sigma_i^theta)``): when components disagree by more than their own
  covariances claim, the fix says so.
* **outliers**: with three or more components, the one whose pose lies
  furthest beyond a chi-square gate (99.9 %, 6 dof) of its own covariance plus
  the others' fused covariance is dropped, and the rest fused again.  The
  result reports the chi-square of the components it kept about the fused
  pose (``FusedFix.consistent``): two components that disagree cannot be told
  apart, and the estimator then gives no fix.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vitlctl.core import so3

GATE_CHI2_6DOF = 22.46  # 99.9 % quantile of chi-square with 6 dof


@dataclass(frozen=True)
class ComponentFix:
    """One component's fix to fuse."""

    R: np.ndarray  # R_SC
    p: np.ndarray  # p_SC [m]
    cov: np.ndarray  # 6x6
    confidence: float  # in (0, 1]
    component: int = -1


@dataclass(frozen=True)
class FusedFix:
    R: np.ndarray
    p: np.ndarray
    cov: np.ndarray
    used: tuple[int, ...]  # indices into the input list
    chi2: float = 0.0  # sum over the used components of r_i^T A_i r_i about the fused pose
    dof: int = 0  # its degrees of freedom, 6 (n_used - 1)

    @property
    def consistent(self) -> bool:
        """Whether the used components agree within their covariances (chi-square at 99.9 %)."""
        from vitlctl.estimation.dkf import chi2_quantile

        return self.dof == 0 or self.chi2 <= chi2_quantile(0.999, self.dof)


def _residual(R: np.ndarray, p: np.ndarray, f: ComponentFix) -> np.ndarray:
    """``[p_i - p, log(R^T R_i)]``: the component's pose about ``(R, p)``, in the covariance's convention."""
    return np.concatenate([f.p - p, so3.log(np.ascontiguousarray(R.T @ f.R))])


def _fuse(fixes: list[ComponentFix], iterations: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    c = np.array([max(f.confidence, 1e-6) for f in fixes])
    rot_var = np.array([max(np.trace(f.cov[3:, 3:]), 1e-12) for f in fixes])
    w = c / rot_var
    M = sum(wi * f.R for wi, f in zip(w, fixes)) / w.sum()
    R = so3.project(np.ascontiguousarray(M))
    A_p = [ci * np.linalg.inv(f.cov[:3, :3]) for ci, f in zip(c, fixes)]
    p = np.linalg.solve(sum(A_p), sum(a @ f.p for a, f in zip(A_p, fixes)))
    infos = [ci * np.linalg.inv(f.cov) for ci, f in zip(c, fixes)]
    info = sum(infos)
    cov = np.linalg.inv(info)
    for _ in range(iterations if len(fixes) > 1 else 0):
        step = cov @ sum(a @ _residual(R, p, f) for a, f in zip(infos, fixes))
        p = p + step[:3]
        R = R @ so3.exp(np.ascontiguousarray(step[3:]))
        if np.linalg.norm(step) < 1e-10:
            break
    if len(fixes) > 1:
        d = np.array([_residual(R, p, f) for f in fixes])
        wn = w / w.sum()
        n_eff = 1.0 / np.sum(wn**2)
        scatter = (d * wn[:, None]).T @ d
        cov = cov + scatter / n_eff
    return R, p, 0.5 * (cov + cov.T)


def fuse(fixes: list[ComponentFix], gate: bool = True) -> FusedFix | None:
    """The fused fix of ``fixes`` (see the module docstring); ``None`` for an empty list."""
    if not fixes:
        return None
    used = list(range(len(fixes)))
    R, p, cov = _fuse(fixes)
    while gate and len(used) >= 3:
        worst, worst_d = -1, GATE_CHI2_6DOF
        for k in used:
            Ro, po, covo = _fuse([fixes[j] for j in used if j != k])
            r = _residual(Ro, po, fixes[k])
            d = float(r @ np.linalg.solve(fixes[k].cov + covo, r))
            if d > worst_d:
                worst, worst_d = k, d
        if worst < 0:
            break
        used.remove(worst)
        R, p, cov = _fuse([fixes[j] for j in used])
    spread = 0.0
    for j in used:
        f = fixes[j]
        r = _residual(R, p, f)
        spread += max(f.confidence, 1e-6) * float(r @ np.linalg.solve(f.cov, r))
    return FusedFix(R, p, cov, tuple(used), spread, 6 * (len(used) - 1))

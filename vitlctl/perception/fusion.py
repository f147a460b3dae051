"""Confidence-weighted fusion of per-component pose fixes into one ``T_SC`` with a 6x6 covariance.  Pure.

Given component fixes ``(R_i, p_i, Sigma_i)`` (``Sigma`` in the
``PoseMeasurement`` convention: ``[dp in S, dtheta right-perturbation in C]``)
and confidences ``c_i`` (the network's presence probability):

* **rotation**: weights ``w_i = c_i / tr(Sigma_i^theta)``; the weighted mean
  of the rotation matrices ``M = sum w_i R_i / sum w_i`` is projected onto
  SO(3), ``R = U diag(1, 1, det(U V^T)) V^T`` (``so3.project``), which is the
  chordal L2 mean: a proper rotation, unlike ``U D V^T``.
* **position**: the information-weighted mean with the position blocks,
  ``p = (sum A_i)^-1 sum A_i p_i``, ``A_i = c_i (Sigma_i^pp)^-1``.
* **covariance**: the information sum ``(sum c_i Sigma_i^-1)^-1`` (every
  component's rotation error is taken in the fused camera frame; they differ by
  the components' disagreement, a second-order effect) plus the weighted scatter
  of the components about the fused pose divided by the effective number of
  components ``n_eff = (sum w)^2 / sum w^2``: when components disagree by more
  than their own covariances claim, the fix says so.
* **outliers**: with three or more components, one whose position or rotation
  lies beyond a chi-square gate (99.9 %, 3 dof) of its own covariance plus the
  others' fused covariance is dropped, and the rest fused again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vitlctl.core import so3

GATE_CHI2_3DOF = 16.27  # 99.9 % quantile of chi-square with 3 dof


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


def _fuse(fixes: list[ComponentFix]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    c = np.array([max(f.confidence, 1e-6) for f in fixes])
    rot_var = np.array([max(np.trace(f.cov[3:, 3:]), 1e-12) for f in fixes])
    w = c / rot_var
    M = sum(wi * f.R for wi, f in zip(w, fixes)) / w.sum()
    R = so3.project(np.ascontiguousarray(M))
    A = [ci * np.linalg.inv(f.cov[:3, :3]) for ci, f in zip(c, fixes)]
    A_sum = sum(A)
    p = np.linalg.solve(A_sum, sum(a @ f.p for a, f in zip(A, fixes)))
    info = sum(ci * np.linalg.inv(f.cov) for ci, f in zip(c, fixes))
    cov = np.linalg.inv(info)
    if len(fixes) > 1:
        d = np.array([np.concatenate([f.p - p, so3.log(np.ascontiguousarray(R.T @ f.R))]) for f in fixes])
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
        worst, worst_d = -1, GATE_CHI2_3DOF
        for k in used:
            others = [fixes[j] for j in used if j != k]
            Ro, po, covo = _fuse(others)
            f = fixes[k]
            dp = f.p - po
            dth = so3.log(np.ascontiguousarray(Ro.T @ f.R))
            d_pos = float(dp @ np.linalg.solve(f.cov[:3, :3] + covo[:3, :3], dp))
            d_rot = float(dth @ np.linalg.solve(f.cov[3:, 3:] + covo[3:, 3:], dth))
            d = max(d_pos, d_rot)
            if d > worst_d:
                worst, worst_d = k, d
        if worst < 0:
            break
        used.remove(worst)
        R, p, cov = _fuse([fixes[j] for j in used])
    return FusedFix(R, p, cov, tuple(used))

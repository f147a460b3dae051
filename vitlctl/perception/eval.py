"""Held-out evaluation of the pose estimator (``vitlctl eval perception``).

Frames the network never saw: body poses drawn from ``data.MISSION_ENVELOPE``
(the outback mission: x = -7.5 .. 0 m, |y| <= 0.3 m, 0.1 .. 1.2 m high, attitude
within +-5 deg) with seed ``data.EVAL_SEED`` (training uses seeds 1 and 2 over a
wider envelope; the covariance is calibrated on ``data.CALIBRATION_SEED``), each
with a randomised look and sensor effects, at the full 640x480 resolution.

Figures
-------
* Errors of every fix handed out: ``||p_SC_est - p_SC_true||`` in metres and as
  a % of two ranges, because "% of range" depends on a free choice of the point
  it is measured to: the distance from the camera centre to the **ship
  reference point** ``(8, 0, 2.5)`` m in S (the aft face of the superstructure
  below the funnel, as ``perception.oracle.ship_reference_m``) and to the
  **landing spot** (the origin of S); rotation ``||log(R_true^T R_est)||``.
* ``detection_rate``: the share of frames with a *correct* fix (within
  ``CORRECT_PCT_RANGE`` % of the reference range and ``CORRECT_DEG``);
  ``gross_error_rate``: frames with a fix outside those bounds (a wrong fix
  handed out), counted apart; ``fix_rate``: frames with any fix.
* ``nees``: the normalised estimation error squared of each fix's 6x6
  covariance, in the covariance's own convention ``[dp, dtheta]`` = true (-)
  estimate (``R_true = R_est exp(dtheta)``, ``p_true = p_est + dp``), as in
  ``pnp.py``; 6 on average for an honest covariance, median ``chi2_6`` 5.35.
* ``outside_envelope``: frames whose true pose lies outside the envelope the
  checkpoint was trained on (their figures are also given apart).
* Per component: how often its own PnP succeeded and its errors.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.stats import chi2

from vitlctl.core import so3
from vitlctl.frames import Pose
from vitlctl.perception.data import EVAL_SEED, MISSION_ENVELOPE, PoseEnvelope, render_sample
from vitlctl.scene.ship import COMPONENTS

SHIP_REFERENCE_M = (8.0, 0.0, 2.5)
LANDING_SPOT_M = (0.0, 0.0, 0.0)
CORRECT_PCT_RANGE = 5.0
"""A fix is correct within this % of the range to the ship reference point ..."""
CORRECT_DEG = 10.0
"""... and this rotation error."""
NEES_MEDIAN_6DOF = float(chi2.ppf(0.5, 6))


def _med(x) -> float:
    return float(np.median(x)) if len(x) else float("nan")


def _pct(x, q) -> float:
    return float(np.percentile(x, q)) if len(x) else float("nan")


def _max(x) -> float:
    return float(np.max(x)) if len(x) else float("nan")


def pose_errors(T_true: Pose, R: np.ndarray, p: np.ndarray, reference=SHIP_REFERENCE_M) -> tuple[float, float, float]:
    """(position error [m], position error [% of the range to ``reference``], rotation error [deg])."""
    rng_m = float(np.linalg.norm(T_true.p - np.asarray(reference)))
    e = float(np.linalg.norm(p - T_true.p))
    rot = float(np.degrees(so3.angle(np.ascontiguousarray(T_true.R.T @ R))))
    return e, 100.0 * e / rng_m, rot


def fix_error(T_true: Pose, R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The 6-vector ``[dp, dtheta]`` = true (-) estimate in the fix covariance's convention."""
    return np.concatenate([T_true.p - p, so3.log(np.ascontiguousarray(R.T @ T_true.R))])


def nees(err: np.ndarray, cov: np.ndarray) -> float:
    return float(err @ np.linalg.solve(cov, err))


def cov_scale_for(nees_raw) -> float:
    """The covariance scale that brings the median per-frame NEES of ``nees_raw`` (at scale 1) to chi2_6's median."""
    return float(np.median(nees_raw) / NEES_MEDIAN_6DOF)


def _figures(rows: list[dict], n: int) -> dict:
    fixes = [r for r in rows if r["fix"]]
    correct = [r for r in fixes if r["correct"]]
    pick = lambda key, rs=fixes: [r[key] for r in rs]  # noqa: E731
    return {
        "frames": int(n),
        "detection_rate": len(correct) / n if n else float("nan"),
        "gross_errors": len(fixes) - len(correct),
        "gross_error_rate": (len(fixes) - len(correct)) / n if n else float("nan"),
        "fix_rate": len(fixes) / n if n else float("nan"),
        "position_error_m_median": _med(pick("e_m")),
        "position_error_m_p90": _pct(pick("e_m"), 90),
        "position_error_m_max": _max(pick("e_m")),
        "position_error_pct_range_median": _med(pick("pct_ref")),
        "position_error_pct_range_p90": _pct(pick("pct_ref"), 90),
        "position_error_pct_landing_range_median": _med(pick("pct_spot")),
        "position_error_pct_landing_range_p90": _pct(pick("pct_spot"), 90),
        "rotation_error_deg_median": _med(pick("rot")),
        "rotation_error_deg_p90": _pct(pick("rot"), 90),
        "rotation_error_deg_max": _max(pick("rot")),
        "nees_median": _med(pick("nees")),
        "nees_mean": float(np.mean(pick("nees"))) if fixes else float("nan"),
    }


def evaluate(estimator, n: int = 200, seed: int = EVAL_SEED, envelope: PoseEnvelope = MISSION_ENVELOPE,
             renderer=None, progress=None) -> dict:
    """Run ``estimator`` (a ``TnnmoEstimator``) on ``n`` held-out frames; the figures as a dict (module docstring)."""
    if renderer is None:
        from vitlctl.config.renderer import MeshRendererConfig
        from vitlctl.render.mesh import MeshRenderer

        renderer = MeshRenderer(MeshRendererConfig())
    T_CB = estimator.T_CB
    rows, times, nees_raw = [], [], []
    comp = {k: {"n_fix": 0, "pos_pct": [], "rot": []} for k in range(len(COMPONENTS))}
    present = np.zeros(len(COMPONENTS))
    for i in range(n):
        s = render_sample(renderer, envelope, seed, i)
        T_true = Pose(s.T_SC[:3, :3], s.T_SC[:3, 3])
        present += s.visible.sum(-1) >= 4
        row = {
            "range_ref_m": float(np.linalg.norm(T_true.p - np.asarray(SHIP_REFERENCE_M))),
            "range_spot_m": float(np.linalg.norm(T_true.p - np.asarray(LANDING_SPOT_M))),
            "inside": bool(estimator.envelope.contains(T_true.compose(T_CB))),
            "fix": False,
        }
        t0 = time.perf_counter()
        d = estimator.estimate_detailed(s.image, 0.1 * i)
        times.append(time.perf_counter() - t0)
        row["reason"] = d.reason
        for k, r in d.components.items():
            _, pp, rr = pose_errors(T_true, r.T_SC.R, r.T_SC.p)
            comp[k]["n_fix"] += 1
            comp[k]["pos_pct"].append(pp)
            comp[k]["rot"].append(rr)
        if d.fix is not None:
            e, pp, rr = pose_errors(T_true, d.fix.R, d.fix.p)
            err = fix_error(T_true, d.fix.R, d.fix.p)
            row.update(fix=True, e_m=e, pct_ref=pp, pct_spot=100.0 * e / max(row["range_spot_m"], 1e-9), rot=rr,
                       nees=nees(err, d.fix.cov), correct=pp <= CORRECT_PCT_RANGE and rr <= CORRECT_DEG)
            nees_raw.append(row["nees"] * estimator.cov_scale)
        rows.append(row)
        if progress:
            progress(i + 1, n)
    per_component = {
        COMPONENTS[k]: {
            "detection_rate": c["n_fix"] / n,
            "present_rate": float(present[k] / n),
            "position_error_pct_range_median": _med(c["pos_pct"]),
            "rotation_error_deg_median": _med(c["rot"]),
        }
        for k, c in comp.items()
    }
    inside = [r for r in rows if r["inside"]]
    outside = [r for r in rows if not r["inside"]]
    return {
        "n": int(n),
        **_figures(rows, n),
        "range_m_median": _med([r["range_ref_m"] for r in rows]),
        "range_point_S_m": list(SHIP_REFERENCE_M),
        "landing_range_m_median": _med([r["range_spot_m"] for r in rows]),
        "correct_if": {"pct_range_max": CORRECT_PCT_RANGE, "rotation_deg_max": CORRECT_DEG},
        "outside_envelope": len(outside),
        "inside_envelope_figures": _figures(inside, len(inside)),
        "outside_envelope_figures": _figures(outside, len(outside)) if outside else None,
        "cov_scale": float(estimator.cov_scale),
        "cov_scale_for_median_nees": cov_scale_for(nees_raw) if nees_raw else float("nan"),
        "inference_s_median": _med(times),
        "per_component": per_component,
        "no_fix": estimator.summary()["no_fix"],
        "seed": int(seed),
        "envelope": {k: list(v) if isinstance(v, tuple) else v for k, v in envelope.__dict__.items()},
        "training_envelope": {k: list(v) if isinstance(v, tuple) else v for k, v in estimator.envelope.__dict__.items()},
        "checkpoint": str(estimator.checkpoint),
    }


def print_table(res: dict, console) -> None:
    from rich.table import Table

    t = Table(title=f"TNN-MO on {res['n']} held-out frames (seed {res['seed']}); correct: <= {CORRECT_PCT_RANGE:g} % of "
                    f"range and <= {CORRECT_DEG:g} deg")
    for col in ("", "correct", "gross", "position m (p90)", "% range (p90)", "% landing range", "rotation deg (p90)",
                "NEES median"):
        t.add_column(col, justify="right" if col else "left")

    def row(name, f):
        t.add_row(name, f"{100 * f['detection_rate']:.1f} %", str(f["gross_errors"]),
                  f"{f['position_error_m_median']:.3f} ({f['position_error_m_p90']:.3f})",
                  f"{f['position_error_pct_range_median']:.3f} ({f['position_error_pct_range_p90']:.3f})",
                  f"{f['position_error_pct_landing_range_median']:.2f}",
                  f"{f['rotation_error_deg_median']:.3f} ({f['rotation_error_deg_p90']:.3f})", f"{f['nees_median']:.2f}")

    row("[bold]fused fix", res)
    if res["outside_envelope"]:
        row("  inside the training envelope", res["inside_envelope_figures"])
        row("  outside it", res["outside_envelope_figures"])
    console.print(t)
    c = Table(title="per component (its own PnP)")
    for col in ("component", "present", "own fix", "% range", "rotation deg"):
        c.add_column(col, justify="right" if col != "component" else "left")
    for name, f in res["per_component"].items():
        c.add_row(name, f"{100 * f['present_rate']:.0f} %", f"{100 * f['detection_rate']:.0f} %",
                  f"{f['position_error_pct_range_median']:.3f}", f"{f['rotation_error_deg_median']:.3f}")
    console.print(c)
    console.print(
        f"ranges: median {res['range_m_median']:.1f} m to the ship reference {tuple(res['range_point_S_m'])} m, "
        f"{res['landing_range_m_median']:.1f} m to the landing spot; {res['outside_envelope']} frames outside the training "
        f"envelope; fixes on {100 * res['fix_rate']:.1f} % of frames; NEES mean {res['nees_mean']:.2f} (honest: 6, "
        f"median 5.35) at cov_scale {res['cov_scale']:g} (the median would be 5.35 at {res['cov_scale_for_median_nees']:.2f}); "
        f"{1000 * res['inference_s_median']:.0f} ms per frame", highlight=False)
    bad = {k: v for k, v in res["no_fix"].items() if v}
    if bad:
        console.print("no fix: " + ", ".join(f"{k} {v}" for k, v in bad.items()), highlight=False)

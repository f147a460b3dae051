"""Held-out evaluation of the pose estimator (``vitlctl eval perception``).

Frames the network never saw: body poses drawn from ``data.MISSION_ENVELOPE``
(the outback mission: x = -7.5 .. 0 m, |y| <= 0.3 m, 0.1 .. 1.2 m high, attitude
within +-5 deg) with seed ``data.EVAL_SEED`` (training uses seeds 1 and 2 over a
wider envelope), each with a randomised look and sensor effects, at the full
640x480 resolution.

Figures: ``position_error_pct_range`` = ``||p_SC_est - p_SC_true|| / range``,
where **range is the distance from the camera centre to the ship reference
point** ``(8, 0, 2.5)`` m in S (the aft face of the superstructure below the
funnel, as ``perception.oracle.ship_reference_m``); ``rotation_error_deg`` =
``||log(R_true^T R_est)||``; ``detection_rate`` = share of frames with a fix.
Per component: how often its own PnP succeeded and its errors.  ``nees`` is the
normalised estimation error squared of the fixes' 6x6 covariance (6 for an
honest covariance).
"""

from __future__ import annotations

import time

import numpy as np

from vitlctl.core import so3
from vitlctl.frames import Pose
from vitlctl.perception.data import EVAL_SEED, MISSION_ENVELOPE, PoseEnvelope, render_sample
from vitlctl.scene.ship import COMPONENTS

SHIP_REFERENCE_M = (8.0, 0.0, 2.5)


def _med(x) -> float:
    return float(np.median(x)) if len(x) else float("nan")


def _pct(x, q) -> float:
    return float(np.percentile(x, q)) if len(x) else float("nan")


def pose_errors(T_true: Pose, R: np.ndarray, p: np.ndarray, reference=SHIP_REFERENCE_M) -> tuple[float, float, float]:
    """(position error [m], position error [% of range], rotation error [deg])."""
    rng_m = float(np.linalg.norm(T_true.p - np.asarray(reference)))
    e = float(np.linalg.norm(p - T_true.p))
    rot = float(np.degrees(so3.angle(np.ascontiguousarray(T_true.R.T @ R))))
    return e, 100.0 * e / rng_m, rot


def evaluate(estimator, n: int = 200, seed: int = EVAL_SEED, envelope: PoseEnvelope = MISSION_ENVELOPE,
             renderer=None, progress=None) -> dict:
    """Run ``estimator`` (a ``TnnmoEstimator``) on ``n`` held-out frames; the figures as a dict."""
    if renderer is None:
        from vitlctl.render.config import MeshRendererConfig
        from vitlctl.render.mesh import MeshRenderer

        renderer = MeshRenderer(MeshRendererConfig())
    pos_m, pos_pct, rot, ranges, nees, times = [], [], [], [], [], []
    comp = {k: {"n_fix": 0, "pos_pct": [], "rot": []} for k in range(len(COMPONENTS))}
    present = np.zeros(len(COMPONENTS))
    for i in range(n):
        s = render_sample(renderer, envelope, seed, i)
        T_true = Pose(s.T_SC[:3, :3], s.T_SC[:3, 3])
        present += s.visible.sum(-1) >= 4
        ranges.append(float(np.linalg.norm(T_true.p - np.asarray(SHIP_REFERENCE_M))))
        t0 = time.perf_counter()
        d = estimator.estimate_detailed(s.image, 0.1 * i)
        times.append(time.perf_counter() - t0)
        for k, r in d.components.items():
            _, pp, rr = pose_errors(T_true, r.T_SC.R, r.T_SC.p)
            comp[k]["n_fix"] += 1
            comp[k]["pos_pct"].append(pp)
            comp[k]["rot"].append(rr)
        if d.fix is not None:
            e, pp, rr = pose_errors(T_true, d.fix.R, d.fix.p)
            pos_m.append(e)
            pos_pct.append(pp)
            rot.append(rr)
            err = np.concatenate([d.fix.p - T_true.p, so3.log(np.ascontiguousarray(d.fix.R.T @ T_true.R))])
            nees.append(float(err @ np.linalg.solve(d.fix.cov, err)))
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
    return {
        "n": int(n),
        "position_error_pct_range_median": _med(pos_pct),
        "rotation_error_deg_median": _med(rot),
        "detection_rate": len(pos_pct) / n,
        "position_error_m_median": _med(pos_m),
        "position_error_pct_range_p90": _pct(pos_pct, 90),
        "rotation_error_deg_p90": _pct(rot, 90),
        "range_m_median": _med(ranges),
        "range_point_S_m": list(SHIP_REFERENCE_M),
        "nees_median": _med(nees),
        "nees_mean": float(np.mean(nees)) if nees else float("nan"),
        "inference_s_median": _med(times),
        "per_component": per_component,
        "no_fix": estimator.summary()["no_fix"],
        "seed": int(seed),
        "envelope": {k: list(v) if isinstance(v, tuple) else v for k, v in envelope.__dict__.items()},
        "checkpoint": str(estimator.checkpoint),
    }


def print_table(res: dict, console) -> None:
    from rich.table import Table

    t = Table(title=f"TNN-MO on {res['n']} held-out frames (range to {tuple(res['range_point_S_m'])} m in S, "
                    f"median {res['range_m_median']:.1f} m)")
    for col in ("", "detected", "position (% range)", "rotation (deg)"):
        t.add_column(col, justify="right" if col else "left")
    t.add_row("[bold]fused fix", f"{100 * res['detection_rate']:.1f} %", f"{res['position_error_pct_range_median']:.3f}",
              f"{res['rotation_error_deg_median']:.3f}")
    for name, c in res["per_component"].items():
        t.add_row(name, f"{100 * c['detection_rate']:.1f} %", f"{c['position_error_pct_range_median']:.3f}",
                  f"{c['rotation_error_deg_median']:.3f}")
    console.print(t)
    console.print(
        f"p90: position {res['position_error_pct_range_p90']:.3f} % of range, rotation {res['rotation_error_deg_p90']:.3f} deg; "
        f"median position error {res['position_error_m_median']:.3f} m; NEES mean {res['nees_mean']:.2f} (6 = honest); "
        f"{1000 * res['inference_s_median']:.0f} ms per frame", highlight=False)
    bad = {k: v for k, v in res["no_fix"].items() if v}
    if bad:
        console.print("no fix: " + ", ".join(f"{k} {v}" for k, v in bad.items()), highlight=False)

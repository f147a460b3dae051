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
from vitlctl.perception.data import EVAL_SEED, MISSION_ENVELOPE, PoseEnvelope, envelope_to_dict, render_sample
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
        "envelope": envelope_to_dict(envelope),
        "training_envelope": envelope_to_dict(estimator.envelope),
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


# --------------------------------------------------------------------------- over the flight volume, by bin

GATE_NEES_6DOF = float(chi2.ppf(0.999, 6))
"""A wrong fix whose NEES is under this (the 99.9 % chi2_6 bound) is one the filter's gate would take: gross and
confident."""
VOLUME_CORRECT_PCT = 5.0
"""Over the volume a fix is correct within this % of the range to the landing spot ..."""
VOLUME_BINS: dict[str, tuple[float, ...]] = {
    "range_m": (2.0, 5.0, 10.0, 15.0, 20.0, 25.0),
    "elevation_deg": (3.0, 15.0, 30.0, 45.0),
    "azimuth_deg": (-60.0, -20.0, 20.0, 60.0),
    "exposure_ev": (-1.5, -0.5, 0.5, 1.0),
    "in_frame": (0.3, 0.6, 0.9, 1.0),
}
"""Bin edges of each coordinate the volume's figures are given by (plus the renderer)."""


def outside_volume(volume) -> "FlightVolume":  # noqa: F821 - the type lives in volume.py
    """A wider volume for the frames the estimator must refuse: ranges to 40 m, elevation to 70 deg, azimuth to
    +-120 deg, attitude to 30 deg, lighting -3 .. +2 EV (``evaluate_volume`` keeps only poses outside ``volume``)."""
    from dataclasses import replace

    return replace(volume, range_m=(1.0, 40.0), elevation_deg=(-2.0, 70.0), azimuth_deg=(-120.0, 120.0),
                   attitude_deg=30.0, exposure_ev=(-3.0, 2.0), wild_fraction=0.0)


def _volume_row(estimator, s, volume, renderer_name: str, i: int) -> dict:
    from vitlctl.perception.volume import in_frame_fraction

    T_true = Pose(s.T_SC[:3, :3], s.T_SC[:3, 3])
    T_SB = T_true.compose(estimator.T_CB)
    c = volume.coordinates(T_SB)
    frac = in_frame_fraction(s.uv, s.depth_m)
    in_view = int(np.sum(s.visible.sum(-1) >= 4))
    row = {**c, "exposure_ev": float(s.exposure_ev), "in_frame": frac, "components_in_view": in_view,
           "renderer": renderer_name, "in_volume": bool(volume.contains(T_SB) and frac >= volume.min_in_frame),
           "fix": False, "correct": False, "gross_confident": False}
    t0 = time.perf_counter()
    d = estimator.estimate_detailed(s.image, 0.1 * i)
    row["inference_s"] = time.perf_counter() - t0
    row["reason"] = d.reason
    row["components_fixed"] = sorted(int(k) for k in d.components)
    if d.fix is not None:
        e, _pp, rr = pose_errors(T_true, d.fix.R, d.fix.p)
        spot = float(np.linalg.norm(T_true.p - np.asarray(LANDING_SPOT_M)))
        pct = 100.0 * e / max(spot, 1e-9)
        nz = nees(fix_error(T_true, d.fix.R, d.fix.p), d.fix.cov)
        correct = pct <= VOLUME_CORRECT_PCT and rr <= CORRECT_DEG
        row.update(fix=True, e_m=e, pct_spot=pct, rot=rr, nees=nz, correct=correct,
                   gross_confident=(not correct) and nz <= GATE_NEES_6DOF)
    return row


def volume_figures(rows: list[dict]) -> dict:
    """The issue's figures for a set of frames: correct-fix rate (also where two components are in view), gross
    errors passed as confident fixes, errors of the fixes (% of the range to the landing spot, m, deg), NEES."""
    n = len(rows)
    fixes = [r for r in rows if r["fix"]]
    two = [r for r in rows if r["components_in_view"] >= 2]
    pick = lambda key: [r[key] for r in fixes]  # noqa: E731
    rate = lambda k, rs: (sum(r[k] for r in rs) / len(rs)) if rs else float("nan")  # noqa: E731
    return {
        "frames": n,
        "fix_rate": len(fixes) / n if n else float("nan"),
        "correct_rate": rate("correct", rows),
        "correct_rate_two_in_view": rate("correct", two),
        "frames_two_in_view": len(two),
        "gross_confident": int(sum(r["gross_confident"] for r in rows)),
        "gross_confident_rate": rate("gross_confident", rows),
        "pct_landing_range_median": _med(pick("pct_spot")),
        "pct_landing_range_p90": _pct(pick("pct_spot"), 90),
        "position_m_median": _med(pick("e_m")),
        "position_m_p90": _pct(pick("e_m"), 90),
        "rotation_deg_median": _med(pick("rot")),
        "rotation_deg_p90": _pct(pick("rot"), 90),
        "nees_median": _med(pick("nees")),
    }


def binned(rows: list[dict], bins: dict[str, tuple[float, ...]] = VOLUME_BINS) -> dict[str, dict[str, dict]]:
    """``{coordinate: {"lo..hi": figures}}`` over ``bins``, and ``{"renderer": {name: figures}}``."""
    out: dict[str, dict[str, dict]] = {}
    for key, edges in bins.items():
        out[key] = {}
        for k, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
            last = k == len(edges) - 2
            sel = [r for r in rows if lo <= r[key] < hi or (last and r[key] == hi)]
            out[key][f"{lo:g}..{hi:g}"] = volume_figures(sel)
    out["renderer"] = {name: volume_figures([r for r in rows if r["renderer"] == name])
                       for name in sorted({r["renderer"] for r in rows})}
    return out


def per_component_rates(rows: list[dict], visible: list[np.ndarray]) -> dict[str, dict]:
    """Each component: frames where it is visible (4+ keypoints) and the share of those where it gave its own fix."""
    out = {}
    for k, name in enumerate(COMPONENTS):
        seen = [r for r, v in zip(rows, visible) if v[k]]
        out[name] = {"visible_frames": len(seen),
                     "detected_when_visible": (sum(k in r["components_fixed"] for r in seen) / len(seen)) if seen
                     else float("nan")}
    return out


def evaluate_volume(estimators: dict, n: int = 200, seed: int = EVAL_SEED, volume=None, n_outside: int = 0,
                    progress=None) -> dict:
    """``estimators``: renderer name -> (estimator, renderer).  ``n`` held-out frames per renderer drawn over
    ``volume`` (default ``volume.FLIGHT_VOLUME``) with seed ``seed``, plus ``n_outside`` per renderer drawn
    outside it (``outside_volume``); figures overall, by bin, per component, and for the frames outside."""
    from vitlctl.perception.volume import FLIGHT_VOLUME

    volume = volume or FLIGHT_VOLUME
    wide = outside_volume(volume)
    rows, out_rows, vis = [], [], []
    total = len(estimators) * (n + n_outside)
    done = 0
    for name, (est, renderer) in estimators.items():
        for i in range(n):
            s = render_sample(renderer, volume, seed, i)
            rows.append(_volume_row(est, s, volume, name, i))
            vis.append(s.visible.sum(-1) >= 4)
            done += 1
            if progress:
                progress(done, total)
        i, kept = 0, 0
        while kept < n_outside:  # poses of the wider volume that are not in this one (or show too little ship)
            s = render_sample(renderer, wide, seed + 1, i)
            i += 1
            r = _volume_row(est, s, volume, name, i)
            if r["in_volume"]:
                continue
            out_rows.append(r)
            kept += 1
            done += 1
            if progress:
                progress(done, total)
    inside = [r for r in rows if r["in_volume"]]
    low_frame = [r for r in rows if not r["in_volume"]]
    return {
        "n_per_renderer": int(n),
        "seed": int(seed),
        "volume": volume.to_dict(),
        "correct_if": {"pct_landing_range_max": VOLUME_CORRECT_PCT, "rotation_deg_max": CORRECT_DEG},
        "gross_confident_if": {"nees_max": GATE_NEES_6DOF},
        "in_volume": volume_figures(inside),
        "bins": binned(inside),
        "too_little_in_frame": volume_figures(low_frame),
        "outside_volume": volume_figures(out_rows) if out_rows else None,
        "per_component": per_component_rates(rows, vis),
        "cov_scale": {name: float(est.cov_scale) for name, (est, _r) in estimators.items()},
        # the scale that would bring the in-volume fixes' median NEES to chi2_6's (run on the calibration seed)
        "cov_scale_for_median_nees": {
            name: cov_scale_for([r["nees"] * float(est.cov_scale) for r in inside if r["fix"] and r["renderer"] == name])
            if any(r["fix"] and r["renderer"] == name for r in inside) else float("nan")
            for name, (est, _r) in estimators.items()},
        "inference_s_median": _med([r["inference_s"] for r in rows]),
        "checkpoints": {name: str(est.checkpoint) for name, (est, _r) in estimators.items()},
        "rows": rows + out_rows,
    }


def print_volume_table(res: dict, console) -> None:
    from rich.console import Console
    from rich.table import Table

    console = console if console.is_terminal else Console(width=190)  # a log gets the tables' natural width

    t = Table(title=f"TNN-MO over the flight volume: {res['n_per_renderer']} held-out frames per renderer (seed "
                    f"{res['seed']}); correct: <= {VOLUME_CORRECT_PCT:g} % of the range to the landing spot and "
                    f"<= {CORRECT_DEG:g} deg; gross confident: wrong with NEES <= {GATE_NEES_6DOF:.1f}")
    for col in ("set", "frames", "correct", "correct (2+ in view)", "gross confident", "% range median (p90)",
                "m median (p90)", "deg median (p90)", "NEES median"):
        t.add_column(col, justify="left" if col == "set" else "right")

    def row(name, f):
        if f is None or not f["frames"]:
            return
        t.add_row(name, str(f["frames"]), f"{100 * f['correct_rate']:.1f} %",
                  f"{100 * f['correct_rate_two_in_view']:.1f} %", f"{f['gross_confident']} ({100 * f['gross_confident_rate']:.1f} %)",
                  f"{f['pct_landing_range_median']:.2f} ({f['pct_landing_range_p90']:.2f})",
                  f"{f['position_m_median']:.3f} ({f['position_m_p90']:.3f})",
                  f"{f['rotation_deg_median']:.2f} ({f['rotation_deg_p90']:.2f})", f"{f['nees_median']:.1f}")

    row("[bold]in the volume", res["in_volume"])
    for key, groups in res["bins"].items():
        for label, f in groups.items():
            row(f"  {key} {label}", f)
    row("[bold]under 30 % of the ship in frame", res["too_little_in_frame"])
    row("[bold]outside the volume", res["outside_volume"])
    console.print(t)
    c = Table(title="per component: its own fix where it is visible (4+ keypoints)")
    for col in ("component", "visible in", "detected"):
        c.add_column(col, justify="right" if col != "component" else "left")
    for name, f in res["per_component"].items():
        c.add_row(name, str(f["visible_frames"]), f"{100 * f['detected_when_visible']:.0f} %")
    console.print(c)
    scales = ", ".join(f"{name} {res['cov_scale'][name]:g} (median NEES 5.35 at {v:.2f})"
                       for name, v in res["cov_scale_for_median_nees"].items())
    console.print(f"{1000 * res['inference_s_median']:.0f} ms per frame (median, estimator end to end); covariance "
                  f"scale: {scales}", highlight=False)

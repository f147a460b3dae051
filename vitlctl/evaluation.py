"""The paper's evaluation table from a flight's histories (in memory or read from MCAP)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from rich.console import Console
from rich.table import Table

from vitlctl.core import so3
from vitlctl.core.metrics import pose_twist_table
from vitlctl.nodes.controller import DISARMED_PHASES

# Table II of the paper (MAE), for the printed comparison.
PAPER_MAE = {
    "estimation": {"position": 0.066, "velocity": 0.032, "attitude_deg": 2.13},
    "control": {"position": 0.089, "velocity": 0.062, "attitude_deg": 4.00},
}
UNITS = {"position": "m", "velocity": "m/s", "attitude_deg": "deg"}


@dataclass
class Histories:
    """Time-aligned arrays of one flight, restricted to the mission window."""

    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    R: np.ndarray
    x_est: np.ndarray
    v_est: np.ndarray
    R_est: np.ndarray
    x_des: np.ndarray
    v_des: np.ndarray
    R_des: np.ndarray


def _index(t: np.ndarray, dt: float) -> np.ndarray:
    return np.round(np.asarray(t) / dt).astype(np.int64)


def align(truth: dict, estimate: dict, desired: dict, command: dict, dt: float) -> Histories:
    """Join the four topics on their tick index and keep the armed mission window.

    Each argument is ``{field: array}`` for one topic (as ``records.read_topics``
    returns, or as the in-memory collector builds).
    """
    keys = [_index(d["t"], dt) for d in (truth, estimate, desired, command)]
    common = keys[0]
    for k in keys[1:]:
        common = np.intersect1d(common, k)
    sel = [np.searchsorted(k, common) for k in keys]
    tr, es, de, co = (
        {f: np.asarray(v)[s] for f, v in d.items()} for d, s in zip((truth, estimate, desired, command), sel)
    )
    active = ~np.isin(de["phase"].astype(str), DISARMED_PHASES)
    if not np.any(active):
        raise ValueError("the flight has no armed mission phase to evaluate")
    return Histories(
        t=tr["t"][active],
        x=tr["x"][active],
        v=tr["v"][active],
        R=tr["R"][active],
        x_est=es["x"][active],
        v_est=es["v"][active],
        R_est=es["R"][active],
        x_des=de["x"][active],
        v_des=de["v"][active],
        R_des=co["R_c"][active],
    )


def evaluate(h: Histories) -> dict:
    """``{"estimation": {...}, "control": {...}}`` with MSE/RMSE/MAE per quantity."""
    return {
        "estimation": pose_twist_table(h.x_est, h.v_est, h.R_est, h.x, h.v, h.R),
        "control": pose_twist_table(h.x_des, h.v_des, h.R_des, h.x, h.v, h.R),
    }


def print_table(metrics: dict, console: Console | None = None, title: str = "Evaluation") -> None:
    console = console or Console()
    table = Table(title=title)
    for col in ("", "quantity", "MSE", "RMSE", "MAE", "paper MAE"):
        table.add_column(col, justify="right" if col not in ("", "quantity") else "left")
    for part in ("estimation", "control"):
        for q in ("position", "velocity", "attitude_deg"):
            s = metrics[part][q]
            name = q.replace("_deg", "")
            table.add_row(
                part if q == "position" else "",
                f"{name} ({UNITS[q]})",
                f"{s['mse']:.5f}",
                f"{s['rmse']:.4f}",
                f"{s['mae']:.4f}",
                f"{PAPER_MAE[part][q]:.3f}",
            )
    console.print(table)


def nees_series(truth: dict, estimate: dict, cov: dict, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """NEES of the pose-and-velocity block (9 dof) at each covariance sample: ``(t, nees)``.

    Error convention of the filter: ``R_true = R_est exp(dtheta)``, ``dx = x - x_est``,
    ``dv = v - v_est``; the accelerometer bias is left out because the truth
    topic does not carry the IMU's bias.
    """
    kt, ke, kc = (_index(d["t"], dt) for d in (truth, estimate, cov))
    common = np.intersect1d(np.intersect1d(kt, ke), kc)
    it, ie, ic = (np.searchsorted(k, common) for k in (kt, ke, kc))
    r_true = np.asarray(truth["R"])[it]
    r_est = np.asarray(estimate["R"])[ie]
    rel = np.einsum("nji,njk->nik", r_est, r_true)
    dtheta = np.stack([so3.log(np.ascontiguousarray(m)) for m in rel])
    err = np.concatenate(
        [dtheta, np.asarray(truth["x"])[it] - np.asarray(estimate["x"])[ie],
         np.asarray(truth["v"])[it] - np.asarray(estimate["v"])[ie]], axis=1
    )
    p9 = np.asarray(cov["P"])[ic][:, :9, :9]
    nees = np.einsum("ni,ni->n", err, np.linalg.solve(p9, err[..., None])[..., 0])
    return np.asarray(truth["t"])[it], nees


def consistency(truth: dict, estimate: dict, cov: dict, dt: float) -> dict:
    """Mean NEES with its two-sided 95 % chi-square bounds for that many samples."""
    from scipy.stats import chi2

    _, nees = nees_series(truth, estimate, cov, dt)
    k, dof = len(nees), 9
    return {
        "nees_mean": float(np.mean(nees)),
        "nees_bounds95": [float(chi2.ppf(0.025, k * dof) / k), float(chi2.ppf(0.975, k * dof) / k)],
        "dof": dof,
        "samples": int(k),
    }

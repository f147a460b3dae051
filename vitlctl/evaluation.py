"""The paper's evaluation table from a flight's histories (in memory or read from MCAP)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from rich.console import Console
from rich.table import Table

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

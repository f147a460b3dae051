"""Sweep summaries: one row per job of a multirun with its overrides and its metrics.

Installed as a Hydra callback (``hydra.callbacks.sweep_summary`` in
conf/config.yaml), so it runs after every ``vitlctl fly -m ...`` whichever
launcher ran the jobs (basic, joblib, submitit on a cluster): it reads each
job's folder, not the launcher's return values.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import yaml
from hydra.experimental.callback import Callback
from omegaconf import DictConfig
from rich.console import Console
from rich.table import Table

METRIC_COLUMNS = [
    ("estimation", "position", "est_pos_mae_m"),
    ("estimation", "velocity", "est_vel_mae_mps"),
    ("estimation", "attitude_deg", "est_att_mae_deg"),
    ("control", "position", "ctl_pos_mae_m"),
    ("control", "velocity", "ctl_vel_mae_mps"),
    ("control", "attitude_deg", "ctl_att_mae_deg"),
]


def job_rows(sweep_dir: Path) -> list[dict[str, Any]]:
    """One dict per job folder under ``sweep_dir`` (job number order)."""
    rows = []
    for job in sorted((p for p in sweep_dir.iterdir() if p.is_dir() and p.name.isdigit()), key=lambda p: int(p.name)):
        ov_path = job / ".hydra" / "overrides.yaml"
        overrides = yaml.safe_load(ov_path.read_text()) if ov_path.is_file() else []
        row: dict[str, Any] = {"job": int(job.name), "overrides": " ".join(overrides)}
        for ov in overrides:
            key, _, value = ov.lstrip("+~").partition("=")
            row[key] = value
        mpath = job / "metrics.json"
        if mpath.is_file():
            m = json.loads(mpath.read_text())
            row["status"] = m.get("stop_reason", "done")
            row["duration_s"] = m.get("duration_s")
            for part, q, col in METRIC_COLUMNS:
                row[col] = m[part][q]["mae"] if m.get(part) else None
            cons = m.get("consistency")
            if cons:
                row["nees_mean"] = cons.get("nees_mean")
                row["fixes_applied"] = cons.get("fixes_applied")
        else:
            row["status"] = "failed"
        rows.append(row)
    return rows


def write_summary(sweep_dir: Path, console: Console | None = None) -> Path:
    """Write ``summary.csv`` in the sweep folder and print the table; returns the CSV path."""
    rows = job_rows(sweep_dir)
    keys: list[str] = []
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)
    path = sweep_dir / "summary.csv"
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow(r)
    console = console or Console()
    table = Table(title=f"sweep summary: {sweep_dir}")
    metric_cols = [c for _, _, c in METRIC_COLUMNS] + ["nees_mean", "fixes_applied"]
    override_keys = [k for k in keys if k not in metric_cols and k not in ("job", "overrides", "status", "duration_s")]
    varying = [k for k in override_keys if len({str(r.get(k)) for r in rows}) > 1] or override_keys[:1]
    shown = ["job", *varying, "status", *(["duration_s"] if "duration_s" in keys else []), *[c for c in metric_cols if c in keys]]
    short = {c: c.replace("_mae", "").replace("_m", " m").replace("_mps", " m/s").replace("_deg", " deg") for c in metric_cols}
    short.update({"est_pos_mae_m": "est pos m", "est_vel_mae_mps": "est vel m/s", "est_att_mae_deg": "est att deg",
                  "ctl_pos_mae_m": "ctl pos m", "ctl_vel_mae_mps": "ctl vel m/s", "ctl_att_mae_deg": "ctl att deg",
                  "nees_mean": "NEES", "fixes_applied": "fixes", "duration_s": "flown s"})
    for k in shown:
        table.add_column(short.get(k, k), justify="right")
    for r in rows:
        cells = []
        for k in shown:
            v = r.get(k, "")
            if k == "status" and v == "mission_complete":
                v = "ok"
            cells.append(f"{v:.1f}" if k == "duration_s" and isinstance(v, float) else
                         f"{v:.4f}" if isinstance(v, float) else str(v))
        table.add_row(*cells)
    table.caption = "MAE per run (est: estimate vs truth, ctl: desired vs truth)"
    console = Console(width=max(console.width, 150)) if console.width < 150 else console
    console.print(table)
    console.print(f"wrote {path}", highlight=False)
    return path


class SweepSummary(Callback):
    """Hydra callback: summarise a multirun when it ends."""

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        if sweep_dir.is_dir():
            write_summary(sweep_dir)

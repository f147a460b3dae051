"""Sweep summaries: one row per job of a multirun with its overrides, its status and its metrics.

Installed as a Hydra callback (``hydra.callbacks.sweep_summary`` in
conf/config.yaml), so it runs after every ``vitlctl fly -m ...`` whichever
launcher ran the jobs (basic, joblib, submitit on a cluster): it reads each
job's folder, not the launcher's return values.

A job that fails does not stop the sweep: ``run_job`` (the job function's
wrapper in a multirun) turns any error into one line on the console and in the
job's ``error.txt`` and returns, so the launcher runs the next job and the
summary is written.  Without it Hydra's basic sweeper re-raises the first
failed job's exception after its batch, and a ``SystemExit`` (the one-line exit
of a config error found at launch) passes Hydra's ``except Exception`` and ends
the process at once: no later job, no ``summary.csv``.  The summary's
``status`` is ``ok`` (the job flew and wrote ``metrics.json``; how the flight
ended is ``stop_reason``) or ``failed`` (``error`` says why); a sweep with a
failed job exits 1 after its summary.
"""

from __future__ import annotations

import csv
import json
import traceback
from collections.abc import Callable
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


ERROR_FILE = "error.txt"  # in a failed job's folder: the one-line error, then the traceback of an unexpected one
NOT_FINISHED = "no metrics.json and no error.txt: the job did not finish (killed, or still running)"


def job_error(exc: BaseException) -> str:
    """One line for a job's failure: a config error's own line, else the exception's type and first line."""
    from vitlctl.config import ConfigError

    if isinstance(exc, ConfigError):
        text = str(exc)
    elif isinstance(exc, SystemExit) or hasattr(exc, "exit_code"):  # typer's Exit: its line was printed already
        code = exc.code if isinstance(exc, SystemExit) else exc.exit_code
        text = code if isinstance(code, str) else f"{type(exc).__name__}: exit code {code}"
    else:
        first = str(exc).strip().splitlines()
        text = f"{type(exc).__name__}: {first[0]}" if first else type(exc).__name__
    return " ".join(str(text).split())


def run_job(fly: Callable[[], dict], out_dir: Path, num: int | None = None) -> dict:
    """One job of a sweep: ``fly()``'s return value, or, whatever it raises (an exception, ``SystemExit``,
    typer's ``Exit``) but Ctrl-C, ``{"status": "failed", "error": line}`` after writing the line (and an unexpected
    error's traceback) to ``out_dir/error.txt`` and printing ``error: job N failed: line``.  Never raises, so the
    launcher goes on to the next job and the sweep to its summary."""
    from vitlctl.config import ConfigError
    from vitlctl.console import error

    out_dir = Path(out_dir)
    (out_dir / ERROR_FILE).unlink(missing_ok=True)  # an earlier sweep's, in a reused hydra.sweep.dir
    try:
        return fly()
    except KeyboardInterrupt:
        raise
    except (Exception, SystemExit) as exc:  # noqa: BLE001 - every failure becomes the job's row, never the sweep's end
        line = job_error(exc)
        text = line + "\n"
        if not isinstance(exc, (ConfigError, SystemExit)) and not hasattr(exc, "exit_code"):
            text += "".join(traceback.format_exception(exc))  # a bug: the traceback for its report, not the console
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / ERROR_FILE).write_text(text)
        error(f"job {num if num is not None else out_dir.name} failed: {line}")
        return {"status": "failed", "error": line}


def job_rows(sweep_dir: Path) -> list[dict[str, Any]]:
    """One dict per job folder under ``sweep_dir`` (job number order): ``job``, ``overrides``, each override's
    value by key, ``status`` (``ok`` or ``failed``), ``stop_reason``, ``error`` and the metrics a job wrote."""
    rows = []
    for job in sorted((p for p in sweep_dir.iterdir() if p.is_dir() and p.name.isdigit()), key=lambda p: int(p.name)):
        ov_path = job / ".hydra" / "overrides.yaml"
        overrides = yaml.safe_load(ov_path.read_text()) if ov_path.is_file() else []
        row: dict[str, Any] = {"job": int(job.name), "overrides": " ".join(overrides)}
        for ov in overrides:
            key, _, value = ov.lstrip("+~").partition("=")
            row[key] = value
        row.update(status="ok", stop_reason="", error="")
        mpath = job / "metrics.json"
        if mpath.is_file():
            m = json.loads(mpath.read_text())
            row["stop_reason"] = m.get("stop_reason", "")
            row["duration_s"] = m.get("duration_s")
            for part, q, col in METRIC_COLUMNS:
                row[col] = m[part][q]["mae"] if m.get(part) else None
            cons = m.get("consistency")
            if cons:
                row["nees_mean"] = cons.get("nees_mean")
                row["fixes_applied"] = cons.get("fixes_applied")
        epath = job / ERROR_FILE
        if epath.is_file():
            row["status"] = "failed"
            row["error"] = (epath.read_text().splitlines() or ["(empty error.txt)"])[0]
        elif not mpath.is_file():
            row["status"] = "failed"
            row["error"] = NOT_FINISHED
        rows.append(row)
    return rows


def _columns(rows: list[dict[str, Any]]) -> list[str]:
    """The CSV's columns: job, overrides, each override key, then status, stop_reason, the metrics, error."""
    metric_cols = ["duration_s", *[c for _, _, c in METRIC_COLUMNS], "nees_mean", "fixes_applied"]
    fixed = {"job", "overrides", "status", "stop_reason", "error", *metric_cols}
    override_keys: list[str] = []
    for r in rows:
        override_keys += [k for k in r if k not in fixed and k not in override_keys]
    present = [c for c in metric_cols if any(c in r for r in rows)]
    return ["job", "overrides", *override_keys, "status", "stop_reason", *present, "error"]


def write_summary(sweep_dir: Path, console: Console | None = None) -> Path:
    """Write ``summary.csv`` in the sweep folder and print the table; returns the CSV path."""
    rows = job_rows(sweep_dir)
    keys = _columns(rows)
    path = sweep_dir / "summary.csv"
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys, restval="")
        w.writeheader()
        for r in rows:
            w.writerow(r)
    console = console or Console()
    table = Table(title=f"sweep summary: {sweep_dir}")
    metric_cols = [c for _, _, c in METRIC_COLUMNS] + ["nees_mean", "fixes_applied"]
    override_keys = keys[2 : keys.index("status")]
    varying = [k for k in override_keys if len({str(r.get(k)) for r in rows}) > 1] or override_keys[:1]
    shown = ["job", *varying, "status", *(["stop_reason"] if any(r["stop_reason"] for r in rows) else []),
             *(["duration_s"] if "duration_s" in keys else []), *[c for c in metric_cols if c in keys]]
    short = {"est_pos_mae_m": "est pos m", "est_vel_mae_mps": "est vel m/s", "est_att_mae_deg": "est att deg",
             "ctl_pos_mae_m": "ctl pos m", "ctl_vel_mae_mps": "ctl vel m/s", "ctl_att_mae_deg": "ctl att deg",
             "nees_mean": "NEES", "fixes_applied": "fixes", "duration_s": "flown s", "stop_reason": "stop"}
    for k in shown:
        table.add_column(short.get(k, k), justify="right", no_wrap=k in ("status", "stop_reason"))
    for r in rows:
        cells = []
        for k in shown:
            v = r.get(k, "")
            v = "" if v is None else v
            cells.append(f"{v:.1f}" if k == "duration_s" and isinstance(v, float) else
                         f"{v:.4f}" if isinstance(v, float) else str(v))
        table.add_row(*cells)
    table.caption = "MAE per run (est: estimate vs truth, ctl: desired vs truth)"
    console = Console(width=max(console.width, 150)) if console.width < 150 else console
    console.print(table)
    for r in rows:  # below the table, whole: an error is one line
        if r["error"]:
            console.print(f"job {r['job']} failed: {r['error']}", highlight=False, soft_wrap=True)
    console.print(f"wrote {path}", highlight=False)
    return path


class SweepSummary(Callback):
    """Hydra callback: summarise a multirun when it ends."""

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        """Write the summary; then, if a job failed, one line and exit code 1 (a CI sweep fails where a job did).

        ``SystemExit`` passes Hydra's callback guard (``except Exception``), and
        nothing runs after this hook but the command's own return."""
        from vitlctl.console import error

        sweep_dir = Path(config.hydra.sweep.dir)
        if not sweep_dir.is_dir():
            return
        path = write_summary(sweep_dir)
        rows = job_rows(sweep_dir)
        failed = [r["job"] for r in rows if r["status"] == "failed"]
        if failed:
            error(f"{len(failed)} of {len(rows)} jobs failed (job{'s' if len(failed) > 1 else ''} "
                  f"{', '.join(map(str, failed))}: status failed in {path})")
            raise SystemExit(1)

"""Accuracy over many seeds (``vitlctl bench accuracy``): the same flight flown N times, summarised.

A figure from one seed says little: the IMU's turn-on biases, the sensor noise,
the perception's draws and the link's jitter all change with the seed.  This
flies one configuration over seeds ``first_seed .. first_seed + N - 1`` (in
parallel worker processes), and reports per metric the median, the 90th
percentile and the worst seed, the completion rate (``mission_complete``) and
Bar-Shalom's Monte-Carlo NEES test over the flights that completed
(``evaluation.monte_carlo_nees``).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from vitlctl.evaluation import PAPER_MAE, monte_carlo_nees

# (key, label, unit, larger is worse)
METRICS = (
    ("est_pos_m", "estimation position", "m", True),
    ("est_vel_mps", "estimation velocity", "m/s", True),
    ("est_att_deg", "estimation attitude", "deg", True),
    ("ctl_pos_m", "control position", "m", True),
    ("ctl_vel_mps", "control velocity", "m/s", True),
    ("ctl_att_deg", "control attitude", "deg", True),
    ("nees", "NEES per flight (9 dof)", "", True),
    ("fixes_applied", "fixes applied", "", False),
    ("fixes_rejected", "fixes rejected", "", True),
    ("filter_resets", "filter resets", "", True),
    ("flown_s", "flown", "s", False),
)
PAPER = {
    "est_pos_m": PAPER_MAE["estimation"]["position"], "est_vel_mps": PAPER_MAE["estimation"]["velocity"],
    "est_att_deg": PAPER_MAE["estimation"]["attitude_deg"], "ctl_pos_m": PAPER_MAE["control"]["position"],
    "ctl_vel_mps": PAPER_MAE["control"]["velocity"], "ctl_att_deg": PAPER_MAE["control"]["attitude_deg"],
}
_MAE_KEYS = (("est_pos_m", "estimation", "position"), ("est_vel_mps", "estimation", "velocity"),
             ("est_att_deg", "estimation", "attitude_deg"), ("ctl_pos_m", "control", "position"),
             ("ctl_vel_mps", "control", "velocity"), ("ctl_att_deg", "control", "attitude_deg"))


def row_of(seed: int, metrics: dict) -> dict:
    """One seed's figures, flat."""
    row = {"seed": int(seed), "stop_reason": metrics.get("stop_reason"), "flown_s": metrics.get("duration_s")}
    for key, part, q in _MAE_KEYS:
        row[key] = metrics[part][q]["mae"] if metrics.get(part) else None
    cons = metrics.get("consistency") or {}
    row["nees"] = cons.get("nees_mean")
    row["fixes_applied"] = cons.get("fixes_applied")
    rejected = cons.get("rejected") or {}
    row["fixes_rejected"] = int(sum(rejected.values())) if rejected else None
    row["rejected"] = rejected
    row["filter_resets"] = cons.get("resets")
    return row


def fly_seed(overrides: list[str], seed: int, threads: int = 1) -> tuple[dict, tuple | None]:
    """Fly one seed (in a worker process); returns its row and its NEES series."""
    os.environ.setdefault("PYTHONWARNINGS", "ignore")
    from vitlctl.config import compose
    from vitlctl.pipeline import run_flight

    cfg = compose([*overrides, f"seed={seed}", "run.record=false", "run.print_table=false"])
    if threads and "threads" in cfg.perception:
        cfg.perception.threads = threads
    with tempfile.TemporaryDirectory() as tmp:
        res = run_flight(cfg, Path(tmp))
    series = None if res.nees is None else (np.asarray(res.nees[0]), np.asarray(res.nees[1]))
    return row_of(seed, res.metrics), series


def summarise(rows: list[dict], series: list[tuple | None]) -> dict:
    """Median, p90 and worst per metric, the completion rate and the Monte-Carlo NEES test."""
    n = len(rows)
    complete = [r["stop_reason"] == "mission_complete" for r in rows]
    out: dict = {"seeds": n, "completed": int(sum(complete)), "completion_rate": sum(complete) / n if n else 0.0,
                 "stop_reasons": {}, "metrics": {}}
    for r in rows:
        out["stop_reasons"][r["stop_reason"]] = out["stop_reasons"].get(r["stop_reason"], 0) + 1
    for key, label, unit, larger_worse in METRICS:
        vals = np.array([r[key] for r in rows if r.get(key) is not None], dtype=float)
        if vals.size == 0:
            continue
        worst_i = int(np.argmax(vals) if larger_worse else np.argmin(vals))
        seeds = [r["seed"] for r in rows if r.get(key) is not None]
        out["metrics"][key] = {
            "label": label, "unit": unit, "median": float(np.median(vals)),
            "p90": float(np.percentile(vals, 90 if larger_worse else 10)), "worst": float(vals[worst_i]),
            "worst_seed": int(seeds[worst_i]), "paper": PAPER.get(key),
        }
    done = [s for s, c in zip(series, complete) if c and s is not None]
    out["monte_carlo_nees"] = monte_carlo_nees(done) if len(done) >= 2 else None
    return out


def run_flights(jobs: list[tuple[list[str], int]], n_jobs: int = 2, progress=None) -> list[tuple[dict, tuple | None]]:
    """Fly every ``(overrides, seed)`` job, ``n_jobs`` at a time (joblib processes), in order.

    ``progress(done, total, row)`` after each.
    """
    from joblib import Parallel, delayed

    threads = 1 if n_jobs > 1 else 0
    saved = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "NUMBA_NUM_THREADS")}
    if n_jobs > 1:
        # one thread per worker: two workers each spinning 2 torch/OpenMP threads on 2 cores run 3x slower.  The
        # workers inherit it; this process gets its own back after (numba refuses a thread count changed under it)
        os.environ.update({"OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"})
    try:
        todo = [delayed(fly_seed)(overrides, seed, threads) for overrides, seed in jobs]
        results = (Parallel(n_jobs=n_jobs, return_as="generator")(todo) if n_jobs > 1
                   else (f(*a, **k) for f, a, k in todo))
        out = []
        for row, ser in results:
            out.append((row, ser))
            if progress:
                progress(len(out), len(jobs), row)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return out


def run_seeds(overrides: list[str], seeds: list[int], jobs: int = 2, progress=None) -> tuple[list[dict], list]:
    """Fly one configuration over ``seeds``; returns the rows and the NEES series, in seed order."""
    done = run_flights([(overrides, s) for s in seeds], jobs, progress)
    order = np.argsort([row["seed"] for row, _ in done])
    return [done[i][0] for i in order], [done[i][1] for i in order]


def print_summary(summary: dict, console, title: str) -> None:
    from rich.table import Table

    t = Table(title=title)
    for col in ("metric", "median", "p90", "worst (seed)", "paper MAE"):
        t.add_column(col, justify="left" if col == "metric" else "right")
    for key, m in summary["metrics"].items():
        fmt = "{:.0f}" if key in ("fixes_applied", "fixes_rejected", "filter_resets") else (
            "{:.1f}" if key in ("flown_s", "nees") else "{:.4f}")
        unit = f" ({m['unit']})" if m["unit"] else ""
        t.add_row(m["label"] + unit, fmt.format(m["median"]), fmt.format(m["p90"]),
                  f"{fmt.format(m['worst'])} ({m['worst_seed']})", "" if m["paper"] is None else f"{m['paper']:.3f}")
    console.print(t)
    reasons = ", ".join(f"{k} {v}" for k, v in summary["stop_reasons"].items())
    console.print(f"completed {summary['completed']} of {summary['seeds']} ({100 * summary['completion_rate']:.0f} %); "
                  f"stops: {reasons}", highlight=False)
    mc = summary.get("monte_carlo_nees")
    if mc:
        console.print(
            f"Monte-Carlo NEES over {mc['runs']} completed flights ({mc['dof']} dof, {mc['times']} times): time-averaged "
            f"ANEES {mc['anees_mean']:.2f}, 95 % interval [{mc['anees_interval'][0]:.2f}, {mc['anees_interval'][1]:.2f}] "
            f"(batch means) -> {'inside' if mc['mean_ok'] else 'outside'}; per time, "
            f"{100 * mc['inside_fraction']:.1f} % inside the band [{mc['band_per_time'][0]:.2f}, "
            f"{mc['band_per_time'][1]:.2f}] of independent runs (needs {100 * mc['inside_fraction_needed']:.1f} %); "
            f"runs' NEES correlated at {mc['cross_run_correlation']:.2f} -> verdict by the {mc['test']}: "
            f"{'CONSISTENT' if mc['consistent'] else 'NOT consistent'}", highlight=False)

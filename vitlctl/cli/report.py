"""``vitlctl report``: the evaluation table and figures of recorded flights, several compared."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from vitlctl.console import console, fail


def report(run_dirs: list[Path] = typer.Argument(..., help="One run folder, or several to compare.")):
    """Evaluation table and figures of recorded flights (``RUN_DIR/report/``); several runs are compared."""
    import time

    from vitlctl.evaluation import UNITS, print_table
    from vitlctl.report import compare, make_report

    t0 = time.perf_counter()
    results = []
    for d in run_dirs:
        try:
            with console.status(f"reporting {d} ..."):
                results.append(make_report(d))
        except (FileNotFoundError, ValueError) as exc:
            fail(str(exc))
    for r in results:
        tag = " (recovered from an unfinished log)" if r["recovered"] else ""
        print_table(r["metrics"], console, title=f"{r['run']}{tag}")
        if r.get("log_damage"):  # corrupt chunks skipped (counted), the rest read
            console.print(f"log: {r['log_damage']}", highlight=False, soft_wrap=True)  # one line, however long
        if r["timing"]:
            tm = r["timing"]
            console.print(
                f"vision: {tm['fixes']} fixes, {tm['vision_rate_hz']:.2f} Hz, delay mean {tm['delay_mean_s']:.3f} s "
                f"p95 {tm['delay_p95_s']:.3f} s, {tm['out_of_order']} out of order",
                highlight=False,
            )
        console.print(f"figures: {Path(r['figures'][0]).parent}", highlight=False)
    if len(results) > 1:
        cmp = compare(run_dirs)
        table = Table(title="comparison (MAE)")
        table.add_column("")
        for r in cmp["runs"]:
            table.add_column(Path(r["run"]).name, justify="right")
        for part in ("estimation", "control"):
            for q in ("position", "velocity", "attitude_deg"):
                table.add_row(f"{part} {q.replace('_deg', '')} ({UNITS[q]})",
                              *[f"{r['metrics'][part][q]['mae']:.4f}" for r in cmp["runs"]])
        console.print(table)
        console.print(f"overlay: {cmp['figure']}", highlight=False)
    console.print(f"report took {time.perf_counter() - t0:.1f} s", highlight=False)

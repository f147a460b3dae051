"""``vitlctl campaign faults``: every fault scenario, over seeds; one row each, a table and JSON."""

from __future__ import annotations

import json
import time
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from vitlctl.cli.common import split_args, validated
from vitlctl.console import ProgressLog, console, fail


def campaign_faults(
    ctx: typer.Context,
    json_path: Path = typer.Option(None, "--json", help="Write every row and the per-scenario summary to this JSON file."),
    seeds: int = typer.Option(3, help="Seeds per scenario in simulated time (0, 1, ...)."),
    scenarios: str = typer.Option("all", help="Comma-separated scenario names, or all."),
    workers: int = typer.Option(2, help="Simulated flights run side by side (one core each)."),
    out: Path = typer.Option(None, help="Folder for the flights' run folders (default runs/campaign/<time>)."),
    realtime: bool = typer.Option(False, "--realtime", help="Also fly the process-level scenarios (kills, the stall, "
                                                            "the link) and three fix faults in real time, once each, "
                                                            "on a shorter outback."),
):
    """Fly every fault scenario (conf/faults/) and judge what the failsafes did.

    Simulated time, over seeds, on the outback mission with the oracle's fixes
    (extra Hydra overrides apply to every flight).  A row fails when the flight
    does not end in the scenario's controlled landing or documented stop, detects
    a vision fault later than failsafe.vision_timeout_s + 0.2 s, leaves the log
    short of the stop, or leaves anything running; the exit status is 1 then.
    """
    from vitlctl.campaign import EXPECTED, REALTIME, fmt, run_campaign, summarise
    from vitlctl.config.faults import REALTIME_ONLY

    overrides, _ = split_args(list(ctx.args))
    base = ["+mission=outback", "perception=oracle", *overrides]
    names = list(EXPECTED) if scenarios == "all" else [s.strip() for s in scenarios.split(",") if s.strip()]
    unknown = [n for n in names if n not in EXPECTED]
    if unknown:
        fail(f"--scenarios: unknown {', '.join(unknown)}; one of {', '.join(EXPECTED)}")
    if seeds < 1:
        fail("--seeds: at least 1")
    validated(base)
    out_dir = out or Path("runs") / "campaign" / time.strftime("%Y-%m-%d_%H-%M-%S")
    out_dir.mkdir(parents=True, exist_ok=True)
    rt_names = [n for n in REALTIME if n in names] if realtime else []
    total = len([n for n in names if n not in REALTIME_ONLY]) * seeds + len(rt_names)
    done = [0]
    t0 = time.perf_counter()
    with ProgressLog("campaign faults", total) as prog:  # flights done; a log: a line per flight
        def progress(row):
            done[0] += 1
            prog.note(done[0], f"{row['scenario']} ({row['runtime']}) seed {row['seed']}: {row['stop_reason']}, "
                               f"{'ok' if row['ok'] else 'FAILED'}")

        rows = run_campaign(names, list(range(seeds)), base, out_dir, workers=workers, realtime=rt_names,
                            progress=progress)
    wall = time.perf_counter() - t0
    table = Table(title=f"campaign faults ({len(rows)} flights, {wall:.0f} s)")
    right = ("seed", "detect s", "est err m", "trk err m", "log gap s")
    for col in ("scenario", "rt", "seed", "failsafe", "detect s", "stop", "est err m", "trk err m", "log gap s",
                "landed x, y m", "ok"):
        table.add_column(col, justify="right" if col in right else "left", overflow="fold")
    for r in rows:
        where = f"{r['landed_xy_m'][0]:.2f}, {r['landed_xy_m'][1]:.2f}" if r["landed"] else "in the air"
        if r["landed"] and r["in_deck_circle"]:
            where += " ◎"
        verdict = "ok" if r["ok"] else "FAIL"
        if not r["log_complete"] or r["left_running"]:
            verdict += f" (log {'complete' if r['log_complete'] else 'SHORT'}, {r['left_running']} left)"
        table.add_row(r["scenario"], "real" if r["runtime"] == "realtime" else r["runtime"], str(r["seed"]),
                      r["failsafe"], fmt(r["detect_s"]), r["stop_reason"].replace("landed_failsafe_", "landed: "),
                      fmt(r["est_err_max_m"], 3), fmt(r["track_err_max_m"], 3), fmt(r["log_gap_s"], 3), where, verdict)
    # a log (not a terminal) gets the table's natural width; a terminal folds it to fit
    (console if console.is_terminal else Console(width=170)).print(table)
    failed = [r for r in rows if not r["ok"]]
    for r in failed:
        console.print(f"FAIL {r['scenario']} ({r['runtime']}, seed {r['seed']}): {r['why']}")
    console.print(f"{len(rows) - len(failed)}/{len(rows)} flights ended as their scenario must, "
                  f"{sum(r['log_complete'] for r in rows)} with the log complete to the stop, "
                  f"{sum(r['left_running'] for r in rows)} processes or ports left (◎: landed in the deck's circle); "
                  f"run folders under {out_dir}")
    if json_path:
        json_path.write_text(json.dumps({"rows": rows, "summary": summarise(rows), "overrides": overrides,
                                         "seeds": seeds, "wall_s": wall}, indent=2))
        console.print(f"wrote {json_path}")
    if failed:
        raise typer.Exit(1)

"""``vitlctl soak``: a long real-time run at the commanded rate, reported per window and as trends per hour."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.table import Table

from vitlctl.cli.common import split_args, validated
from vitlctl.console import ProgressLog, console


def soak(
    ctx: typer.Context,
    duration: float = typer.Option(3600.0, help="Seconds to run."),
    window: float = typer.Option(60.0, help="Seconds per reported window."),
    json_path: Path = typer.Option(None, "--json", help="Write the windows and trends to this JSON file."),
):
    """Long real-time run at the commanded rate: rate, delay and memory per window, and their trends per hour.

    Extra arguments are config overrides, e.g. ``scheduling.rate_hz=8.5 scheduling.instances=3``.
    """
    from datetime import datetime

    from vitlctl.runtime.bench import soak as run_soak

    overrides, _ = split_args(list(ctx.args))
    overrides = ["+mission=hover", f"mission.hover_s={duration + 60:g}", "runtime=realtime",
                 "runtime.show_status=false", *overrides]
    cfg, typed = validated(overrides)
    run_dir = Path("runs") / "soak" / f"{datetime.now():%Y-%m-%d-%H-%M-%S}"
    run_dir.mkdir(parents=True, exist_ok=True)
    # the run's fraction; each closed window on the bar and as a log line, else a log line every LOG_EVERY_S
    with ProgressLog("soak", 1.0, count=False) as prog:
        last = ["first window open"]

        def progress(frac, w):
            last[0] = (f"last window {w['frequency_hz']:.2f} Hz, delay {w['delay_mean_s']:.3f} s, "
                       f"{w['dropped_total']} dropped, {sum(v for v in w['rss_mb'].values() if v == v):.0f} MB")
            prog.note(frac, f"t = {w['t_end_s']:.0f}/{duration:g} s  {last[0]}")

        def tick(frac, fixes):
            prog.update(frac, f"t = {frac * duration:.0f}/{duration:g} s  {last[0]}; {fixes} fixes since")

        result = run_soak(typed, duration, window, run_dir, progress=progress, tick=tick)
    table = Table(title=f"soak: commanded {result['commanded_rate_hz']:g} Hz from {result['instances']} instances")
    for col in ("t [s]", "rate Hz", "delay s", "p95 s", "dropped", "memory MB"):
        table.add_column(col, justify="right")
    for w in result["windows"]:
        table.add_row(f"{w['t_end_s']:.0f}", f"{w['frequency_hz']:.3f}", f"{w['delay_mean_s']:.3f}",
                      f"{w['delay_p95_s']:.3f}", str(w["dropped_total"]),
                      f"{sum(v for v in w['rss_mb'].values() if v == v):.0f}")
    console.print(table)
    tr = result["trend_per_hour"]
    if result["interrupted"]:
        console.print(f"interrupted after {len(result['windows'])} windows: the figures cover those", highlight=False)
    console.print(f"trend per hour: rate {tr['frequency_hz']:+.4f} Hz, delay {tr['delay_mean_s']:+.4f} s, "
                  f"memory {tr['rss_total_mb']:+.1f} MB", highlight=False)
    out = json_path or (run_dir / "soak.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    console.print(f"wrote {out}")

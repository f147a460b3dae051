"""The ``vitlctl`` command line (typer).

Flight commands hand their extra arguments to a ``@hydra.main`` function, so
Hydra overrides, ``-m`` multirun and ``hydra/launcher=joblib`` work as in any
Hydra app; before that, every job's config is composed and validated here so
a bad key or value fails with one line and nothing is launched.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import typer
from rich.table import Table

from vitlctl.config import ConfigError, ensure_registered, expand_sweep, load
from vitlctl.console import PASS_THROUGH as _PASS_THROUGH
from vitlctl.console import console
from vitlctl.console import fail as _fail

app = typer.Typer(no_args_is_help=True, add_completion=False, help="Vision-in-the-loop validation of ship-based UAV flight.")
bench_app = typer.Typer(no_args_is_help=True, help="Benchmarks: print a table and write JSON.")
app.add_typer(bench_app, name="bench")


def _register_subcommands() -> None:
    from vitlctl.gui.cli import gui_command
    from vitlctl.perception.cli import eval_perception_cmd, export_onnx_cmd, train_cmd
    from vitlctl.render.cli import bench_render_command, render_app

    app.add_typer(render_app, name="render")
    bench_app.command("render")(bench_render_command)
    app.command("gui", context_settings={"allow_extra_args": True, "ignore_unknown_options": True})(gui_command)
    app.command("train")(train_cmd)
    export_app = typer.Typer(no_args_is_help=True, help="Export models for deployment runtimes.")
    export_app.command("onnx")(export_onnx_cmd)
    app.add_typer(export_app, name="export")
    eval_app = typer.Typer(no_args_is_help=True, help="Evaluate components on held-out data.")
    eval_app.command("perception")(eval_perception_cmd)
    app.add_typer(eval_app, name="eval")


_register_subcommands()


def _split_args(args: list[str]) -> tuple[list[str], bool]:
    """Hydra overrides and whether -m/--multirun was given (other flags go to Hydra as they are)."""
    multirun = any(a in ("-m", "--multirun") for a in args)
    overrides = [a for a in args if not a.startswith("-")]
    return overrides, multirun


def _validated(overrides: list[str]):
    """Compose, validate and dry-build (nothing runs): every config error surfaces here."""
    from vitlctl.pipeline import build_flight

    try:
        cfg, typed = load(overrides)
        build_flight(typed)
        return cfg, typed
    except ConfigError as exc:
        _fail(str(exc))


@app.command(context_settings=_PASS_THROUGH)
def fly(ctx: typer.Context):
    """Fly a mission, e.g. ``vitlctl fly +mission=outback estimator=truth``; ``-m`` sweeps."""
    args = list(ctx.args)
    overrides, multirun = _split_args(args)
    jobs = expand_sweep(overrides) if multirun else [overrides]
    for job in jobs:
        _validated(job)
    from vitlctl.fly import hydra_entry

    # Hydra's parser wants -m before the overrides; users may put it anywhere.
    ordered = [a for a in args if a in ("-m", "--multirun")] + [a for a in args if a not in ("-m", "--multirun")]
    sys.argv = ["vitlctl-fly", *ordered]
    hydra_entry()


@app.command(context_settings=_PASS_THROUGH)
def config(ctx: typer.Context, resolve: bool = typer.Option(False, help="Resolve ${...} interpolations.")):
    """Print the composed config for the given overrides (read-only)."""
    from omegaconf import OmegaConf

    overrides, _ = _split_args(list(ctx.args))
    cfg, _ = _validated(overrides)
    console.print(OmegaConf.to_yaml(cfg, resolve=resolve), highlight=False, end="")


@bench_app.command("loop", context_settings=_PASS_THROUGH)
def bench_loop(
    ctx: typer.Context,
    json_path: Path = typer.Option(None, "--json", help="Write the figures to this JSON file."),
    repeats: int = typer.Option(3, help="Flights per variant; the best is reported (the least disturbed)."),
):
    """Simulated seconds per wall second of the default flight stack on the outback mission.

    The flight stack (plant, IMU, Vicon, oracle fixes at the paper's worst case,
    DKF, mission, controller) runs on one core; it is timed without the MCAP log (the loop) and with it
    (the log's writer process then runs beside it).
    """
    from vitlctl.pipeline import run_flight

    overrides, _ = _split_args(list(ctx.args))
    if not any(o.startswith("+mission=") for o in overrides):
        overrides = ["+mission=outback", *overrides]
    if not any(o.startswith("perception=") for o in overrides):
        overrides = ["perception=oracle", *overrides]  # the loop's benchmark: oracle fixes (no network in the loop)
    cfg, _ = _validated(overrides)
    rest = [o for o in overrides if not o.startswith("+mission=")]
    warm, _ = _validated(["+mission=hover", "mission.hover_s=0.5", *rest])
    results = {}
    with tempfile.TemporaryDirectory() as tmp, console.status("warming up (compiling the core)..."):
        run_flight(warm, Path(tmp) / "warmup")
        for record in (False, True):
            best = None
            for i in range(max(1, repeats)):
                m = run_flight(cfg, Path(tmp) / f"bench-{record}-{i}", record=record).metrics
                if best is None or m["wall_s"] < best["wall_s"]:
                    best = m
            results[record] = best
    loop, logged = results[False], results[True]
    out = {
        "real_time_factor": loop["real_time_factor"],
        "sim_s": loop["duration_s"],
        "wall_s": loop["wall_s"],
        "with_mcap_log": {"real_time_factor": logged["real_time_factor"], "wall_s": logged["wall_s"]},
        "overrides": overrides,
        "repeats": repeats,
    }
    table = Table(title="bench loop (outback, 200 Hz)")
    for col in ("variant", "sim_s", "wall_s", "real-time factor"):
        table.add_column(col, justify="right")
    table.add_row("flight stack, one core", f"{loop['duration_s']:.1f}", f"{loop['wall_s']:.2f}",
                  f"{loop['real_time_factor']:.1f}x")
    table.add_row("+ MCAP log of every topic", f"{logged['duration_s']:.1f}", f"{logged['wall_s']:.2f}",
                  f"{logged['real_time_factor']:.1f}x")
    console.print(table)
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(out, indent=2))
        console.print(f"wrote {json_path}")


@bench_app.command("dkf")
def bench_dkf_cmd(
    json_path: Path = typer.Option(None, "--json", help="Write the figures to this JSON file."),
    repeats: int = typer.Option(100, help="Delayed updates timed per delay and mode."),
    gyro_bias: bool = typer.Option(True, "--gyro-bias/--no-gyro-bias", help="15-state filter (the flight default) or 12."),
):
    """Cost of the DKF per IMU step and per delayed update (0.05, 0.55, 5.5 s at 200 Hz) vs a numpy baseline."""
    from vitlctl.estimation.bench import bench_dkf, print_bench_table

    with console.status("timing the delayed Kalman filter..."):
        result = bench_dkf(repeats=repeats, estimate_gyro_bias=gyro_bias)
    print_bench_table(result, console)
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(result, indent=2))
        console.print(f"wrote {json_path}")


@bench_app.command("accuracy", context_settings=_PASS_THROUGH)
def bench_accuracy_cmd(
    ctx: typer.Context,
    seeds: int = typer.Option(20, help="Flights: seeds first_seed .. first_seed + seeds - 1."),
    first_seed: int = typer.Option(0, help="First seed (calibration runs use another range than reported ones)."),
    jobs: int = typer.Option(2, help="Flights in parallel (worker processes, one thread each)."),
    json_path: Path = typer.Option(None, "--json", help="Write the rows and the summary to this JSON file."),
):
    """The same flight over many seeds: median, p90 and worst of every error, completion rate, Monte-Carlo NEES.

    Extra arguments are config overrides (default mission: ``+mission=outback``), e.g.
    ``perception=oracle`` or ``estimator.mode=naive``.
    """
    from datetime import datetime

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from vitlctl.accuracy import print_summary, run_seeds, summarise

    if seeds < 1:
        _fail(f"--seeds: must be >= 1, got {seeds}")
    if jobs < 1:
        _fail(f"--jobs: must be >= 1, got {jobs}")
    if first_seed < 0:
        _fail(f"--first-seed: must be >= 0, got {first_seed}")
    overrides, _ = _split_args(list(ctx.args))
    if not any(o.lstrip("+").startswith("mission=") for o in overrides):
        overrides = ["+mission=outback", *overrides]
    _validated(overrides)
    seed_list = list(range(first_seed, first_seed + seeds))
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                  console=console) as prog:
        task = prog.add_task("bench accuracy", total=len(seed_list))

        def progress(done, total, row):
            line = f"seed {row['seed']}: {row['stop_reason']}, est {row['est_pos_m'] or float('nan'):.3f} m"
            prog.update(task, completed=done, description=line)
            if not console.is_terminal:  # a log: one line per flight instead of a live bar
                console.print(f"[{done}/{total}] {line}", highlight=False)

        rows, series = run_seeds(overrides, seed_list, jobs=jobs, progress=progress)
    summary = summarise(rows, series)
    print_summary(summary, console, title=f"bench accuracy: {' '.join(overrides)} over {len(rows)} seeds "
                                          f"({seed_list[0]}..{seed_list[-1]})")
    out = json_path or Path("runs") / "bench" / f"accuracy-{datetime.now():%Y-%m-%d-%H-%M-%S}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"overrides": overrides, "seeds": seed_list, "summary": summary, "rows": rows},
                              indent=2))
    import numpy as np

    series_path = out.with_suffix(".nees.npz")  # each flight's NEES series, for a re-analysis
    np.savez_compressed(series_path, **{f"{k}_{r['seed']}": v for r, s in zip(rows, series) if s is not None
                                        for k, v in zip(("t", "nees"), s)})
    console.print(f"wrote {out} and {series_path}", highlight=False)


def _parse_instances(spec: str) -> list[int]:
    """'1..4' -> [1, 2, 3, 4]; '2' -> [2]; '1,3' -> [1, 3]."""
    try:
        if ".." in spec:
            lo, hi = (int(x) for x in spec.split(".."))
            out = list(range(lo, hi + 1))
        else:
            out = [int(x) for x in spec.split(",")]
    except ValueError:
        _fail(f"--instances: expected N, A..B or A,B,..., got {spec!r}")
    if not out or min(out) < 1:
        _fail(f"--instances: needs at least one instance, got {spec!r}")
    return out


@bench_app.command("inference", context_settings=_PASS_THROUGH)
def bench_inference_cmd(
    ctx: typer.Context,
    instances: str = typer.Option("1..4", help="Instance counts: N, A..B or A,B,..."),
    duration: float = typer.Option(20.0, help="Measured seconds per configuration (after a 3 s warm-up)."),
    rate: float = typer.Option(20.0, help="Commanded frame rate; above the throughput so every instance stays busy."),
    json_path: Path = typer.Option(None, "--json", help="Write the figures to this JSON file (and the plot beside it)."),
):
    """Fix rate and delay of 1..N parallel staggered estimator instances, without and with the flight controller.

    Extra arguments are config overrides, e.g. ``perception=oracle`` or a model size
    (``perception.checkpoint=...``).
    """
    from datetime import datetime

    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from vitlctl.runtime.bench import bench_inference

    counts = _parse_instances(instances)
    if duration <= 0:
        _fail(f"--duration: must be > 0, got {duration}")
    overrides, _ = _split_args(list(ctx.args))
    overrides = ["+mission=outback", "runtime=realtime", f"scheduling.rate_hz={rate}",
                 "runtime.show_status=false", *overrides]
    cfg, typed = _validated(overrides)
    run_dir = Path("runs") / "bench" / f"inference-{datetime.now():%Y-%m-%d-%H-%M-%S}"
    run_dir.mkdir(parents=True, exist_ok=True)
    total = len(counts) * 2
    with Progress(TextColumn("{task.description}"), BarColumn(), TimeRemainingColumn(), console=console) as prog:
        task = prog.add_task("inference bench", total=total)
        done_cfgs = {}

        def progress(n, with_fc, frac):
            key = (n, with_fc)
            done_cfgs[key] = frac
            prog.update(task, completed=sum(done_cfgs.values()),
                        description=f"{n} instance{'s' if n > 1 else ''} {'with' if with_fc else 'without'} FC")

        result = bench_inference(typed, counts, duration, run_dir, progress=progress)
    result["perception"] = type(typed.perception).__name__
    result["overrides"] = overrides
    table = Table(title=f"bench inference ({result['perception']}, commanded {rate:g} Hz, {duration:g} s each)")
    for col in ("instances", "w/o FC Hz", "w/o FC delay s", "w/ FC Hz", "w/ FC delay s", "p95 delay w/ FC", "FC misses"):
        table.add_column(col, justify="right")
    by = {(r["instances"], r["with_fc"]): r for r in result["rows"]}
    for n in counts:
        a, b = by[(n, False)], by[(n, True)]
        table.add_row(str(n), f"{a['frequency_hz']:.2f}", f"{a['delay_s']:.3f}", f"{b['frequency_hz']:.2f}",
                      f"{b['delay_s']:.3f}", f"{b['delay_p95_s']:.3f}", str(b["fc_deadline_misses"]))
    console.print(table)
    out_json = json_path or (run_dir / "bench_inference.json")
    out_json.parent.mkdir(parents=True, exist_ok=True)
    out_json.write_text(json.dumps(result, indent=2))
    plot = out_json.with_suffix(".png")
    _plot_throughput_delay(result, plot)
    console.print(f"wrote {out_json} and {plot}")


@app.command(context_settings=_PASS_THROUGH)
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

    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from vitlctl.runtime.bench import soak as run_soak

    overrides, _ = _split_args(list(ctx.args))
    overrides = ["+mission=hover", f"mission.hover_s={duration + 60:g}", "runtime=realtime",
                 "runtime.show_status=false", *overrides]
    cfg, typed = _validated(overrides)
    run_dir = Path("runs") / "soak" / f"{datetime.now():%Y-%m-%d-%H-%M-%S}"
    run_dir.mkdir(parents=True, exist_ok=True)
    with Progress(TextColumn("{task.description}"), BarColumn(), TimeRemainingColumn(), console=console) as prog:
        task = prog.add_task("soak", total=1.0)

        def progress(frac, w):
            prog.update(task, completed=frac, description=(
                f"soak: {w['frequency_hz']:.2f} Hz, delay {w['delay_mean_s']:.3f} s, "
                f"{sum(v for v in w['rss_mb'].values() if v == v):.0f} MB"))

        result = run_soak(typed, duration, window, run_dir, progress=progress)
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


def _plot_throughput_delay(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.2))
    for with_fc, style in ((False, "o-"), (True, "s--")):
        rows = [r for r in result["rows"] if r["with_fc"] == with_fc]
        ax.plot([r["delay_s"] for r in rows], [r["frequency_hz"] for r in rows], style,
                label="with flight controller" if with_fc else "without flight controller")
        for r in rows:
            ax.annotate(str(r["instances"]), (r["delay_s"], r["frequency_hz"]), textcoords="offset points", xytext=(5, 4))
    ax.set_xlabel("average delay, capture to fix [s]")
    ax.set_ylabel("average fix rate [Hz]")
    ax.set_title("throughput-delay trade-off (labels: instances)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


@app.command()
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
            _fail(str(exc))
    for r in results:
        tag = " (recovered from an unfinished log)" if r["recovered"] else ""
        print_table(r["metrics"], console, title=f"{r['run']}{tag}")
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


def main() -> None:
    ensure_registered()
    app()


if __name__ == "__main__":
    main()

"""``vitlctl bench loop|dkf|accuracy|inference|network``: each prints a table and writes JSON.

``bench render`` is the renderers' own (``vitlctl/render/cli.py``); ``vitlctl/cli/__init__.py`` mounts them all
on ``bench``.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import typer
from rich.table import Table

from vitlctl.cli.common import split_args, validated
from vitlctl.console import ProgressLog, console, fail, real_time_factor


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

    overrides, _ = split_args(list(ctx.args))
    if not any(o.startswith("+mission=") for o in overrides):
        overrides = ["+mission=outback", *overrides]
    if not any(o.startswith("perception=") for o in overrides):
        overrides = ["perception=oracle", *overrides]  # the loop's benchmark: oracle fixes (no network in the loop)
    cfg, _ = validated(overrides)
    rest = [o for o in overrides if not o.startswith("+mission=")]
    warm, _ = validated(["+mission=hover", "mission.hover_s=0.5", *rest])
    results = {}
    repeats = max(1, repeats)
    # flights done on the bar (never a display inside a timed flight: it would be part of what is timed)
    with tempfile.TemporaryDirectory() as tmp, ProgressLog("bench loop", 1 + 2 * repeats) as prog:
        prog.update(0, "warming up (compiling the core) ...")
        run_flight(warm, Path(tmp) / "warmup")
        prog.note(1, "warmed up (the core compiled)")
        for record in (False, True):
            best = None
            for i in range(repeats):
                m = run_flight(cfg, Path(tmp) / f"bench-{record}-{i}", record=record).metrics
                if best is None or m["wall_s"] < best["wall_s"]:
                    best = m
                prog.note(2 + i + (repeats if record else 0), f"{'with' if record else 'without'} the MCAP log, "
                          f"flight {i + 1}/{repeats}: {m['wall_s']:.2f} s, {real_time_factor(m['real_time_factor'])} "
                          "real time")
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
                  real_time_factor(loop["real_time_factor"]))
    table.add_row("+ MCAP log of every topic", f"{logged['duration_s']:.1f}", f"{logged['wall_s']:.2f}",
                  real_time_factor(logged["real_time_factor"]))
    console.print(table)
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(out, indent=2))
        console.print(f"wrote {json_path}")


def bench_dkf_cmd(
    json_path: Path = typer.Option(None, "--json", help="Write the figures to this JSON file."),
    repeats: int = typer.Option(100, help="Delayed updates timed per delay and mode."),
    gyro_bias: bool = typer.Option(True, "--gyro-bias/--no-gyro-bias", help="15-state filter (the flight default) or 12."),
):
    """Cost of the DKF per IMU step and per delayed update (0.05, 0.55, 5.5 s at 200 Hz) vs a numpy baseline."""
    from vitlctl.estimation.bench import bench_dkf, print_bench_table

    with ProgressLog("bench dkf", 1) as prog:  # timed rounds done; a log: a line every LOG_EVERY_S
        result = bench_dkf(repeats=repeats, estimate_gyro_bias=gyro_bias,
                           progress=lambda done, total, line: prog.update(done, line, total=total))
    print_bench_table(result, console)
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(result, indent=2))
        console.print(f"wrote {json_path}")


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

    from vitlctl.accuracy import print_summary, run_seeds, summarise

    if seeds < 1:
        fail(f"--seeds: must be >= 1, got {seeds}")
    if jobs < 1:
        fail(f"--jobs: must be >= 1, got {jobs}")
    if first_seed < 0:
        fail(f"--first-seed: must be >= 0, got {first_seed}")
    overrides, _ = split_args(list(ctx.args))
    if not any(o.lstrip("+").startswith("mission=") for o in overrides):
        overrides = ["+mission=outback", *overrides]
    validated(overrides)
    seed_list = list(range(first_seed, first_seed + seeds))
    with ProgressLog("bench accuracy", len(seed_list)) as prog:  # flights done; a log: a line per flight
        def progress(done, total, row):
            prog.note(done, f"seed {row['seed']}: {row['stop_reason']}, est {row['est_pos_m'] or float('nan'):.3f} m")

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
        fail(f"--instances: expected N, A..B or A,B,..., got {spec!r}")
    if not out or min(out) < 1:
        fail(f"--instances: needs at least one instance, got {spec!r}")
    return out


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

    from vitlctl.runtime.bench import bench_inference

    counts = _parse_instances(instances)
    if duration <= 0:
        fail(f"--duration: must be > 0, got {duration}")
    overrides, _ = split_args(list(ctx.args))
    overrides = ["+mission=outback", "runtime=realtime", f"scheduling.rate_hz={rate}",
                 "runtime.show_status=false", *overrides]
    cfg, typed = validated(overrides)
    run_dir = Path("runs") / "bench" / f"inference-{datetime.now():%Y-%m-%d-%H-%M-%S}"
    run_dir.mkdir(parents=True, exist_ok=True)
    total = len(counts) * 2
    # configurations done (fractions of each); a log: a line every LOG_EVERY_S (the bench's loop calls this often)
    with ProgressLog("bench inference", total, count=False) as prog:
        done_cfgs = {}

        def progress(n, with_fc, frac, fixes):
            done_cfgs[(n, with_fc)] = frac
            prog.update(sum(done_cfgs.values()), f"{n} instance{'s' if n > 1 else ''} "
                                                 f"{'with' if with_fc else 'without'} FC: {fixes} fixes")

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


def bench_network_cmd(
    ctx: typer.Context,
    backends: str = typer.Option("torch,onnxruntime", help="Backends to time: torch, onnxruntime (comma-separated)."),
    threads: str = typer.Option("1", help="Intra-op thread counts to time each backend with: N or A,B,..."),
    frames: int = typer.Option(30, help="Rendered frames timed per configuration (after 3 warm-up passes)."),
    json_path: Path = typer.Option(None, "--json", help="Write the figures to this JSON file."),
):
    """One frame's TNN-MO forward pass, per backend and thread count: the estimator's network time (what an instance
    spends on a frame besides the PnP), on mesh frames of the mission's envelope.

    Extra arguments are config overrides (``perception.checkpoint=...``).  A thread count applies to the process
    (torch's is process-wide): of several configurations, each runs in a child process of its own.
    """
    import multiprocessing as mp

    names = [b.strip() for b in backends.split(",") if b.strip()]
    bad = [b for b in names if b not in ("torch", "onnxruntime")]
    if bad or not names:
        fail(f"--backends: {', '.join(bad) or 'none given'}; each one of torch, onnxruntime")
    try:
        counts = [int(x) for x in threads.split(",")]
    except ValueError:
        fail(f"--threads: {threads!r} is not N or A,B,...")
    if any(n < 1 for n in counts) or frames < 1:
        fail("--threads and --frames: each must be >= 1")
    overrides, _ = split_args(list(ctx.args))
    _cfg, typed = validated(["perception=tnnmo", *overrides])
    if not hasattr(typed.perception, "checkpoint"):
        fail("bench network times TNN-MO: leave perception=tnnmo (set perception.checkpoint=... for other weights)")
    rows = []
    ctx_mp = mp.get_context("spawn")
    with ProgressLog("bench network", len(names) * len(counts)) as prog:
        for b in names:
            for n in counts:
                prog.update(len(rows), f"{b} on {n} thread{'s' if n > 1 else ''}")
                job = (typed.perception.checkpoint, b, n, frames)
                if len(names) * len(counts) == 1:  # one configuration: its thread count is this process's own
                    got = _time_network(*job)
                else:
                    with ctx_mp.Pool(1) as pool:
                        got = pool.apply(_time_network, job)
                if isinstance(got, str):
                    fail(got)
                rows.append(got)
    table = Table(title=f"bench network (TNN-MO forward pass, {frames} frames each)")
    for col in ("backend", "threads", "median ms", "p90 ms", "max ms", "frames/s"):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(r["backend"], str(r["threads"]), f"{r['median_ms']:.1f}", f"{r['p90_ms']:.1f}",
                      f"{r['max_ms']:.1f}", f"{1e3 / r['median_ms']:.1f}")
    console.print(table)
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps({"frames": frames, "checkpoint": typed.perception.checkpoint, "rows": rows},
                                        indent=2))
        console.print(f"wrote {json_path}")


def _time_network(checkpoint: str, backend: str, threads: int, frames: int):
    """In a child process: the forward-pass times of one backend on ``threads`` threads (a dict), or the one-line
    reason it cannot run (a str)."""
    import time
    import warnings

    import numpy as np

    warnings.filterwarnings("ignore")  # the ONNX exporter's tracer warnings (the export is checked in the tests)
    from vitlctl.config.renderer import MeshRendererConfig
    from vitlctl.perception.data import EVAL_SEED, MISSION_ENVELOPE, render_sample
    from vitlctl.perception.estimator import BackendError, TnnmoEstimator
    from vitlctl.render.mesh import MeshRenderer

    try:
        est = TnnmoEstimator(checkpoint, threads=threads, backend=backend)
    except (BackendError, FileNotFoundError) as exc:
        return str(exc).splitlines()[0]
    renderer = MeshRenderer(MeshRendererConfig())
    imgs = [render_sample(renderer, MISSION_ENVELOPE, EVAL_SEED + 100 + i, 0).image for i in range(min(frames, 8))]
    for img in imgs[:3]:
        est.network(img)
    ms = []
    for i in range(frames):
        t = time.perf_counter()
        est.network(imgs[i % len(imgs)])
        ms.append(1e3 * (time.perf_counter() - t))
    a = np.asarray(ms)
    return {"backend": backend, "threads": threads, "median_ms": float(np.median(a)),
            "p90_ms": float(np.percentile(a, 90)), "max_ms": float(a.max()), "frames": frames}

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
from rich.console import Console
from rich.table import Table

from vitlctl.config import ConfigError, ensure_registered, expand_sweep, load

app = typer.Typer(no_args_is_help=True, add_completion=False, help="Vision-in-the-loop validation of ship-based UAV flight.")
bench_app = typer.Typer(no_args_is_help=True, help="Benchmarks: print a table and write JSON.")
app.add_typer(bench_app, name="bench")

console = Console()
err_console = Console(stderr=True)

_PASS_THROUGH = {"allow_extra_args": True, "ignore_unknown_options": True}


def _fail(message: str, code: int = 2):
    err_console.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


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

    sys.argv = ["vitlctl-fly", *args]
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
):
    """Simulated seconds per wall second of the default flight stack on the outback mission."""
    from vitlctl.pipeline import run_flight

    overrides, _ = _split_args(list(ctx.args))
    if not any(o.startswith("+mission=") for o in overrides):
        overrides = ["+mission=outback", *overrides]
    cfg, _ = _validated(overrides)
    warm, _ = _validated(["+mission=hover", "mission.hover_s=0.5", *[o for o in overrides if not o.startswith("+mission=")]])
    with tempfile.TemporaryDirectory() as tmp, console.status("warming up (compiling the core)..."):
        run_flight(warm, Path(tmp) / "warmup")
    with tempfile.TemporaryDirectory() as tmp, console.status("flying the mission in simulated time..."):
        result = run_flight(cfg, Path(tmp) / "bench")
    m = result.metrics
    out = {
        "real_time_factor": m["real_time_factor"],
        "sim_s": m["duration_s"],
        "wall_s": m["wall_s"],
        "overrides": overrides,
        "topics_logged": result.topic_counts,
    }
    table = Table(title="bench loop")
    for col in ("mission", "sim_s", "wall_s", "real-time factor"):
        table.add_column(col, justify="right")
    table.add_row(str(cfg.mission.name), f"{out['sim_s']:.1f}", f"{out['wall_s']:.2f}", f"{out['real_time_factor']:.1f}x")
    console.print(table)
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(out, indent=2))
        console.print(f"wrote {json_path}")


def main() -> None:
    ensure_registered()
    app()


if __name__ == "__main__":
    main()

"""The ``vitlctl`` command line (typer): the root app, where every command group is mounted.

One module per group: ``flight`` (``fly``, ``config``), ``bench`` (``bench loop|dkf|accuracy|inference``),
``soak``, ``report``, ``keys`` (``keys generate``), ``hw`` (``hw check``), ``kill``; ``common`` holds the
helpers they share (argument split, config validation).  The renderers', GUI's and pose estimator's commands
come from ``render/cli.py``, ``gui/cli.py`` and ``perception/cli.py``.  Command modules import their heavy
libraries inside the command bodies, so ``vitlctl --help`` and ``vitlctl config`` stay fast.
"""

from __future__ import annotations

import typer

from vitlctl.cli import bench, campaign, flight, hw, keys, kill, report, soak
from vitlctl.config import ensure_registered
from vitlctl.console import PASS_THROUGH

app = typer.Typer(no_args_is_help=True, add_completion=False, help="Vision-in-the-loop validation of ship-based UAV flight.")
bench_app = typer.Typer(no_args_is_help=True, help="Benchmarks: print a table and write JSON.")
app.add_typer(bench_app, name="bench")
campaign_app = typer.Typer(no_args_is_help=True, help="Campaigns: many flights, one verdict each; a table and JSON.")
app.add_typer(campaign_app, name="campaign")
keys_app = typer.Typer(no_args_is_help=True, help="CURVE keys of the real-time processes (docs/security.md).")
app.add_typer(keys_app, name="keys")
hw_app = typer.Typer(no_args_is_help=True, help="The vehicle's hardware: check each device before a flight.")
app.add_typer(hw_app, name="hw")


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


def _register_commands() -> None:
    """This package's own commands, in the order ``--help`` lists them (after gui and train)."""
    app.command("fly", context_settings=PASS_THROUGH)(flight.fly)
    app.command("config", context_settings=PASS_THROUGH)(flight.config)
    bench_app.command("loop", context_settings=PASS_THROUGH)(bench.bench_loop)
    bench_app.command("dkf")(bench.bench_dkf_cmd)
    bench_app.command("accuracy", context_settings=PASS_THROUGH)(bench.bench_accuracy_cmd)
    bench_app.command("inference", context_settings=PASS_THROUGH)(bench.bench_inference_cmd)
    bench_app.command("network", context_settings=PASS_THROUGH)(bench.bench_network_cmd)
    app.command("soak", context_settings=PASS_THROUGH)(soak.soak)
    campaign_app.command("faults", context_settings=PASS_THROUGH)(campaign.campaign_faults)
    app.command("report")(report.report)
    keys_app.command("generate", context_settings=PASS_THROUGH)(keys.keys_generate)
    hw_app.command("check", context_settings=PASS_THROUGH)(hw.hw_check)
    app.command("kill", context_settings=PASS_THROUGH)(kill.kill)


_register_subcommands()
_register_commands()


def main() -> None:
    ensure_registered()
    app()

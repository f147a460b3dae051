"""``vitlctl hw check [overrides]``: one line per device of the configured hardware, and a non-zero exit when
any fails (``vitlctl.hwcheck``)."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from vitlctl.console import console, fail


def hw_check(ctx: typer.Context,
             duration: float = typer.Option(2.0, "--duration", help="Seconds each device is measured.", min=0.2,
                                            max=600.0),
             role: str = typer.Option("both", "--role", help="Which machine this is: both (one machine), ground "
                                      "(serves the clock for the onboard machine's check) or onboard."),
             json_path: Path = typer.Option(None, "--json", help="Write the lines to this JSON file.")):
    """Measure each device (IMU, motion capture, camera, motors, the ground-onboard link) for --duration s: its
    rate, latency and a sanity figure, pass or fail; exit 1 when any fails.  Extra arguments are config
    overrides (``hardware=lab hardware.imu.port=/dev/ttyUSB0``); the link is runtime=realtime's."""
    from vitlctl.cli.common import split_args
    from vitlctl.config import ConfigError, load
    from vitlctl.hwcheck import ROLES, print_table, run_checks

    if role not in ROLES:
        fail(f"--role: {role!r} is none of {', '.join(ROLES)}")
    overrides, _ = split_args(list(ctx.args))
    if not any(o.startswith("runtime=") for o in overrides):
        overrides = ["runtime=realtime", *overrides]  # the link's hosts and ports are the real-time runtime's
    try:
        cfg, typed = load(overrides)
        rows = run_checks(typed, duration, role)
    except ConfigError as exc:
        fail(str(exc))
    hardware = cfg.hardware.get("_target_", "?").rsplit(".", 1)[-1]
    print_table(rows, console, f"hw check ({hardware}, {role}, {duration:g} s)")
    bad = [r.device for r in rows if not r.ok]
    console.print(f"{len(rows) - len(bad)}/{len(rows)} devices pass" + (f"; failed: {', '.join(bad)}" if bad else ""))
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps({"overrides": overrides, "role": role, "duration_s": duration,
                                         "devices": [r.as_dict() for r in rows], "ok": not bad}, indent=2))
        console.print(f"wrote {json_path}")
    if bad:
        raise typer.Exit(1)

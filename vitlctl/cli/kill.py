"""``vitlctl kill [overrides]``: cut the motors of the real-time flight the config names, from any terminal.

It goes straight to the flight's processes (``vitlctl.runtime.wall.kill_endpoint``), not through the
supervisor or the GUI, so it works whatever they are doing; the flight computer cuts the motors within a tick
of receiving it (the controller's output and, on the lab's vehicle, the motor driver's force-disarm) and the
flight ends as ``killed``.
"""

from __future__ import annotations

import typer

from vitlctl.console import console, fail


def kill(ctx: typer.Context,
         for_s: float = typer.Option(2.0, "--for", help="Seconds to keep sending it.", min=0.2, max=60.0)):
    """Cut the motors of the running real-time flight now (give the flight's runtime.base_port, hosts and keys
    as overrides where they are not the defaults)."""
    from vitlctl.cli.common import split_args
    from vitlctl.config import ConfigError, load
    from vitlctl.runtime.wall import kill_endpoint, send_kill
    from vitlctl.transport import TransportError

    overrides, _ = split_args(list(ctx.args))
    if not any(o.startswith("runtime=") for o in overrides):
        overrides = ["runtime=realtime", *overrides]
    try:
        _, typed = load(overrides)
        ep = kill_endpoint(typed.runtime)
        sent = send_kill(typed.runtime, for_s)
    except (ConfigError, TransportError) as exc:
        fail(str(exc))
    console.print(f"kill sent {sent} times over {for_s:g} s on {ep}: a flight listening there has cut its motors "
                  f"and ends as killed", highlight=False)

"""``vitlctl keys generate DIR``: a CURVE key pair per real-time process, for ``runtime.curve.keys_dir``.

The processes are the flight graph's (``graph.processes``, for the config the
extra arguments compose, e.g. ``scheduling.instances=3``) and the supervisor;
``docs/security.md`` says which files go on which machine.
"""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from vitlctl.console import console, fail


def keys_generate(ctx: typer.Context,
                  keys_dir: Path = typer.Argument(..., metavar="DIR",
                                                  help="Folder for the key pairs (created, mode 0700).")):
    """A key pair per real-time process in DIR (<process>.key public, <process>.key_secret secret, mode 0600);
    pairs already there are kept.  Extra arguments are config overrides (which processes: scheduling.instances)."""
    from vitlctl.cli.common import split_args
    from vitlctl.config import ConfigError, load
    from vitlctl.graph import flight_graph, processes
    from vitlctl.runtime.wall import SUPERVISOR
    from vitlctl.transport import generate_keys, key_files

    overrides, _ = split_args(list(ctx.args))
    try:
        _, typed = load(overrides)
        procs = processes(flight_graph(typed), typed)
    except ConfigError as exc:
        fail(str(exc))
    machine = {SUPERVISOR: "ground", **{p.name: p.role.machine for p in procs}}
    try:
        made = generate_keys(keys_dir, list(machine))
    except OSError as exc:
        fail(f"{keys_dir}: cannot write keys ({exc.strerror})")
    table = Table(title=f"CURVE keys in {keys_dir}")
    for col in ("process", "machine", "secret file", ""):
        table.add_column(col)
    for name, new in made:
        table.add_row(name, machine[name], str(key_files(keys_dir, name)[1]), "made" if new else "kept")
    console.print(table)
    onboard = [n for n, m in machine.items() if m == "onboard"]
    console.print(f"use with runtime.curve.keys_dir={keys_dir}; on two machines the onboard one gets every *.key and "
                  f"only the onboard secrets ({', '.join(onboard) or 'none'}): see docs/security.md", highlight=False,
                  soft_wrap=True)

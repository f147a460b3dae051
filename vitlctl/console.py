"""The command line's consoles and its one way to fail: a one-line error on stderr, exit code 2.

Every command group (``vitlctl/cli/``, ``render/cli.py``, ``perception/cli.py``,
``gui/cli.py``) and the flight's Hydra entry point (``fly.py``) use these.
"""

from __future__ import annotations

import typer
from rich.console import Console

# Tables are wide: give them room even when stdout is not a terminal (CI logs, pipes).
console = Console(width=max(Console().width, 120))
err_console = Console(stderr=True)

# typer context settings of commands whose extra arguments are Hydra overrides
PASS_THROUGH = {"allow_extra_args": True, "ignore_unknown_options": True}


def error(message: str) -> None:
    """Print ``error: <message>`` on stderr, as one line."""
    err_console.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)


def fail(message: str, code: int = 2):
    """A command's bad input: the one-line error, then exit with ``code``."""
    error(message)
    raise typer.Exit(code)


# events worth a console line while a flight runs: the failsafes' transitions and the processes' fates
NOTEWORTHY = ("failsafe_", "backup_source", "process_lost", "restart", "fault_injected", "fault_cleared", "recording_failed",
              "filter_reset", "waiting_for_fix", "armed")


def noteworthy(kind: str) -> bool:
    return kind.startswith(NOTEWORTHY)


class EventLines:
    """A tap that prints each noteworthy event as one line, as it happens (``t = ... s  kind: detail``)."""

    def __init__(self, out: Console | None = None):
        self.out = out or console

    def __call__(self, topic: str, msg, t: float) -> None:
        if topic == "events" and noteworthy(msg.kind):
            self.out.print(f"t = {msg.t:7.2f} s  {msg.kind}: {msg.detail}", highlight=False, soft_wrap=True)

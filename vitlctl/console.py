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

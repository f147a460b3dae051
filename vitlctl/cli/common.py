"""Helpers every flight-running command shares: split its extra arguments and validate the config.

The console, the one-line failure and the pass-through context settings live in ``vitlctl.console``.
"""

from __future__ import annotations

from vitlctl.config import ConfigError, load
from vitlctl.console import fail


def split_args(args: list[str]) -> tuple[list[str], bool]:
    """Hydra overrides and whether -m/--multirun was given (other flags go to Hydra as they are)."""
    multirun = any(a in ("-m", "--multirun") for a in args)
    overrides = [a for a in args if not a.startswith("-")]
    return overrides, multirun


def validated(overrides: list[str]):
    """Compose, validate and dry-build (nothing runs): every config error surfaces here."""
    from vitlctl.pipeline import build_flight

    try:
        cfg, typed = load(overrides)
        build_flight(typed)
        return cfg, typed
    except ConfigError as exc:
        fail(str(exc))

"""``vitlctl fly`` and ``vitlctl config``.

``fly`` hands its extra arguments to a ``@hydra.main`` function (``vitlctl.fly``), so Hydra overrides,
``-m`` multirun and ``hydra/launcher=joblib`` work as in any Hydra app; before that, every job's config
is composed and validated here so a bad key or value fails with one line and nothing is launched.  A job that
fails later (at launch or in flight) is a ``failed`` row of the sweep's ``summary.csv`` with its error; the
other jobs run, and the sweep exits 1 (``vitlctl.sweep``).
"""

from __future__ import annotations

import sys

import typer

from vitlctl.cli.common import split_args, validated
from vitlctl.config import expand_sweep
from vitlctl.console import console


def fly(ctx: typer.Context):
    """Fly a mission, e.g. ``vitlctl fly +mission=outback estimator=truth``; ``-m`` sweeps."""
    args = list(ctx.args)
    overrides, multirun = split_args(args)
    jobs = expand_sweep(overrides) if multirun else [overrides]
    for job in jobs:
        validated(job)
    from vitlctl.fly import hydra_entry

    # Hydra's parser wants -m before the overrides; users may put it anywhere.
    ordered = [a for a in args if a in ("-m", "--multirun")] + [a for a in args if a not in ("-m", "--multirun")]
    sys.argv = ["vitlctl-fly", *ordered]
    hydra_entry()


def config(ctx: typer.Context, resolve: bool = typer.Option(False, help="Resolve ${...} interpolations.")):
    """Print the composed config for the given overrides (read-only)."""
    from omegaconf import OmegaConf

    overrides, _ = split_args(list(ctx.args))
    cfg, _ = validated(overrides)
    console.print(OmegaConf.to_yaml(cfg, resolve=resolve), highlight=False, end="")

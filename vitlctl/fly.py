"""The Hydra job behind ``vitlctl fly``: one flight per (multi)run job."""

from __future__ import annotations

from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig
from rich.console import Console

from vitlctl.config import CONF_DIR, VERSION_BASE, ConfigError, ensure_registered
from vitlctl.console import EventLines, error
from vitlctl.evaluation import print_table
from vitlctl.pipeline import run_flight


def task(cfg: DictConfig) -> dict:
    """Fly the composed config into Hydra's output dir; returns the metrics.

    A job of a multirun never raises: a failure is one line on the console and in the job's ``error.txt``, and the
    sweep goes on to its next job and its summary (``vitlctl.sweep.run_job``).
    """
    ensure_registered()
    out_dir = Path(HydraConfig.get().runtime.output_dir)
    if HydraConfig.get().mode == RunMode.MULTIRUN:
        from vitlctl.sweep import run_job

        return run_job(lambda: _fly(cfg, out_dir), out_dir, HydraConfig.get().job.num)
    try:
        return _fly(cfg, out_dir)
    except ConfigError as exc:  # found only at launch (a port in use): one line, as the start-up checks
        error(str(exc))
        raise SystemExit(2) from None


def _fly(cfg: DictConfig, out_dir: Path) -> dict:
    """One flight into ``out_dir``: the table and the closing line on the console; returns the metrics."""
    if cfg.gui:  # the web GUI beside the flight, fed through a bus tap (vitlctl.gui.cli)
        from vitlctl.gui.cli import fly_with_gui

        result = fly_with_gui(cfg, out_dir, list(HydraConfig.get().overrides.task))
    elif cfg.runtime.get("base_port") is None:  # simulated time: the failsafes' events as they happen
        result = run_flight(cfg, out_dir, extra_taps=(EventLines(),))
    else:  # real time: the supervisor prints them (a tap here would be one more subscriber on the link)
        result = run_flight(cfg, out_dir)
    console = Console()
    m = result.metrics
    rtf = m["real_time_factor"]
    if cfg.run.print_table and m["estimation"] is not None:
        print_table(m, console, title=f"{cfg.mission.name}: estimator={HydraConfig.get().runtime.choices.get('estimator')}")
    console.print(
        f"{m['duration_s']:.1f} s simulated in {m['wall_s']:.2f} s ({rtf:.1f}x real time), "
        f"stop: {m['stop_reason']}; run folder: {out_dir}",
        highlight=False,
    )
    return m


hydra_entry = hydra.main(config_path=str(CONF_DIR), config_name="config", version_base=VERSION_BASE)(task)

"""The Hydra job behind ``vitlctl fly``: one flight per (multi)run job."""

from __future__ import annotations

import shlex
from contextlib import nullcontext
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig
from rich.console import Console

from vitlctl.config import CONF_DIR, VERSION_BASE, ConfigError, ensure_registered
from vitlctl.console import EventLines, FlightProgress, console, error, real_time_factor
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
    from vitlctl.runtime.supervisor import StartError

    try:
        return _fly(cfg, out_dir)
    except ConfigError as exc:  # found only at launch (a port in use): one line, as the start-up checks
        error(str(exc))
        raise SystemExit(2) from None
    except StartError as exc:  # a real-time flight that could not start (the other machine, the clocks)
        error(str(exc))
        raise SystemExit(1) from None


def _fly(cfg: DictConfig, out_dir: Path) -> dict:
    """One flight into ``out_dir``: its progress, the table and the closing lines on the console; returns the
    metrics."""
    multirun = HydraConfig.get().mode == RunMode.MULTIRUN
    if cfg.gui:  # the web GUI beside the flight, fed through a bus tap (vitlctl.gui.cli)
        from vitlctl.gui.cli import fly_with_gui

        result = fly_with_gui(cfg, out_dir, list(HydraConfig.get().overrides.task))
    elif cfg.runtime.get("base_port") is None:  # simulated time: its progress, the failsafes' events as they happen
        with flight_progress(cfg, multirun) as progress:
            result = run_flight(cfg, out_dir, extra_taps=(EventLines(),), progress=progress)
    else:  # real time: the supervisor prints its status and the events (a tap here would be one more subscriber)
        result = run_flight(cfg, out_dir)
    m = result.metrics
    if cfg.run.print_table and m.get("estimation") is not None:
        estimator = HydraConfig.get().runtime.choices.get("estimator")
        print_table(m, Console(), title=f"{cfg.mission.name}: estimator={estimator}")
    for line in closing_lines(m, out_dir, next_commands=not multirun):
        console.print(line, highlight=False, markup=False, soft_wrap=True)
    return m


def flight_progress(cfg: DictConfig, multirun: bool = False):
    """The simulated flight's progress display (``run.progress``, ``run.progress_log_s``), or none; a sweep's jobs
    print lines named after the job (a parallel launcher's jobs share the terminal)."""
    if not cfg.run.progress:
        return nullcontext(None)
    if multirun:
        return FlightProgress(cfg.mission.name, live=False, log_every_s=cfg.run.progress_log_s,
                              prefix=f"job {HydraConfig.get().job.num}: ")
    return FlightProgress(cfg.mission.name, log_every_s=cfg.run.progress_log_s)


def closing_lines(m: dict, out_dir: Path, next_commands: bool = True) -> list[str]:
    """What a flight prints last: how long it took, why it stopped, its run folder and, where it has a log, the
    commands that read it (the report; the GUI's replay)."""
    folder = _shown(Path(out_dir))
    if "processes" in m:  # real time: flown on the wall clock, the rest of the wall time is the start and the stop
        first = f"{m['duration_s']:.1f} s flown in real time ({m['wall_s']:.2f} s with the start and the stop), " \
                f"stop: {m['stop_reason']}"
    else:
        first = (f"{m['duration_s']:.1f} s simulated in {m['wall_s']:.2f} s ({real_time_factor(m['real_time_factor'])} "
                 f"real time), stop: {m['stop_reason']}")
    lines = [first, f"run folder: {folder}"]
    if next_commands and (Path(out_dir) / "flight.mcap").is_file():
        q = shlex.quote(folder)
        report, replay = f"vitlctl report {q}", f"vitlctl gui --replay {q}"
        w = max(len(report), len(replay))
        lines += ["next:",
                  f"  {report:<{w}}  # the table and the paper's figures, from the log",
                  f"  {replay:<{w}}  # play the flight back in the browser"]
    return lines


def _shown(path: Path) -> str:
    """``path`` relative to the working directory when it lies inside it (shorter to copy), else absolute."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


hydra_entry = hydra.main(config_path=str(CONF_DIR), config_name="config", version_base=VERSION_BASE)(task)

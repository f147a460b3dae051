"""Flights started from the GUI: ``run_flight`` in a background thread, paced to the wall clock.

One flight at a time.  It writes a normal run folder
(``<runs_dir>/<date>/<time>-<mission>/``: config.yaml, flight.mcap, metrics.json)
and feeds the GUI only through the bus tap it is given.  A flight started by
``vitlctl fly ... gui=true`` runs in the command's own thread instead; the
runner then only tracks it (``attach`` / ``finish``) so Land and Abort work alike.
"""

from __future__ import annotations

import copy
import threading
from datetime import datetime
from pathlib import Path

from omegaconf import DictConfig

from vitlctl.config import ConfigError
from vitlctl.pipeline import FlightControl, FlightResult, run_flight


def new_run_dir(runs_dir: Path, mission: str, now: datetime) -> Path:
    """``runs_dir/<YYYY-mm-dd>/<HH-MM-SS>-<mission>`` (as ``vitlctl fly``), made unique with a suffix."""
    base = Path(runs_dir) / f"{now:%Y-%m-%d}" / f"{now:%H-%M-%S}-{mission}"
    path, k = base, 1
    while path.exists():
        k += 1
        path = base.with_name(f"{base.name}-{k}")
    return path


class FlightRunner:
    """Starts, tracks, lands and aborts the GUI's flight."""

    def __init__(self, tap, runs_dir: Path):
        self.tap = tap
        self.runs_dir = Path(runs_dir)
        self.state = "idle"  # idle, running, finished, failed
        self.detail = ""
        self.run_dir: Path | None = None
        self.result: FlightResult | None = None
        self.started_by_gui = False
        self._control: FlightControl | None = None
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    @property
    def running(self) -> bool:
        return self.state == "running"

    def start(self, cfg: DictConfig, mission: str) -> Path:
        """Fly ``cfg`` (paced: ``runtime.pace=1``) in a background thread; returns its run folder."""
        with self._lock:
            if self.running:
                raise RuntimeError("a flight is running: land or abort it first")
            if "pace" not in cfg.runtime:
                raise ConfigError("runtime: flights from the GUI run in simulated time (runtime=sim)")
            cfg = copy.deepcopy(cfg)
            cfg.runtime.pace = 1.0
            run_dir = new_run_dir(self.runs_dir, mission, datetime.now())
            control = FlightControl()
            self._begin(control, run_dir, by_gui=True)
            self._thread = threading.Thread(
                target=self._fly, args=(cfg, run_dir, control), name="vitl-gui-flight", daemon=True
            )
            self._thread.start()
            return run_dir

    def _begin(self, control: FlightControl, run_dir: Path, by_gui: bool) -> None:
        self.tap.clear()
        self._control = control
        self.run_dir = Path(run_dir)
        self.result = None
        self.started_by_gui = by_gui
        self.state, self.detail = "running", ""

    def _fly(self, cfg: DictConfig, run_dir: Path, control: FlightControl) -> None:
        try:
            result = run_flight(cfg, run_dir, extra_taps=(self.tap,), control=control)
        except Exception as exc:  # noqa: BLE001 - shown in the GUI as one line; the GUI stays up
            if control.abort_requested:  # aborted before anything could be evaluated: the log is still there
                self.state, self.detail = "finished", "aborted (too early to evaluate)"
                return
            self.finish(None, f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}")
        else:
            self.finish(result)

    def attach(self, control: FlightControl, run_dir: Path) -> None:
        """Track a flight someone else runs (``vitlctl fly ... gui=true``)."""
        with self._lock:
            self._begin(control, run_dir, by_gui=False)

    def finish(self, result: FlightResult | None, error: str = "") -> None:
        self.result = result
        if result is not None:
            self.state, self.detail = "finished", str(result.metrics.get("stop_reason", ""))
        else:
            self.state, self.detail = "failed", error

    def land(self) -> bool:
        """Finish the current move, hover, land (False when no flight runs)."""
        if self.running and self._control is not None:
            self._control.land()
            return True
        return False

    def abort(self) -> bool:
        """Stop the flight now (the run folder keeps what was logged)."""
        if self.running and self._control is not None:
            self._control.abort()
            return True
        return False

    def kill(self) -> bool:
        """Cut the motors now (latched); the flight ends as killed (False when no flight runs)."""
        if self.running and self._control is not None:
            self._control.kill()
            return True
        return False

    def join(self, timeout_s: float | None = None) -> None:
        if self._thread is not None:
            self._thread.join(timeout_s)

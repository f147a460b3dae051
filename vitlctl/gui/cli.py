"""``vitlctl gui`` (serve the GUI, live or ``--replay RUN_DIR``) and the ``vitlctl fly ... gui=true`` hook."""

from __future__ import annotations

import logging
import time
from pathlib import Path

import typer
from omegaconf import DictConfig
from rich.console import Console

from vitlctl.config import ConfigError, load, validate
from vitlctl.console import fail as _fail

console = Console()
LOCAL_HOSTS = ("127.0.0.1", "localhost", "::1")


def _key(override: str) -> str:
    return override.lstrip("+~").split("=", 1)[0]


def user_set(overrides: list[str] | tuple[str, ...], key: str) -> bool:
    """Whether the command line set ``key`` (``key=...``, ``+key=...`` or ``~key``)."""
    return any(_key(o) == key for o in overrides)


def gui_overrides(overrides: list[str] | tuple[str, ...]) -> list[str]:
    """The overrides a flight started from the GUI inherits: not the mission (the GUI picks it), gui or pace."""
    return [o for o in overrides if _key(o) not in ("mission", "gui", "runtime.pace")]


def _mission_choice(overrides: list[str]) -> str | None:
    for o in overrides:
        if _key(o) == "mission" and "=" in o:
            return o.split("=", 1)[1]
    return None


def _announce(app, what: str) -> None:
    host = app.server.get_host()
    console.print(f"[bold]vitlctl gui[/]: {what} at {app.url}", highlight=False, soft_wrap=True)
    if host not in LOCAL_HOSTS:
        console.print(
            f"[yellow]note:[/] bound to {host}: anyone who can reach this machine can open and fly it", highlight=False
        )


def _serve_until_interrupted(app) -> None:
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        console.print("stopping the GUI", highlight=False)


def gui_command(
    ctx: typer.Context,
    host: str = typer.Option(None, "--host", help="Address to bind (default viewer.host, 127.0.0.1)."),
    port: int = typer.Option(None, "--port", help="Port (default viewer.port, 8080; 0 = any free port)."),
    replay: Path = typer.Option(None, "--replay", help="Play back this run folder instead of flying."),
):
    """Serve the web GUI: plan, fly and watch missions, or ``--replay RUN_DIR`` a recorded flight.

    Extra arguments are config overrides (``+mission=outback``, ``renderer=gaussian``, ``viewer.trail_s=30``);
    flights started from the GUI use them and write normal run folders.
    """
    from vitlctl.gui.app import GuiApp
    from vitlctl.gui.replay import load_replay
    from vitlctl.pipeline import build_flight

    overrides = [a for a in ctx.args if not a.startswith("-")]
    try:
        _, typed = load(overrides)
        build_flight(typed)
    except ConfigError as exc:
        _fail(str(exc))
    if port is not None and not 0 <= port <= 65535:
        _fail(f"--port: must be in 0..65535, got {port}")
    rep = None
    if replay is not None:
        try:
            with console.status(f"reading {replay} ..."):
                rep = load_replay(replay, typed.viewer.history_rate_hz)
        except (FileNotFoundError, ValueError) as exc:
            _fail(str(exc).splitlines()[0])
    try:
        app = GuiApp(
            typed,
            base_overrides=gui_overrides(overrides),
            replay=rep,
            host=host,
            port=port,
            mission=_mission_choice(overrides),
        ).start()
    except OSError as exc:
        _fail(f"--host/--port: cannot serve there ({exc})")
    _announce(app, f"replaying {replay}" if rep is not None else "serving")
    try:
        _serve_until_interrupted(app)
    finally:
        app.stop()




def fly_with_gui(cfg: DictConfig, out_dir: Path, overrides: list[str] | tuple[str, ...]):
    """``run_flight`` with the GUI beside it: fed through a bus tap, paced to the wall clock unless
    ``runtime.pace`` was set on the command line.  Returns the ``FlightResult``."""
    from vitlctl.gui.app import GuiApp
    from vitlctl.pipeline import FlightControl, run_flight

    logging.getLogger("websockets").setLevel(logging.WARNING)  # Hydra's job logging would print every connection
    if not user_set(overrides, "runtime.pace") and "pace" in cfg.runtime:
        cfg.runtime.pace = 1.0
    typed = validate(cfg)
    app = GuiApp(typed, base_overrides=gui_overrides(overrides), mission=str(cfg.mission.name)).start()
    _announce(app, f"watching {out_dir}")
    control = FlightControl()
    app.attach_flight(control, Path(out_dir))
    try:
        try:
            result = run_flight(cfg, out_dir, extra_taps=(app.buffer,), control=control)
        except Exception as exc:
            app.flight_finished(None, f"{type(exc).__name__}: {exc}")
            raise
        app.flight_finished(result)
        if typed.viewer.keep_open:
            console.print(
                f"flight done ({result.metrics['stop_reason']}); the GUI stays at {app.url}: Ctrl-C to quit",
                highlight=False,
            )
            _serve_until_interrupted(app)
        return result
    finally:
        app.stop()

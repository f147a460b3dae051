"""``vitlctl gui`` (serve the GUI, live or ``--replay RUN_DIR``) and the ``vitlctl fly ... gui=true`` hook."""

from __future__ import annotations

import logging
import time
from pathlib import Path

import typer
from omegaconf import DictConfig
from rich.console import Console

from vitlctl.config import ConfigError, load, validate
from vitlctl.config.viewer import is_loopback
from vitlctl.console import fail as _fail

console = Console()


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


def announcement(app, what: str) -> list[str]:
    """The lines printed when the GUI starts: its URL (with the token) and what the binding exposes."""
    host = app.server.get_host()
    lines = [f"vitlctl gui: {what} at {app.url}"]
    if not is_loopback(host):
        lines.append(
            f"note: bound to {host}, open to the network: every browser and script needs the token in this URL "
            "(viewer.require_token cannot turn it off here)"
        )
    elif app.token is None:
        lines.append(
            "note: viewer.require_token=false: any local user can open this GUI and fly "
            "(pages of other origins are still refused)"
        )
    return lines


def _announce(app, what: str) -> None:
    for line in announcement(app, what):
        console.print(line, highlight=False, soft_wrap=True, markup=False)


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
    from vitlctl.records.reader import run_folder_problem

    overrides = [a for a in ctx.args if not a.startswith("-")]
    try:  # what is wrong with the command line is said before the GUI, the network and the flight load
        _, typed = load(overrides)
    except ConfigError as exc:
        _fail(str(exc))
    if port is not None and not 0 <= port <= 65535:
        _fail(f"--port: must be in 0..65535, got {port}")
    if replay is not None and run_folder_problem(replay) is not None:
        _fail(run_folder_problem(replay))

    from vitlctl.gui.app import GuiApp
    from vitlctl.gui.auth import UnguardedServer
    from vitlctl.gui.replay import load_replay
    from vitlctl.pipeline import build_flight

    try:
        build_flight(typed)
    except ConfigError as exc:
        _fail(str(exc))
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
    except (ConfigError, UnguardedServer) as exc:
        _fail(str(exc))
    _announce(app, f"replaying {replay}" if rep is not None else "serving")
    try:
        _serve_until_interrupted(app)
    finally:
        app.stop()




def fly_with_gui(cfg: DictConfig, out_dir: Path, overrides: list[str] | tuple[str, ...]):
    """``run_flight`` with the GUI beside it: fed through a bus tap, paced to the wall clock unless
    ``runtime.pace`` was set on the command line.  Returns the ``FlightResult``."""
    from vitlctl.gui.app import GuiApp
    from vitlctl.gui.auth import UnguardedServer
    from vitlctl.pipeline import FlightControl, run_flight

    logging.getLogger("websockets").setLevel(logging.WARNING)  # Hydra's job logging would print every connection
    if not user_set(overrides, "runtime.pace") and "pace" in cfg.runtime:
        cfg.runtime.pace = 1.0
    typed = validate(cfg)
    try:
        app = GuiApp(typed, base_overrides=gui_overrides(overrides), mission=str(cfg.mission.name)).start()
    except UnguardedServer as exc:  # the GUI could not be guarded: the flight does not start (one line, exit 2)
        raise ConfigError(f"gui=true: {exc}") from None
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

"""Mission configs on disk for the GUI: list them, compose one with edited parameters, save a plan.

The project's missions are ``conf/mission/*.yaml``; the user's are in ``viewer.missions_dir``
(``<dir>/mission/<name>.yaml``, a config folder on Hydra's search path after ``conf/``), where the
GUI saves its plans: never into the source tree.

Composition goes through ``vitlctl.config.load`` (the same validation as
``vitlctl fly``), under a lock: Hydra's compose API keeps global state and the
GUI calls it from viser's callback threads.  Beside a ``vitlctl fly ... gui=true``
flight the GUI runs inside the ``@hydra.main`` job, whose GlobalHydra would make
compose refuse: it is set aside for the composition and put back.
"""

from __future__ import annotations

import threading
from contextlib import contextmanager
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from vitlctl.config import CONF_DIR, load
from vitlctl.config.viewer import MISSIONS_DIR_ENV
from vitlctl.gui.planning import SAVED_MARK, mission_name_problem, mission_overlay, param_overrides

_compose_lock = threading.Lock()


@contextmanager
def _beside_a_hydra_app():
    """Compose as if no ``@hydra.main`` app were running (the running job's GlobalHydra is restored after)."""
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.singleton import Singleton

    saved = Singleton._instances.pop(GlobalHydra, None)
    try:
        yield
    finally:
        if saved is not None:
            Singleton._instances[GlobalHydra] = saved


def mission_names(*config_dirs: Path | str) -> list[str]:
    """The options of the ``mission`` group in ``config_dirs`` (default ``conf/``: ``<dir>/mission/*.yaml``), sorted."""
    dirs = config_dirs or (CONF_DIR,)
    return sorted({p.stem for d in dirs for p in (Path(d).expanduser() / "mission").glob("*.yaml")})


def without_mission(overrides: list[str] | tuple[str, ...]) -> list[str]:
    """``overrides`` less any ``+mission=...`` choice (the GUI picks the mission)."""
    return [o for o in overrides if not o.lstrip("+~").startswith("mission=")]


def compose_mission(
    name: str, params: dict[str, float] | None = None, base_overrides: list[str] | tuple[str, ...] = ()
):
    """``(cfg, typed)`` of the flight with mission ``name`` and edited ``params``; raises ``ConfigError``."""
    overrides = [f"+mission={name}", *without_mission(base_overrides), *param_overrides(params or {})]
    with _compose_lock, _beside_a_hydra_app():
        return load(overrides)


def _saved_by_gui(path: Path) -> bool:
    lines = path.read_text().splitlines()
    return len(lines) > 1 and lines[1].startswith(SAVED_MARK)


def save_mission(name: str, cfg: DictConfig, source: str, missions_dir: Path | str, conf_dir: Path = CONF_DIR) -> Path:
    """Write the composed mission of ``cfg`` as ``<missions_dir>/mission/<name>.yaml``.

    Refuses (``ValueError``, one line) a bad name, the name of a project mission
    (``conf/mission/<name>.yaml`` comes first on Hydra's search path: the saved one
    would never fly), a folder in the source tree, or a file that exists and was not
    saved by the GUI (a hand-written mission is never overwritten).
    """
    problem = mission_name_problem(name)
    if problem:
        raise ValueError(problem)
    conf_dir = Path(conf_dir).resolve()
    if (conf_dir / "mission" / f"{name}.yaml").exists():
        raise ValueError(f"{name}: a mission of the project (conf/mission/{name}.yaml); choose another name")
    folder = Path(missions_dir).expanduser().resolve() / "mission"
    if folder.is_relative_to(conf_dir.parent):
        raise ValueError(
            f"viewer.missions_dir is in the vitlctl source tree: set {MISSIONS_DIR_ENV} to a folder of your own"
        )
    path = folder / f"{name}.yaml"
    if path.exists() and not _saved_by_gui(path):
        raise ValueError(f"{path.name}: exists and was not saved by the GUI; choose another name")
    text = mission_overlay(name, OmegaConf.to_container(cfg.mission, resolve=False), source)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    except OSError as exc:
        raise ValueError(f"{path.name}: cannot write it in viewer.missions_dir ({exc.strerror or exc})") from None
    return path

"""Plugins: outside packages add config options (hardware, backends) by entry point.

A plugin declares, in its own ``pyproject.toml``::

    [project.entry-points."vitlctl.plugins"]
    mock = "vitlctl_mock.config:register"

and ``register(cs: ConfigStore)`` (in a module that imports no implementation, so that
reading a config stays light) stores its options (e.g. ``hardware/mock``)
with the ``_target_`` classes the pipeline builds.  Nothing in vitlctl lists
plugins by name; vitlctl's own options arrive the same way (entry point
``builtin``), so a plugin's option is a first-class citizen.
"""

from __future__ import annotations

from importlib.metadata import entry_points

from hydra.core.config_store import ConfigStore

ENTRY_POINT_GROUP = "vitlctl.plugins"
BUILTIN = "builtin"  # vitlctl's own groups register through the same entry point (vitlctl.config.schema:register)


def discover() -> dict[str, object]:
    """Installed plugin entry points by name."""
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def register_all(cs: ConfigStore | None = None) -> list[str]:
    """Let every installed plugin store its config options; returns their names."""
    cs = cs or ConfigStore.instance()
    names = []
    for name, ep in sorted(discover().items()):
        ep.load()(cs)
        names.append(name)
    return names

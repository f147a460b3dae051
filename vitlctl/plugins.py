"""Plugins: outside packages add config options (hardware, backends) by entry point.

A plugin declares, in its own ``pyproject.toml``::

    [project.entry-points."vitlctl.plugins"]
    mock = "vitlctl_mock:register"

and ``register(cs: ConfigStore)`` stores its options (e.g. ``hardware/mock``)
with the ``_target_`` classes the pipeline builds.  Nothing in vitlctl lists
plugins by name.
"""

from __future__ import annotations

from importlib.metadata import entry_points

from hydra.core.config_store import ConfigStore

ENTRY_POINT_GROUP = "vitlctl.plugins"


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

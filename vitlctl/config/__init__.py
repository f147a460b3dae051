"""Config composition, validation and building.

* ``compose(overrides)`` - read-only composition (``vitlctl config``, tests);
  flights go through ``@hydra.main`` so that multirun and run dirs work.
* ``validate(cfg)`` - the composed config as typed objects, with every range and
  cross-field rule checked; raises ``ConfigError`` with one line naming the key.
* ``build(node, **deps)`` - import the option's ``_target_`` and construct it from
  its typed config object (component-owns-its-config).
* ``explain(exc)`` - any Hydra/OmegaConf composition error as one line.
"""

from __future__ import annotations

import dataclasses
import importlib
import itertools
import math
import warnings
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

CONF_DIR = Path(__file__).resolve().parents[2] / "conf"
VERSION_BASE = "1.3"

_registered = False


class ConfigError(ValueError):
    """A bad config: the message is one line that names the key."""


def ensure_registered() -> None:
    """Store every option's schema in Hydra's ConfigStore (once), through the ``vitlctl.plugins`` entry points.

    The built-in groups come in by the same entry point as a plugin's
    (``builtin = "vitlctl.config.schema:register"``); a checkout that was not
    installed (no entry points) still gets them.
    """
    global _registered
    # The user's missions folder (conf/config.yaml's hydra.searchpath, viewer.missions_dir) exists only once the GUI
    # has saved a mission there; until then Hydra would warn on every composition that it "is not available".  (Set
    # on every call: a test runner resets the filters between tests; an identical filter replaces the old one.)
    warnings.filterwarnings("ignore", message=r"provider=hydra\.searchpath in main, path=.* is not available")
    if _registered:
        return
    from hydra.core.config_store import ConfigStore

    from vitlctl import plugins

    names = plugins.register_all()
    if plugins.BUILTIN not in names:
        from vitlctl.config import schema

        schema.register(ConfigStore.instance())
    _registered = True


def compose(overrides: list[str] | tuple[str, ...] = (), return_hydra_config: bool = False) -> DictConfig:
    """Compose ``conf/config.yaml`` with overrides (no run dir, no multirun)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    ensure_registered()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=VERSION_BASE):
        return hydra_compose("config", overrides=list(overrides), return_hydra_config=return_hydra_config)


def _check_value(key: str, value: Any, meta: dict) -> None:
    values = list(value) if isinstance(value, (list, tuple)) else [value]
    if meta.get("length") is not None and isinstance(value, (list, tuple)) and len(value) != meta["length"]:
        raise ConfigError(f"{key}: needs {meta['length']} values, got {len(value)}")
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            if meta.get("choices") and v not in meta["choices"]:
                raise ConfigError(f"{key}: must be one of {', '.join(map(str, meta['choices']))}; got {v!r}")
            continue
        if isinstance(v, float) and not math.isfinite(v):
            raise ConfigError(f"{key}: must be finite, got {v}")
        for op, bound, ok in (
            (">", meta.get("gt"), lambda a, b: a > b),
            (">=", meta.get("ge"), lambda a, b: a >= b),
            ("<", meta.get("lt"), lambda a, b: a < b),
            ("<=", meta.get("le"), lambda a, b: a <= b),
        ):
            if bound is not None and not ok(v, bound):
                why = f" ({meta['why']})" if meta.get("why") and op.startswith("<") else ""
                got = f"{v:g}" if isinstance(v, float) and abs(v) >= 1e7 else str(v)  # 1e+08, not 100000000.0
                raise ConfigError(f"{key}: must be {op} {bound}{why}, got {got}")


def _walk(obj: Any, prefix: str) -> None:
    if dataclasses.is_dataclass(obj):
        for f in dataclasses.fields(obj):
            if f.name.startswith("_"):
                continue
            key = f"{prefix}.{f.name}" if prefix else f.name
            val = getattr(obj, f.name)
            if f.metadata:
                _check_value(key, val, f.metadata)
            _walk(val, key)
        check = getattr(obj, "check", None)
        if callable(check):
            for msg in check():
                raise ConfigError(f"{prefix}.{msg}" if prefix else msg)
        inputs = getattr(obj, "inputs", None)
        if callable(inputs) and inputs():  # files the option reads: its target checks them (a .ply, in full)
            for msg in target_of(obj).check_inputs(obj):
                raise ConfigError(f"{prefix}.{msg}" if prefix else msg)
    elif isinstance(obj, (list, tuple)):
        for i, item in enumerate(obj):
            _walk(item, f"{prefix}[{i}]")
    elif isinstance(obj, dict):
        for k, item in obj.items():
            _walk(item, f"{prefix}.{k}" if prefix else str(k))


def validate(cfg: DictConfig):
    """Typed view of a composed config with every rule checked (raises ``ConfigError``): each field's range, each
    option's ``check()``, and the files an option reads (``inputs()``) by its target's ``check_inputs(config)``."""
    try:
        obj = OmegaConf.to_object(cfg)
    except Exception as exc:  # noqa: BLE001 - turned into one line for the user
        raise ConfigError(explain(exc)) from None
    _walk(obj, "")
    return obj


def target_of(node: Any):
    """The class (or factory) an option's ``_target_`` names, imported."""
    target = getattr(node, "_target_", None)
    if not target:
        raise ConfigError(f"{type(node).__name__}: no _target_ to build")
    module, _, name = target.rpartition(".")
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError):
        raise ConfigError(f"_target_: cannot import {target!r}") from None


def build(node: Any, **deps):
    """Construct the object an option names: ``_target_(config_object, **deps)``."""
    obj = OmegaConf.to_object(node) if isinstance(node, (DictConfig, ListConfig)) else node
    return target_of(obj)(obj, **deps)


def explain(exc: BaseException) -> str:
    """One line for a composition / validation error, naming the key where known."""
    if isinstance(exc, ConfigError):
        return str(exc)
    seen = exc
    full_key = None
    msg = None
    while seen is not None:
        key = getattr(seen, "full_key", None)
        if key:
            full_key = key
            msg = getattr(seen, "msg", None) or str(seen).splitlines()[0]
        seen = seen.__cause__ or seen.__context__
    if full_key is not None:
        return f"{full_key}: {msg.splitlines()[0]}"
    text = str(exc)
    head, _, options = text.partition("Available options in")
    lines = [ln.strip() for ln in head.splitlines() if ln.strip()]
    line = "; ".join(lines) if lines else type(exc).__name__
    if options:
        group, _, rest = options.split("Config search path")[0].partition(":")
        line += f"; options in{group}: " + ", ".join(o.strip() for o in rest.split() if o.strip())
    return line


def expand_sweep(overrides: list[str]) -> list[list[str]]:
    """Every job's override list of a multirun (cartesian product of sweeps)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parser = OverridesParser.create()
    parsed = parser.parse_overrides(overrides)
    choices = []
    for ov in parsed:
        if ov.is_sweep_override():
            key = ov.get_key_element()
            choices.append([f"{key}={v}" for v in ov.sweep_string_iterator()])
        else:
            choices.append([ov.input_line])
    return [list(c) for c in itertools.product(*choices)] if choices else [[]]


def load(overrides: list[str] | tuple[str, ...] = ()):
    """Compose and validate; any problem is a one-line ``ConfigError``.  Returns (cfg, typed)."""
    try:
        cfg = compose(overrides)
    except Exception as exc:  # noqa: BLE001 - Hydra/OmegaConf composition errors, as one line
        raise ConfigError(explain(exc)) from None
    return cfg, validate(cfg)

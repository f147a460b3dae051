"""A renderer from its config option alone (the render commands, tests): compose, validate, build.

``load_renderer("mesh", overrides)`` composes the flight config with
``renderer=<name>`` (so the camera is the flight's ``camera`` group) and builds
it; the schemas are in ``vitlctl.config.renderer``.
"""

from __future__ import annotations


def load_renderer_config(name: str = "mesh", overrides: list[str] | tuple[str, ...] = ()):
    """Compose the flight config with ``renderer=<name>`` and validate it: ``(renderer config, camera config)``.

    Overrides read as in a full composition (``renderer.supersample=2``,
    ``camera.pitch_down_deg=12``; a key with neither prefix is the renderer's).
    Raises ``ConfigError`` with one line naming the key.
    """
    from vitlctl.config import CONF_DIR, ConfigError, compose, explain, validate

    if not (CONF_DIR / "renderer" / f"{name}.yaml").exists():
        options = ", ".join(sorted(p.stem for p in (CONF_DIR / "renderer").glob("*.yaml")))
        raise ConfigError(f"renderer: no option {name!r}; options: {options}")
    ovr = [o if o.lstrip("+~").startswith(("renderer.", "camera.")) else "renderer." + o for o in overrides]
    try:
        cfg = compose([f"renderer={name}", *ovr])
    except Exception as exc:  # noqa: BLE001 - Hydra/OmegaConf composition errors, as one line
        raise ConfigError(explain(exc)) from None
    typed = validate(cfg)
    return typed.renderer, typed.camera


def load_renderer(name: str = "mesh", overrides: list[str] | tuple[str, ...] = ()):
    """Build the renderer an option describes, with the composed camera (see ``load_renderer_config``)."""
    from vitlctl.config import build
    from vitlctl.scene.camera import Camera

    renderer, camera = load_renderer_config(name, overrides)
    return build(renderer, camera=Camera.from_config(camera))

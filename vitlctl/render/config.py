"""Config schemas of the ``renderer`` group (``conf/renderer/{mesh,gaussian}.yaml``).

Each option is an image source: nominal appearance and its randomisation,
plus the backend's own settings.  The camera it renders with is the flight's
``camera`` group (intrinsics and T_BC), shared with the perception, the filter
and the GUI.  Build one with ``vitlctl.config.build(node, camera=...)`` from a
composed config, with ``load_renderer("mesh", overrides)`` standalone, or
directly, e.g. ``MeshRenderer(MeshRendererConfig(), camera=camera)``.
"""

from __future__ import annotations

from dataclasses import dataclass

from vitlctl.config.fields import fld
from vitlctl.scene.config import AppearanceConfig, RandomizeConfig


@dataclass
class MeshRendererConfig:
    """Fast CPU z-buffer rasteriser of the procedural ship, with keypoint ground truth."""

    _target_: str = "vitlctl.render.mesh.MeshRenderer"
    appearance: AppearanceConfig = fld(AppearanceConfig(), "nominal sea, sky and sun")
    randomize: RandomizeConfig = fld(RandomizeConfig(), "domain randomisation ranges")
    supersample: int = fld(1, "anti-aliasing: render at this many times the resolution, then area-average", ge=1, le=4)


@dataclass
class GaussianRendererConfig:
    """3D Gaussian Splatting renderer of a standard (INRIA-layout) .ply: numba CPU, gsplat on CUDA."""

    _target_: str = "vitlctl.render.gaussian.GaussianRenderer"
    ply_path: str = fld("", "3DGS .ply to render; empty = the procedural ship, turned into Gaussians in memory")
    procedural_gaussians: int = fld(200_000, "Gaussians of the in-memory procedural ship (ply_path empty)", gt=0)
    ply_position_in_ship_m: list[float] = fld([0.0, 0.0, 0.0], "origin of the .ply's frame in S", unit="m", length=3)
    ply_rpy_deg: list[float] = fld([0.0, 0.0, 0.0], "roll, pitch, yaw of the .ply's frame in S", unit="deg", length=3)
    ply_scale: float = fld(1.0, "metres per .ply unit (p_S = scale R p_ply + position; the 3DGS near cull, z <= 0.2, "
                                "is in .ply units)", gt=0)
    max_sh_degree: int = fld(3, "highest spherical-harmonics degree evaluated (the file's degree if lower)", ge=0, le=3)
    backend: str = fld("auto", "auto: gsplat where CUDA and gsplat are present, else cpu",
                       choices=("auto", "cpu", "gsplat"))
    background: str = fld("sea_sky", "what shows through transparent pixels", choices=("sea_sky", "black", "white"))
    appearance: AppearanceConfig = fld(AppearanceConfig(), "nominal sea, sky and sun (background and export shading)")
    randomize: RandomizeConfig = fld(RandomizeConfig(), "domain randomisation ranges")


RENDERER_SCHEMAS: dict[str, type] = {"mesh": MeshRendererConfig, "gaussian": GaussianRendererConfig}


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

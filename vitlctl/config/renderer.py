"""The ``renderer`` group: the ground station's image source (``vitlctl.render``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from vitlctl.config.fields import fld
from vitlctl.config.scene import AppearanceConfig, RandomizeConfig

# The most Gaussians a model may have (a .ply's vertex count, renderer.procedural_gaussians).  A trained ship is
# 0.2-3 M; a city-scale 3DGS scene is ~10 M.  10 M Gaussians are a 2.5 GB degree-3 .ply and ~9.5 GB at the peak
# of loading it (read_ply: the body, its values as float64, the model as float32; 0.94 GB measured for 1 M),
# beside the renderer's own buffers.
MAX_GAUSSIANS = 10_000_000
GAUSSIANS_WHY = "MAX_GAUSSIANS: a trained ship is 0.2-3 M Gaussians, 10 M a 2.5 GB .ply and ~9.5 GB while it loads"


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
    ply_path: str = fld("", "3DGS .ply to render; empty = the procedural ship, turned into Gaussians in memory "
                            "(checked in full when the config is validated: a bad file fails at start)")
    procedural_gaussians: int = fld(200_000, "Gaussians of the in-memory procedural ship (ply_path empty)", gt=0,
                                    le=MAX_GAUSSIANS, why=GAUSSIANS_WHY)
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

    def inputs(self) -> dict[str, str]:
        """The files this option reads: the .ply, checked in full at validation by
        ``GaussianRenderer.check_inputs`` (``vitlctl.render.ply.check_ply``: bounded memory, once per file and
        modification time)."""
        return {"ply_path": self.ply_path} if self.ply_path else {}


SCHEMAS: dict[str, type] = {"mesh": MeshRendererConfig, "gaussian": GaussianRendererConfig}


def register(cs) -> None:
    """Store this group's schemas in Hydra's ConfigStore under ``schema/renderer/<option>``."""
    for name, node in SCHEMAS.items():
        cs.store(group="schema/renderer", name=name, node=node)

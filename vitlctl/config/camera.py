"""The ``camera`` group: intrinsics and T_BC, used by the renderer, the perception, the filter and the GUI."""

from __future__ import annotations

from dataclasses import dataclass

from vitlctl.config.fields import fld

# A renderer works in float32 on the image (x renderer.supersample^2 for the mesh one): 4096 x 4096 is 200 MB a
# frame buffer; the network sees 640 x 480.
MAX_IMAGE_PX = 4096
IMAGE_WHY = "MAX_IMAGE_PX: a 4096 x 4096 float frame is 200 MB; the network sees 640 x 480"


@dataclass
class CameraConfig:
    """Pinhole camera (OpenCV frame C: x right, y down, z forward) and its body-from-camera extrinsic T_BC.

    The defaults frame the ship's superstructure, bridge, funnel and flight-deck
    rails along the whole outback leg (x = 0 .. -7.5 m at 1.0 m, facing the bow);
    tests/test_scene.py checks it.  Pixel (u, v) = (0, 0) is the centre of the
    top-left pixel.
    """

    width_px: int = fld(640, "image width", unit="px", gt=0, le=MAX_IMAGE_PX, why=IMAGE_WHY)
    height_px: int = fld(480, "image height", unit="px", gt=0, le=MAX_IMAGE_PX, why=IMAGE_WHY)
    fx_px: float = fld(420.0, "focal length along x (74.6 deg horizontal field of view at 640 px)", unit="px", gt=0)
    fy_px: float = fld(420.0, "focal length along y", unit="px", gt=0)
    cx_px: float = fld(319.5, "principal point x (pixel centres at integers)", unit="px")
    cy_px: float = fld(239.5, "principal point y", unit="px")
    position_in_body_m: list[float] = fld([0.10, 0.0, -0.05], "camera centre in the body frame (FLU)", unit="m",
                                          length=3)
    pitch_down_deg: float = fld(8.0, "tilt of the optical axis below body +x", unit="deg", ge=-90, le=90)
    near_m: float = fld(0.05, "mesh renderer near clipping distance", unit="m", gt=0)


SCHEMAS: dict[str, type] = {"default": CameraConfig}


def register(cs) -> None:
    """Store this group's schemas in Hydra's ConfigStore under ``schema/camera/<option>``."""
    for name, node in SCHEMAS.items():
        cs.store(group="schema/camera", name=name, node=node)

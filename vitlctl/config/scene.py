"""The look of the scene (nested in each renderer option) and where the ship sits (the root's ``ship``).

Colours are RGB in [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

from vitlctl.config.fields import fld


def _range_errors(obj, names: tuple[str, ...]) -> list[str]:
    errs = []
    for name in names:
        lo, hi = getattr(obj, name)
        if lo > hi:
            errs.append(f"{name}: low end {lo} exceeds high end {hi}")
    return errs


@dataclass
class AppearanceConfig:
    """The nominal (un-randomised) look: sea, sky and sun."""

    sky_zenith_rgb: list[float] = fld([0.30, 0.50, 0.80], "sky colour overhead", ge=0, le=1, length=3)
    sky_horizon_rgb: list[float] = fld([0.78, 0.85, 0.92], "sky colour at the horizon", ge=0, le=1, length=3)
    sea_rgb: list[float] = fld([0.06, 0.19, 0.28], "deep-water colour seen from above", ge=0, le=1, length=3)
    sea_texture_amplitude: float = fld(0.06, "wave texture contrast (added brightness at +1 sigma)", ge=0, le=1)
    sea_texture_scale_m: float = fld(3.0, "typical wave length of the texture", unit="m", gt=0)
    cloud_amount: float = fld(0.25, "cloud cover of the sky (0 clear .. 1 overcast)", ge=0, le=1)
    sun_azimuth_deg: float = fld(140.0, "sun direction in S, from +x (bow) toward +y (port)", unit="deg")
    sun_elevation_deg: float = fld(50.0, "sun height above the horizon", unit="deg", ge=-90, le=90)
    ambient: float = fld(0.5, "share of sky light in the ship's shading (1 = no sun shading)", ge=0, le=1)
    haze_distance_m: float = fld(2500.0, "distance at which the sea is half-way to the horizon colour", unit="m", gt=0)
    sea_level_m: float = fld(-1.8, "sea surface height in S (the deck is 1.8 m above the water)", unit="m")
    exposure_ev: float = fld(0.0, "exposure change (brightness x 2^ev)", unit="EV")


@dataclass
class RandomizeConfig:
    """Domain randomisation, drawn from the numpy Generator passed to ``render``.

    Each ``[low, high]`` pair is sampled uniformly.  With no Generator (or
    ``enabled: false``) a renderer draws the nominal ``appearance`` and adds no
    sensor effects, so frames are exactly repeatable.
    """

    enabled: bool = fld(True, "randomise when a Generator is passed to render()")
    sea_rgb_jitter: float = fld(0.05, "uniform +- jitter of each sea colour channel", ge=0, le=1)
    sky_rgb_jitter: float = fld(0.08, "uniform +- jitter of each sky colour channel", ge=0, le=1)
    sea_texture_amplitude: list[float] = fld([0.0, 0.15], "wave texture contrast range", ge=0, le=1, length=2)
    sea_texture_scale_m: list[float] = fld([1.0, 6.0], "wave length range", unit="m", gt=0, length=2)
    cloud_amount: list[float] = fld([0.0, 0.8], "cloud cover range", ge=0, le=1, length=2)
    sun_azimuth_deg: list[float] = fld([0.0, 360.0], "sun azimuth range", unit="deg", length=2)
    sun_elevation_deg: list[float] = fld([15.0, 80.0], "sun elevation range", unit="deg", ge=-90, le=90, length=2)
    ambient: list[float] = fld([0.35, 0.7], "ambient share range", ge=0, le=1, length=2)
    exposure_ev: list[float] = fld([-0.7, 0.5], "exposure range", unit="EV", length=2)
    blur_sigma_px: list[float] = fld([0.0, 1.2], "Gaussian blur sigma range (0 = none)", unit="px", ge=0, length=2)
    noise_sigma: list[float] = fld([0.0, 0.03], "additive Gaussian sensor noise range (fraction of full scale)", ge=0,
                                   length=2)
    jpeg_probability: float = fld(0.5, "chance that a frame goes through JPEG compression", ge=0, le=1)
    jpeg_quality: list[int] = fld([35, 95], "JPEG quality range", ge=1, le=100, length=2)

    def check(self) -> list[str]:
        return _range_errors(
            self,
            ("sea_texture_amplitude", "sea_texture_scale_m", "cloud_amount", "sun_azimuth_deg", "sun_elevation_deg",
             "ambient", "exposure_ev", "blur_sigma_px", "noise_sigma", "jpeg_quality"),
        )


@dataclass
class ShipConfig:
    """Where the (static, level) virtual ship sits in the lab's world frame."""

    position_in_world_m: list[float] = fld([0.0, 0.0, 0.0], "origin of S in W", unit="m", length=3)
    yaw_in_world_deg: float = fld(0.0, "heading of the ship's x axis in W", unit="deg")

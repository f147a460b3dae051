"""Appearance of sea, sky and light, and its domain randomisation.  Pure except ``sensor_effects`` (OpenCV).

``nominal(appearance_cfg)`` is the configured look; ``sample(appearance_cfg,
randomize_cfg, rng)`` draws one from the ranges with a passed numpy Generator,
so a seed reproduces a frame exactly.  Textures come from a fixed bank built
from a constant seed; a draw picks one, a rotation and an offset.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from vitlctl.config.scene import AppearanceConfig, RandomizeConfig

TEXTURE_SIZE = 128
TEXTURE_BANK = 8
WAVES_PER_TILE = 8.0  # dominant wave crests per sea texture tile
CLOUD_TILE_M = 6000.0
CLOUD_HEIGHT_M = 1500.0


@dataclass(frozen=True)
class Appearance:
    """Everything that sets how one frame looks besides the pose."""

    sky_zenith: np.ndarray
    sky_horizon: np.ndarray
    sea_rgb: np.ndarray
    sea_texture_amplitude: float
    sea_texture_scale_m: float
    cloud_amount: float
    sun_dir_S: np.ndarray  # unit vector toward the sun, in S
    ambient: float
    haze_distance_m: float
    sea_level_m: float
    exposure_ev: float
    texture_index: int = 0
    texture_angle_rad: float = 0.0
    texture_offset: tuple[float, float] = (0.0, 0.0)
    blur_sigma_px: float = 0.0
    noise_sigma: float = 0.0
    jpeg_quality: int = 0  # 0: no JPEG round trip

    @property
    def gain(self) -> float:
        return float(2.0**self.exposure_ev)

    def shade(self, normals: np.ndarray, colours: np.ndarray) -> np.ndarray:
        """Flat Lambert shading of faces: colour * (ambient + (1 - ambient) * max(0, n . sun))."""
        lam = np.clip(normals @ self.sun_dir_S, 0.0, None)
        k = self.ambient + (1.0 - self.ambient) * lam
        return (colours * k[:, None]).astype(np.float32)

    def params(self) -> np.ndarray:
        """The flat parameter vector the background kernels read (see ``vitlctl.render.background``)."""
        p = np.zeros(24)
        sea_mean = max(float(np.mean(self.sea_rgb)), 0.02)
        p[0:3] = self.sky_zenith
        p[3:6] = self.sky_horizon
        p[6:9] = self.sea_rgb
        p[9] = self.sea_texture_amplitude
        p[10] = self.sea_texture_scale_m
        p[11] = self.cloud_amount
        p[12:15] = self.sun_dir_S
        p[15] = 1.0 / self.haze_distance_m
        p[16] = self.sea_level_m
        p[17] = self.gain
        p[18] = np.cos(self.texture_angle_rad)
        p[19] = np.sin(self.texture_angle_rad)
        p[20], p[21] = self.texture_offset
        p[22] = 1.0 / sea_mean  # texture amplitude is in absolute brightness
        p[23] = 1.6 - 3.2 * self.cloud_amount  # cloud threshold on the unit-variance texture
        return p


def sun_direction(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    az, el = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
    return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


def nominal(cfg: AppearanceConfig) -> Appearance:
    """The configured look, with no sensor effects."""
    return Appearance(
        sky_zenith=np.array(cfg.sky_zenith_rgb, float),
        sky_horizon=np.array(cfg.sky_horizon_rgb, float),
        sea_rgb=np.array(cfg.sea_rgb, float),
        sea_texture_amplitude=float(cfg.sea_texture_amplitude),
        sea_texture_scale_m=float(cfg.sea_texture_scale_m),
        cloud_amount=float(cfg.cloud_amount),
        sun_dir_S=sun_direction(cfg.sun_azimuth_deg, cfg.sun_elevation_deg),
        ambient=float(cfg.ambient),
        haze_distance_m=float(cfg.haze_distance_m),
        sea_level_m=float(cfg.sea_level_m),
        exposure_ev=float(cfg.exposure_ev),
    )


def sample(cfg: AppearanceConfig, rnd: RandomizeConfig, rng: np.random.Generator) -> Appearance:
    """One randomised look drawn with ``rng`` (the same Generator state gives the same look)."""
    base = nominal(cfg)

    def u(pair):
        return float(rng.uniform(pair[0], pair[1]))

    def jitter(rgb, amount):
        return np.clip(rgb + rng.uniform(-amount, amount, size=3), 0.0, 1.0)

    use_jpeg = rng.random() < rnd.jpeg_probability
    quality = int(rng.integers(rnd.jpeg_quality[0], rnd.jpeg_quality[1] + 1))
    return replace(
        base,
        sky_zenith=jitter(base.sky_zenith, rnd.sky_rgb_jitter),
        sky_horizon=jitter(base.sky_horizon, rnd.sky_rgb_jitter),
        sea_rgb=jitter(base.sea_rgb, rnd.sea_rgb_jitter),
        sea_texture_amplitude=u(rnd.sea_texture_amplitude),
        sea_texture_scale_m=u(rnd.sea_texture_scale_m),
        cloud_amount=u(rnd.cloud_amount),
        sun_dir_S=sun_direction(u(rnd.sun_azimuth_deg), u(rnd.sun_elevation_deg)),
        ambient=u(rnd.ambient),
        exposure_ev=u(rnd.exposure_ev),
        texture_index=int(rng.integers(TEXTURE_BANK)),
        texture_angle_rad=float(rng.uniform(0, 2 * np.pi)),
        texture_offset=(float(rng.random()), float(rng.random())),
        blur_sigma_px=u(rnd.blur_sigma_px),
        noise_sigma=u(rnd.noise_sigma),
        jpeg_quality=quality if use_jpeg else 0,
    )


def _filtered_noise(rng: np.random.Generator, n: int, spectrum) -> np.ndarray:
    """Tileable noise: white noise shaped in the Fourier domain, zero mean and unit std."""
    white = rng.standard_normal((n, n))
    f = np.fft.fftfreq(n) * n  # cycles per tile
    kx, ky = np.meshgrid(f, f, indexing="xy")
    field = np.real(np.fft.ifft2(np.fft.fft2(white) * spectrum(kx, ky)))
    field -= field.mean()
    return (field / (field.std() + 1e-12)).astype(np.float32)


@lru_cache(maxsize=1)
def texture_bank() -> tuple[np.ndarray, np.ndarray]:
    """(TEXTURE_BANK, N, N) sea textures (wind-stretched waves) and cloud textures (fractal), fixed seed."""
    rng = np.random.default_rng(20240604)
    n = TEXTURE_SIZE

    def waves(kx, ky):
        # Peak near WAVES_PER_TILE crests along x, longer crests along y (a wind direction).
        k = np.sqrt(kx**2 + (2.5 * ky) ** 2)
        swell = np.exp(-0.5 * ((k - WAVES_PER_TILE) / (0.6 * WAVES_PER_TILE)) ** 2)
        return swell + 0.25 * np.exp(-0.5 * (k / 40.0) ** 2) * (k > 12)  # plus short chop

    def clouds(kx, ky):
        k = np.sqrt(kx**2 + ky**2)
        return np.where(k > 0, (k + 1.0) ** -1.6, 0.0)

    sea = np.stack([_filtered_noise(rng, n, waves) for _ in range(TEXTURE_BANK)])
    sky = np.stack([_filtered_noise(rng, n, clouds) for _ in range(TEXTURE_BANK)])
    return sea, sky


def sensor_effects(image: np.ndarray, look: Appearance, rng: np.random.Generator | None) -> np.ndarray:
    """Blur, additive noise and a JPEG round trip (RGB uint8 in and out)."""
    import cv2

    out = image
    if look.blur_sigma_px > 0.05:
        out = cv2.GaussianBlur(out, (0, 0), look.blur_sigma_px)
    if look.noise_sigma > 0 and rng is not None:
        noise = rng.standard_normal(out.shape, dtype=np.float32) * np.float32(255.0 * look.noise_sigma)
        out = np.clip(out.astype(np.float32) + noise, 0, 255).astype(np.uint8)
    if look.jpeg_quality > 0:
        ok, buf = cv2.imencode(".jpg", out[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(look.jpeg_quality)])
        if ok:
            out = cv2.imdecode(buf, cv2.IMREAD_COLOR)[:, :, ::-1].copy()
    return out

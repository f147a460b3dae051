"""Sea and sky behind the ship, evaluated per pixel from the camera ray (numba).

The sea is the plane ``z = sea_level`` in S, coloured deep-water blue mixed
with the reflected sky by Schlick's Fresnel term, textured with waves (faded
with distance so it does not alias), with a sun glint and haze toward the
horizon.  The sky is a zenith-to-horizon gradient with clouds on a plane
1.5 km up and a sun glow.  The parameter vector is ``Appearance.params()``
(reciprocals precomputed there).

The per-pixel code sits inline in one loop: a numba call per pixel that takes
arrays costs reference counting, which doubled the time of this pass.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from vitlctl.scene.randomize import CLOUD_HEIGHT_M, CLOUD_TILE_M, WAVES_PER_TILE

_TEX_CUTOFF = 4.0  # pixel footprint (in quarter waves) beyond which the wave texture is dropped (fade < 6 %)


@njit(cache=True, fastmath=True, inline="always")
def _tex(tex, u, v):
    """Bilinear, wrapping lookup of a square power-of-two texture at tile coordinates (u, v) (1 = one tile)."""
    n = tex.shape[0]
    mask = n - 1
    fu = u * n
    fv = v * n
    iu = math.floor(fu)
    iv = math.floor(fv)
    au = fu - iu
    av = fv - iv
    i0 = int(iu) & mask
    j0 = int(iv) & mask
    i1 = (i0 + 1) & mask
    j1 = (j0 + 1) & mask
    return (tex[j0, i0] * (1 - au) + tex[j0, i1] * au) * (1 - av) + (tex[j1, i0] * (1 - au) + tex[j1, i1] * au) * av


@njit(parallel=True, cache=True, fastmath=True, error_model="numpy")
def fill_background(out, key, fill_where_positive, R_SC, c_S, f_px, fy, px0, py0, p, sea_tex, cloud_tex, stride):
    """Write the sea/sky colour into ``out`` (H, W, 3) where ``key > 0`` (or ``key <= 0``), before exposure.

    ``R_SC``, ``c_S``: camera rotation and centre in S; ``f_px, fy, px0, py0``: intrinsics.
    """
    H, W = key.shape
    cx = c_S[0]
    cy = c_S[1]
    cz = c_S[2]
    h_r = p[3]
    h_g = p[4]
    h_b = p[5]
    height = cz - p[16]
    scale = p[10]
    inv_tile = 1.0 / (scale * WAVES_PER_TILE)
    for i in prange(H):
        y = (i * stride) % H  # rows interleaved across threads: sky and sea rows cost differently
        ry = (y - py0) / fy
        for x in range(W):
            if (key[y, x] > 0.0) != fill_where_positive:
                continue
            rx = (x - px0) / f_px
            dx = R_SC[0, 0] * rx + R_SC[0, 1] * ry + R_SC[0, 2]
            dy = R_SC[1, 0] * rx + R_SC[1, 1] * ry + R_SC[1, 2]
            dz = R_SC[2, 0] * rx + R_SC[2, 1] * ry + R_SC[2, 2]
            inv_norm = 1.0 / math.sqrt(dx * dx + dy * dy + dz * dz)
            ux = dx * inv_norm
            uy = dy * inv_norm
            uz = dz * inv_norm
            if uz < -1e-6 and height > 0.0:
                c = -uz
                t = height / c  # distance along the unit ray to the sea
                w = 0.0
                fp = t / (f_px * c * 0.25 * scale)  # ground footprint of a pixel / a quarter wave
                if fp < _TEX_CUTOFF:
                    hx = cx + t * ux
                    hy = cy + t * uy
                    ru = (p[18] * hx - p[19] * hy) * inv_tile + p[20]
                    rv = (p[19] * hx + p[18] * hy) * inv_tile + p[21]
                    w = _tex(sea_tex, ru, rv) / (1.0 + fp * fp)
                k = 1.0 + p[9] * w * p[22]
                # Fresnel (Schlick, n = 1.33) mixes in the sky seen in reflection.
                q = 1.0 - c
                q2 = q * q
                fres = 0.02 + 0.98 * q2 * q2 * q
                g = math.sqrt(c)  # the sky's gradient at the reflected ray's elevation c
                r = p[6] * k + ((h_r + (p[0] - h_r) * g) - p[6] * k) * fres
                gg = p[7] * k + ((h_g + (p[1] - h_g) * g) - p[7] * k) * fres
                b = p[8] * k + ((h_b + (p[2] - h_b) * g) - p[8] * k) * fres
                s = ux * p[12] + uy * p[13] - uz * p[14]  # reflected ray . sun
                if s > 0.8 and p[14] > 0.0:  # below 0.8 both glint lobes are < 2e-4
                    s40 = s**40
                    s400 = s40**10 if s > 0.97 else 0.0
                    glint = (0.6 * s400 + 0.08 * s40) * (1.0 - 0.7 * p[11]) * (1.0 + 0.8 * w)
                    r += glint
                    gg += glint * 0.97
                    b += glint * 0.9
                xh = t * p[15]
                haze = xh / (1.0 + xh)  # rational fall-off toward the horizon colour (cheaper than exp)
                r += (h_r - r) * haze
                gg += (h_g - gg) * haze
                b += (h_b - b) * haze
            else:
                el = max(uz, 0.0)
                g = math.sqrt(el)
                r = h_r + (p[0] - h_r) * g
                gg = h_g + (p[1] - h_g) * g
                b = h_b + (p[2] - h_b) * g
                cover = 0.0
                if p[11] > 0.0 and uz > 0.01:
                    reach = (CLOUD_HEIGHT_M - cz) / uz
                    cu = (cx + reach * ux) * (1.0 / CLOUD_TILE_M) + p[21]
                    cv = (cy + reach * uy) * (1.0 / CLOUD_TILE_M) + p[20]
                    val = _tex(cloud_tex, cu, cv)
                    cover = min(max((val - p[23]) * 1.25, 0.0), 1.0) * min(uz * 12.5, 1.0)
                    shade = 0.82 + 0.15 * el
                    r += (0.96 * shade - r) * cover
                    gg += (0.96 * shade - gg) * cover
                    b += (0.97 * shade - b) * cover
                s = ux * p[12] + uy * p[13] + uz * p[14]
                if s > 0.6:  # below 0.6 the glow is < 2e-6
                    glow = 0.25 * s**24
                    if s > 0.997:
                        glow += 3.0 * s**3000
                    glow *= 1.0 - 0.8 * cover
                    r += glow
                    gg += glow * 0.96
                    b += glow * 0.85
            out[y, x, 0] = r
            out[y, x, 1] = gg
            out[y, x, 2] = b


@njit(cache=True, fastmath=True, inline="always")
def _to_u8(x):
    if x <= 0.0:
        return np.uint8(0)
    if x >= 1.0:
        return np.uint8(255)
    return np.uint8(int(x * 255.0 + 0.5))


@njit(parallel=True, cache=True, fastmath=True)
def to_u8(img, gain, out):
    """uint8 frame of a float frame times the exposure gain (clipped to [0, 1] first)."""
    H, W, _ = img.shape
    for y in prange(H):
        for x in range(W):
            for c in range(3):
                out[y, x, c] = _to_u8(img[y, x, c] * gain)


@njit(parallel=True, cache=True, fastmath=True)
def composite(colour, transmittance, background, out):
    """``out = colour + T * background`` (splats composited over sea and sky)."""
    H, W = transmittance.shape
    for y in prange(H):
        for x in range(W):
            T = transmittance[y, x]
            for c in range(3):
                v = colour[y, x, c]
                if T > 0.0:
                    v += T * background[y, x, c]
                out[y, x, c] = v


def coprime_stride(n: int) -> int:
    """A stride near n / 2 + 1 that visits every index of range(n) once (interleaved work split)."""
    s = max(1, n // 2 + 1)
    while math.gcd(s, n) != 1:
        s += 1
    return s


def background_image(look, camera, T_SC, key: np.ndarray | None = None, fill_where_positive: bool = True,
                     out: np.ndarray | None = None) -> np.ndarray:
    """Float (H, W, 3) sea/sky (before exposure) where ``key > 0`` (everywhere when ``key`` is None)."""
    from vitlctl.scene.randomize import texture_bank

    H, W = camera.height, camera.width
    if key is None:
        key = np.ones((H, W), dtype=np.float32)
        fill_where_positive = True
    if out is None:
        out = np.zeros((H, W, 3), dtype=np.float32)
    sea_tex, cloud_tex = texture_bank()
    fill_background(out, key, fill_where_positive, np.ascontiguousarray(T_SC.R, dtype=np.float64),
                    np.asarray(T_SC.p, dtype=np.float64), camera.fx, camera.fy, camera.cx, camera.cy, look.params(),
                    sea_tex[look.texture_index], cloud_tex[look.texture_index], coprime_stride(H))
    return out

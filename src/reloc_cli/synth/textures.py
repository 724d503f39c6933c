"""Procedural, non-repeating albedo textures, one per surface.

Each surface gets its own hue and its own random content at every scale from
about half a metre down to a centimetre: smooth coloured noise octaves and a
"dead leaves" layer of anti-aliased shapes (discs, ellipses, rectangles,
triangles, rings, stripes) whose colours mix the local colour with a random
one. Large shapes keep places distinct at low resolution (a 8x8-pixel cell at
160x120 covers several centimetres); small ones give SIFT its keypoints.

Everything is defined in metres on the surface: layers come from random
streams keyed by (seed, surface, layer), so the same scene appears at every
texture density, with the layers finer than a texel left out.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from reloc_cli.synth.config import rng_stream

TEXTURE_KEY = 1
NOISE_OCTAVES_M = (0.5, 0.2, 0.08, 0.03, 0.012)
NOISE_LUM_AMP = (0.10, 0.08, 0.06, 0.05, 0.04)
NOISE_CHROMA_AMP = (0.07, 0.05, 0.03, 0.02, 0.01)
SMOOTH_NOISE_DENSITY = 100.0
"""Texels per metre at which the smooth octaves (all but the last) are summed."""
SHAPE_BANDS_M = (0.2, 0.1, 0.05, 0.025, 0.0125, 0.008)
"""Smallest shape radius of each band; a band spans radii [r, 2r]."""
SHAPE_COVERAGE = (0.7, 0.55, 0.45, 0.35, 0.3, 0.25)
"""Mean number of shapes of a band covering a point."""
SHAPE_COLOUR_MIX = ((0.75, 1.0), (0.65, 1.0), (0.5, 0.95), (0.4, 0.9), (0.35, 0.8), (0.3, 0.7))
"""Range of the weight of a shape's random colour against the colour beneath it."""
SHIFT = 4  # cv2 sub-pixel bits
GOLDEN = 0.6180339887498949


def hsv_to_rgb(h: np.ndarray, s: np.ndarray, v: np.ndarray) -> np.ndarray:
    """HSV in [0, 1] (broadcastable arrays) -> RGB (..., 3) in [0, 1]."""
    h6 = (np.asarray(h) % 1.0) * 6.0
    k = np.stack([(5.0 + h6) % 6.0, (3.0 + h6) % 6.0, (1.0 + h6) % 6.0], axis=-1)
    ramp = np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)
    s, v = np.asarray(s)[..., None], np.asarray(v)[..., None]
    return v - v * s * ramp


def texture_shape(size_m: np.ndarray, density: float) -> tuple[int, int]:
    """(height, width) in texels of a surface of (u, v) size ``size_m`` metres."""
    return (max(1, math.ceil(size_m[1] * density)), max(1, math.ceil(size_m[0] * density)))


def _warp(
    src: np.ndarray, scale: float, offset: float, hw: tuple[int, int], flags: int
) -> np.ndarray:
    """dst[j, i] = src at (scale * (i + 0.5) + offset, scale * (j + 0.5) + offset)."""
    M = np.array([[scale, 0.0, 0.5 * scale + offset], [0.0, scale, 0.5 * scale + offset]])
    out = cv2.warpAffine(
        src, M, (hw[1], hw[0]), flags=flags | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE
    )
    return out.reshape(hw[0], hw[1], -1)


def _noise_octave(
    hw: tuple[int, int], size_m: np.ndarray, density: float, octave: int, rng: np.random.Generator
) -> np.ndarray:
    """Smooth coloured noise with grid spacing NOISE_OCTAVES_M[octave], cubic-interpolated.

    Grid node k lies at (k - 1) * spacing metres, whatever the density, so the
    noise is the same function of the surface point at every resolution.
    """
    spacing = NOISE_OCTAVES_M[octave]
    nu = math.ceil(size_m[0] / spacing) + 4
    nv = math.ceil(size_m[1] / spacing) + 4
    lum = rng.normal(size=(nv, nu, 1)) * NOISE_LUM_AMP[octave]
    chroma = rng.normal(size=(nv, nu, 3)) * NOISE_CHROMA_AMP[octave]
    grid = (lum + chroma).astype(np.float32)
    return _warp(grid, 1.0 / (density * spacing), 1.0, hw, cv2.INTER_CUBIC)


def _smooth_noise(
    hw: tuple[int, int], size_m: np.ndarray, density: float, surface: int, seed: int
) -> np.ndarray:
    """The smooth octaves summed at a coarse density, then resampled to ``hw``."""
    coarse = min(density, SMOOTH_NOISE_DENSITY)
    hw_c = texture_shape(size_m, coarse)
    total = np.zeros((*hw_c, 3), np.float32)
    for octave, spacing in enumerate(NOISE_OCTAVES_M[:-1]):
        if spacing >= 2.0 / coarse:
            rng = rng_stream(seed, TEXTURE_KEY, surface, 1, octave)
            total += _noise_octave(hw_c, size_m, coarse, octave, rng)
    if coarse == density:
        return total
    return _warp(total, coarse / density, -0.5, hw, cv2.INTER_LINEAR)


def _random_colours(n: int, hue: float, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) RGB in [0, 1]: mostly near the surface's hue, some anywhere."""
    near = rng.uniform(size=n) < 0.7
    h = np.where(near, hue + rng.normal(scale=0.1, size=n), rng.uniform(size=n))
    s = rng.uniform(0.15, 0.9, size=n)
    v = rng.uniform(0.08, 0.97, size=n)
    return hsv_to_rgb(h, s, v)


def _draw_band(
    canvas: np.ndarray,
    size_m: np.ndarray,
    density: float,
    band: int,
    hue: float,
    rng: np.random.Generator,
) -> None:
    """Draw one band of shapes onto ``canvas`` (uint8, H x W x 3) in place."""
    r_min = SHAPE_BANDS_M[band]
    area = float(size_m[0] * size_m[1])
    mean_r2 = 3.0 / math.log(4.0) * r_min**2  # E[r^2] for r = r_min * 2^U, U uniform
    n = int(rng.poisson(SHAPE_COVERAGE[band] * area / (math.pi * mean_r2)))
    if n == 0:
        return
    radius = r_min * np.exp2(rng.uniform(size=n))
    u = rng.uniform(-radius, size_m[0] + radius)
    v = rng.uniform(-radius, size_m[1] + radius)
    kind = rng.integers(0, 6, size=n)
    aspect = rng.uniform(0.3, 1.0, size=n)
    angle = rng.uniform(0.0, np.pi, size=n)
    colours = _random_colours(n, hue, rng)
    lo, hi = SHAPE_COLOUR_MIX[band]
    mix = rng.uniform(lo, hi, size=(n, 1))
    jitter = rng.uniform(-0.5, 0.5, size=(n, 4))

    h, w = canvas.shape[:2]
    # The colour under each shape's centre before this band: small shapes stay close to it.
    px = np.clip((u * density).astype(np.int64), 0, w - 1)
    py = np.clip((v * density).astype(np.int64), 0, h - 1)
    local = canvas[py, px].astype(np.float64) / 255.0
    colour = (255.0 * (mix * colours + (1.0 - mix) * local)).tolist()
    # Fixed-point pixel coordinates (texel centres at integers).
    one = 1 << SHIFT
    x = (u * density - 0.5) * one
    y = (v * density - 0.5) * one
    r = np.maximum(radius * density * one, 1.0)
    polygons = _polygons(x, y, r, kind, aspect, angle, jitter)
    centres = np.round(np.stack([x, y], axis=1)).astype(np.int64).tolist()
    r_int = np.round(r).astype(np.int64).tolist()
    minor = np.round(np.maximum(1.0, r * aspect)).astype(np.int64).tolist()
    ring = np.maximum(1, 0.35 * r * aspect / one).astype(np.int64).tolist()
    stripe = np.maximum(1, 0.4 * r * aspect / one).astype(np.int64).tolist()
    ends = (
        np.round(
            np.stack([x, y], axis=1)[:, None, :]
            + np.array([-1.0, 1.0])[None, :, None]
            * (1.5 * r[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1))[:, None, :]
        )
        .astype(np.int64)
        .tolist()
    )
    degrees = np.degrees(angle).tolist()
    aa = cv2.LINE_AA
    for i, k in enumerate(kind.tolist()):
        c, centre = colour[i], tuple(centres[i])
        if k == 0:
            cv2.circle(canvas, centre, r_int[i], c, -1, aa, SHIFT)
        elif k == 1:
            cv2.ellipse(canvas, centre, (r_int[i], minor[i]), degrees[i], 0, 360, c, -1, aa, SHIFT)
        elif k == 2:
            cv2.fillPoly(canvas, [polygons[i]], c, aa, SHIFT)
        elif k == 3:
            cv2.fillPoly(canvas, [polygons[i, :3]], c, aa, SHIFT)
        elif k == 4:
            cv2.circle(canvas, centre, (4 * r_int[i]) // 5, c, ring[i], aa, SHIFT)
        else:
            cv2.line(canvas, tuple(ends[i][0]), tuple(ends[i][1]), c, stripe[i], aa, SHIFT)


def _polygons(
    x: np.ndarray,
    y: np.ndarray,
    r: np.ndarray,
    kind: np.ndarray,
    aspect: np.ndarray,
    angle: np.ndarray,
    jitter: np.ndarray,
) -> np.ndarray:
    """(n, 4, 2) int32 vertices: jittered rectangles (kind 2) and triangles (first 3, kind 3)."""
    corners = np.where(kind == 2, 4, 3)[:, None]
    k = np.arange(4)[None, :]
    t = angle[:, None] + 2.0 * np.pi * k / corners + jitter
    scale = np.where((kind[:, None] == 2) & (k % 2 == 1), aspect[:, None], 1.0)
    pts = np.stack(
        [x[:, None] + r[:, None] * scale * np.cos(t), y[:, None] + r[:, None] * scale * np.sin(t)],
        axis=2,
    )
    return np.round(pts).astype(np.int32)


def surface_albedo(
    size_m: np.ndarray, density: float, surface_index: int, seed: int, hidden: bool = False
) -> np.ndarray:
    """The albedo texture of one surface, (H, W, 3) float32 RGB in [0, 1].

    Texel (row j, column i) covers u in [i, i + 1) / density, v in [j, j + 1) / density.
    Hidden surfaces get one flat texel (they are never seen).
    """
    # Hues of successive surfaces are spread by the golden ratio from a per-seed start.
    hue = (rng_stream(seed, TEXTURE_KEY).uniform() + GOLDEN * surface_index) % 1.0
    base_rng = rng_stream(seed, TEXTURE_KEY, surface_index, 0)
    base = hsv_to_rgb(hue, base_rng.uniform(0.25, 0.7), base_rng.uniform(0.35, 0.75))
    if hidden:
        return np.broadcast_to(base.astype(np.float32), (1, 1, 3)).copy()
    hw = texture_shape(size_m, density)
    albedo = _smooth_noise(hw, size_m, density, surface_index, seed)
    albedo += base.astype(np.float32)
    canvas = (np.clip(albedo, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    for band, r_min in enumerate(SHAPE_BANDS_M):
        if 2.0 * r_min * density >= 1.5:  # a shape must span at least ~1.5 texels
            rng = rng_stream(seed, TEXTURE_KEY, surface_index, 2, band)
            _draw_band(canvas, size_m, density, band, hue, rng)
    albedo = canvas.astype(np.float32) * np.float32(1.0 / 255.0)
    grain = len(NOISE_OCTAVES_M) - 1
    if NOISE_OCTAVES_M[grain] * density >= 2.0:
        rng = rng_stream(seed, TEXTURE_KEY, surface_index, 3)
        albedo += _noise_octave(hw, size_m, density, grain, rng)
    return np.clip(albedo, 0.02, 0.98)

"""All surface textures in one mip-mapped atlas, sampled trilinearly per pixel.

Mip level l halves the resolution l times (2x2 box filter). Each surface's
region starts at a multiple of 2^(LEVELS-1) texels, so regions stay disjoint at
every level, and samples are clamped to their own region: no bleeding between
surfaces. Texel i of level l is centred at (i + 0.5) * 2^l level-0 texels.
The bilinear fetches are cv2.remap's (1/32-texel weights), two per pixel.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from reloc_cli.errors import ConfigError

LEVELS = 6
ALIGN = 1 << (LEVELS - 1)


MAX_ATLAS_SIDE = 32000  # cv2.remap needs images under 32767 pixels a side


@dataclass(frozen=True)
class TextureAtlas:
    """Every surface's texture at every mip level, in one RGB image.

    Level 0 fills the left part of ``image_HW3``; levels 1.. are stacked top to
    bottom to its right (the classic mip-map layout).

    Attributes:
        density: level-0 texels per metre.
        image_HW3: uint8 RGB texels of all levels.
        origin_x_SL, origin_y_SL: float32, each surface's region origin at each level,
            in ``image_HW3`` pixels.
        last_x_SL, last_y_SL: float32, the last texel centre of each region (size - 1).
    """

    density: float
    image_HW3: np.ndarray
    origin_x_SL: np.ndarray
    origin_y_SL: np.ndarray
    last_x_SL: np.ndarray
    last_y_SL: np.ndarray

    @property
    def nbytes(self) -> int:
        return int(self.image_HW3.nbytes)

    def sample(
        self, sid_HW: np.ndarray, u_HW: np.ndarray, v_HW: np.ndarray, level_HW: np.ndarray
    ) -> np.ndarray:
        """Trilinear RGB (H, W, 3) float32 in [0, 255] at texture coordinates (metres).

        ``level_HW`` is the continuous mip level (log2 of the pixel footprint in
        texels). Inputs are 2D so that cv2.remap can do the bilinear fetches.
        """
        level = np.clip(level_HW, 0.0, LEVELS - 1.0)
        l0 = level.astype(np.int32)
        frac = (level - l0)[..., None]
        l1 = np.minimum(l0 + 1, LEVELS - 1)
        x = (u_HW * self.density).astype(np.float32)
        y = (v_HW * self.density).astype(np.float32)
        a = self._bilinear(sid_HW, x, y, l0).astype(np.float32)
        b = self._bilinear(sid_HW, x, y, l1)
        a += frac * (b - a)
        return a

    def _bilinear(
        self, sid_HW: np.ndarray, x0_HW: np.ndarray, y0_HW: np.ndarray, level_HW: np.ndarray
    ) -> np.ndarray:
        """Bilinear uint8 RGB (H, W, 3) at one level per pixel, clamped to each region."""
        flat = sid_HW * LEVELS + level_HW
        scale = LEVEL_SCALE[level_HW]
        # Level-0 texel coordinate x0 lies at x0 * 2^-l - 0.5 in level-l texel centres.
        x = x0_HW * scale
        x -= 0.5
        np.maximum(x, 0.0, out=x)
        np.minimum(x, self.last_x_SL.reshape(-1)[flat], out=x)
        x += self.origin_x_SL.reshape(-1)[flat]
        y = y0_HW * scale
        y -= 0.5
        np.maximum(y, 0.0, out=y)
        np.minimum(y, self.last_y_SL.reshape(-1)[flat], out=y)
        y += self.origin_y_SL.reshape(-1)[flat]
        return cv2.remap(self.image_HW3, x, y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


LEVEL_SCALE = np.exp2(-np.arange(LEVELS, dtype=np.float32)).astype(np.float32)


def mip_chain(rgb_HW3: np.ndarray) -> list[np.ndarray]:
    """Levels 0..LEVELS-1 of a float32 texture; odd sizes repeat their last row/column."""
    levels = [rgb_HW3]
    for _ in range(LEVELS - 1):
        prev = levels[-1]
        h, w = prev.shape[:2]
        if h % 2 or w % 2:
            prev = np.pad(prev, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
        levels.append(
            0.25 * (prev[0::2, 0::2] + prev[1::2, 0::2] + prev[0::2, 1::2] + prev[1::2, 1::2])
        )
    return levels


def _quantize(rgb: np.ndarray) -> np.ndarray:
    return np.clip(rgb * 255.0 + 0.5, 0.0, 255.0).astype(np.uint8)


def _shelf_pack(shapes_hw: list[tuple[int, int]]) -> tuple[np.ndarray, int, int]:
    """Origins (S, 2) as (x, y), atlas width and height; all multiples of ALIGN."""
    up = [(math.ceil(h / ALIGN) * ALIGN, math.ceil(w / ALIGN) * ALIGN) for h, w in shapes_hw]
    total = sum(h * w for h, w in up)
    width = max(max(w for _, w in up), math.ceil(math.sqrt(total) * 1.1 / ALIGN) * ALIGN)
    order = sorted(range(len(up)), key=lambda s: (-up[s][0], s))
    origins = np.zeros((len(up), 2), dtype=np.int64)
    x = y = shelf_h = 0
    for s in order:
        h, w = up[s]
        if x + w > width:
            x, y, shelf_h = 0, y + shelf_h, 0
        origins[s] = (x, y)
        x += w
        shelf_h = max(shelf_h, h)
    return origins, width, y + shelf_h


def build_atlas(
    shapes_hw: list[tuple[int, int]],
    texture_of: Callable[[int], np.ndarray],
    density: float,
) -> TextureAtlas:
    """Pack per-surface textures into a mip-mapped atlas.

    ``texture_of(s)`` makes surface s's float32 RGB texture in [0, 1] of shape
    ``shapes_hw[s]``; textures are made one at a time, so only the uint8 atlas
    stays in memory. Raises ConfigError when the atlas would be too large to sample.
    """
    origins, width, height = _shelf_pack(shapes_hw)
    # Level l sits right of level 0, below levels 1..l-1.
    level_x = [0] + [width] * (LEVELS - 1)
    level_y = [0] + [sum(height >> j for j in range(1, k)) for k in range(1, LEVELS)]
    total_w, total_h = width + (width >> 1), height
    if max(total_w, total_h) > MAX_ATLAS_SIDE:
        raise ConfigError(
            f"the texture atlas would be {total_w} x {total_h} texels (at most "
            f"{MAX_ATLAS_SIDE} a side): lower texels_per_metre or the room size"
        )
    image = np.zeros((total_h, total_w, 3), np.uint8)
    S = len(shapes_hw)
    tables = np.zeros((4, S, LEVELS), np.float32)
    for s in range(S):
        tex = texture_of(s)
        if tex.shape[:2] != tuple(shapes_hw[s]):
            raise ValueError(f"texture {s} has shape {tex.shape[:2]}, expected {shapes_hw[s]}")
        for k, level in enumerate(mip_chain(tex)):
            h, w = level.shape[:2]
            ox = level_x[k] + (int(origins[s, 0]) >> k)
            oy = level_y[k] + (int(origins[s, 1]) >> k)
            image[oy : oy + h, ox : ox + w] = _quantize(level)
            tables[:, s, k] = (ox, oy, w - 1, h - 1)
    return TextureAtlas(
        density=density,
        image_HW3=image,
        origin_x_SL=tables[0],
        origin_y_SL=tables[1],
        last_x_SL=tables[2],
        last_y_SL=tables[3],
    )

"""All surface textures in one mip-mapped atlas, sampled trilinearly per pixel.

Mip level l halves the resolution l times (2x2 box filter). Each surface's
region starts at a multiple of 2^(LEVELS-1) texels, so regions stay disjoint at
every level, and samples are clamped to their own region: no bleeding between
surfaces. Texel i of level l is centred at (i + 0.5) * 2^l level-0 texels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

LEVELS = 6
ALIGN = 1 << (LEVELS - 1)


@dataclass(frozen=True)
class TextureAtlas:
    """Packed RGB texels of every level.

    Attributes:
        density: level-0 texels per metre.
        texels_T: (T,) uint32, RGB packed little-endian (R in the low byte), all levels.
        level_base_L, level_width_L: where level l starts in ``texels_T`` and its row width.
        offset_x_SL, offset_y_SL: each surface's region origin at each level (texels).
        size_x_SL, size_y_SL: each surface's region size at each level (texels).
    """

    density: float
    texels_T: np.ndarray
    level_base_L: np.ndarray
    level_width_L: np.ndarray
    offset_x_SL: np.ndarray
    offset_y_SL: np.ndarray
    size_x_SL: np.ndarray
    size_y_SL: np.ndarray

    @property
    def nbytes(self) -> int:
        return int(self.texels_T.nbytes)

    def sample(
        self, sid_N: np.ndarray, u_N: np.ndarray, v_N: np.ndarray, level_N: np.ndarray
    ) -> np.ndarray:
        """Trilinear RGB (N, 3) float32 in [0, 255] at texture coordinates (metres).

        ``level_N`` is the continuous mip level (log2 of the pixel footprint in texels).
        """
        level = np.clip(level_N, 0.0, LEVELS - 1.0)
        l0 = level.astype(np.int32)
        frac = (level - l0).astype(np.float32)[:, None]
        l1 = np.minimum(l0 + 1, LEVELS - 1)
        x = (u_N * self.density).astype(np.float32)
        y = (v_N * self.density).astype(np.float32)
        a = self._bilinear(sid_N, x, y, l0)
        b = self._bilinear(sid_N, x, y, l1)
        a += frac * (b - a)
        return a

    def _bilinear(
        self, sid_N: np.ndarray, x0_N: np.ndarray, y0_N: np.ndarray, level_N: np.ndarray
    ) -> np.ndarray:
        flat = sid_N * LEVELS + level_N
        scale = np.exp2(-level_N.astype(np.float32))
        sx = self.size_x_SL.reshape(-1)[flat]
        sy = self.size_y_SL.reshape(-1)[flat]
        x = np.clip(x0_N * scale - 0.5, 0.0, sx - 1)
        y = np.clip(y0_N * scale - 0.5, 0.0, sy - 1)
        xi = x.astype(np.int32)
        yi = y.astype(np.int32)
        fx = (x - xi)[:, None]
        fy = (y - yi)[:, None]
        dx = (xi + 1 < sx).astype(np.int32)
        dy = (yi + 1 < sy).astype(np.int32)
        width = self.level_width_L[level_N]
        row = self.level_base_L[level_N] + (self.offset_y_SL.reshape(-1)[flat] + yi) * width
        i00 = row + self.offset_x_SL.reshape(-1)[flat] + xi
        i10 = i00 + dy * width
        c00 = _unpack(self.texels_T[i00])
        c01 = _unpack(self.texels_T[i00 + dx])
        c10 = _unpack(self.texels_T[i10])
        c11 = _unpack(self.texels_T[i10 + dx])
        top = c00 + fx * (c01 - c00)
        bottom = c10 + fx * (c11 - c10)
        return top + fy * (bottom - top)


def _unpack(packed_N: np.ndarray) -> np.ndarray:
    return packed_N.view(np.uint8).reshape(-1, 4)[:, :3].astype(np.float32)


def _pack(rgb_HW3: np.ndarray) -> np.ndarray:
    h, w = rgb_HW3.shape[:2]
    rgba = np.zeros((h, w, 4), dtype=np.uint8)
    rgba[..., :3] = rgb_HW3
    return rgba.view(np.uint32).reshape(h, w)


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


def build_atlas(textures: list[np.ndarray], density: float) -> TextureAtlas:
    """Pack per-surface float32 RGB textures in [0, 1] into a mip-mapped atlas."""
    shapes = [t.shape[:2] for t in textures]
    origins, width, height = _shelf_pack(shapes)
    S = len(textures)
    off_x = np.zeros((S, LEVELS), np.int32)
    off_y = np.zeros((S, LEVELS), np.int32)
    size_x = np.zeros((S, LEVELS), np.int32)
    size_y = np.zeros((S, LEVELS), np.int32)
    level_atlases = [np.zeros((height >> k, width >> k), np.uint32) for k in range(LEVELS)]
    for s, tex in enumerate(textures):
        for k, level in enumerate(mip_chain(tex)):
            h, w = level.shape[:2]
            ox, oy = int(origins[s, 0]) >> k, int(origins[s, 1]) >> k
            level_atlases[k][oy : oy + h, ox : ox + w] = _pack(_quantize(level))
            off_x[s, k], off_y[s, k], size_x[s, k], size_y[s, k] = ox, oy, w, h
    bases = np.cumsum([0] + [a.size for a in level_atlases[:-1]]).astype(np.int64)
    return TextureAtlas(
        density=density,
        texels_T=np.concatenate([a.reshape(-1) for a in level_atlases]),
        level_base_L=bases,
        level_width_L=np.array([a.shape[1] for a in level_atlases], dtype=np.int64),
        offset_x_SL=off_x,
        offset_y_SL=off_y,
        size_x_SL=size_x,
        size_y_SL=size_y,
    )

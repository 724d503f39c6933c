"""Fixed soft lighting, baked into the textures once (Lambertian, view-independent).

Two spherical area lights under the ceiling plus an ambient term light every
surface; boxes cast soft shadows (several samples per light). Irradiance is
computed on a coarse grid per surface and interpolated to the texels: it is
smooth, so this is exact enough, and baking keeps every view of a point
photometrically identical.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from reloc_cli.synth.room import Box, Surfaces

AMBIENT = 0.42
LIGHT_INTENSITY = 0.7
FALLOFF_M = 1.8  # irradiance halves at this distance
GRID_M = 0.08
SAMPLES_PER_LIGHT = 8


@dataclass(frozen=True)
class Light:
    position: tuple[float, float, float]
    radius: float
    intensity: float


def default_lights(room_size: tuple[float, float, float]) -> tuple[Light, ...]:
    lx, ly, lz = room_size
    z = lz - 0.6
    return (
        Light((0.3 * lx, 0.45 * ly, z), 0.25, LIGHT_INTENSITY),
        Light((0.7 * lx, 0.55 * ly, z), 0.25, LIGHT_INTENSITY),
    )


def _sphere_samples(light: Light, n: int) -> np.ndarray:
    """A fixed Fibonacci pattern of n points on the light's sphere (n, 3)."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (3.0 - np.sqrt(5.0)) * k
    r = np.sqrt(1.0 - z * z)
    return np.array(light.position) + light.radius * np.stack(
        [r * np.cos(phi), r * np.sin(phi), z], axis=1
    )


def segment_blocked(start_N3: np.ndarray, end_N3: np.ndarray, boxes: tuple[Box, ...]) -> np.ndarray:
    """(N,) bool: does the segment start -> end pass through any box?"""
    blocked = np.zeros(len(start_N3), dtype=bool)
    d = end_N3 - start_N3
    for box in boxes:
        R = box.rotation()
        o_l = (start_N3 - np.array(box.centre)) @ R
        d_l = d @ R
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / np.where(np.abs(d_l) < 1e-12, 1e-12, d_l)
        half = np.array(box.half)
        ta, tb = (-half - o_l) * inv, (half - o_l) * inv
        t_near = np.minimum(ta, tb).max(axis=1)
        t_far = np.maximum(ta, tb).min(axis=1)
        blocked |= (t_near <= t_far) & (t_far > 0.0) & (t_near < 1.0)
    return blocked


def irradiance_at(
    points_N3: np.ndarray,
    normals_N3: np.ndarray,
    lights: tuple[Light, ...],
    boxes: tuple[Box, ...],
) -> np.ndarray:
    """Irradiance (N,) at surface points: ambient + soft-shadowed Lambertian lights."""
    E = np.full(len(points_N3), AMBIENT)
    start = points_N3 + 2e-3 * normals_N3
    for light in lights:
        for sample in _sphere_samples(light, SAMPLES_PER_LIGHT):
            to_light = sample - points_N3
            dist = np.linalg.norm(to_light, axis=1)
            cos = np.maximum(0.0, np.einsum("ni,ni->n", normals_N3, to_light) / dist)
            lit = cos > 0
            visible = np.zeros(len(points_N3), dtype=bool)
            visible[lit] = ~segment_blocked(
                start[lit], np.broadcast_to(sample, (lit.sum(), 3)), boxes
            )
            weight = light.intensity / SAMPLES_PER_LIGHT / (1.0 + (dist / FALLOFF_M) ** 2)
            E += np.where(visible, weight * cos, 0.0)
    return E


def irradiance_grids(
    surfaces: Surfaces, lights: tuple[Light, ...], boxes: tuple[Box, ...]
) -> list[np.ndarray]:
    """Per surface, irradiance on a regular grid spanning it corner to corner (nv, nu)."""
    shapes, points = [], []
    for s in range(len(surfaces)):
        w, h = surfaces.size_S2[s]
        nu, nv = math.ceil(w / GRID_M) + 1, math.ceil(h / GRID_M) + 1
        gu, gv = np.meshgrid(np.linspace(0.0, w, nu), np.linspace(0.0, h, nv))
        points.append(
            surfaces.origin_S3[s]
            + gu.reshape(-1, 1) * surfaces.axis_u_S3[s]
            + gv.reshape(-1, 1) * surfaces.axis_v_S3[s]
        )
        shapes.append((nv, nu))
    normals = np.concatenate(
        [np.broadcast_to(surfaces.normal_S3[s], p.shape) for s, p in enumerate(points)]
    )
    E_all = irradiance_at(np.concatenate(points), normals, lights, boxes).astype(np.float32)
    ends = np.cumsum([nv * nu for nv, nu in shapes])
    return [E.reshape(shape) for E, shape in zip(np.split(E_all, ends[:-1]), shapes, strict=True)]


def irradiance_map(
    grid: np.ndarray, size_m: np.ndarray, shape_hw: tuple[int, int], density: float
) -> np.ndarray:
    """A surface's irradiance grid interpolated to its texel centres: (H, W) float32."""
    nv, nu = grid.shape
    h, w = shape_hw
    # Texel centre (j + 0.5) / density metres -> grid coordinate in node units.
    cu = (nu - 1) / max(float(size_m[0]), 1e-9) / density
    cv = (nv - 1) / max(float(size_m[1]), 1e-9) / density
    M = np.array([[cu, 0.0, 0.5 * cu], [0.0, cv, 0.5 * cv]])
    out = cv2.warpAffine(
        grid,
        M,
        (w, h),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )
    return out.reshape(h, w)

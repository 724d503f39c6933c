"""The scene (geometry + baked, mip-mapped textures) and the per-frame renderer."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reloc_cli.synth.atlas import LEVELS, TextureAtlas, build_atlas
from reloc_cli.synth.config import SynthConfig, rng_stream
from reloc_cli.synth.lighting import Light, default_lights, irradiance_grids, irradiance_map
from reloc_cli.synth.raycast import cast
from reloc_cli.synth.room import Layout, build_surfaces, place_boxes
from reloc_cli.synth.textures import surface_albedo, texture_shape
from reloc_cli.synth.trajectories import LoopShape, loop_shape

LAYOUT_KEY = 0


@dataclass(frozen=True)
class Scene:
    """Everything needed to render any view of the room (built from ``config``)."""

    config: SynthConfig
    layout: Layout
    loop: LoopShape
    lights: tuple[Light, ...]
    atlas: TextureAtlas


def build_scene(config: SynthConfig) -> Scene:
    """Lay out the room, generate every surface's texture and bake the lighting."""
    loop = loop_shape(config.room_size, config.view_spread)
    boxes = place_boxes(config.objects, config.room_size, loop, rng_stream(config.seed, LAYOUT_KEY))
    surfaces = build_surfaces(config.room_size, boxes)
    density = config.texture_density
    lights = default_lights(config.room_size)
    irradiance = irradiance_grids(surfaces, lights, boxes)
    shapes = [
        (1, 1) if surfaces.hidden_S[s] else texture_shape(surfaces.size_S2[s], density)
        for s in range(len(surfaces))
    ]

    def texture_of(s: int) -> np.ndarray:
        size = surfaces.size_S2[s]
        albedo = surface_albedo(size, density, s, config.seed, bool(surfaces.hidden_S[s]))
        albedo *= irradiance_map(irradiance[s], size, shapes[s], density)[..., None]
        return albedo

    layout = Layout(room_size=config.room_size, boxes=boxes, surfaces=surfaces)
    atlas = build_atlas(shapes, texture_of, density)
    return Scene(config=config, layout=layout, loop=loop, lights=lights, atlas=atlas)


def camera_rays(K_33: np.ndarray, width: int, height: int) -> np.ndarray:
    """x and y (2, H, W) float32 of the camera-frame rays K^-1 [u, v, 1] at pixel centres."""
    K_inv = np.linalg.inv(K_33)
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    x = K_inv[0, 0] * u + K_inv[0, 1] * v + K_inv[0, 2]
    y = K_inv[1, 0] * u + K_inv[1, 1] * v + K_inv[1, 2]
    return np.stack([x, y]).astype(np.float32)


def mip_level(
    scene: Scene,
    sid_HW: np.ndarray,
    depth_HW: np.ndarray,
    d_cam_2HW: np.ndarray,
    world_from_cam_44: np.ndarray,
    K_33: np.ndarray,
) -> np.ndarray:
    """log2 of each pixel's footprint in level-0 texels (the larger of its two axes).

    A pixel step du moves the hit point p = t d on the plane n.p = c by
    dp/du = t (e_u - (n.e_u / n.d) d) with e_u = dd/du = K^-1[:, 0] (camera frame).
    """
    K_inv = np.linalg.inv(K_33)
    normal_cam_S3 = (scene.layout.surfaces.normal_S3 @ world_from_cam_44[:3, :3]).astype(np.float32)
    n = normal_cam_S3.T
    xc, yc = d_cam_2HW
    n_dot_d = n[0][sid_HW] * xc + n[1][sid_HW] * yc + n[2][sid_HW]
    n_dot_d = np.where(np.abs(n_dot_d) < 1e-6, np.float32(1e-6), n_dot_d)
    d_sq = xc * xc + yc * yc + 1.0
    largest = None
    for axis in range(2):
        e = K_inv[:, axis].astype(np.float32)
        q = (normal_cam_S3 @ e)[sid_HW] / n_dot_d
        e_dot_d = e[0] * xc + e[1] * yc
        length_sq = float(e @ e) - 2.0 * q * e_dot_d + q * q * d_sq
        largest = length_sq if largest is None else np.maximum(largest, length_sq)
    footprint_sq = np.maximum(largest, 1e-20) * depth_HW * depth_HW
    level = 0.5 * np.log2(footprint_sq) + np.float32(np.log2(scene.atlas.density))
    return np.clip(level, 0.0, LEVELS - 1.0)


def render_frame(
    scene: Scene, world_from_cam_44: np.ndarray, K_33: np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """Render one view: RGB (H, W, 3) uint8 and z-depth (H, W) float32 metres.

    ``world_from_cam_44`` uses OpenCV camera axes (x right, y down, z forward);
    pixel centres are at integer coordinates. Every pixel sees a surface (the
    room is closed), so the depth is positive everywhere.
    """
    K_33 = np.asarray(K_33, dtype=np.float64)
    if K_33.shape != (3, 3) or not np.array_equal(K_33[2], [0.0, 0.0, 1.0]):
        raise ValueError(f"K must be 3x3 with last row (0, 0, 1), got {K_33.tolist()}")
    if K_33[0, 0] <= 0 or K_33[1, 1] <= 0 or K_33[1, 0] != 0:
        raise ValueError(
            f"K must be upper triangular with positive focal lengths, got {K_33.tolist()}"
        )
    if width < 1 or height < 1:
        raise ValueError(f"image size must be positive, got {width} x {height}")
    d_cam = camera_rays(K_33, width, height)
    depth, sid, d_world = cast(scene.layout, world_from_cam_44, K_33, d_cam)
    surfaces = scene.layout.surfaces
    # Hit points relative to the camera centre: t * d (float32 is exact to microns here).
    rel = [depth * d_world[i] for i in range(3)]
    rel_origin_S3 = surfaces.origin_S3 - world_from_cam_44[:3, 3]
    tex = []
    for axes_S3 in (surfaces.axis_u_S3, surfaces.axis_v_S3):
        a = axes_S3.astype(np.float32)
        offset_S = np.einsum("si,si->s", rel_origin_S3, axes_S3).astype(np.float32)
        tex.append(a[sid, 0] * rel[0] + a[sid, 1] * rel[1] + a[sid, 2] * rel[2] - offset_S[sid])
    level = mip_level(scene, sid, depth, d_cam, world_from_cam_44, K_33)
    rgb = scene.atlas.sample(sid, tex[0], tex[1], level)
    rgb += 0.5
    return rgb.astype(np.uint8), depth

"""The dense warm start's targets (not in the paper): points of `prepare`'s plane-sweep
depth of the training frames, computed from their images and poses alone.

For each training frame with a depth map (``SceneData.dense``: camera z in metres at
``scale`` of the native size, NaN where the sweep kept none), every ``block``-th map
pixel with a depth is lifted to a world point with the map's K and the frame's pose,
and its pixel is carried to the training resolution W x H (pixel centres,
docs/conventions.md); ``block`` keeps about ``per_cell`` points a side of an output
cell. In a sample the points move with the shift and crop (or zoom and roll) like
the keypoints of Eq. 4, and those outside it are dropped.
"""

from __future__ import annotations

import numpy as np
import torch

from reloc_cli.grid import OUTPUT_STRIDE, pixels_inside
from reloc_cli.losses.batch import PointTargets
from reloc_cli.scene.data import SceneData

POINTS_PER_CELL = 2
"""Swept points kept a side of an output cell (so about 4 a cell)."""


def frame_points(
    scene: SceneData,
    train_index: np.ndarray,
    size: tuple[int, int],
    device: torch.device,
    per_cell: int = POINTS_PER_CELL,
) -> list[PointTargets | None]:
    """Per training frame (``train_index``, scene indices) its points at W x H = ``size``."""
    dense = scene.dense
    width, height = size
    out: list[PointTargets | None] = []
    for f in train_index:
        frame = scene.frames[int(f)]
        at = dense.position(int(f)) if dense is not None else None
        if dense is None or at is None:
            out.append(None)
            continue
        depth = dense.depth_FHW[at]
        sx, sy = width / frame.width, height / frame.height
        block = max(1, int(OUTPUT_STRIDE / (sx / dense.scale) / per_cell))
        sub = depth[::block, ::block]
        v, u = np.nonzero(np.isfinite(sub))
        if len(v) == 0:
            out.append(None)
            continue
        u_m, v_m, z = u * block, v * block, sub[v, u].astype(np.float64)
        rays_3N = np.linalg.inv(dense.K_F33[at]) @ np.stack([u_m, v_m, np.ones_like(z)])
        cam_N3 = (rays_3N * z).T
        world_N3 = cam_N3 @ frame.world_from_cam[:3, :3].T + frame.world_from_cam[:3, 3]
        native_N2 = (np.stack([u_m, v_m], 1) + 0.5) / dense.scale - 0.5
        xy_N2 = (native_N2 + 0.5) * np.array([[sx, sy]]) - 0.5
        out.append(
            PointTargets(
                xy_N2=torch.as_tensor(xy_N2, dtype=torch.float32, device=device),
                world_N3=torch.as_tensor(world_N3, dtype=torch.float32, device=device),
            )
        )
    return out


def points_in_sample(
    points: PointTargets | None, to_sample: tuple[int, int] | torch.Tensor, size: tuple[int, int]
) -> PointTargets | None:
    """A frame's points in a sample of ``size`` (w, h): ``to_sample`` maps the frame's
    pixels at W x H to the sample's, an offset (ox, oy) or a (3, 3) affine map."""
    if points is None:
        return None
    cw, ch = size
    if isinstance(to_sample, torch.Tensor):
        m = to_sample.to(device=points.xy_N2.device, dtype=torch.float32)
        xy = points.xy_N2 @ m[:2, :2].T + m[:2, 2]
    else:
        xy = points.xy_N2 + torch.tensor(to_sample, dtype=torch.float32, device=points.xy_N2.device)
    inside = pixels_inside(xy, ch // OUTPUT_STRIDE, cw // OUTPUT_STRIDE)
    return PointTargets(xy[inside], points.world_N3[inside])

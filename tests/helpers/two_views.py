"""Two float64 cameras looking at one grid of cells, and exact multi-view targets
between them: the geometry of the multi-view and warm-start loss tests."""

from __future__ import annotations

import torch

from reloc_cli.grid import cell_centres_pixels
from reloc_cli.losses.batch import MultiViewTargets
from reloc_cli.losses.reprojection import pixel_rays, project_pixels, transform_points

F64 = torch.float64
H_CELLS, W_CELLS = 6, 8
K1 = torch.tensor([[60.0, 0.0, 31.0], [0.0, 64.0, 24.5], [0.0, 0.0, 1.0]], dtype=F64)
K2 = torch.tensor([[500.0, 0.0, 330.0], [0.0, 480.0, 230.0], [0.0, 0.0, 1.0]], dtype=F64)


def rigid(omega: list[float], t: list[float]) -> torch.Tensor:
    w = torch.tensor(omega, dtype=F64)
    skew = torch.tensor([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]], dtype=F64)
    T = torch.eye(4, dtype=F64)
    T[:3, :3] = torch.linalg.matrix_exp(skew)
    T[:3, 3] = torch.tensor(t, dtype=F64)
    return T


WORLD_FROM_CAM1 = rigid([0.1, -0.2, 0.05], [0.5, 0.2, -1.0])
CAM1_FROM_WORLD = torch.linalg.inv(WORLD_FROM_CAM1)
# the second camera: 30 cm to the side, turned towards the scene
CAM2_FROM_WORLD = torch.linalg.inv(WORLD_FROM_CAM1 @ rigid([0.0, -0.12, 0.03], [0.3, 0.05, 0.0]))


def true_grid(depth_hw: torch.Tensor) -> torch.Tensor:
    """World points (3, h, w) seen by camera 1 at its cell centres at the given depths."""
    xy = cell_centres_pixels(H_CELLS, W_CELLS, dtype=F64)
    pts_cam = pixel_rays(xy, K1) * depth_hw.reshape(-1, 1)
    return transform_points(WORLD_FROM_CAM1, pts_cam).T.reshape(3, H_CELLS, W_CELLS)


def targets_for(kp_xy: torch.Tensor, kp_world: torch.Tensor) -> MultiViewTargets:
    """Exact observations of the keypoints' world points in camera 2."""
    pts_cam2 = transform_points(CAM2_FROM_WORLD, kp_world)
    assert (pts_cam2[:, 2] > 0.5).all()
    k = len(kp_xy)
    return MultiViewTargets(
        kp_xy_K2=kp_xy,
        other_cam_from_world_K44=CAM2_FROM_WORLD.expand(k, 4, 4),
        other_K_K33=K2.expand(k, 3, 3),
        other_xy_K2=project_pixels(pts_cam2, K2),
    )

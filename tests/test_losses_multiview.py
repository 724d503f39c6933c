"""Eq. 4 (efficient form): zero at the true geometry, P_i^- and keypoint sampling."""

from __future__ import annotations

import torch

from helpers.two_views import (
    CAM1_FROM_WORLD,
    F64,
    H_CELLS,
    K1,
    W_CELLS,
    WORLD_FROM_CAM1,
    targets_for,
    true_grid,
)
from reloc_cli.grid import cell_centres_pixels
from reloc_cli.grid import pixel_cells as keypoint_cells
from reloc_cli.losses.multiview import (
    multiview_loss,
    multiview_terms,
    sample_at_keypoints,
)
from reloc_cli.losses.reprojection import (
    angle_loss,
    pixel_rays,
    transform_points,
)


def random_depths(seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return 1.5 + 2.0 * torch.rand(H_CELLS, W_CELLS, generator=g, dtype=F64)


def cell_keypoints(indices: list[int], depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    xy = cell_centres_pixels(H_CELLS, W_CELLS, dtype=F64)[indices]
    world = true_grid(depth).reshape(3, -1).T[indices]
    return xy, world


def test_keypoint_cells_use_the_block_that_holds_the_pixel():
    kp = torch.tensor([[7.4, 0.0], [7.6, 0.0], [-0.5, -0.5], [63.4, 47.4], [12.0, 9.0]])
    assert keypoint_cells(kp, H_CELLS, W_CELLS).tolist() == [0, 1, 0, 47, 9]


def test_bilinear_sampling_is_exact_at_cell_centres_and_interpolates_between():
    grid = torch.randn(3, H_CELLS, W_CELLS, dtype=F64, generator=torch.Generator().manual_seed(0))
    xy = cell_centres_pixels(H_CELLS, W_CELLS, dtype=F64)
    torch.testing.assert_close(sample_at_keypoints(grid, xy), grid.reshape(3, -1).T)
    between = torch.tensor([[7.5, 3.5], [11.5, 7.5], [-0.5, -0.5]], dtype=F64)
    sampled = sample_at_keypoints(grid, between)
    torch.testing.assert_close(sampled[0], (grid[:, 0, 0] + grid[:, 0, 1]) / 2)
    torch.testing.assert_close(sampled[1], (grid[:, 0, 1] + grid[:, 1, 1]) / 2)
    torch.testing.assert_close(sampled[2], grid[:, 0, 0])  # border held outside the centres


def test_multi_is_zero_at_the_true_geometry():
    depth = random_depths(1)
    kp_xy, kp_world = cell_keypoints([0, 5, 13, 22, 40, 47], depth)
    single, multi = multiview_terms(
        true_grid(depth), K1, CAM1_FROM_WORLD, targets_for(kp_xy, kp_world)
    )
    assert single.abs() < 1e-9 and multi.abs() < 1e-9


def test_multi_is_zero_for_subpixel_keypoints_on_a_fronto_parallel_plane():
    """Bilinear sampling is exact there, so keypoints need not sit on cell centres."""
    depth = torch.full((H_CELLS, W_CELLS), 2.5, dtype=F64)
    g = torch.Generator().manual_seed(2)
    kp_xy = torch.tensor([3.5, 3.5], dtype=F64) + torch.rand(20, 2, generator=g, dtype=F64) * (
        torch.tensor([8.0 * (W_CELLS - 1), 8.0 * (H_CELLS - 1)], dtype=F64)
    )
    kp_world = transform_points(WORLD_FROM_CAM1, pixel_rays(kp_xy, K1) * 2.5)
    targets = targets_for(kp_xy, kp_world)
    loss = multiview_loss(true_grid(depth), K1, CAM1_FROM_WORLD, targets)
    assert loss.abs() < 1e-8


def test_wrong_geometry_is_penalised_in_the_other_view_and_weighted_by_lambda():
    depth = random_depths(3)
    kp_xy, kp_world = cell_keypoints([9, 10, 30], depth)
    targets = targets_for(kp_xy, kp_world)
    # slide every prediction along its own pixel ray: invisible to camera 1, not to camera 2
    wrong = true_grid(depth * 1.3)
    single, multi = multiview_terms(wrong, K1, CAM1_FROM_WORLD, targets)
    assert single.abs() < 1e-9
    assert multi > 0.5 / (H_CELLS * W_CELLS)
    total = multiview_loss(wrong, K1, CAM1_FROM_WORLD, targets, lambda_multi=60.0)
    torch.testing.assert_close(total, single + 60.0 * multi)


def test_cells_with_keypoints_leave_the_single_view_term():
    depth = random_depths(4)
    kp_xy, kp_world = cell_keypoints([12], depth)
    targets = targets_for(kp_xy, kp_world)
    pred = true_grid(depth)
    for cell, should_change in ((12, False), (13, True)):
        moved = pred.clone()
        moved.reshape(3, -1)[:, cell] += torch.tensor([0.3, -0.2, 0.1], dtype=F64)
        single, multi = multiview_terms(moved, K1, CAM1_FROM_WORLD, targets)
        assert (single > 1e-3) == should_change
        assert (multi > 1e-3) != should_change  # the keypoint at cell 12's centre sees only it


def test_no_targets_or_keypoints_outside_give_the_single_view_loss():
    depth = random_depths(5)
    pred = true_grid(depth) + 0.05
    xy = cell_centres_pixels(H_CELLS, W_CELLS, dtype=F64)
    pred_cam = transform_points(CAM1_FROM_WORLD, pred.reshape(3, -1).T)
    mean_ang = angle_loss(pred_cam, xy, K1).mean()
    single, multi = multiview_terms(pred, K1, CAM1_FROM_WORLD, None)
    torch.testing.assert_close(single, mean_ang)
    assert multi == 0
    outside = targets_for(torch.tensor([[-3.0, 10.0], [64.0, 20.0]], dtype=F64), pred[:, 0, :2].T)
    single, multi = multiview_terms(pred, K1, CAM1_FROM_WORLD, outside)
    torch.testing.assert_close(single, mean_ang)
    assert multi == 0


def test_multiview_gradcheck_float64():
    depth = random_depths(6)[:3, :4]
    g = torch.Generator().manual_seed(7)
    xy = cell_centres_pixels(3, 4, dtype=F64)
    pred = transform_points(WORLD_FROM_CAM1, pixel_rays(xy, K1) * depth.reshape(-1, 1))
    pred = pred.T.reshape(3, 3, 4) + 0.1 * torch.randn(3, 3, 4, generator=g, dtype=F64)
    kp_xy = torch.tensor([[5.1, 6.3], [17.7, 12.2], [26.0, 3.9]], dtype=F64)
    kp_world = transform_points(WORLD_FROM_CAM1, pixel_rays(kp_xy, K1) * 2.0)
    targets = targets_for(kp_xy, kp_world)
    pred.requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda p: multiview_loss(p, K1, CAM1_FROM_WORLD, targets, lambda_multi=3.0), (pred,)
    )

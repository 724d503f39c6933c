"""Eq. 4, the multi-view reprojection loss, in the paper's efficient form (Sec. 4.2).

The paper's points k are the network's output cells. For one training image I_i
with prediction grid (3, h, w):

  single = sum over cells without a co-visible point (P_i^-) of ang_i(cell) / (h w)
  multi  = sum over cells with one (P_i^*) of [ang_i(k) + ang_m(k)] / (h w)
  L_multi = single + lambda * multi

**One record per cell.** COLMAP gives keypoints, and a cell's 8x8 block may hold
several (about two on the demo scene's cells). Each occupied cell counts
once, through the keypoint nearest its centre (``grid.one_per_cell``, ties to the
lower index); the others in that cell are not used this step. The cell is chosen
after the random shift and crop, on the grid of the sample itself.

ang_i(k) is the angle loss of the prediction at the cell's keypoint in its own
view against the keypoint's pixel, ang_m(k) in the one other view I_m the sampler
drew for it (``MultiViewTargets``). **Every term is in the pixels of the training
input**: the sampler hands the other view's K and pixel scaled to the training
resolution, so lambda weighs like-for-like terms whatever the native image sizes.
Dividing both sums by the number of cells (not by the number of points in each
set) keeps lambda's meaning relative to the single-view term as the paper's plain
sums have it.

Keypoint -> prediction grid: the prediction at a keypoint is the grid
bilinearly sampled at the keypoint's position (``grid.grid_sample_coordinates``),
clamped at the border cells, so the target is the keypoint's sub-pixel position.
Keypoints outside the image (possible after the random shift) are ignored.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from reloc_cli.grid import (
    cell_centres_pixels,
    grid_sample_coordinates,
    one_per_cell,
    pixel_cells,
    pixels_inside,
)
from reloc_cli.losses.batch import MultiViewTargets, PointTargets
from reloc_cli.losses.reprojection import angle_loss, transform_points, with_proxy_depth


def sample_at_keypoints(pred_world_3hw: Tensor, kp_xy_K2: Tensor) -> Tensor:
    """Bilinear sample of the prediction grid at keypoint pixels: (K, 3).

    Exact at cell centres (``grid.cell_centres_pixels``); beyond the outer cell
    centres it holds the border value.
    """
    _, h, w = pred_world_3hw.shape
    grid = grid_sample_coordinates(kp_xy_K2.to(pred_world_3hw.dtype), h, w).view(1, 1, -1, 2)
    sampled = F.grid_sample(pred_world_3hw[None], grid, "bilinear", "border", False)
    return sampled[0, :, 0].transpose(0, 1)


def cell_records(kp_xy_K2: Tensor, h: int, w: int) -> Tensor:
    """Indices of the keypoints that stand for their cells: inside the image, one per
    occupied cell (the nearest to its centre). (P,) int64, sorted."""
    inside = torch.nonzero(pixels_inside(kp_xy_K2, h, w)).squeeze(1)
    return inside[one_per_cell(kp_xy_K2[inside], h, w)]


def multiview_terms(
    pred_world_3hw: Tensor,
    K_33: Tensor,
    cam_from_world_44: Tensor,
    targets: MultiViewTargets | None,
    eps: float = 1e-6,
    proxy_depth: float | None = None,
    proxy_bound: float = 50.0,
) -> tuple[Tensor, Tensor]:
    """(single, multi) of Eq. 4 for one image, both already divided by h*w.

    proxy_depth: if set, invalid predictions (camera z outside [proxy_depth /
    proxy_bound, proxy_bound * proxy_depth], or below 0.1 m) are pulled to that depth on
    their rays (``reprojection.with_proxy_depth``; not in the paper): in the single-view
    sum and in the own-view term of the cells with a keypoint.

    pred_world_3hw: world scene coordinates of the image; K_33 its intrinsics
    (of the network input); cam_from_world_44 its ground-truth pose; targets
    its keypoints, other views in training-input pixels (None or no keypoints:
    plain single-view angle loss, multi 0).
    """
    _, h, w = pred_world_3hw.shape
    xy_N2 = cell_centres_pixels(h, w, device=pred_world_3hw.device, dtype=pred_world_3hw.dtype)
    pred_cam_N3 = transform_points(cam_from_world_44, pred_world_3hw.reshape(3, -1).T)
    per_cell = angle_loss(pred_cam_N3, xy_N2, K_33, eps)
    if proxy_depth is not None:
        per_cell = with_proxy_depth(
            per_cell, pred_cam_N3, xy_N2, K_33, proxy_depth, bound=proxy_bound
        )
    zero = per_cell.new_zeros(())
    if targets is None or targets.kp_xy_K2.shape[0] == 0:
        return per_cell.sum() / (h * w), zero

    dtype = pred_world_3hw.dtype
    keep = cell_records(targets.kp_xy_K2.to(dtype), h, w)
    if keep.shape[0] == 0:
        return per_cell.sum() / (h * w), zero
    kp_xy = targets.kp_xy_K2[keep].to(dtype)
    free = torch.ones(h * w, dtype=torch.bool, device=per_cell.device)
    free[pixel_cells(kp_xy, h, w)] = False
    single = per_cell[free].sum() / (h * w)

    pred_kp_world_K3 = sample_at_keypoints(pred_world_3hw, kp_xy)
    pred_kp_cam_K3 = transform_points(cam_from_world_44, pred_kp_world_K3)
    own = angle_loss(pred_kp_cam_K3, kp_xy, K_33, eps)
    if proxy_depth is not None:
        own = with_proxy_depth(own, pred_kp_cam_K3, kp_xy, K_33, proxy_depth, bound=proxy_bound)
    other_from_world = targets.other_cam_from_world_K44[keep].to(dtype)
    pred_kp_other = transform_points(other_from_world, pred_kp_world_K3[:, None])[:, 0]
    other_xy, other_K = targets.other_xy_K2[keep].to(dtype), targets.other_K_K33[keep]
    other = angle_loss(pred_kp_other, other_xy, other_K.to(dtype), eps)
    return single, (own.sum() + other.sum()) / (h * w)


def triangulated_term(pred_world_3hw: Tensor, targets: MultiViewTargets | None) -> Tensor:
    """Warm start (not in the paper): sum of ||y_k - X_k|| over keypoints / (h*w), metres.

    Every keypoint inside the image counts (not one per cell as in Eq. 4): this is
    supervision by sparse SfM points, and each keypoint is a point of its own.

    X_k is the keypoint's point triangulated by `prepare` from the training images and
    their poses. Unlike the angle terms, its gradient does not fade when a prediction
    has run far along its ray, which is where single-view training sends depth first.
    """
    if targets is None or targets.point_world_K3 is None:
        return pred_world_3hw.new_zeros(())
    return point_term(pred_world_3hw, PointTargets(targets.kp_xy_K2, targets.point_world_K3))


def point_term(pred_world_3hw: Tensor, targets: PointTargets | None) -> Tensor:
    """Sum of ||y_k - X_k|| over the target points inside the image / (h*w), metres:
    y_k is the prediction sampled bilinearly at the point's pixel (``sample_at_keypoints``),
    X_k its world point (the warm starts' terms, not in the paper)."""
    _, h, w = pred_world_3hw.shape
    zero = pred_world_3hw.new_zeros(())
    if targets is None or targets.xy_N2.shape[0] == 0:
        return zero
    inside = pixels_inside(targets.xy_N2, h, w)
    if not bool(inside.any()):
        return zero
    xy = targets.xy_N2[inside].to(pred_world_3hw.dtype)
    pred_world_N3 = sample_at_keypoints(pred_world_3hw, xy)
    points = targets.world_N3[inside].to(pred_world_3hw.dtype)
    return (pred_world_N3 - points).norm(dim=1).sum() / (h * w)


def multiview_loss(
    pred_world_3hw: Tensor,
    K_33: Tensor,
    cam_from_world_44: Tensor,
    targets: MultiViewTargets | None,
    lambda_multi: float = 60.0,
    eps: float = 1e-6,
) -> Tensor:
    """Eq. 4 (efficient form) for one image: single + lambda_multi * multi, a scalar."""
    single, multi = multiview_terms(pred_world_3hw, K_33, cam_from_world_44, targets, eps)
    return single + lambda_multi * multi

"""Eq. 4, the multi-view reprojection loss, in the paper's efficient form (Sec. 4.2).

For one training image I_i with prediction grid (3, h, w):

  single = sum over cells without a keypoint (P_i^-) of ang(cell) / (h w)
  multi  = sum over keypoints k (P_i^*) of [ang_i(k) + ang_m(k)] / (h w)
  L_multi = single + lambda * multi

ang_i(k) is the angle loss of the keypoint's prediction in its own view against
the keypoint's pixel, ang_m(k) in the one other view I_m the sampler drew for it
(``MultiViewTargets``). Dividing both sums by the number of cells (not by the
number of points in each set) keeps lambda's meaning relative to the
single-view term as the paper's plain sums have it.

Keypoint -> prediction grid: the prediction at a keypoint is the grid
bilinearly sampled at the keypoint's position, grid coordinate
((u - 3.5) / 8, (v - 3.5) / 8), clamped at the border cells; a keypoint's cell
(the one removed from P_i^-) is the cell whose 8x8 block holds its pixel,
(floor((v + 0.5) / 8), floor((u + 0.5) / 8)). Keypoints outside the image
(possible after the random shift) have no cell and are ignored.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from reloc_cli.losses.batch import MultiViewTargets
from reloc_cli.losses.reprojection import (
    OUTPUT_STRIDE,
    angle_loss,
    cell_centres_pixels,
    transform_points,
)


def keypoints_in_image(kp_xy_K2: Tensor, h: int, w: int, stride: int = OUTPUT_STRIDE) -> Tensor:
    """(K,) bool: the keypoint lies inside the H x W = (h*stride) x (w*stride) image."""
    u, v = kp_xy_K2.unbind(-1)
    W, H = w * stride, h * stride
    return (u >= -0.5) & (u < W - 0.5) & (v >= -0.5) & (v < H - 0.5)


def keypoint_cells(kp_xy_K2: Tensor, h: int, w: int, stride: int = OUTPUT_STRIDE) -> Tensor:
    """(K,) row-major index of the cell whose stride x stride block holds each keypoint."""
    col = torch.floor((kp_xy_K2[:, 0] + 0.5) / stride).long().clamp(0, w - 1)
    row = torch.floor((kp_xy_K2[:, 1] + 0.5) / stride).long().clamp(0, h - 1)
    return row * w + col


def sample_at_keypoints(
    pred_world_3hw: Tensor, kp_xy_K2: Tensor, stride: int = OUTPUT_STRIDE
) -> Tensor:
    """Bilinear sample of the prediction grid at keypoint pixels: (K, 3).

    With align_corners=False, normalised x = 2 (u + 0.5) / (stride w) - 1 puts
    cell c's centre at pixel stride c + (stride - 1) / 2, matching
    ``cell_centres_pixels``; outside the outer cell centres it holds the border.
    """
    _, h, w = pred_world_3hw.shape
    kp_xy_K2 = kp_xy_K2.to(pred_world_3hw.dtype)
    scale = kp_xy_K2.new_tensor([2.0 / (stride * w), 2.0 / (stride * h)])
    grid = ((kp_xy_K2 + 0.5) * scale - 1.0).view(1, 1, -1, 2)
    sampled = F.grid_sample(pred_world_3hw[None], grid, "bilinear", "border", False)
    return sampled[0, :, 0].transpose(0, 1)


def multiview_terms(
    pred_world_3hw: Tensor,
    K_33: Tensor,
    cam_from_world_44: Tensor,
    targets: MultiViewTargets | None,
    eps: float = 1e-6,
) -> tuple[Tensor, Tensor]:
    """(single, multi) of Eq. 4 for one image, both already divided by h*w.

    pred_world_3hw: world scene coordinates of the image; K_33 its intrinsics
    (of the network input); cam_from_world_44 its ground-truth pose; targets
    its keypoints (None or no keypoints: plain single-view angle loss, multi 0).
    """
    _, h, w = pred_world_3hw.shape
    xy_N2 = cell_centres_pixels(h, w, device=pred_world_3hw.device, dtype=pred_world_3hw.dtype)
    pred_cam_N3 = transform_points(cam_from_world_44, pred_world_3hw.reshape(3, -1).T)
    per_cell = angle_loss(pred_cam_N3, xy_N2, K_33, eps)
    zero = per_cell.new_zeros(())
    if targets is None or targets.kp_xy_K2.shape[0] == 0:
        return per_cell.sum() / (h * w), zero

    dtype = pred_world_3hw.dtype
    inside = keypoints_in_image(targets.kp_xy_K2, h, w)
    kp_xy = targets.kp_xy_K2[inside].to(dtype)
    free = torch.ones(h * w, dtype=torch.bool, device=per_cell.device)
    free[keypoint_cells(kp_xy, h, w)] = False
    single = per_cell[free].sum() / (h * w)
    if kp_xy.shape[0] == 0:
        return single, zero

    pred_kp_world_K3 = sample_at_keypoints(pred_world_3hw, kp_xy)
    own = angle_loss(transform_points(cam_from_world_44, pred_kp_world_K3), kp_xy, K_33, eps)
    other_from_world = targets.other_cam_from_world_K44[inside].to(dtype)
    pred_kp_other = transform_points(other_from_world, pred_kp_world_K3[:, None])[:, 0]
    other_xy, other_K = targets.other_xy_K2[inside].to(dtype), targets.other_K_K33[inside]
    other = angle_loss(pred_kp_other, other_xy, other_K.to(dtype), eps)
    return single, (own.sum() + other.sum()) / (h * w)


def triangulated_term(pred_world_3hw: Tensor, targets: MultiViewTargets | None) -> Tensor:
    """Warm start (not in the paper): sum of ||y_k - X_k|| over keypoints / (h*w), metres.

    X_k is the keypoint's point triangulated by `prepare` from the training images and
    their poses. Unlike the angle terms, its gradient does not fade when a prediction
    has run far along its ray, which is where single-view training sends depth first.
    """
    _, h, w = pred_world_3hw.shape
    zero = pred_world_3hw.new_zeros(())
    if targets is None or targets.point_world_K3 is None or targets.kp_xy_K2.shape[0] == 0:
        return zero
    inside = keypoints_in_image(targets.kp_xy_K2, h, w)
    if not bool(inside.any()):
        return zero
    kp_xy = targets.kp_xy_K2[inside].to(pred_world_3hw.dtype)
    pred_kp_world_K3 = sample_at_keypoints(pred_world_3hw, kp_xy)
    points = targets.point_world_K3[inside].to(pred_world_3hw.dtype)
    return (pred_kp_world_K3 - points).norm(dim=1).sum() / (h * w)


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

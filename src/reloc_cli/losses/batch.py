"""What one training step hands to the losses: built by ``training`` (the sampler),
consumed by ``losses`` (``compute_loss``). All tensors are on the training device.

Shapes: B batch, H x W input image, h x w = H/8 x W/8 prediction grid, K_b the
number of multi-view keypoints of sample b (ragged, so kept per sample).
Pixel coordinates follow docs/conventions.md (integer pixel centres) and refer to
the input image as fed to the network, i.e. after resizing and the random shift;
K_B33 is adjusted to match.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class MultiViewTargets:
    """Multi-view constraints of one sample (Eq. 4, the paper's efficient form).

    For each keypoint k seen in this image and in at least one other training image,
    the sampler has already drawn one other view I_m at random.

    kp_xy_K2: (K, 2) keypoint pixels in this (resized, shifted) input image.
    other_cam_from_world_K44: (K, 4, 4) cam_from_world of the drawn view.
    other_K_K33: (K, 3, 3) intrinsics of the drawn view, scaled to the training input's
        resolution (the sampler's W x H), so that its angle term is in the same pixel
        units as the own view's.
    other_xy_K2: (K, 2) the point's pixel in the drawn view (same resolution as other_K).

    Several keypoints may fall in one output cell; the loss keeps one per cell
    (``reloc_cli.grid.one_per_cell``).
    """

    kp_xy_K2: torch.Tensor
    other_cam_from_world_K44: torch.Tensor
    other_K_K33: torch.Tensor
    other_xy_K2: torch.Tensor
    point_world_K3: torch.Tensor | None = None
    """(K, 3) the keypoint's triangulated world point (from `prepare`), used only by the
    optional triangulated warm start (not a term of the paper)."""


@dataclass
class PointTargets:
    """3D points with their pixels in one sample (the warm starts' targets).

    xy_N2: (N, 2) pixels in this (resized, shifted, cropped) input image.
    world_N3: (N, 3) world points, metres.
    """

    xy_N2: torch.Tensor
    world_N3: torch.Tensor


@dataclass
class PhotometricTargets:
    """A neighbouring frame for the photometric loss (Eq. 5-7), at output resolution.

    image_B3hw: this sample's input image resized to h x w, values in [0, 1].
    neighbour_image_B3hw: the neighbour frame resized to h x w, values in [0, 1].
    neighbour_K_B33: the neighbour's intrinsics at h x w.
    neighbour_cam_from_world_B44: the neighbour's cam_from_world.
    """

    image_B3hw: torch.Tensor
    neighbour_image_B3hw: torch.Tensor
    neighbour_K_B33: torch.Tensor
    neighbour_cam_from_world_B44: torch.Tensor


@dataclass
class TrainBatch:
    """One training step's input.

    image_B3HW: RGB in [0, 1], float32, H and W multiples of 8.
    K_B33: intrinsics of image_B3HW (after resize and shift).
    cam_from_world_B44: ground-truth cam_from_world of each image.
    multiview: per-sample MultiViewTargets (None when the loss has no multi term
        or the frame has no co-visibility).
    photometric: PhotometricTargets (None when the loss has no photo term).
    points: per-sample PointTargets of the dense warm start (None when off, or for a
        sample whose frame has no dense depth).
    """

    image_B3HW: torch.Tensor
    K_B33: torch.Tensor
    cam_from_world_B44: torch.Tensor
    multiview: list[MultiViewTargets | None] | None = None
    photometric: PhotometricTargets | None = None
    points: list[PointTargets | None] | None = None

"""Eq. 5-7, the photometric reconstruction loss, at the prediction resolution or finer.

Each cell's predicted world point is projected into a neighbouring frame (Eq. 5,
with the neighbour's K at h x w and its cam_from_world); the neighbour image is
sampled there bilinearly, giving a reconstruction of this image at h x w, which
is compared with this image resized to h x w (Eq. 6):

  (1 - alpha) |I^ - I| + alpha (1 - SSIM(I^, I)) / 2,   alpha = 0.85,

SSIM being Godard et al.'s simplified SSIM on 3x3 blocks (3x3 average pooling,
reflection padding, C1 = 0.01^2, C2 = 0.03^2, images in [0, 1]); both terms are
averaged over the colour channels. A cell counts only when its point is in
front of the neighbour (z > min_depth) and projects inside the neighbour image;
elsewhere the reconstruction takes this image's own value (so SSIM windows
see no garbage) and the cell adds 0. The loss is the sum over valid cells
divided by h*w (the paper's sum, normalised like the other terms), averaged
over the batch. lambda (Eq. 7, default 20) is applied in ``compute_loss``.

Finer images (``--photo-stride`` 4, 2 or 1 instead of the output grid's 8; not a
setting of the paper, which compares at its prediction resolution): the sampler
pools the images by that stride, and the prediction grid is upsampled bilinearly
to their size (``upsampled_to``) before Eq. 5, so h x w above are the images'; the
per-pixel mean keeps the term's scale.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from reloc_cli.losses.batch import PhotometricTargets

SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2


def ssim_3x3(x_BChw: Tensor, y_BChw: Tensor) -> Tensor:
    """Simplified SSIM per pixel on 3x3 blocks (Godard et al. 2017): (B, C, h, w)."""
    # one padded pooling pass over x, y, x^2, y^2 and xy stacked along the channels
    stacked = torch.cat((x_BChw, y_BChw, x_BChw**2, y_BChw**2, x_BChw * y_BChw), dim=1)
    pooled = F.avg_pool2d(F.pad(stacked, (1, 1, 1, 1), mode="reflect"), 3, 1)
    mu_x, mu_y, xx, yy, xy = pooled.chunk(5, dim=1)
    sigma_x = xx - mu_x**2
    sigma_y = yy - mu_y**2
    sigma_xy = xy - mu_x * mu_y
    numerator = (2 * mu_x * mu_y + SSIM_C1) * (2 * sigma_xy + SSIM_C2)
    denominator = (mu_x**2 + mu_y**2 + SSIM_C1) * (sigma_x + sigma_y + SSIM_C2)
    return numerator / denominator


def project_into_neighbour(
    pred_world_B3hw: Tensor, K_B33: Tensor, cam_from_world_B44: Tensor, min_depth: float
) -> tuple[Tensor, Tensor]:
    """Pixels (B, h, w, 2) of the predictions in the neighbour, and validity (B, h, w).

    Valid: z > min_depth and the pixel inside [-0.5, w - 0.5] x [-0.5, h - 0.5].
    Invalid pixels are set to (0, 0) through a safe divisor, so no inf or NaN
    reaches grid_sample or the backward pass.
    """
    B, _, h, w = pred_world_B3hw.shape
    pts = pred_world_B3hw.reshape(B, 3, -1)
    cam = cam_from_world_B44[:, :3, :3] @ pts + cam_from_world_B44[:, :3, 3:]
    x, y, z = cam.unbind(1)
    in_front = z > min_depth
    z_safe = torch.where(in_front, z, torch.ones_like(z))
    fx, fy, s = K_B33[:, 0, 0, None], K_B33[:, 1, 1, None], K_B33[:, 0, 1, None]
    cx, cy = K_B33[:, 0, 2, None], K_B33[:, 1, 2, None]
    u = (fx * x + s * y) / z_safe + cx
    v = fy * y / z_safe + cy
    inside = (u >= -0.5) & (u <= w - 0.5) & (v >= -0.5) & (v <= h - 0.5)
    valid = in_front & inside
    uv = torch.stack((u, v), dim=-1) * valid[..., None]
    return uv.reshape(B, h, w, 2), valid.reshape(B, h, w)


def upsampled_to(pred_world_B3hw: Tensor, size_hw: tuple[int, int] | torch.Size) -> Tensor:
    """The prediction grid (B, 3, h, w) bilinearly upsampled to (B, 3, k h, k w), k an
    integer (k = 1: unchanged). With ``align_corners=False`` fine pixel i samples the
    grid at (i + 0.5) / k - 0.5; a cell's centre, input pixel 8c + 3.5, lies at fine
    position k c + (k - 1) / 2 of images pooled by 8 / k, which samples the grid at
    exactly c. Between centres the surface is taken as linear."""
    _, _, h, w = pred_world_B3hw.shape
    H, W = int(size_hw[0]), int(size_hw[1])
    if (h, w) == (H, W):
        return pred_world_B3hw
    k = H // h
    if k < 1 or (k * h, k * w) != (H, W):
        raise ValueError(
            f"photometric images of {H}x{W} are not a whole multiple of the prediction grid {h}x{w}"
        )
    return F.interpolate(pred_world_B3hw, scale_factor=k, mode="bilinear", align_corners=False)


def photometric_maps(
    pred_world_B3hw: Tensor,
    targets: PhotometricTargets,
    alpha: float = 0.85,
    min_depth: float = 0.1,
) -> tuple[Tensor, Tensor]:
    """Per-cell Eq. 6 values (B, h, w) and validity (B, h, w); invalid cells are 0."""
    pred_world_B3hw = upsampled_to(pred_world_B3hw, targets.image_B3hw.shape[-2:])
    B, _, h, w = pred_world_B3hw.shape
    image = targets.image_B3hw.to(pred_world_B3hw.dtype)
    neighbour = targets.neighbour_image_B3hw.to(pred_world_B3hw.dtype)
    if image.shape != (B, 3, h, w) or neighbour.shape != (B, 3, h, w):
        raise ValueError(
            f"photometric images {tuple(image.shape)}, {tuple(neighbour.shape)} do not match "
            f"the prediction grid {(B, 3, h, w)}"
        )
    uv, valid = project_into_neighbour(
        pred_world_B3hw,
        targets.neighbour_K_B33.to(pred_world_B3hw.dtype),
        targets.neighbour_cam_from_world_B44.to(pred_world_B3hw.dtype),
        min_depth,
    )
    # align_corners=False: normalised -1 and 1 are the outer pixel edges -0.5 and w - 0.5
    scale = uv.new_tensor([2.0 / w, 2.0 / h])
    sampled = F.grid_sample(neighbour, (uv + 0.5) * scale - 1.0, "bilinear", "border", False)
    mask = valid[:, None]
    recon = torch.where(mask, sampled, image)
    l1 = (recon - image).abs().mean(dim=1)
    dssim = ((1.0 - ssim_3x3(recon, image)) / 2.0).clamp(0.0, 1.0).mean(dim=1)
    per_cell = ((1.0 - alpha) * l1 + alpha * dssim) * valid
    return per_cell, valid


def photometric_loss(
    pred_world_B3hw: Tensor,
    targets: PhotometricTargets,
    alpha: float = 0.85,
    min_depth: float = 0.1,
) -> Tensor:
    """Eq. 6, a scalar: sum over valid cells / (h*w), averaged over the batch."""
    per_cell, _ = photometric_maps(pred_world_B3hw, targets, alpha, min_depth)
    return per_cell.mean()  # invalid cells are 0: the per-image sum / (h*w), batch-averaged

"""Zoom and roll augmentation (``--augment-scale``, ``--augment-rotation``; not in the paper).

A training window is replaced by the view of its camera zoomed by s and rotated by
theta about its optical axis, both about the window's centre pixel, as DSAC* and ACE
augment. The rotated camera sees X' = R_z X, so its pixel of the shifted frame's
pixel p is q = K' R_z K_shift^-1 p: an affine map, since R_z keeps z. K' is the
window's K with its focal lengths (and skew) times s and the principal point that
keeps the window's centre pixel on the frame pixel it had; the sample's
cam_from_world is R_z times the frame's. ``docs/training.md``, step 3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F


@dataclass(frozen=True)
class ZoomedView:
    """One augmented sample.

    image_3hw: (3, h, w) uint8, resampled bilinearly, black outside the frame.
    K_33: its intrinsics (dtype and device of the window's K).
    cam_from_cam_44: (4, 4) float32 R_z; the sample's cam_from_world is this times the frame's.
    frame_to_sample_33: (3, 3) float64 affine map from the frame's unshifted pixels at the
        training resolution (where its keypoints are) to the sample's pixels.
    """

    image_3hw: torch.Tensor
    K_33: torch.Tensor
    cam_from_cam_44: torch.Tensor
    frame_to_sample_33: torch.Tensor


def zoom_and_roll(
    shifted_3HW: torch.Tensor,
    K_crop_33: torch.Tensor,
    shift: tuple[int, int],
    origin: tuple[int, int],
    size: tuple[int, int],
    scale: float,
    theta: float,
) -> ZoomedView:
    """The window of ``size`` (w, h) at ``origin`` (x0, y0) of ``shifted_3HW`` (a frame
    at the training resolution shifted by ``shift`` (dx, dy)), whose camera is
    ``K_crop_33``, zoomed by ``scale`` and rolled by ``theta`` radians."""
    cw, ch = size
    H, W = shifted_3HW.shape[-2:]
    c, sn = float(np.cos(theta)), float(np.sin(theta))
    f64 = torch.float64
    Rz = torch.tensor([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]], dtype=f64)
    K_crop = K_crop_33.detach().to("cpu", f64)
    K_shift = K_crop.clone()
    K_shift[:2, 2] += torch.tensor(origin, dtype=f64)
    centre = torch.tensor([(cw - 1) / 2.0, (ch - 1) / 2.0, 1.0], dtype=f64)
    ray = Rz @ torch.linalg.solve(K_crop, centre)  # the centre's ray, rotated (z = 1)
    K_new = K_crop.clone()
    K_new[:2, :2] *= scale
    K_new[:2, 2] = centre[:2] - K_new[:2, :2] @ ray[:2]
    sample_from_shift = K_new @ Rz @ torch.linalg.inv(K_shift)
    # grid_sample: every sample pixel's position in the shifted frame, normalised
    # with align_corners=False (-1 and 1 are the outer pixel edges)
    qy, qx = torch.meshgrid(torch.arange(ch, dtype=f64), torch.arange(cw, dtype=f64), indexing="ij")
    q = torch.stack((qx, qy, torch.ones_like(qx)), dim=-1)  # (ch, cw, 3)
    p = q @ torch.linalg.inv(sample_from_shift).T
    grid = ((p[..., :2] + 0.5) / torch.tensor([W, H], dtype=f64) * 2.0 - 1.0).to(torch.float32)
    source = shifted_3HW.float()[None]
    image = F.grid_sample(source, grid[None].to(source.device), "bilinear", "zeros", False)[0]
    unshift = torch.eye(3, dtype=f64)
    unshift[:2, 2] = torch.tensor(shift, dtype=f64)
    cam_from_cam = torch.eye(4, dtype=torch.float32)
    cam_from_cam[:3, :3] = Rz.to(torch.float32)
    return ZoomedView(
        image_3hw=image.round_().clamp_(0, 255).to(torch.uint8),  # as the other samples
        K_33=K_new.to(device=K_crop_33.device, dtype=K_crop_33.dtype),
        cam_from_cam_44=cam_from_cam,
        frame_to_sample_33=sample_from_shift @ unshift,
    )

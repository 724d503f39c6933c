"""Eq. 5-7 on an analytic image pair: a textured plane seen from two cameras."""

from __future__ import annotations

import math

import pytest
import torch

from helpers.two_views import rigid
from reloc_cli.losses.batch import PhotometricTargets
from reloc_cli.losses.photometric import (
    photometric_loss,
    photometric_maps,
    project_into_neighbour,
    ssim_3x3,
    upsampled_to,
)

F64 = torch.float64
H, W = 24, 32  # the prediction grid, and the size both images are given at
K_HW = torch.tensor([[27.0, 0.0, 15.2], [0.0, 29.0, 11.7], [0.0, 0.0, 1.0]], dtype=F64)
PLANE_Z = 2.5  # the world plane z = 2.5 m, textured


WORLD_FROM_CAM1 = rigid([0.02, -0.03, 0.01], [0.0, 0.0, 0.0])
WORLD_FROM_CAM2 = rigid([-0.03, 0.06, 0.02], [0.2, -0.08, 0.15])


def texture(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Smooth RGB in [0.1, 0.9] (periods about 1 m, i.e. 10 pixels at this scale)."""
    tau = 2 * math.pi
    r = 0.5 + 0.2 * torch.sin(tau * x / 1.1) + 0.15 * torch.cos(tau * y / 0.9)
    g = 0.5 + 0.25 * torch.sin(tau * (x + y) / 1.3 + 1.0)
    b = 0.5 + 0.2 * torch.cos(tau * x / 0.8 - 0.5) * torch.sin(tau * y / 1.2)
    return torch.stack((r, g, b))


def render(world_from_cam: torch.Tensor, factor: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """Image (3, H, W) and the world points seen at each pixel (3, H, W); ``factor``
    renders at (factor H, factor W) with K for those pixels (pixel-centre convention)."""
    h, w, K = H * factor, W * factor, K_HW.clone()
    K[:2] *= factor
    K[:2, 2] += (factor - 1) / 2
    v, u = torch.meshgrid(torch.arange(h, dtype=F64), torch.arange(w, dtype=F64), indexing="ij")
    rays = torch.stack((u, v, torch.ones_like(u)), -1) @ torch.linalg.inv(K).T
    dirs = rays @ world_from_cam[:3, :3].T
    centre = world_from_cam[:3, 3]
    t = (PLANE_Z - centre[2]) / dirs[..., 2]
    pts = centre + t[..., None] * dirs
    return texture(pts[..., 0], pts[..., 1]), pts.permute(2, 0, 1)


IMAGE1, POINTS1 = render(WORLD_FROM_CAM1)
IMAGE2, _ = render(WORLD_FROM_CAM2)


def targets(image=IMAGE1, neighbour=IMAGE2, world_from_neighbour=WORLD_FROM_CAM2):
    return PhotometricTargets(
        image_B3hw=image[None],
        neighbour_image_B3hw=neighbour[None],
        neighbour_K_B33=K_HW[None],
        neighbour_cam_from_world_B44=torch.linalg.inv(world_from_neighbour)[None],
    )


def noisy(sigma: float, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return POINTS1 + sigma * torch.randn(POINTS1.shape, generator=g, dtype=F64)


def test_ssim_is_one_for_identical_images_and_less_otherwise():
    torch.testing.assert_close(
        ssim_3x3(IMAGE1[None], IMAGE1[None]), torch.ones(1, 3, H, W, dtype=F64)
    )
    assert ssim_3x3(IMAGE1[None], IMAGE2[None]).mean() < 0.9


def test_the_pair_overlaps_mostly():
    _, valid = project_into_neighbour(
        POINTS1[None], K_HW[None], torch.linalg.inv(WORLD_FROM_CAM2)[None], 0.1
    )
    assert 0.6 < valid.double().mean() < 0.98  # some cells leave the neighbour: the mask matters


def test_photo_is_near_zero_with_true_coordinates_and_grows_with_perturbed_ones():
    at_truth = photometric_loss(POINTS1[None], targets())
    losses = [photometric_loss(noisy(sigma)[None], targets()) for sigma in (0.05, 0.1, 0.2)]
    assert at_truth < 0.01
    assert losses[0] > 3 * at_truth
    assert losses[0] < losses[1] < losses[2]


def test_upsampling_keeps_cell_centres_and_a_linear_field():
    """An affine field of the grid's (row, col) is reproduced at every interior fine pixel
    i, which samples the grid at (i + 0.5) / k - 0.5."""
    k = 4
    r, c = torch.meshgrid(torch.arange(H, dtype=F64), torch.arange(W, dtype=F64), indexing="ij")
    field = torch.stack((0.3 * r - 0.1 * c + 2.0, 0.05 * c, r + c))[None]
    fine = upsampled_to(field, (k * H, k * W))
    assert fine.shape == (1, 3, k * H, k * W)
    fr, fc = (torch.arange(k * n, dtype=F64) for n in (H, W))
    at_r, at_c = torch.meshgrid((fr + 0.5) / k - 0.5, (fc + 0.5) / k - 0.5, indexing="ij")
    expected = torch.stack((0.3 * at_r - 0.1 * at_c + 2.0, 0.05 * at_c, at_r + at_c))[None]
    inner = (slice(None), slice(None), slice(k, -k), slice(k, -k))
    torch.testing.assert_close(fine[inner], expected[inner])
    assert upsampled_to(field, (H, W)) is field
    with pytest.raises(ValueError, match="whole multiple"):
        upsampled_to(field, (2 * H, 3 * W))


def test_finer_images_are_near_zero_at_the_truth_and_grow_with_perturbed_coordinates():
    """Images at twice the grid's resolution against the true grid points upsampled: the
    same ordering as at the grid's own size."""
    image, _ = render(WORLD_FROM_CAM1, 2)
    neighbour, _ = render(WORLD_FROM_CAM2, 2)
    K = K_HW.clone()
    K[:2] *= 2
    K[:2, 2] += 0.5
    fine = PhotometricTargets(
        image[None], neighbour[None], K[None], torch.linalg.inv(WORLD_FROM_CAM2)[None]
    )
    at_truth = photometric_loss(POINTS1[None], fine)
    losses = [photometric_loss(noisy(sigma)[None], fine) for sigma in (0.05, 0.1, 0.2)]
    assert at_truth < 0.01
    assert losses[0] > 3 * at_truth
    assert losses[0] < losses[1] < losses[2]
    _, valid = photometric_maps(POINTS1[None], fine)
    assert valid.shape == (1, 2 * H, 2 * W)


def test_photo_is_exactly_zero_against_itself():
    """Neighbour = the frame itself: projections land on pixel centres, sampling is exact."""
    loss = photometric_loss(POINTS1[None], targets(IMAGE1, IMAGE1, WORLD_FROM_CAM1))
    assert loss.abs() < 1e-12


def test_cells_behind_or_outside_the_neighbour_are_masked_with_finite_gradients():
    pred = POINTS1.clone()
    pred[:, 0, :4] = torch.tensor([0.0, 0.0, -3.0], dtype=F64)[:, None]  # behind both cameras
    pred[:, 1, :4] = WORLD_FROM_CAM2[:3, 3, None]  # at the neighbour's centre: z = 0
    pred[:, 2, :4] = torch.tensor([40.0, 0.0, 2.5], dtype=F64)[:, None]  # far outside its view
    pred.requires_grad_(True)
    per_cell, valid = photometric_maps(pred[None], targets())
    assert not valid[0, :3, :4].any()
    assert (per_cell[0, :3, :4] == 0).all()
    per_cell.sum().backward()
    assert torch.isfinite(pred.grad).all()
    assert (pred.grad[:, :3, :4] == 0).all()


def test_photometric_gradcheck_float64():
    h, w = 6, 8
    pts = POINTS1[:, 8 : 8 + h, 10 : 10 + w] + 0.01
    image = IMAGE1[:, 8 : 8 + h, 10 : 10 + w]
    neighbour = IMAGE2[:, 8 : 8 + h, 10 : 10 + w]
    # the crops' own K: shift the principal point
    K = K_HW.clone()
    K[0, 2] -= 10
    K[1, 2] -= 8
    t = PhotometricTargets(
        image[None], neighbour[None], K[None], torch.linalg.inv(WORLD_FROM_CAM2)[None]
    )
    pts = pts[None].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p: photometric_loss(p, t), (pts,), atol=1e-5)


def test_photo_on_the_synthetic_room_is_low_at_the_truth_and_grows_with_noise():
    """Two rendered 80x60 views of ``reloc_cli.synth``'s room, 10 cm and 3 degrees apart."""
    import numpy as np

    from reloc_cli import geometry as g
    from reloc_cli.synth.config import SynthConfig, intrinsics
    from reloc_cli.synth.render import build_scene, render_frame

    config = SynthConfig(width=80, height=60, objects=4, focal_aspect=1.03)
    scene = build_scene(config)
    K = intrinsics(config)
    # OpenCV camera axes in the room's z-up frame: looking along +x
    looking_x = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    yaw = 0.05
    turn = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    world_from_cam1 = g.rigid(looking_x, [1.2, 1.75, 1.3])
    world_from_cam2 = g.rigid(turn @ looking_x, [1.2, 1.85, 1.3])
    rgb1, depth1 = render_frame(scene, world_from_cam1, K, 80, 60)
    rgb2, _ = render_frame(scene, world_from_cam2, K, 80, 60)
    v, u = np.mgrid[0:60, 0:80]
    pts_cam = g.unproject(K, np.stack((u.ravel(), v.ravel()), 1), depth1.ravel())
    truth = torch.tensor(g.transform_points(world_from_cam1, pts_cam).T.reshape(1, 3, 60, 80))
    t = PhotometricTargets(
        torch.tensor(rgb1 / 255.0).permute(2, 0, 1)[None],
        torch.tensor(rgb2 / 255.0).permute(2, 0, 1)[None],
        torch.tensor(K)[None],
        torch.tensor(g.invert_rigid(world_from_cam2))[None],
    )
    gen = torch.Generator().manual_seed(0)
    at_truth = photometric_loss(truth, t)
    noisy_losses = [
        photometric_loss(truth + s * torch.randn(truth.shape, generator=gen, dtype=F64), t)
        for s in (0.02, 0.05, 0.1)
    ]
    assert at_truth < 0.04
    assert noisy_losses[0] > 3 * at_truth
    assert noisy_losses[0] < noisy_losses[1] < noisy_losses[2]

"""The triangulated warm start (not a term of the paper): zero at the truth, and its
gradient does not fade for a prediction that ran far along its ray."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from helpers.two_views import F64, H_CELLS, W_CELLS, targets_for, true_grid
from reloc_cli.losses.multiview import sample_at_keypoints, triangulated_term


def _setup():
    depth = torch.linspace(1.0, 3.0, H_CELLS * W_CELLS, dtype=F64).reshape(H_CELLS, W_CELLS)
    grid = true_grid(depth)
    kp_xy = torch.tensor([[10.3, 9.7], [30.0, 20.5], [50.2, 40.1]], dtype=F64)
    kp_world = sample_at_keypoints(grid, kp_xy)
    targets = dataclasses.replace(targets_for(kp_xy, kp_world), point_world_K3=kp_world)
    return grid, targets


def test_triangulated_term_is_zero_at_the_truth_and_grows_with_error():
    grid, targets = _setup()
    assert float(triangulated_term(grid, targets)) == pytest.approx(0.0, abs=1e-12)
    moved = grid + 0.1  # every coordinate off by 10 cm
    expected = 3 * (0.1 * 3**0.5) / (H_CELLS * W_CELLS)
    assert float(triangulated_term(moved, targets)) == pytest.approx(expected, rel=1e-9)


def test_triangulated_term_gradient_does_not_fade_far_along_the_ray():
    grid, targets = _setup()
    far = grid.clone()
    far = far + 100.0 * (far - grid.mean(dim=(1, 2), keepdim=True))  # far away
    far.requires_grad_(True)
    triangulated_term(far, targets).backward()
    assert torch.isfinite(far.grad).all()
    assert float(far.grad.abs().sum()) > 1e-3


def test_triangulated_term_without_points_is_zero():
    grid, targets = _setup()
    plain = dataclasses.replace(targets, point_world_K3=None)
    assert float(triangulated_term(grid + 1.0, plain)) == 0.0
    assert float(triangulated_term(grid, None)) == 0.0

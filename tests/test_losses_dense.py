"""The dense warm start (not a term of the paper): its points come from the plane-sweep
depth at the right pixels and world positions, its term is the mean 3D distance, and
it is on only for an ang loss with a weight."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from helpers.box_scene import build_box_scene, with_true_depth
from reloc_cli.losses.batch import PointTargets
from reloc_cli.losses.multiview import point_term, sample_at_keypoints
from reloc_cli.losses.options import LossOptions
from reloc_cli.losses.terms import LossPlan, parse_loss_spec
from reloc_cli.training.dense_targets import frame_points, points_in_sample


def test_point_term_is_the_summed_distance_over_the_cells() -> None:
    grid = torch.zeros(3, 4, 5, dtype=torch.float64)
    xy = torch.tensor([[3.5, 3.5], [11.5, 19.5], [100.0, 3.5]], dtype=torch.float64)
    world = sample_at_keypoints(grid, xy[:2]) + torch.tensor([0.0, 0.0, 0.3], dtype=torch.float64)
    targets = PointTargets(xy, torch.cat([world, torch.zeros(1, 3, dtype=torch.float64)]))
    # the third point lies outside the 40x32 image and does not count
    assert float(point_term(grid, targets)) == pytest.approx(2 * 0.3 / 20, rel=1e-12)
    assert float(point_term(grid, None)) == 0.0


def test_the_swept_points_land_on_the_true_surface(tmp_path: Path) -> None:
    box = build_box_scene(tmp_path, train_per_sequence=2, train_sequences=1, test_frames=1)
    scene = with_true_depth(box).scene
    train = scene.split_indices("train")
    first = scene.frames[int(train[0])]
    size = (first.width, first.height)
    points = frame_points(scene, train, size, torch.device("cpu"))
    p = points[0]
    assert p is not None and len(p.xy_N2) > 10
    # each point's pixel, at the training resolution, sees its world point
    cam = p.world_N3.double().numpy() @ first.cam_from_world[:3, :3].T + first.cam_from_world[:3, 3]
    proj = cam[:, :2] / cam[:, 2:] * np.diag(first.K)[:2] + first.K[:2, 2]
    assert np.allclose(proj, p.xy_N2.double().numpy(), atol=1e-3)
    # a shift moves the points with the image; those leaving the sample are dropped
    moved = points_in_sample(p, (-8, 0), (size[0] - 8, size[1]))
    assert moved is not None and len(moved.xy_N2) < len(p.xy_N2)
    assert float(moved.xy_N2[:, 0].min()) >= -0.5


def test_the_dense_term_is_on_only_with_a_weight() -> None:
    ang = parse_loss_spec("ang")
    off = LossPlan.build(ang, LossOptions(warm_iterations=10), 100)
    on = LossPlan.build(ang, LossOptions(warm_iterations=10, lambda_depth=50.0), 100)
    assert [t.name for t in off.terms] == ["single"]
    assert [(t.name, t.weight, t.first, t.last) for t in on.terms][1] == ("depth", 50.0, 0, 10)
    assert not ang.reads("points", LossOptions(lambda_depth=0.0))
    assert ang.reads("points", LossOptions(lambda_depth=1.0))
    assert not parse_loss_spec("rep").reads("points", LossOptions(lambda_depth=1.0))

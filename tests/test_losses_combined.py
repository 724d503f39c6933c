"""Loss-spec parser and compute_loss on a TrainBatch built from exact synthetic geometry."""

from __future__ import annotations

import pytest
import torch

from reloc_cli.errors import ConfigError
from reloc_cli.grid import cell_centres_pixels
from reloc_cli.losses.batch import MultiViewTargets, PhotometricTargets, TrainBatch
from reloc_cli.losses.combined import compute_loss
from reloc_cli.losses.options import LossOptions
from reloc_cli.losses.reprojection import (
    constant_depth_targets,
    pixel_rays,
    project_pixels,
    transform_points,
)
from reloc_cli.losses.terms import LOSS_SPECS, LossSpec, parse_loss_spec
from reloc_cli.model.networks import build_network

h, w = 4, 6
K = torch.tensor([[40.0, 0.0, 23.0], [0.0, 42.0, 16.5], [0.0, 0.0, 1.0]])


def rigid(omega: list[float], t: list[float]) -> torch.Tensor:
    x, y, z = omega
    skew = torch.tensor([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    T = torch.eye(4)
    T[:3, :3] = torch.linalg.matrix_exp(skew)
    T[:3, 3] = torch.tensor(t)
    return T


WORLD_FROM_CAM = torch.stack(
    (rigid([0.1, 0.2, 0.0], [1.0, 0.0, 0.5]), rigid([0.0, -0.3, 0.1], [0.0, 1.0, 0.0]))
)
CAM_FROM_WORLD = torch.linalg.inv(WORLD_FROM_CAM)
OTHER_FROM_WORLD = torch.linalg.inv(WORLD_FROM_CAM @ rigid([0.0, 0.05, 0.0], [0.2, 0.0, 0.0]))
DEPTH = 2.0 + torch.rand(2, h * w, generator=torch.Generator().manual_seed(0))


def true_pred() -> torch.Tensor:
    """World points (2, 3, h, w) on each cell's ray at DEPTH."""
    xy = cell_centres_pixels(h, w)
    pts_cam = pixel_rays(xy, K) * DEPTH[..., None]
    return transform_points(WORLD_FROM_CAM, pts_cam).transpose(1, 2).reshape(2, 3, h, w)


def batch(with_multi: bool = True, with_photo: bool = True) -> TrainBatch:
    world = true_pred().flatten(2).transpose(1, 2)
    multiview = []
    for b, cells in enumerate(([1, 8, 20], [])):
        k = len(cells)
        pts_other = transform_points(OTHER_FROM_WORLD[b], world[b, cells])
        multiview.append(
            MultiViewTargets(
                kp_xy_K2=cell_centres_pixels(h, w)[cells],
                other_cam_from_world_K44=OTHER_FROM_WORLD[b].expand(k, 4, 4),
                other_K_K33=K.expand(k, 3, 3),
                other_xy_K2=project_pixels(pts_other, K),
            )
        )
    multiview[1] = None  # a frame without co-visibility
    K_hw = K.clone()
    K_hw[:2] /= 8.0
    K_hw[:2, 2] = (K[:2, 2] + 0.5) / 8.0 - 0.5
    images = torch.rand(2, 3, h, w, generator=torch.Generator().manual_seed(1))
    photometric = PhotometricTargets(images, images, K_hw.expand(2, 3, 3), CAM_FROM_WORLD)
    return TrainBatch(
        image_B3HW=torch.rand(2, 3, 8 * h, 8 * w),
        K_B33=K.expand(2, 3, 3),
        cam_from_world_B44=CAM_FROM_WORLD,
        multiview=multiview if with_multi else None,
        photometric=photometric if with_photo else None,
    )


@pytest.mark.parametrize("text", LOSS_SPECS)
def test_every_valid_spec_parses_and_round_trips(text):
    spec = parse_loss_spec(text)
    assert str(spec) == text
    assert parse_loss_spec(f" {text.upper()} ") == spec


def test_spec_terms_may_come_in_any_order():
    assert parse_loss_spec("photo+ang+multi") == LossSpec(frozenset({"ang", "multi", "photo"}))
    assert parse_loss_spec("init+rep") == LossSpec(frozenset({"rep", "init"}))


@pytest.mark.parametrize(
    "text", ["", "rap", "ang+init", "rep+multi", "ang+ang", "ang+multi+multi", "rep+ang", "ang+"]
)
def test_unknown_specs_list_the_valid_ones(text):
    with pytest.raises(ConfigError) as info:
        parse_loss_spec(text)
    message = str(info.value)
    assert all(spec in message for spec in LOSS_SPECS)


@pytest.mark.parametrize("text", LOSS_SPECS)
def test_every_spec_is_zero_and_fully_valid_at_the_true_geometry(text):
    loss, metrics = compute_loss(parse_loss_spec(text), true_pred(), batch())
    assert loss.ndim == 0
    assert loss.abs() < 1e-3
    assert metrics["valid_share"] == 1.0
    assert metrics["median_reprojection_px"] < 1e-3
    expected = {"loss", "single", "valid_share", "median_reprojection_px"}
    expected |= {"multi"} if "multi" in text else set()
    expected |= {"photo"} if "photo" in text else set()
    assert set(metrics) == expected


def test_terms_are_weighted_by_the_lambdas():
    pred = true_pred() + 0.05 * torch.randn(2, 3, h, w, generator=torch.Generator().manual_seed(2))
    options = LossOptions(lambda_multi=7.0, lambda_photo=3.0)
    loss, m = compute_loss(parse_loss_spec("ang+multi+photo"), pred, batch(), options)
    assert m["multi"] > 0 and m["photo"] > 0
    torch.testing.assert_close(loss.item(), m["single"] + 7.0 * m["multi"] + 3.0 * m["photo"])
    _, m_ang = compute_loss(parse_loss_spec("ang"), pred, batch())
    assert m["single"] < m_ang["single"]  # keypoint cells left the single-view term


def test_init_stage_trains_towards_constant_depth_targets():
    spec = parse_loss_spec("rep+init")
    xy = cell_centres_pixels(h, w)
    targets = constant_depth_targets(xy, K, WORLD_FROM_CAM, 3.0)
    at_targets = targets.transpose(1, 2).reshape(2, 3, h, w)
    loss, m = compute_loss(spec, at_targets, batch(), stage="init")
    assert loss < 1e-5 and set(m) == {"loss", "init", "valid_share", "median_reprojection_px"}
    loss_true, _ = compute_loss(spec, true_pred(), batch(), stage="init")
    torch.testing.assert_close(
        loss_true, (DEPTH - 3.0).abs().mul(pixel_rays(xy, K).norm(dim=-1)).mean()
    )
    loss_other, _ = compute_loss(
        spec, at_targets, batch(), LossOptions(init_depth=2.0), stage="init"
    )
    assert loss_other > 0.5
    with pytest.raises(ValueError, match="no init stage"):
        compute_loss(parse_loss_spec("ang"), at_targets, batch(), stage="init")


def test_predictions_behind_the_camera_fool_rep_but_not_dsacstar_handling_or_ang():
    mirrored_cam = -pixel_rays(cell_centres_pixels(h, w), K) * DEPTH[..., None]
    mirrored = transform_points(WORLD_FROM_CAM, mirrored_cam).transpose(1, 2).reshape(2, 3, h, w)
    rep, m = compute_loss(parse_loss_spec("rep"), mirrored, batch())
    assert rep < 1e-3
    assert m["valid_share"] == 0.0 and m["median_reprojection_px"] > 100
    # DSAC++'s own second stage has no test for points behind the camera: it is fooled
    # too, which is why it needs its constant-depth stage first (the paper's Fig. 2)
    rep_init_dsacpp, _ = compute_loss(parse_loss_spec("rep+init"), mirrored, batch())
    assert rep_init_dsacpp < 1e-3
    dsacstar = LossOptions(rep_init_handling="dsacstar")
    rep_init, _ = compute_loss(parse_loss_spec("rep+init"), mirrored, batch(), dsacstar)
    assert rep_init > 5.0  # L1 to the targets at 3 m in front: about |-z - 3| + ... > 5 m
    ang, _ = compute_loss(parse_loss_spec("ang"), mirrored, batch())
    assert ang > 70.0  # twice |d| >= 2 f


def test_dsacpp_handling_clamps_errors_at_100_px_and_gradients_at_500_px_per_metre():
    pred = true_pred().clone()
    pred[0, :, 1, 1] += torch.tensor([30.0, 0.0, 0.0])  # far off: > 100 px
    n = pred.shape[0] * pred.shape[2] * pred.shape[3]
    only_far, _ = compute_loss(parse_loss_spec("rep+init"), pred, batch())
    assert float(only_far) * n == pytest.approx(100.0, abs=1e-3)  # clamped at 100 px
    pred[0, :, 0, 0] += torch.tensor([0.0, 0.0, 1e-3])  # a small error: a live gradient
    pred.requires_grad_(True)
    loss, _ = compute_loss(parse_loss_spec("rep+init"), pred, batch())
    loss.backward()
    assert pred.grad is not None
    assert torch.all(pred.grad[0, :, 1, 1] == 0.0)
    # no element of d(error_c)/d(y_c) exceeds DSAC++'s 500 px/m
    assert float(pred.grad.abs().max()) * n <= 500.0 + 1e-3
    errors_only = LossOptions(rep_init_handling="dsacpp")
    far = true_pred().clone()
    far[:, 0] += 30.0  # every cell far off
    clamped, _ = compute_loss(parse_loss_spec("rep+init"), far, batch(), errors_only)
    assert float(clamped) == pytest.approx(100.0)


def test_valid_share_counts_depth_and_reprojection():
    pred = true_pred().clone()
    pred[0, :, 0, :] += 3.0  # a row far off in image 0 (6 of 48 cells)
    _, m = compute_loss(parse_loss_spec("ang"), pred, batch())
    assert m["valid_share"] == pytest.approx(42 / 48)


def test_missing_targets_and_bad_shapes_are_programming_errors():
    with pytest.raises(ValueError, match="multiview"):
        compute_loss(parse_loss_spec("ang+multi"), true_pred(), batch(with_multi=False))
    with pytest.raises(ValueError, match="photometric"):
        compute_loss(parse_loss_spec("ang+photo"), true_pred(), batch(with_photo=False))
    with pytest.raises(ValueError, match="does not match"):
        compute_loss(parse_loss_spec("ang"), true_pred()[:, :, :3], batch())
    with pytest.raises(ValueError, match="stage"):
        compute_loss(parse_loss_spec("ang"), true_pred(), batch(), stage="warmup")  # type: ignore[arg-type]


def test_loss_options_are_checked():
    with pytest.raises(ConfigError, match="--init-depth"):
        LossOptions(init_depth=0.0)
    with pytest.raises(ConfigError, match="--lambda-multi"):
        LossOptions(lambda_multi=-1.0)
    with pytest.raises(ConfigError, match="photo_alpha"):
        LossOptions(photo_alpha=1.5)


@pytest.mark.parametrize("text", LOSS_SPECS)
def test_a_random_network_gets_finite_gradients_from_every_spec(text):
    net = build_network("tiny", output_offset_3=WORLD_FROM_CAM[:, :3, 3].mean(0), generator=5)
    b = batch()
    for stage in ("init", "main") if "init" in text else ("main",):
        net.zero_grad()
        loss, metrics = compute_loss(parse_loss_spec(text), net(b.image_B3HW), b, stage=stage)
        loss.backward()
        assert torch.isfinite(loss) and all(map(lambda v: v == v, metrics.values()))
        grads = [p.grad for p in net.parameters()]
        assert all(g is not None and torch.isfinite(g).all() for g in grads)
        assert sum(float(g.abs().sum()) for g in grads) > 0

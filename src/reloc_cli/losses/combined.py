"""``compute_loss``: one training step's loss for any loss spec, plus metrics.

The terms and which of them a spec trains with in which stage are data
(``losses.terms.TERMS``); this module holds what they share over one step
(``LossStep``: the prediction in camera and pixel terms), each term's function over
a step, and their weighted sum:

- init:   mean distance to DSAC++'s constant-depth targets (rep+init's stage 'init')
- rep:    mean Eq. 1 pixel error (unguarded: from scratch it may not converge); with
          +init, DSAC++'s error clamped at 100 px with its element-wise gradient clamp
          (``rep_init_handling='dsacpp'``, default) or DSAC*'s handling of invalid
          predictions (``'dsacstar'``)
- ang:    mean Eq. 2 angle loss; with +multi on the cells without correspondences
          (Eq. 4's P_i^-, the efficient form's single-view part)
- multi:  Eq. 4's multi-view part, times lambda_multi
- tri:    stage 'warm': lambda_tri times the triangulated-point term (not in the paper)
- photo:  lambda_photo times Eq. 6
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from functools import cache, cached_property

import torch
from torch import Tensor

from reloc_cli.errors import ConfigError
from reloc_cli.grid import OUTPUT_STRIDE, cell_centres_pixels
from reloc_cli.losses.batch import TrainBatch
from reloc_cli.losses.multiview import multiview_terms, point_term, triangulated_term
from reloc_cli.losses.options import LossOptions
from reloc_cli.losses.photometric import photometric_loss
from reloc_cli.losses.reprojection import (
    DSACPP_GRAD_CLAMP,
    angle_loss,
    clamp_gradient,
    constant_depth_targets,
    dsac_reprojection_loss,
    dsacpp_reprojection_loss,
    init_loss,
    reprojection_loss,
    transform_points,
    with_proxy_depth,
)
from reloc_cli.losses.terms import STAGES, LossSpec, Stage, Term, active_terms, has_stage


def _check_shapes(pred_world_B3hw: Tensor, batch: TrainBatch) -> None:
    B, C, h, w = pred_world_B3hw.shape
    image_shape = tuple(batch.image_B3HW.shape)
    if C != 3 or image_shape != (B, 3, h * OUTPUT_STRIDE, w * OUTPUT_STRIDE):
        raise ValueError(f"prediction {(B, C, h, w)} does not match the image {image_shape}")
    if batch.K_B33.shape != (B, 3, 3) or batch.cam_from_world_B44.shape != (B, 4, 4):
        raise ValueError(
            f"K {tuple(batch.K_B33.shape)} / cam_from_world {tuple(batch.cam_from_world_B44.shape)}"
            f" do not match the batch size {B}"
        )


def _quality(pred_cam_BN3: Tensor, xy_N2: Tensor, K: Tensor, options: LossOptions) -> dict:
    """valid_share and median_reprojection_px (z clamped to valid_min_depth, so finite)."""
    z = pred_cam_BN3[..., 2]
    clamped = torch.cat(
        (pred_cam_BN3[..., :2], z.clamp(min=options.valid_min_depth)[..., None]), -1
    )
    err = reprojection_loss(clamped, xy_N2, K)
    valid = (z > options.valid_min_depth) & (err <= options.valid_reprojection_px)
    return {
        "valid_share": float(valid.float().mean()),
        "median_reprojection_px": float(err.median()),
    }


class LossStep:
    """What the terms of one step share: the spec, the prediction in camera and pixel terms.

    A term's function (``TERMS``' ``compute``) takes a LossStep and returns its mean."""

    def __init__(
        self, spec: LossSpec, pred_world_B3hw: Tensor, batch: TrainBatch, options: LossOptions
    ) -> None:
        h, w = pred_world_B3hw.shape[-2:]
        dtype, device = pred_world_B3hw.dtype, pred_world_B3hw.device
        self.spec = spec
        self.pred_world_B3hw = pred_world_B3hw
        self.batch = batch
        self.options = options
        self.xy_N2 = cell_centres_pixels(h, w, device=device, dtype=dtype)
        self.K_B133 = batch.K_B33.to(dtype)[:, None]
        self.cam_from_world_B44 = batch.cam_from_world_B44.to(dtype)
        self.pred_cam_BN3 = self.to_cam(pred_world_B3hw)

    def to_cam(self, pred_world_B3hw: Tensor) -> Tensor:
        return transform_points(self.cam_from_world_B44, pred_world_B3hw.flatten(2).transpose(1, 2))

    @property
    def multiview_targets(self) -> list:
        """batch.multiview, checked: one entry (or None) per sample."""
        targets = self.batch.multiview
        if targets is None or len(targets) != self.pred_world_B3hw.shape[0]:
            raise ValueError(
                "a +multi loss needs batch.multiview with one entry (or None) per sample"
            )
        return list(targets)

    @cached_property
    def multiview(self) -> tuple[Tensor, Tensor]:
        """Eq. 4's two parts, computed together: (single on P_i^-, multi)."""
        pred, batch, options = self.pred_world_B3hw, self.batch, self.options
        targets = self.multiview_targets
        pairs = [
            multiview_terms(
                pred[b],
                batch.K_B33[b].to(pred.dtype),
                self.cam_from_world_B44[b],
                targets[b],
                options.angle_eps,
                options.proxy_depth,  # type: ignore[arg-type]  # a number: compute_loss checks
                options.proxy_bound,
            )
            for b in range(len(targets))
        ]
        return torch.stack([p[0] for p in pairs]).mean(), torch.stack([p[1] for p in pairs]).mean()


# --- each term's function over one step (named by TERMS' ``compute``) ------------------


def init_term(s: LossStep) -> Tensor:
    targets = constant_depth_targets(s.xy_N2, s.K_B133, None, s.options.init_depth)
    return init_loss(s.pred_cam_BN3, targets).mean()


def rep_term(s: LossStep) -> Tensor:
    if "init" not in s.spec:
        return reprojection_loss(s.pred_cam_BN3, s.xy_N2, s.K_B133).mean()
    o = s.options
    if o.rep_init_handling == "dsacpp":
        n = s.pred_cam_BN3.shape[0] * s.pred_cam_BN3.shape[1]
        # DSAC++ clamps d(error_c)/d(y_c) at 500 px/m; the mean's gradient is that / n
        clamped = clamp_gradient(s.pred_world_B3hw, DSACPP_GRAD_CLAMP / n)
        return dsacpp_reprojection_loss(s.to_cam(clamped), s.xy_N2, s.K_B133).mean()
    per_cell, _ = dsac_reprojection_loss(
        s.pred_cam_BN3, s.xy_N2, s.K_B133, o.init_depth, o.min_depth, o.max_depth,
        o.max_reprojection_px, o.soft_clamp_px,
    )  # fmt: skip
    return per_cell.mean()


def ang_term(s: LossStep) -> Tensor:
    if "multi" in s.spec:
        return s.multiview[0]
    per_cell = angle_loss(s.pred_cam_BN3, s.xy_N2, s.K_B133, s.options.angle_eps)
    depth = s.options.proxy_depth
    if depth is not None:
        per_cell = with_proxy_depth(
            per_cell, s.pred_cam_BN3, s.xy_N2, s.K_B133, depth,  # type: ignore[arg-type]
            bound=s.options.proxy_bound,
        )  # fmt: skip
    return per_cell.mean()


def multi_term(s: LossStep) -> Tensor:
    return s.multiview[1]


def tri_term(s: LossStep) -> Tensor:
    return torch.stack(
        [triangulated_term(s.pred_world_B3hw[b], t) for b, t in enumerate(s.multiview_targets)]
    ).mean()


def depth_term(s: LossStep) -> Tensor:
    """The dense warm start: per sample, the 3D distance between the prediction at each
    dense point inside it and the point (metres), summed over the h w cells."""
    points = s.batch.points
    if points is None or len(points) != s.pred_world_B3hw.shape[0]:
        raise ValueError("a dense warm start needs batch.points with one entry per sample")
    return torch.stack([point_term(s.pred_world_B3hw[b], p) for b, p in enumerate(points)]).mean()


def photo_term(s: LossStep) -> Tensor:
    if s.batch.photometric is None:
        raise ValueError("a +photo loss needs batch.photometric")
    return photometric_loss(
        s.pred_world_B3hw, s.batch.photometric, s.options.photo_alpha, s.options.min_depth
    )


@cache
def term_function(term: Term) -> Callable[[LossStep], Tensor]:
    """The function ``term.compute`` names (``module:function``)."""
    module, name = term.compute.split(":")
    return getattr(importlib.import_module(module), name)


def compute_loss(
    spec: LossSpec,
    pred_world_B3hw: Tensor,
    batch: TrainBatch,
    options: LossOptions | None = None,
    stage: Stage = "main",
    weighted_terms: dict[str, Tensor] | None = None,
) -> tuple[Tensor, dict[str, float]]:
    """The scalar loss of one step and its metrics: the sum of ``spec``'s terms active
    in ``stage`` (``TERMS``), each times its weight.

    pred_world_B3hw: the network's world coordinates (B, 3, h, w), h x w = H/8 x W/8.
    stage: 'init' trains rep+init towards its constant-depth targets; 'main' is
        the loss proper; 'warm' is 'main' plus lambda_tri times the triangulated-point
        term (a warm start for +multi specs, not in the paper). Metrics: loss, each
        active term unweighted (single: the base term; init in stage init),
        valid_share (z > 0.1 m and within 10 px), median_reprojection_px.
    weighted_terms: if given, filled with each term as it enters the total (weights
        applied, graph kept), for per-term gradient diagnostics.
    """
    options = LossOptions() if options is None else options
    _check_shapes(pred_world_B3hw, batch)
    if stage not in STAGES:
        raise ValueError(f"stage must be 'init', 'warm' or 'main', got {stage!r}")
    if not has_stage(spec, options, stage):
        raise ValueError(f"loss {spec} has no {stage} stage")
    if options.proxy_depth == "auto":
        raise ValueError("proxy_depth 'auto' must be set from the scene first (for_scene)")

    step = LossStep(spec, pred_world_B3hw, batch, options)
    terms: dict[str, Tensor] = {}
    total: Tensor | None = None
    for term in active_terms(spec, options, stage):
        value = terms[term.metric] = term_function(term)(step)
        weight = term.weight_in(options)
        part = value if term.weight is None else weight * value
        total = part if total is None else total + part
        if weighted_terms is not None:
            weighted_terms[term.metric] = value * weight
    if total is None:  # every spec has a term in every stage it has
        raise ConfigError(f"the loss spec has no active term in stage {stage!r}")
    with torch.no_grad():
        metrics = {"loss": float(total)}
        metrics.update({name: float(value) for name, value in terms.items()})
        metrics.update(_quality(step.pred_cam_BN3, step.xy_N2, step.K_B133, options))
    return total, metrics

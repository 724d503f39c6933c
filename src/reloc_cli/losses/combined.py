"""``compute_loss``: one training step's loss for any ``LossSpec``, plus metrics.

The loss is a table of terms (``TERMS``): each entry says which specs it belongs to,
in which stages it is active, its weight in ``LossOptions`` and how it is computed,
so a new term is one entry. ``LossPlan`` reads the same table to say which terms a
run trains with, with which weights and in which steps (config.json's ``loss_terms``).

Per-cell terms are averaged over the h*w cells and the batch, so every term is
"per prediction" and lambda_multi / lambda_photo weigh them as in Eq. 4 and 7:

- rep:        mean Eq. 1 pixel error (unguarded: from scratch it may not converge)
- rep+init:   stage 'init': mean distance to constant-depth targets (DSAC++);
              stage 'main': DSAC++'s reprojection error clamped at 100 px with its
              element-wise gradient clamp (``rep_init_handling='dsacpp'``, default),
              or DSAC*'s handling of invalid predictions (``'dsacstar'``)
- ang:        mean Eq. 2 angle loss
- +multi:     Eq. 4 efficient form: single (cells without keypoints) + lambda_multi * multi;
              stage 'warm' adds lambda_tri * the triangulated-point term (not in the paper)
- +photo:     + lambda_photo * Eq. 6
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import torch
from torch import Tensor

from reloc_cli.errors import ConfigError
from reloc_cli.grid import OUTPUT_STRIDE, cell_centres_pixels
from reloc_cli.losses.batch import TrainBatch
from reloc_cli.losses.multiview import multiview_terms, triangulated_term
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
from reloc_cli.losses.spec import LossSpec

REP_INIT_HANDLING = ("dsacpp", "dsacstar")


@dataclass(frozen=True)
class LossOptions:
    """Weights and thresholds of the losses (defaults: the paper, DSAC++ and DSAC*)."""

    lambda_multi: float = 60.0
    """Eq. 4's balance weight (the paper: 60)."""
    lambda_photo: float = 20.0
    """Eq. 7's balance weight (the paper: 20)."""
    init_depth: float = 3.0
    """rep+init: depth (camera z, metres) of the constant-depth targets (DSAC++ indoors: 3 m)."""
    min_depth: float = 0.1
    """rep+init invalid when camera z < this (DSAC*: 0.1 m); photo: neighbour z must exceed it."""
    max_depth: float = 1000.0
    """rep+init invalid when camera z > this (DSAC*: 1000 m)."""
    max_reprojection_px: float = 1000.0
    """rep+init invalid when the reprojection error exceeds this (DSAC*: 1000 px)."""
    soft_clamp_px: float | None = 100.0
    """rep+init: robust sqrt beyond this error (DSAC*: 100 px); None: plain error."""
    lambda_tri: float = 1000.0
    """Stage 'warm' only (not in the paper): weight of the triangulated-point term, pixels
    per metre of 3D error."""
    rep_init_handling: str = "dsacpp"
    """rep+init's second stage: ``dsacpp`` (DSAC++, which the paper compares against:
    errors clamped at 100 px, gradients at 500 px/m) or ``dsacstar`` (DSAC*: invalid
    predictions pulled to their constant-depth targets)."""
    proxy_depth: float | str | None = None
    """Not in the paper (None: off): pull invalid predictions of the angle terms (camera
    z < 0.1 m or outside ``proxy_bound`` times this depth either way) to this depth
    (metres) on their rays
    (``reprojection.with_proxy_depth``); ``auto``: the median depth of the scene's
    triangulated points, set by ``for_scene`` before the loss is computed."""
    proxy_bound: float = 50.0
    """With ``proxy_depth``: a prediction is invalid beyond this factor of the proxy depth
    or nearer than the proxy depth over it (and below 0.1 m). 50 (DSAC*'s spirit) only
    catches a runaway; 2-3 acts as a depth prior from the scene on drift along the rays."""
    init_iterations: int | None = None
    """rep+init: steps of the constant-depth stage 'init'; None: a third of the run."""
    warm_iterations: int = 0
    """Triangulated warm start (not in the paper; 0: off): for the first this many steps
    of a +multi loss (stage 'warm'), add lambda_tri times the mean 3D distance between the
    predictions at keypoints and their points triangulated by `prepare`."""
    photo_alpha: float = 0.85
    """Eq. 6's SSIM weight."""
    angle_eps: float = 1e-6
    """Lower bound on |D| in Eq. 2 (metres), so that D = 0 stays finite."""
    valid_reprojection_px: float = 10.0
    """Metric valid_share: within this reprojection error ..."""
    valid_min_depth: float = 0.1
    """... and in front of the camera by more than this (metres)."""

    def __post_init__(self) -> None:
        positive = ("init_depth", "min_depth", "max_depth", "max_reprojection_px")
        positive += ("angle_eps", "valid_reprojection_px", "valid_min_depth")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"loss option {name} must be positive, got {getattr(self, name)}")
        for name in ("lambda_multi", "lambda_photo", "lambda_tri"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.photo_alpha <= 1.0:
            raise ConfigError(f"photo_alpha must lie in [0, 1], got {self.photo_alpha}")
        if isinstance(self.proxy_depth, str) and self.proxy_depth != "auto":
            try:  # a number of metres as typed (--proxy-depth 2.5)
                object.__setattr__(self, "proxy_depth", float(self.proxy_depth))
            except ValueError:
                raise ConfigError(
                    f"proxy_depth must be auto or metres, got {self.proxy_depth!r}"
                ) from None
        if self.proxy_depth not in (None, "auto") and not self.proxy_depth > 0:  # type: ignore[operator]
            raise ConfigError(f"proxy_depth must be positive or None, got {self.proxy_depth}")
        if not self.proxy_bound > 1.0:
            raise ConfigError(f"proxy_bound must exceed 1, got {self.proxy_bound}")
        if self.init_iterations is not None and self.init_iterations < 0:
            raise ConfigError(f"init_iterations must be >= 0, got {self.init_iterations}")
        if self.warm_iterations < 0:
            raise ConfigError(f"warm_iterations must be >= 0, got {self.warm_iterations}")
        if self.rep_init_handling not in REP_INIT_HANDLING:
            raise ConfigError(
                f"rep_init_handling must be one of {', '.join(REP_INIT_HANDLING)}, "
                f"got {self.rep_init_handling!r}"
            )
        if self.soft_clamp_px is not None and not self.soft_clamp_px > 0:
            raise ConfigError(f"soft_clamp_px must be positive or None, got {self.soft_clamp_px}")

    def for_scene(self, typical_depth_m: float) -> LossOptions:
        """These options with ``proxy_depth='auto'`` set to the scene's typical depth."""
        if self.proxy_depth != "auto":
            return self
        return dataclasses.replace(self, proxy_depth=float(typical_depth_m))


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


class _Step:
    """What the terms of one step share: the prediction in camera and pixel terms."""

    def __init__(self, pred_world_B3hw: Tensor, batch: TrainBatch, options: LossOptions) -> None:
        h, w = pred_world_B3hw.shape[-2:]
        dtype, device = pred_world_B3hw.dtype, pred_world_B3hw.device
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


def _init(s: _Step) -> Tensor:
    targets = constant_depth_targets(s.xy_N2, s.K_B133, None, s.options.init_depth)
    return init_loss(s.pred_cam_BN3, targets).mean()


def _rep_dsacpp(s: _Step) -> Tensor:
    n = s.pred_cam_BN3.shape[0] * s.pred_cam_BN3.shape[1]
    # DSAC++ clamps d(error_c)/d(y_c) at 500 px/m; the mean's gradient is that / n
    clamped = clamp_gradient(s.pred_world_B3hw, DSACPP_GRAD_CLAMP / n)
    return dsacpp_reprojection_loss(s.to_cam(clamped), s.xy_N2, s.K_B133).mean()


def _rep_dsacstar(s: _Step) -> Tensor:
    o = s.options
    per_cell, _ = dsac_reprojection_loss(
        s.pred_cam_BN3, s.xy_N2, s.K_B133, o.init_depth, o.min_depth, o.max_depth,
        o.max_reprojection_px, o.soft_clamp_px,
    )  # fmt: skip
    return per_cell.mean()


def _rep(s: _Step) -> Tensor:
    return reprojection_loss(s.pred_cam_BN3, s.xy_N2, s.K_B133).mean()


def _ang(s: _Step) -> Tensor:
    per_cell = angle_loss(s.pred_cam_BN3, s.xy_N2, s.K_B133, s.options.angle_eps)
    depth = s.options.proxy_depth
    if depth is not None:
        per_cell = with_proxy_depth(
            per_cell, s.pred_cam_BN3, s.xy_N2, s.K_B133, depth,  # type: ignore[arg-type]
            bound=s.options.proxy_bound,
        )  # fmt: skip
    return per_cell.mean()


def _tri(s: _Step) -> Tensor:
    return torch.stack(
        [triangulated_term(s.pred_world_B3hw[b], t) for b, t in enumerate(s.multiview_targets)]
    ).mean()


def _photo(s: _Step) -> Tensor:
    if s.batch.photometric is None:
        raise ValueError("a +photo loss needs batch.photometric")
    return photometric_loss(
        s.pred_world_B3hw, s.batch.photometric, s.options.photo_alpha, s.options.min_depth
    )


Stage = Literal["init", "warm", "main"]
STAGES: tuple[Stage, ...] = ("init", "warm", "main")


@dataclass(frozen=True)
class Term:
    """One entry of ``TERMS``.

    name: its metric (metrics.jsonl) and its name in the plan; several entries may share
        one (``single`` is the base term, whichever the spec's base is).
    what: one line for config.json and the report.
    applies: whether a spec (with these options) has this term.
    stages: the stages it is active in.
    weight: the LossOptions field that weighs it (None: 1).
    compute: the mean term for one step.
    """

    name: str
    what: str
    applies: Callable[[LossSpec, LossOptions], bool]
    stages: frozenset[str]
    weight: str | None
    compute: Callable[[_Step], Tensor]

    def weight_in(self, options: LossOptions) -> float:
        return 1.0 if self.weight is None else float(getattr(options, self.weight))


_AFTER_INIT = frozenset({"warm", "main"})

TERMS: tuple[Term, ...] = (
    Term(
        "init", "DSAC++ constant-depth targets",
        lambda spec, o: spec.init, frozenset({"init"}), None, _init,
    ),
    Term(
        "single", "rep (Eq. 1) with DSAC++'s handling of invalid predictions",
        lambda spec, o: spec.base == "rep" and spec.init and o.rep_init_handling == "dsacpp",
        _AFTER_INIT, None, _rep_dsacpp,
    ),
    Term(
        "single", "rep (Eq. 1) with DSAC*'s handling of invalid predictions",
        lambda spec, o: spec.base == "rep" and spec.init and o.rep_init_handling == "dsacstar",
        _AFTER_INIT, None, _rep_dsacstar,
    ),
    Term(
        "single", "rep (Eq. 1)",
        lambda spec, o: spec.base == "rep" and not spec.init, _AFTER_INIT, None, _rep,
    ),
    Term(
        "single", "ang (Eq. 2) on cells without correspondences (Eq. 4's P_i^-)",
        lambda spec, o: spec.base == "ang" and spec.multi,
        _AFTER_INIT, None, lambda s: s.multiview[0],
    ),
    Term(
        "single", "ang (Eq. 2)",
        lambda spec, o: spec.base == "ang" and not spec.multi, _AFTER_INIT, None, _ang,
    ),
    Term(
        "multi", "multi-view (Eq. 4)",
        lambda spec, o: spec.multi, _AFTER_INIT, "lambda_multi", lambda s: s.multiview[1],
    ),
    Term(
        "tri", "triangulated warm start (sparse SfM points; not in the paper)",
        lambda spec, o: spec.multi, frozenset({"warm"}), "lambda_tri", _tri,
    ),
    Term(
        "photo", "photometric (Eq. 5-7)",
        lambda spec, o: spec.photo, _AFTER_INIT, "lambda_photo", _photo,
    ),
)  # fmt: skip
"""Every loss term, in the order they are summed."""


def active_terms(spec: LossSpec, options: LossOptions, stage: str) -> list[Term]:
    """The entries of ``TERMS`` that ``spec`` trains with in ``stage``."""
    return [t for t in TERMS if stage in t.stages and t.applies(spec, options)]


@dataclass(frozen=True)
class PlannedTerm:
    """A term of a run: its weight and the steps [first, last) it is active in."""

    name: str
    what: str
    weight: float
    first: int
    last: int

    def record(self) -> dict[str, object]:
        return {"term": self.name, "what": self.what, "weight": self.weight,
                "iterations": [self.first, self.last]}  # fmt: skip


@dataclass(frozen=True)
class LossPlan:
    """A loss spec parsed and laid over a run: which terms are active, with which
    weights, in which steps. Stage 'init' covers [0, init_end) (rep+init only), stage
    'warm' [init_end, warm_end) (+multi with a warm start only), 'main' the rest; with
    a time budget the same fractions of the budget."""

    spec: LossSpec
    options: LossOptions
    iterations: int
    init_end: int
    warm_end: int

    @staticmethod
    def init_steps(options: LossOptions, iterations: int) -> int:
        """rep+init's constant-depth steps: ``init_iterations``, or a third of the run."""
        if options.init_iterations is not None:
            return options.init_iterations
        return iterations // 3

    @classmethod
    def build(cls, spec: LossSpec, options: LossOptions, iterations: int) -> LossPlan:
        init_end = cls.init_steps(options, iterations) if spec.init else 0
        warm = options.warm_iterations if spec.multi else 0
        return cls(spec, options, iterations, init_end, max(init_end, min(warm, iterations)))

    def stage(self, at: float) -> Stage:
        """The stage at ``at``, a fraction of the run (steps, or the time budget)."""
        if self.spec.init and at < self.init_end / self.iterations:
            return "init"
        if self.spec.multi and at < self.options.warm_iterations / self.iterations:
            return "warm"
        return "main"

    def _windows(self) -> dict[str, tuple[int, int]]:
        """The stages this run has, each as steps [first, last)."""
        windows = {"main": (self.warm_end, self.iterations)}
        if self.spec.init:
            windows["init"] = (0, self.init_end)
        if self.spec.multi and self.options.warm_iterations > 0:
            windows["warm"] = (self.init_end, self.warm_end)
        return windows

    @property
    def terms(self) -> tuple[PlannedTerm, ...]:
        """Every term of the run, each with the steps of the stages it is active in."""
        windows = self._windows()
        planned = []
        for term in TERMS:
            spans = [windows[s] for s in STAGES if s in term.stages and s in windows]
            if spans and term.applies(self.spec, self.options):
                first, last = min(a for a, _ in spans), max(b for _, b in spans)
                planned.append(
                    PlannedTerm(term.name, term.what, term.weight_in(self.options), first, last)
                )
        return tuple(planned)

    def records(self, time_budget: bool = False) -> list[dict[str, object]]:
        """config.json's ``loss_terms``: term, what, weight, ``share_of_run`` [first, last)
        as fractions of the schedule, and iterations [first, last). With ``time_budget``
        (a ``--minutes`` run, whose stages follow wall time) the step numbers are only
        nominal, so they are left out and the shares are of the time budget."""
        records = []
        for t in self.terms:
            record = t.record()
            record["share_of_run"] = [
                round(t.first / self.iterations, 4),
                round(t.last / self.iterations, 4),
            ]
            if time_budget:
                del record["iterations"]
            records.append(record)
        return records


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
    if stage == "init" and not spec.init:
        raise ValueError(f"loss {spec} has no init stage")
    if stage not in STAGES:
        raise ValueError(f"stage must be 'init', 'warm' or 'main', got {stage!r}")
    if stage == "warm" and not spec.multi:
        raise ValueError(f"the warm stage needs a +multi loss (co-visibility), not {spec}")
    if options.proxy_depth == "auto":
        raise ValueError("proxy_depth 'auto' must be set from the scene first (for_scene)")

    step = _Step(pred_world_B3hw, batch, options)
    terms: dict[str, Tensor] = {}
    total: Tensor | None = None
    for term in active_terms(spec, options, stage):
        value = terms[term.name] = term.compute(step)
        weight = term.weight_in(options)
        part = value if term.weight is None else weight * value
        total = part if total is None else total + part
        if weighted_terms is not None:
            weighted_terms[term.name] = value * weight
    if total is None:  # every spec has a term in every stage it has
        raise ConfigError(f"the loss spec has no active term in stage {stage!r}")
    with torch.no_grad():
        metrics = {"loss": float(total)}
        metrics.update({name: float(value) for name, value in terms.items()})
        metrics.update(_quality(step.pred_cam_BN3, step.xy_N2, step.K_B133, options))
    return total, metrics

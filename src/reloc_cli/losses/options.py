"""``LossOptions``: the weights, thresholds and stage lengths of the loss terms.

Defaults are the paper's (lambda 60 and 20), DSAC++'s and DSAC*'s; each field is one
option (``reloc_cli.options``): its default, help and check are written here only.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from reloc_cli.errors import ConfigError
from reloc_cli.options import (
    Check,
    between,
    non_negative,
    one_of,
    option,
    positive,
    settle,
)

REP_INIT_HANDLING = ("dsacpp", "dsacstar")


def _proxy_depth(value: Any, _: Any) -> float | str:
    """``auto`` or a number of metres (``--proxy-depth 2.5`` arrives as text)."""
    if value == "auto":
        return value
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ConfigError(
            f"--proxy-depth must be auto or a positive number of metres, got {value!r}"
        ) from None


_AUTO_OR_POSITIVE = Check(lambda v: v == "auto" or v > 0, "auto or a positive number of metres")


@dataclass(frozen=True)
class LossOptions:
    """Weights and thresholds of the losses (``losses.terms``; defaults: the paper, DSAC++, DSAC*)."""

    init_depth: float = option(
        3.0, "rep+init: depth of the constant-depth targets, metres (DSAC++ indoors: 3).",
        check=positive,
    )  # fmt: skip
    init_iterations: int | None = option(
        None, "rep+init: steps of the constant-depth stage.",
        check=non_negative, none="a third of --iterations",
    )  # fmt: skip
    rep_init_handling: str = option(
        "dsacpp",
        "rep+init after its constant-depth stage: dsacpp (errors clamped at 100 px, "
        "gradients at 500 px/m, as DSAC++, which the paper compares against) or dsacstar "
        "(DSAC*: invalid predictions pulled to their constant-depth targets).",
        check=one_of(REP_INIT_HANDLING),
    )
    proxy_depth: float | str | None = option(
        None,
        "Not in the paper: pull predictions of the angle terms that lie behind the camera "
        "(z < 0.1 m) or outside --proxy-bound times this depth either way to this depth on "
        "their rays (metres, or auto: the median depth of the scene's triangulated points).",
        coerce=_proxy_depth, check=_AUTO_OR_POSITIVE,
    )  # fmt: skip
    proxy_bound: float = option(
        50.0,
        "With --proxy-depth: predictions nearer than the proxy depth over this factor or "
        "beyond this factor of it count as invalid (50 catches runaways; 2-3 is a depth "
        "prior from the scene).",
        check=Check(lambda v: v > 1, "above 1"),
    )
    lambda_multi: float = option(
        60.0, "Weight of Eq. 4's multi-view term.", check=non_negative, paper=True
    )
    lambda_photo: float = option(
        20.0, "Weight of Eq. 7's photometric term.", check=non_negative, paper=True
    )
    warm_iterations: int = option(
        0,
        "Triangulated warm start (not in the paper; sparse SfM points as supervision): the "
        "first N steps of a +multi loss also pull the predictions at keypoints to their "
        "points triangulated by prepare.",
        check=non_negative,
    )
    lambda_tri: float = option(
        1000.0, "Weight of the warm start's 3D distance, pixels per metre.", check=non_negative
    )
    lambda_depth: float = option(
        0.0,
        "Dense warm start (not in the paper; prepare's plane-sweep depth of the training "
        "frames, computed from their images and poses, as supervision): for the first "
        "--warm-iterations steps of an ang loss, this weight times the 3D distance between "
        "the predictions and the swept points, pixels per metre (0: off).",
        check=non_negative,
    )
    depth_from_scene: bool = option(
        False,
        "The dense warm start off, said in the summary, on a scene without dense depth "
        "(prepare wrote none); an explicit --lambda-depth fixes it, and such a scene is then "
        "an error. Resolved when the run starts: the stored config holds the weight used.",
        flag="--depth-from-scene/--depth-required",
        paper=True,
    )
    photo_alpha: float = option(0.85, "Eq. 6's SSIM weight.", check=between(0, 1), cli=False)
    min_depth: float = option(
        0.1,
        "rep+init: invalid when camera z is below this (DSAC*: 0.1 m); +photo: a "
        "neighbour's z must exceed it.",
        check=positive, cli=False,
    )  # fmt: skip
    max_depth: float = option(
        1000.0, "rep+init: invalid when camera z exceeds this (DSAC*: 1000 m).",
        check=positive, cli=False,
    )  # fmt: skip
    max_reprojection_px: float = option(
        1000.0, "rep+init: invalid beyond this reprojection error (DSAC*: 1000 px).",
        check=positive, cli=False,
    )  # fmt: skip
    soft_clamp_px: float | None = option(
        100.0, "rep+init: a robust square root beyond this error (DSAC*: 100 px); None: plain.",
        check=positive, cli=False,
    )  # fmt: skip
    angle_eps: float = option(
        1e-6, "Lower bound on |D| in Eq. 2 (metres), so that D = 0 stays finite.",
        check=positive, cli=False,
    )  # fmt: skip
    valid_reprojection_px: float = option(
        10.0, "The valid_share metric: within this reprojection error ...",
        check=positive, cli=False,
    )  # fmt: skip
    valid_min_depth: float = option(
        0.1, "... and in front of the camera by more than this (metres).",
        check=positive, cli=False,
    )  # fmt: skip

    def __post_init__(self) -> None:
        settle(self)

    def for_scene(self, typical_depth_m: float) -> LossOptions:
        """These options with ``proxy_depth='auto'`` set to the scene's typical depth."""
        if self.proxy_depth != "auto":
            return self
        return dataclasses.replace(self, proxy_depth=float(typical_depth_m))

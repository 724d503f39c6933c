"""What a recipe derives from the scene `prepare` wrote, rather than from constants.

**The input height** (``SamplerOptions.height_from_scene``, set by the ``fast``
recipe). The multi-view term (Eq. 4) and the warm start train the output cells
that hold a corresponded keypoint (Eq. 4's P*); the other cells (P-) get only the
single-view angle term, which fixes their rays but not their depth, and a small
share of the gradient. On a scene with few corresponded keypoints per output cell
a lower input height puts more of them in each cell, and its validation poses were
closer (docs/results.md, "The `fast` recipe's settings").

The rule: train at the recipe's height H unless the training frames hold fewer
than ``MIN_KEYPOINTS_PER_CELL`` corresponded keypoints per output cell there (mean
over the training frames, keypoints counted once each), then at H / 2 (a multiple
of 8). Two heights only: those are the ones measured.

**The dense warm start** (``LossOptions.depth_from_scene``, set by the ``fast``
recipe): on a scene whose `prepare` wrote no dense depth (``--no-dense``, ``--covis
none``, or too few triangulated points to sweep), the recipe's ``--lambda-depth`` is
set to 0 and the summary says so; an explicit ``--lambda-depth`` needs the depth.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from reloc_cli.grid import OUTPUT_STRIDE, input_size
from reloc_cli.scene.data import SceneData

if TYPE_CHECKING:
    from reloc_cli.training.config import TrainConfig

MIN_KEYPOINTS_PER_CELL = 1.0
"""Fewer corresponded keypoints per output cell than this at the recipe's height
halves it (between the two scenes measured: docs/results.md, "The `fast` recipe's
settings")."""


@dataclass(frozen=True)
class HeightChoice:
    """The input height chosen for a scene, and what it was chosen from."""

    height: int
    keypoints_per_frame: float
    keypoints_per_cell: float  # at the recipe's height
    recipe_height: int

    def describe(self) -> str:
        if self.height == self.recipe_height:
            return (
                f"input height {self.height}: {self.keypoints_per_frame:.0f} corresponded "
                f"keypoints per training frame, {self.keypoints_per_cell:.2f} per output cell"
            )
        return (
            f"input height {self.height}, not {self.recipe_height}: "
            f"{self.keypoints_per_frame:.0f} corresponded keypoints per training frame are "
            f"{self.keypoints_per_cell:.2f} per output cell at {self.recipe_height} "
            f"(fewer than {MIN_KEYPOINTS_PER_CELL:g})"
        )


def keypoints_per_frame(scene: SceneData, train_index: np.ndarray) -> float:
    """Mean number of corresponded keypoints of the training frames."""
    if len(train_index) == 0:
        return 0.0
    return float(np.mean([scene.covis.frame(int(f)).num_keypoints for f in train_index]))


def choose_image_height(scene: SceneData, train_index: np.ndarray, height: int) -> HeightChoice:
    """``height``, or half of it for a scene with few keypoints per cell (module docstring)."""
    first = scene.frames[int(train_index[0])]
    width, _ = input_size(first.width, first.height, height)
    cells = (width // OUTPUT_STRIDE) * (height // OUTPUT_STRIDE)
    per_frame = keypoints_per_frame(scene, train_index)
    per_cell = per_frame / cells
    chosen = height
    if per_cell < MIN_KEYPOINTS_PER_CELL:
        chosen = max(OUTPUT_STRIDE, (height // 2) // OUTPUT_STRIDE * OUTPUT_STRIDE)
    return HeightChoice(chosen, per_frame, per_cell, height)


def resolve_scene_height(
    config: TrainConfig, scene: SceneData
) -> tuple[TrainConfig, HeightChoice | None]:
    """``config`` with ``height_from_scene`` applied (the module docstring): the chosen
    height as ``image_height``, crops no larger than the images, and the flag off (so
    the stored config is final: a resume as started, or with the recipe named again,
    resolves to what the checkpoint holds)."""
    sampler = config.sampler
    train = scene.split_indices("train")
    if not sampler.height_from_scene or len(train) == 0:
        return config, None
    choice = choose_image_height(scene, train, sampler.image_height)
    changes: dict = {"image_height": choice.height, "height_from_scene": False}  # consumed
    if sampler.crop_size is not None:
        first = scene.frames[int(train[0])]
        width, height = input_size(first.width, first.height, choice.height)
        changes["crop_size"] = (min(sampler.crop_size[0], width), min(sampler.crop_size[1], height))
    if sampler.coarse_height is not None and sampler.coarse_height >= choice.height:
        changes["coarse_height"] = None
    return dataclasses.replace(config, **changes), choice


NO_DENSE_NOTE = (
    "off: the scene has no dense depth (prepare's --no-dense, --covis none, or too few "
    "points to sweep); `reloc prepare` with --dense adds it"
)


def resolve_scene_depth(config: TrainConfig, scene: SceneData) -> tuple[TrainConfig, str | None]:
    """``config`` with ``depth_from_scene`` applied (the module docstring) and consumed,
    and the note for the summary (None: the dense warm start runs as configured)."""
    if not config.losses.depth_from_scene:
        return config, None
    if scene.dense is not None and len(scene.dense.frames_F) > 0:
        return dataclasses.replace(config, depth_from_scene=False), None
    note = NO_DENSE_NOTE if config.losses.lambda_depth > 0 else None
    return dataclasses.replace(config, lambda_depth=0.0, depth_from_scene=False), note


def resolve_scene_defaults(
    config: TrainConfig, scene: SceneData
) -> tuple[TrainConfig, HeightChoice | None, str | None]:
    """``config`` with everything a recipe derives from the scene applied: the input
    height (and how it was chosen) and the dense warm start (and the note when off)."""
    config, height = resolve_scene_height(config, scene)
    config, depth_note = resolve_scene_depth(config, scene)
    return config, height, depth_note

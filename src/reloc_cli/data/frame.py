"""The Frame record: one image of a dataset with its pose and intrinsics."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from reloc_cli.geometry import invert_rigid

Split = Literal["train", "test"]


@dataclass(frozen=True)
class Frame:
    """One image of a dataset, in the project's conventions (docs/conventions.md).

    Attributes:
        name: a stable, unique name within the dataset, e.g. ``seq-01/frame-000000``.
        image_path: absolute path of the colour image.
        world_from_cam: (4, 4) float64, camera -> world, rotation re-orthonormalised.
        K: (3, 3) float64 intrinsics of ``image_path`` at its native size.
        width, height: native image size in pixels.
        split: ``"train"`` or ``"test"``.
        sequence: sequence id (e.g. ``seq-01``); frames of one sequence are a trajectory.
        index: position within the sequence (frame number), used for neighbours.
        depth_path: optional depth image, registered to the colour image unless
            ``depth_registered`` is False (7-Scenes' raw depth is not).
        depth_scale: depth image value per metre (1000 for millimetres).
    """

    name: str
    image_path: Path
    world_from_cam: np.ndarray = field(repr=False)
    K: np.ndarray = field(repr=False)
    width: int
    height: int
    split: Split
    sequence: str
    index: int
    depth_path: Path | None = None
    depth_scale: float = 1000.0
    depth_registered: bool = True

    @property
    def cam_from_world(self) -> np.ndarray:
        return invert_rigid(self.world_from_cam)

"""Score one model on a scene's test split: 5cm/5° share, median pose errors, and the
median scene-coordinate error where the frames have depth (time_to_accuracy.py's helper)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from reloc_cli.evaluation.errors import frame_errors
from reloc_cli.evaluation.scene_coords import scene_coordinate_errors
from reloc_cli.evaluation.summary import Threshold, summarize
from reloc_cli.localization.config import LocalizeConfig
from reloc_cli.localization.localize import localize
from reloc_cli.localization.pose_file import read_pose_file
from reloc_cli.scene.io import load_scene
from reloc_cli.training.checkpoint import load_inference_model


@dataclass(frozen=True)
class SplitScore:
    test_frames: int
    within_5_pct: float  # test frames within 5 cm and 5 degrees, in percent
    median_t_m: float  # inf when more than half of the frames failed
    median_r_deg: float
    median_coord_m: float  # of every coord_every-th scored frame; nan without depth


def score_test_split(
    model: Path, scene_path: Path, poses_out: Path, every: int = 1, coord_every: int = 5
) -> SplitScore:
    """Localize every ``every``-th test frame with ``model`` (a run folder or snapshot),
    writing ``poses_out``, and score it; depth is used only to measure, on the CPU."""
    config = LocalizeConfig(
        model=model, out=poses_out, scene=scene_path, overwrite=True, every=every
    )
    localize(config)
    scene = load_scene(scene_path)
    test = [scene.frames[i] for i in scene.split_indices("test")][::every]
    gt = {f.name: f.cam_from_world for f in test}
    five = Threshold(0.05, 5.0, "5cm,5deg")
    stats = summarize(frame_errors(read_pose_file(poses_out), gt, scene.name), [five]).complete
    measured = test[::coord_every]
    coord = float("nan")
    if measured and all(f.depth_path is not None for f in measured):
        net = load_inference_model(model, torch.device("cpu"))
        coord = float(np.median(scene_coordinate_errors(net, measured, torch.device("cpu"))))
    return SplitScore(len(test), stats.within_pct(0), stats.median_t_m, stats.median_r_deg, coord)

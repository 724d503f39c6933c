"""The tiny training run of the training tests: its config on a box room, its weights."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from helpers.box_scene import BoxScene
from reloc_cli.training.checkpoint import read_checkpoint
from reloc_cli.training.config import TrainConfig


def tiny(box: BoxScene, out: Path, **kw: Any) -> TrainConfig:
    """12 steps of the tiny net with the ang loss, on the CPU; ``kw`` overrides options."""
    options: dict[str, Any] = {
        "loss": "ang",
        "arch": "tiny",
        "iterations": 12,
        "image_height": 48,
        "lr": 1e-3,
        "device": "cpu",
        "threads": 1,
        "log_every": 4,
        "checkpoint_every": 5,
        "seed": 0,
    }
    options.update(kw)
    return TrainConfig(scene_path=box.path, out_dir=out, **options)


def weights(run_dir: Path) -> dict[str, torch.Tensor]:
    """The model weights of a run folder's checkpoint."""
    return read_checkpoint(run_dir)["model"]

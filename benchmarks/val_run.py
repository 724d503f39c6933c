"""Shared by solver_settings.py and photo_refine.py: a run's network, scene and validation frames.

Run those scripts as ``python benchmarks/NAME.py``: this folder is then first on
the import path.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from reloc_cli.model.inference import InferenceModel
from reloc_cli.scene.data import SceneData
from reloc_cli.scene.io import load_scene
from reloc_cli.training.checkpoint import load_inference_model
from reloc_cli.training.validation import validation_frames


def run_parser(doc: str) -> argparse.ArgumentParser:
    """A parser with CHECKPOINT SCENE --val-frames --threads (add the script's own)."""
    parser = argparse.ArgumentParser(description=doc.split("\n")[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("scene", type=Path)
    parser.add_argument("--val-frames", type=int, default=20, help="as the run was trained")
    parser.add_argument("--threads", type=int, default=2)
    return parser


@dataclass(frozen=True)
class ValRun:
    model: InferenceModel
    scene: SceneData
    val_index: np.ndarray  # scene indices of the run's validation frames
    device: torch.device


def load_val_run(args: argparse.Namespace) -> ValRun:
    """The network (CPU, ``--threads``), the scene and the run's validation frames."""
    torch.set_num_threads(args.threads)
    device = torch.device("cpu")
    scene = load_scene(args.scene)
    model = load_inference_model(args.checkpoint, device)
    return ValRun(model, scene, validation_frames(scene, args.val_frames), device)

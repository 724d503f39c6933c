"""A small localized "world" for the HTML report and export tests, without training.

Noise images with known poses form a real scene file (train + test frames); the
stand-in network of helpers/stand_in_model.py returns exact scene coordinates (30 %
outliers, some NaN) and all-NaN for one test frame, which therefore fails. The
real ``localize`` writes the pose file and side file; a run folder holds a
config.json and a metrics.jsonl as ``reloc train`` writes them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from helpers.stand_in_model import TruthImage, make_images, stand_in_model, truth_frames
from reloc_cli.cli.common import Loaders
from reloc_cli.localization.localize import LocalizeConfig, localize
from reloc_cli.scene.data import SceneData
from reloc_cli.scene.io import save_scene
from reloc_cli.solver.base import SolverOptions
from reloc_cli.training.config import TrainConfig
from reloc_cli.training.metrics_log import append_metrics
from reloc_cli.training.run_folder import RunFolder, RunMetadata

K = np.array([[250.0, 0.0, 161.0], [0.0, 255.0, 118.5], [0.0, 0.0, 1.0]])
OPTIONS = SolverOptions(hypotheses=64, threshold_px=3.0)
N_TRAIN, N_TEST, FAILING = 5, 6, 2  # FAILING: index among the test frames


@dataclass(frozen=True)
class World:
    root: Path
    scene: Path
    run: Path
    poses: Path
    test_images: list[TruthImage]
    train_images: list[TruthImage]
    model: object

    @property
    def test_names(self) -> list[str]:
        return [img.path.name for img in self.test_images]

    def load_model(self, path: Path, device: object) -> object:
        """The stand-in model, whatever the run folder: a model loader for localize,
        export and report (``model_loader=world.load_model``)."""
        return self.model

    @property
    def loaders(self) -> Loaders:
        """For the CLI: ``CliRunner().invoke(app, args, obj=world.loaders)``."""
        return Loaders(model=self.load_model)


def write_run_folder(run: Path, scene: Path, iterations: int = 400) -> None:
    """config.json and metrics.jsonl as `reloc train` writes them (made-up values)."""
    config = TrainConfig(
        scene_path=scene, out_dir=run, loss="ang+multi", arch="tiny", iterations=iterations,
        recipe="fast", precision="fp32", warm_iterations=100, image_height=120, val_frames=2,
        val_every=200,
    )  # fmt: skip
    meta = RunMetadata("tiny", 120, 160, (0.0, 0.0, 0.0), "stand-in", "ang+multi", N_TRAIN)
    folder = RunFolder(run)
    folder.write_config(config, meta)
    for it in range(50, iterations + 1, 50):
        stage = "warm" if it <= 100 else "main"
        append_metrics(
            folder.metrics_file,
            {
                "iteration": it, "stage": stage, "lr": 3e-4 * (0.5 if it > 300 else 1.0),
                "loss": 10.0 / it, "single": 5.0 / it, "multi": 0.05 / it,
                "valid_share": min(1.0, it / iterations), "median_reprojection_px": 100.0 / it,
                "wall_s": it / 10, "samples": 50,
            },
        )  # fmt: skip
        if it % 200 == 0:  # validation lines, as `train --val-frames` logs them
            append_metrics(
                folder.metrics_file,
                {
                    "iteration": it, "wall_s": it / 10, "val_frames": 2.0,
                    "val_5cm5deg": it / (2.0 * iterations), "val_median_t_m": 2.0 / it,
                    "val_median_r_deg": 100.0 / it, "val_failed": 0.0,
                },
            )  # fmt: skip


def build_world(root: Path, seed: int = 3) -> World:
    images = make_images(root / "data", N_TRAIN + N_TEST, K, seed=seed)
    train, test = images[:N_TRAIN], images[N_TRAIN:]
    scene = SceneData.bare(
        "stand-in", root / "data", truth_frames(train, "train", 0) + truth_frames(test, "test", 100)
    )
    scene_path = save_scene(root / "scene.h5", scene)
    run = root / "run"
    write_run_folder(run, scene_path)
    world = World(
        root, scene_path, run, run / "poses.txt", test, train,
        stand_in_model(test, nan_images=(FAILING,)),
    )  # fmt: skip
    config = LocalizeConfig(model=run, out=world.poses, scene=scene_path, solver_options=OPTIONS)
    localize(config, model_loader=world.load_model)
    return world

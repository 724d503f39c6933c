"""What a run reached: ``TrainResult`` (what train() returns) and config.json's ``result``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from reloc_cli.training.config import TrainConfig
from reloc_cli.training.validation import ValidationResult

if TYPE_CHECKING:
    from reloc_cli.training.setup import TrainingRun


@dataclass(frozen=True)
class TrainResult:
    """What a call to train() did.

    iteration: steps completed in total (a resumed run counts the earlier ones);
    precision: the resolved --precision (fp32 or bf16);
    steps_this_run: steps taken by this call; wall_s / iterations_per_s: this call's
    training time (preloading excluded); final_metrics: means over the last log
    window; interrupted: stopped by Ctrl-C (a checkpoint was written).
    """

    run_dir: Path
    checkpoint: Path
    iteration: int
    steps_this_run: int
    wall_s: float
    iterations_per_s: float
    final_metrics: dict[str, float]
    num_parameters: int
    precision: str
    image_size: tuple[int, int]
    sample_size: tuple[int, int]
    num_train_frames: int
    frames_left_out: int
    interrupted: bool
    checkpoint_iteration: int | None
    config: TrainConfig
    world_size: int = 1  # processes of a data-parallel run; batch_size is per process
    input_note: str | None = None  # how the input height was chosen from the scene (fast)
    depth_note: str | None = None  # the recipe's dense warm start off for this scene
    validation_frames: int = 0  # of num_train_frames, held out for validation (--val-frames)
    last_validation: ValidationResult | None = None  # the latest validation of this call


def result_summary(run: TrainingRun, result: TrainResult) -> dict:
    """What config.json's ``result`` records: steps reached, time, terms, validation."""
    summary = {
        "iterations_done": result.iteration,
        "train_seconds": round(run.train_seconds + run.elapsed_s, 3),
        "precision": result.precision,
        "loss_terms": run.plan.records(time_budget=run.config.optim.minutes is not None),
        "interrupted": result.interrupted,
    }
    if run.best is not None:
        summary["best_validation"] = run.best.to_metrics()
    optim = run.config.optim
    if (
        optim.minutes is None
        and optim.cap_minutes is not None
        and result.iteration < optim.iterations
    ):
        cut = {
            "cap_minutes": optim.cap_minutes,
            "steps_reached": result.iteration,
            "steps_planned": optim.iterations,
        }
        if run.last_validation is not None:
            cut["validation"] = run.last_validation.to_metrics()
        summary["cut_short_by_cap"] = cut
    if result.input_note is not None:
        summary["input_height"] = result.input_note
    if result.depth_note is not None:
        summary["dense_warm_start"] = result.depth_note
    return summary

"""A training run's live state and its setup: ``setup_run(config) -> TrainingRun``.

``setup_run`` loads the scene, chooses the input height from it (``scene_defaults``),
builds the network (its output offset: the mean training camera centre), the Adam
optimiser, the sampler and the validator, and restores all of them from the run
folder's checkpoint on --resume. ``training.loop`` steps the run.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from reloc_cli.devices import adam, resolve_device, resolve_memory_format, resolve_precision
from reloc_cli.errors import CheckpointError, ConfigError
from reloc_cli.losses.options import LossOptions
from reloc_cli.losses.terms import LossPlan
from reloc_cli.model.networks import CoordinateNet, build_network
from reloc_cli.progress import SILENT, ProgressSink, running
from reloc_cli.scene.data import SceneData
from reloc_cli.scene.io import load_scene
from reloc_cli.training import checkpoint as ckpt
from reloc_cli.training import guards
from reloc_cli.training.config import RESUMABLE_CHANGES, TrainConfig, config_changes
from reloc_cli.training.diagnostics import SceneScale, scene_scale
from reloc_cli.training.distributed import Ranks, check_resume
from reloc_cli.training.metrics_log import truncate_after
from reloc_cli.training.run_folder import RunFolder, RunMetadata
from reloc_cli.training.sampler import FrameSampler, StagedSampler
from reloc_cli.training.scene_defaults import HeightChoice, resolve_scene_defaults
from reloc_cli.training.scene_record import SceneRecord, record_scene
from reloc_cli.training.validation import ValidationResult, Validator, validation_frames


@dataclass
class TrainingRun:
    """The live state of a run (what a checkpoint captures)."""

    config: TrainConfig
    plan: LossPlan
    device: torch.device
    net: CoordinateNet
    optimizer: torch.optim.Adam
    sampler: FrameSampler | StagedSampler
    meta: RunMetadata
    loss_options: LossOptions  # config.losses with proxy_depth auto set from the scene
    precision: str = "fp32"  # config.run.precision resolved for the device: fp32 or bf16
    scale: SceneScale | None = None
    height_choice: HeightChoice | None = None  # the input height chosen from the scene
    depth_note: str | None = None  # the dense warm start turned off for the scene
    validator: Validator | None = None
    best: ValidationResult | None = None
    last_validation: ValidationResult | None = None  # this call's latest
    iteration: int = 0
    last_checkpoint: int | None = None
    stepping: bool = False  # inside optimizer.step: the weights are half updated
    train_seconds: float = 0.0  # training wall time of earlier calls (resume)
    elapsed_s: float = 0.0  # training wall time of this call so far
    timings: dict[str, float] = field(default_factory=dict)
    on_checkpoint: Callable[[int], None] | None = None  # called after each checkpoint
    ranks: Ranks = field(default_factory=Ranks)  # one process unless torchrun started several
    model: torch.nn.Module | None = None  # what a step calls: DDP around net with several ranks
    scene_record: SceneRecord | None = None  # config.json's "scene" (training.scene_record)

    @property
    def folder(self) -> RunFolder:
        return RunFolder(Path(self.config.out_dir))

    @property
    def checkpoint_file(self) -> Path:
        return self.folder.checkpoint

    def position(self, iteration: int, elapsed_s: float) -> float:
        """Where the run is in its schedule, 0 to 1: steps, or time with --minutes;
        with --cap-minutes whichever of the two is further along."""
        optim = self.config.optim
        if optim.minutes is not None:
            return (self.train_seconds + elapsed_s) / (60.0 * optim.minutes)
        steps = iteration / optim.iterations
        if optim.cap_minutes is not None:
            return max(steps, (self.train_seconds + elapsed_s) / (60.0 * optim.cap_minutes))
        return steps

    def time_led(self, iteration: int, position: float | None) -> bool:
        """Whether the schedule follows the clock at ``position``: always with --minutes,
        with --cap-minutes once the time is further along than the steps."""
        optim = self.config.optim
        if position is None:
            return False
        if optim.minutes is not None:
            return True
        return optim.cap_minutes is not None and position > iteration / optim.iterations

    @property
    def timed(self) -> bool:
        """A run whose end may come from the clock (--minutes or --cap-minutes)."""
        return self.config.optim.minutes is not None or self.config.optim.cap_minutes is not None

    def stage(self, iteration: int, position: float | None = None) -> str:
        """The loss stage; boundaries are iterations, or, while the clock leads
        (``time_led``), the same fractions of the time budget (``position``)."""
        optim = self.config.optim
        timed = self.time_led(iteration, position)
        return self.plan.stage(position if timed else iteration / optim.iterations)  # type: ignore[arg-type]


def _derived_seeds(seed: int) -> tuple[int, int]:
    """Independent seeds for initialisation and sampling, from one user seed."""
    init, sample = np.random.SeedSequence(seed).spawn(2)
    return int(init.generate_state(1)[0]), int(sample.generate_state(1)[0])


def mean_camera_centre(scene: SceneData) -> tuple[float, float, float]:
    centres = np.stack(
        [scene.frames[int(f)].world_from_cam[:3, 3] for f in scene.split_indices("train")]
    )
    c = centres.mean(axis=0)
    return float(c[0]), float(c[1]), float(c[2])


def _check_run_dir(config: TrainConfig) -> None:
    file = RunFolder(Path(config.out_dir)).checkpoint
    if config.run.resume and not file.is_file():
        raise CheckpointError("nothing to resume: no checkpoint in the run folder", file)
    if not config.run.resume and file.exists():
        raise ConfigError(
            f"the run folder {config.out_dir} already holds a checkpoint; pass --resume to "
            f"continue it or choose another --out"
        )
    if Path(config.out_dir).exists() and not Path(config.out_dir).is_dir():
        raise ConfigError(f"--out {config.out_dir} is a file, expected a folder")


def setup_run(
    config: TrainConfig, progress: ProgressSink = SILENT, ranks: Ranks | None = None
) -> TrainingRun:
    """Load the scene, build the network, optimiser and sampler (resuming if asked).

    progress: task ``loading images`` (one unit a training image decoded). ranks: this
    process's place in a data-parallel run (None: one process)."""
    ranks = ranks or Ranks()
    device = ranks.device(config.run.device)
    _check_run_dir(config)
    scene = load_scene(config.scene_path)
    config, height_choice, depth_note = resolve_scene_defaults(config, scene)
    spec, plan = config.spec, config.loss_plan
    guards.before_training(config, spec, scene, device)  # run folder, covis, memory
    init_seed, sample_seed = _derived_seeds(config.run.seed)
    offset = mean_camera_centre(scene) if len(scene.split_indices("train")) else (0.0, 0.0, 0.0)
    net = build_network(
        config.model.arch,
        output_offset_3=offset,
        generator=init_seed,
        output_scale=config.model.output_scale,
    ).to(device, memory_format=resolve_memory_format(config.run.memory_format, device))
    # multi and photo follow the loss spec; each rank draws the global batch, keeps its slice
    options = dataclasses.replace(
        config.sampler, batch_size=ranks.global_batch_size(config.sampler.batch_size)
    )
    held_out = validation_frames(scene, config.run.val_frames)
    with running(progress, "loading images", len(scene.split_indices("train"))):
        sampler: FrameSampler | StagedSampler = FrameSampler(
            scene, options, device, torch.Generator().manual_seed(sample_seed),
            lambda: progress.update("loading images", advance=1), held_out,
        )  # fmt: skip
    if options.coarse_height is not None:
        coarse_options = dataclasses.replace(
            options, image_height=options.coarse_height, crop_size=None, crops_per_frame=1,
            coarse_height=None,
        )  # fmt: skip
        coarse = FrameSampler(
            scene, coarse_options, device, torch.Generator().manual_seed(sample_seed + 1),
            None, held_out,
        )  # fmt: skip
        sampler = StagedSampler(sampler, coarse, options.coarse_until)
    validator = None
    if len(held_out) and ranks.is_main:
        frames = [scene.frames[int(f)] for f in held_out]
        validator = Validator(frames, sampler.height, device, seed=config.run.seed)
    optim = config.optim
    optimizer = adam(net.parameters(), lr=optim.lr, betas=optim.adam_betas, eps=optim.adam_eps)
    meta = RunMetadata(
        arch=config.model.arch,
        image_height=sampler.height,
        image_width=sampler.width,
        output_offset=offset,
        scene_name=scene.name,
        loss_spec=config.loss,
        num_train_frames=len(sampler.train_index),
    )
    scale = scene_scale(scene, sampler.train_index)
    loss_options = config.losses.for_scene(scale.typical_depth_m)
    precision = resolve_precision(config.run.precision, device)
    run = TrainingRun(config, plan, device, net, optimizer, sampler, meta, loss_options, precision)
    run.scale = scale
    run.height_choice = height_choice
    run.depth_note = depth_note
    run.validator = validator
    run.ranks = ranks
    if ranks.is_main:
        run.scene_record = record_scene(config.scene_path, scene)
    if config.run.resume:
        _restore(run)
    run.model = ranks.wrap(net, device)
    return run


def _warm_start_spans_run(config: TrainConfig) -> bool:
    """The triangulated warm start runs for the whole schedule (as in ``fast``)."""
    return 0 < config.optim.iterations <= config.losses.warm_iterations


def _restore(run: TrainingRun) -> None:
    payload = ckpt.read_checkpoint(run.checkpoint_file, map_location="cpu")
    stored = TrainConfig.from_dict(payload["config"])
    changed = [k for k in config_changes(stored, run.config) if k not in RESUMABLE_CHANGES]
    stored_world = int(payload.get("world_size", 1))
    stored_batch, batch = stored.sampler.batch_size, run.config.sampler.batch_size
    if check_resume(stored_world, stored_batch, run.ranks, batch, run.checkpoint_file):
        changed.remove("batch_size")  # the same global batch on another number of processes
    if (
        "warm_iterations" in changed
        and _warm_start_spans_run(stored)
        and _warm_start_spans_run(run.config)
    ):
        changed.remove("warm_iterations")  # a whole-run warm start stays one for a longer run
    if changed:
        raise ConfigError(
            f"cannot resume with other options than the run was started with: "
            f"{', '.join(changed)} differ (see {run.folder.config_file})"
        )
    meta = RunMetadata.from_dict(payload["meta"])
    if (meta.scene_name, meta.num_train_frames) != (run.meta.scene_name, run.meta.num_train_frames):
        raise ConfigError(
            f"the run was trained on scene {meta.scene_name!r} ({meta.num_train_frames} training "
            f"frames), not on {run.meta.scene_name!r} ({run.meta.num_train_frames})"
        )
    try:
        run.net.load_state_dict(payload["model"], strict=True)
        run.optimizer.load_state_dict(payload["optimizer"])
        run.sampler.load_state_dict(payload["sampler"])
    except (RuntimeError, KeyError, ValueError) as exc:
        raise CheckpointError(
            f"checkpoint does not fit this run (arch {run.config.model.arch!r}): "
            f"{ckpt.mismatch_summary(run.net, payload, exc)}",
            run.checkpoint_file,
        ) from exc
    run.iteration = int(payload["iteration"])
    run.last_checkpoint = run.iteration
    progress = payload.get("progress", {})
    run.train_seconds = float(progress.get("train_seconds", 0.0))
    if "best_val_5cm5deg" in progress:
        run.best = ValidationResult(
            frames=int(progress.get("best_val_frames", 0)),
            within_5cm_5deg=float(progress["best_val_5cm5deg"]),
            median_t_m=float(progress.get("best_val_median_t_m", float("inf"))),
            median_r_deg=float(progress.get("best_val_median_r_deg", float("inf"))),
            failed=int(progress.get("best_val_failed", 0)),
        )
    if run.ranks.is_main:
        truncate_after(run.folder.metrics_file, run.iteration)


def check_before_launch(config: TrainConfig) -> None:
    """What ``setup_run`` checks before it builds anything (the run folder, the scene
    file, the settings against the scene and the device), for ``reloc train --nproc``:
    bad input is one line before N processes start, not one line from each."""
    _check_run_dir(config)
    scene = load_scene(config.scene_path)
    config, _, _ = resolve_scene_defaults(config, scene)
    guards.before_training(config, config.spec, scene, resolve_device(config.run.device))

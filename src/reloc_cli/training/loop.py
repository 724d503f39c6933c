"""The training loop: ``train(config) -> TrainResult``.

One step: draw a batch (``sampler``), predict world coordinates, ``compute_loss``
for the loss spec in the stage the plan (``config.loss_plan``) puts the step in
(``init`` for the first ``init_iterations`` of ``rep+init``, ``warm`` for the warm
start of a +multi loss, else ``main``), backward, Adam step at the schedule's lr (``schedule``).

- Output offset: the network adds the mean training camera centre to its output,
  so an untrained net predicts points near the cameras rather than at the world
  origin, which may be far away (DSAC* does the same without depth).
- Randomness: two torch.Generators derived from ``seed`` (network initialisation
  and sampling); the global RNG is neither seeded nor used. On the CPU with the
  same thread count a run is reproducible bit for bit, and resume is exact.
- ``threads`` sets torch's CPU thread count for the duration of train() only.
- Ctrl-C: the first SIGINT lets the current step finish, writes a checkpoint and
  returns with ``interrupted=True``; a second one stops at once (the last
  checkpoint is kept).
- A NaN or inf loss raises TrainingDiverged before the step is applied; the last
  checkpoint on disk is left as it was. A checkpoint is never written from
  non-finite weights.
- Several processes (torchrun): ``ranks`` (``training.distributed``) slices each
  global batch, averages the metrics, agrees on time and stop, and lets only rank
  0 write and validate.
"""

from __future__ import annotations

import dataclasses
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from reloc_cli.atomic import atomic_path
from reloc_cli.devices import resolve_memory_format, resolve_precision
from reloc_cli.errors import CheckpointError, ConfigError, TrainingDiverged
from reloc_cli.losses.combined import LossOptions, LossPlan, compute_loss
from reloc_cli.model.networks import CoordinateNet, build_network, count_parameters
from reloc_cli.progress import SILENT, ProgressSink, running
from reloc_cli.scene.data import SceneData
from reloc_cli.scene.io import load_scene
from reloc_cli.training import checkpoint as ckpt
from reloc_cli.training import guards
from reloc_cli.training.config import RESUMABLE_CHANGES, TrainConfig, config_changes
from reloc_cli.training.diagnostics import (
    SceneScale,
    prediction_diagnostics,
    scene_scale,
    term_gradient_norms,
)
from reloc_cli.training.distributed import Ranks, check_resume, is_peer_failure
from reloc_cli.training.metrics_log import MetricsWindow, append_metrics, truncate_after
from reloc_cli.training.process import deferred_sigint, torch_threads
from reloc_cli.training.run_folder import RunFolder
from reloc_cli.training.sampler import FrameSampler, StagedSampler
from reloc_cli.training.scene_defaults import HeightChoice, resolve_scene_height
from reloc_cli.training.schedule import learning_rate
from reloc_cli.training.timing import PhaseClock
from reloc_cli.training.validation import ValidationResult, Validator, validation_frames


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


@dataclass
class TrainingRun:
    """The live state of a run (what a checkpoint captures)."""

    config: TrainConfig
    plan: LossPlan
    device: torch.device
    net: CoordinateNet
    optimizer: torch.optim.Adam
    sampler: FrameSampler | StagedSampler
    meta: ckpt.RunMetadata
    loss_options: LossOptions  # config.losses with proxy_depth auto set from the scene
    precision: str = "fp32"  # config.run.precision resolved for the device: fp32 or bf16
    scale: SceneScale | None = None
    height_choice: HeightChoice | None = None  # the input height chosen from the scene
    validator: Validator | None = None
    best: ValidationResult | None = None
    iteration: int = 0
    last_checkpoint: int | None = None
    stepping: bool = False  # inside optimizer.step: the weights are half updated
    train_seconds: float = 0.0  # training wall time of earlier calls (resume)
    elapsed_s: float = 0.0  # training wall time of this call so far
    timings: dict[str, float] = field(default_factory=dict)
    on_checkpoint: Callable[[int], None] | None = None  # called after each checkpoint
    ranks: Ranks = field(default_factory=Ranks)  # one process unless torchrun started several
    model: torch.nn.Module | None = None  # what a step calls: DDP around net with several ranks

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


class _NonFiniteLoss(Exception):
    def __init__(self, value: float, stage: str) -> None:
        super().__init__(value)
        self.value = value
        self.stage = stage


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
    spec, plan = config.spec, config.loss_plan
    device = ranks.device(config.run.device)
    _check_run_dir(config)
    scene = load_scene(config.scene_path)
    config, height_choice = resolve_scene_height(config, scene)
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
    optimizer = torch.optim.Adam(
        net.parameters(), lr=optim.lr, betas=optim.adam_betas, eps=optim.adam_eps
    )
    meta = ckpt.RunMetadata(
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
    run.validator = validator
    run.ranks = ranks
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
    meta = ckpt.RunMetadata.from_dict(payload["meta"])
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


def train_step(
    run: TrainingRun,
    timings: dict[str, float] | None = None,
    position: float | None = None,
    diagnose: bool = False,
) -> dict[str, float]:
    """One optimiser step; returns compute_loss's metrics plus ``lr``.

    ``timings`` (optional) accumulates seconds spent in sample / forward / loss /
    backward / optimizer (the benchmark reads it; synchronises on CUDA).
    ``position``: the run's place in a time-budgeted schedule (``--minutes``).
    ``diagnose``: add ``training.diagnostics``' depth, extent and per-term gradients.
    """
    clock = PhaseClock(run.device, timings)
    it = run.iteration
    timed = run.time_led(it, position)
    lr = learning_rate(run.config.optim, it, position if timed else None)
    for group in run.optimizer.param_groups:
        group["lr"] = lr
    stage = run.stage(it, position)
    batch = run.ranks.shard(run.sampler.sample(position))  # this rank's slice
    clock.lap("sample")
    with torch.autocast(
        device_type=run.device.type,
        dtype=torch.bfloat16,
        enabled=run.precision == "bf16",
    ):
        layout = resolve_memory_format(run.config.run.memory_format, run.device)
        image_B3HW = batch.image_B3HW.contiguous(memory_format=layout)
        net = run.model or run.net  # DDP around run.net with several ranks
        pred_world_B3hw = net(image_B3HW)  # float32: the head opts out of autocast
    clock.lap("forward")
    weighted: dict[str, torch.Tensor] | None = {} if diagnose else None
    loss, metrics = compute_loss(
        run.plan.spec, pred_world_B3hw, batch, run.loss_options, stage, weighted_terms=weighted
    )
    clock.lap("loss")
    if weighted is not None and run.scale is not None:
        metrics.update(prediction_diagnostics(pred_world_B3hw, batch.cam_from_world_B44, run.scale))
        metrics.update(term_gradient_norms(weighted, pred_world_B3hw))
    metrics["loss"] = float(loss.detach())  # the loss this rank backpropagates
    metrics = run.ranks.mean(metrics)  # the global batch's; a NaN on one rank stops all
    value = metrics["loss"]
    if not np.isfinite(value):
        raise _NonFiniteLoss(value, stage)
    run.optimizer.zero_grad(set_to_none=True)
    loss.backward()
    clock.lap("backward")
    clip = run.config.optim.grad_clip_norm
    if clip is not None:
        torch.nn.utils.clip_grad_norm_(run.net.parameters(), clip)
    run.stepping = True
    run.optimizer.step()
    run.iteration = it + 1
    run.stepping = False
    clock.lap("optimizer")
    return {**metrics, "lr": lr}


def save(
    run: TrainingRun, sampler_state: dict[str, torch.Tensor], metrics: dict[str, float]
) -> None:
    """Write run/checkpoint.pt for the current iteration (never from non-finite weights)."""
    for name, tensor in run.net.state_dict().items():
        if tensor.is_floating_point() and not torch.isfinite(tensor).all():
            raise TrainingDiverged(
                f"weights became non-finite ({name}) at iteration {run.iteration}; "
                f"{_kept(run)}; lower --lr"
            )
    if not run.ranks.is_main:  # only rank 0 writes; the others keep the same books
        run.last_checkpoint = run.iteration
        return
    ckpt.save_checkpoint(
        run.checkpoint_file,
        model_state=run.net.state_dict(),
        optimizer_state=run.optimizer.state_dict(),
        sampler_state=sampler_state,
        iteration=run.iteration,
        config=run.config,
        meta=run.meta,
        metrics=metrics,
        progress=_progress_state(run),
        world_size=run.ranks.world_size,
    )
    run.last_checkpoint = run.iteration
    if run.config.run.keep_checkpoints:
        # a copy per checkpoint, for curves of accuracy against training time
        snapshot = run.folder.snapshot_path(run.iteration)
        snapshot.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(snapshot) as tmp:
            shutil.copyfile(run.checkpoint_file, tmp)
    if run.on_checkpoint is not None:
        run.on_checkpoint(run.iteration)


def _progress_state(run: TrainingRun) -> dict[str, float]:
    state = {"train_seconds": run.train_seconds + run.elapsed_s}
    if run.best is not None:
        state.update({f"best_{k}": v for k, v in run.best.to_metrics().items()})
    return state


def _kept(run: TrainingRun) -> str:
    if run.last_checkpoint is None:
        return "no checkpoint had been written yet"
    return f"the last good checkpoint (iteration {run.last_checkpoint}) is kept in {run.checkpoint_file}"


def train(
    config: TrainConfig,
    progress: ProgressSink = SILENT,
    on_checkpoint: Callable[[int], None] | None = None,
    ranks: Ranks | None = None,
) -> TrainResult:
    """Train (or resume) a run; see the module docstring. Raises RelocError subclasses.

    progress: tasks ``loading images`` (``setup_run``) and ``training``: steps out of
    ``config.iterations`` (``done``: the steps of a resumed run), or with a time
    budget per mille of it (info ``budget_minutes``); each update carries the step's
    ``loss`` and ``valid_share``.
    on_checkpoint(iteration): called after each checkpoint is written (the CLI
    draws the training curves there; rank 0 only). ``ranks``: this process's place
    in a data-parallel run (``distributed.joined``); None is one process.
    """
    ranks = ranks or Ranks()
    progress = progress if ranks.is_main else SILENT  # rank 0 shows the bars
    with torch_threads(config.run.threads):
        run = setup_run(config, progress, ranks)
        config = run.config  # with what was derived from the scene (height_from_scene)
        run.on_checkpoint = on_checkpoint
        distributed = ranks.describe(config.sampler.batch_size) if ranks.active else None
        if ranks.is_main:
            run.folder.write_config(config, run.meta, distributed=distributed)
        try:
            result = _loop(run, progress)
        except RuntimeError as exc:
            if ranks.active and is_peer_failure(exc):
                raise ranks.lost(exc, run.iteration, _kept(run)) from exc
            raise
    if ranks.is_main:
        summary = _result_summary(run, result)
        run.folder.write_config(config, run.meta, summary, distributed)
    return result


def _result_summary(run: TrainingRun, result: TrainResult) -> dict:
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
    if result.input_note is not None:
        summary["input_height"] = result.input_note
    return summary


def _finished(run: TrainingRun, position: float) -> bool:
    if run.timed:
        return position >= 1.0
    return run.iteration >= run.config.optim.iterations


def _loop(run: TrainingRun, progress: ProgressSink) -> TrainResult:
    config, every = run.config, run.config.run
    log_path = run.folder.metrics_file
    window, last_means = MetricsWindow(), {}
    start_iteration, interrupted = run.iteration, False
    timed = run.timed
    optim = config.optim
    budget: dict[str, float] = {}
    if optim.minutes is not None:
        budget = {"budget_minutes": optim.minutes}
    elif optim.cap_minutes is not None:  # steps, or the cap's minutes if those come first
        budget = {"budget_minutes": optim.cap_minutes, "budget_steps": optim.iterations}
    total, already = (1000, 0) if timed else (config.optim.iterations, run.iteration)
    t0 = time.perf_counter()
    with deferred_sigint() as sigint, running(progress, "training", total, already, **budget):
        while True:
            run.elapsed_s = time.perf_counter() - t0
            if timed:  # the lr, stage and end follow the time: one clock for all ranks
                run.elapsed_s, _ = run.ranks.agree(run.elapsed_s)
            position = run.position(run.iteration, run.elapsed_s)
            if _finished(run, position):
                break
            _maybe_fold(run, position, log_path)
            sampler_state = run.sampler.state_dict()  # the state before this step's draws
            diagnose = (run.iteration + 1) % every.log_every == 0
            try:
                metrics = train_step(run, position=position, diagnose=diagnose)
            except _NonFiniteLoss as exc:
                raise TrainingDiverged(
                    f"the loss became {exc.value} at iteration {run.iteration + 1} "
                    f"({exc.stage} stage); training stopped, {_kept(run)}. "
                    f"Try a lower --lr or check the scene's poses"
                ) from None
            except KeyboardInterrupt:
                # a second Ctrl-C (or one outside the main thread). Before
                # optimizer.step the weights still match sampler_state; inside it
                # they are half updated and the last checkpoint is kept instead.
                if not run.stepping:
                    save(run, sampler_state, window.means() or last_means)
                interrupted = True
                break
            window.add(metrics)
            # every rank stops after the same step: the largest time, anyone's Ctrl-C
            run.elapsed_s, stop = run.ranks.agree(time.perf_counter() - t0, sigint["stop"])
            position = run.position(run.iteration, run.elapsed_s)
            step = {"done": min(1000, round(1000 * position))} if timed else {"advance": 1}
            shown = {k: metrics[k] for k in ("loss", "valid_share") if k in metrics}
            progress.update("training", **step, **shown)
            done = run.iteration
            last = _finished(run, position)
            if done % every.log_every == 0 or last:
                last_means = _log(log_path, run, window, run.elapsed_s, position)
            validated = _maybe_validate(run, done, last, log_path)
            if done % every.checkpoint_every == 0 or last or validated:
                save(run, run.sampler.state_dict(), last_means)
                if validated and run.best is validated:
                    _copy_best(run)
            out_of_time = (
                every.max_minutes is not None and run.elapsed_s >= 60.0 * every.max_minutes
            )
            if out_of_time:
                if run.last_checkpoint != done:
                    last_means = _log(log_path, run, window, run.elapsed_s, position)
                    save(run, run.sampler.state_dict(), last_means)
                break
            if stop:
                if run.last_checkpoint != done:
                    save(run, run.sampler.state_dict(), window.means() or last_means)
                interrupted = True
                break
    wall = time.perf_counter() - t0
    run.elapsed_s = wall
    steps = run.iteration - start_iteration
    if window.count:
        last_means = window.means()
    return TrainResult(
        run_dir=Path(config.out_dir),
        checkpoint=run.checkpoint_file,
        iteration=run.iteration,
        steps_this_run=steps,
        wall_s=wall,
        iterations_per_s=steps / wall if wall > 0 else 0.0,
        final_metrics=last_means,
        num_parameters=count_parameters(run.net),
        precision=run.precision,
        image_size=(run.sampler.width, run.sampler.height),
        sample_size=run.sampler.sample_size,
        num_train_frames=len(run.sampler.train_index),
        frames_left_out=run.sampler.frames_left_out,
        interrupted=interrupted,
        checkpoint_iteration=run.last_checkpoint,
        config=config,
        world_size=run.ranks.world_size,
        input_note=run.height_choice.describe() if run.height_choice is not None else None,
    )


def _maybe_fold(run: TrainingRun, position: float, log_path: Path) -> None:
    """Fold the validation frames back into training once the schedule passes val_fold_at."""
    fold_at = run.config.run.val_fold_at
    if fold_at is None or run.sampler.folded or position < fold_at:
        return
    run.sampler.fold_in()
    if run.ranks.is_main:
        append_metrics(
            log_path,
            {"iteration": run.iteration, "event": "validation frames folded into training"},
        )


def _maybe_validate(
    run: TrainingRun, done: int, last: bool, log_path: Path
) -> ValidationResult | None:
    """Localize the validation frames every val_every steps (and at the end); keep the best."""
    if run.validator is None or run.sampler.folded:
        return None
    if done % run.config.run.val_every != 0 and not last:
        return None
    result = run.validator(run.net)
    record = {"iteration": done, "wall_s": round(run.elapsed_s, 3), **result.to_metrics()}
    append_metrics(log_path, record)
    if result.better_than(run.best):
        run.best = result
    return result


def _copy_best(run: TrainingRun) -> None:
    with atomic_path(run.folder.best) as tmp:
        shutil.copyfile(run.checkpoint_file, tmp)


def _log(
    path: Path, run: TrainingRun, window: MetricsWindow, wall_s: float, position: float
) -> dict[str, float]:
    means = window.means()
    record = {
        "iteration": run.iteration,
        "stage": run.stage(run.iteration - 1, position),
        "wall_s": round(wall_s, 3),
        "samples": window.count,
        **means,
    }
    if run.ranks.is_main:
        append_metrics(path, record)
    window.reset()
    return means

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

import shutil
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from reloc_cli.atomic import atomic_path
from reloc_cli.devices import resolve_memory_format
from reloc_cli.errors import TrainingDiverged
from reloc_cli.losses.combined import compute_loss
from reloc_cli.model.networks import count_parameters
from reloc_cli.progress import SILENT, ProgressSink, running
from reloc_cli.training import checkpoint as ckpt
from reloc_cli.training.config import TrainConfig
from reloc_cli.training.diagnostics import (
    prediction_diagnostics,
    term_gradient_norms,
)
from reloc_cli.training.distributed import Ranks, is_peer_failure
from reloc_cli.training.metrics_log import MetricsWindow, append_metrics
from reloc_cli.training.process import deferred_sigint, torch_threads
from reloc_cli.training.result import TrainResult, result_summary
from reloc_cli.training.schedule import learning_rate
from reloc_cli.training.setup import TrainingRun, setup_run
from reloc_cli.training.timing import PhaseClock
from reloc_cli.training.validation import ValidationResult


class _NonFiniteLoss(Exception):
    def __init__(self, value: float, stage: str) -> None:
        super().__init__(value)
        self.value = value
        self.stage = stage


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
        scene = run.scene_record.to_dict() if run.scene_record is not None else None
        if ranks.is_main:
            run.folder.write_config(config, run.meta, distributed=distributed, scene=scene)
        try:
            result = _loop(run, progress)
        except RuntimeError as exc:
            if ranks.active and is_peer_failure(exc):
                raise ranks.lost(exc, run.iteration, _kept(run)) from exc
            raise
    if ranks.is_main:
        summary = result_summary(run, result)
        run.folder.write_config(config, run.meta, summary, distributed, scene)
    return result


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
        validation_frames=run.sampler.validation_count,
        interrupted=interrupted,
        checkpoint_iteration=run.last_checkpoint,
        config=config,
        world_size=run.ranks.world_size,
        input_note=run.height_choice.describe() if run.height_choice is not None else None,
        depth_note=run.depth_note,
        last_validation=run.last_validation,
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
    run.last_validation = result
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

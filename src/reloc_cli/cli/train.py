"""`reloc train`: parse options into a TrainConfig, call train(), render a summary."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.table import Table

from reloc_cli.cli.common import console, err_console, handle_errors
from reloc_cli.cli.options import DeviceOption, QuietOption, SceneFileArgument, SeedOption
from reloc_cli.cli.progress import TrainingBars
from reloc_cli.errors import ConfigError, RelocError
from reloc_cli.losses.spec import LOSS_SPEC_HELP, LOSS_SPECS
from reloc_cli.model.networks import ARCHS
from reloc_cli.training.config import RECIPES, build_config, option_default, recipe_overrides
from reloc_cli.training.run_folder import RunFolder

if TYPE_CHECKING:
    from reloc_cli.training.loop import TrainResult

INTERRUPTED_EXIT = 130

_ARCHS_TEXT = "; ".join(f"{name} {info.parameters:,}" for name, info in ARCHS.items())


def _value_text(name: str, value: object, iterations: int | None = None) -> str:
    """An option's value as the help writes it (``crop_size`` (160, 120) -> 160x120)."""
    if value is None or value is False:
        return "off"
    if value is True:
        return "on"
    if name == "crop_size" and isinstance(value, tuple):
        return "x".join(str(v) for v in value)
    if name == "lr_milestones" and isinstance(value, tuple) and iterations is not None:
        return ",".join(_steps(round(m * iterations)) for m in value) + f" of {_steps(iterations)}"
    if isinstance(value, tuple):
        return ",".join(_value_text(name, v) for v in value)
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _steps(n: int) -> str:
    """600000 -> 600K."""
    return f"{n // 1000}K" if n % 1000 == 0 else str(n)


SHORT_RUN_SHARE = 0.5
"""A capped run that reached less than this share of its steps says so in its summary."""


def _iterations_text(done: int, iterations: int, minutes: float | None, cap: float | None) -> str:
    """The summary's iterations row: of the steps asked for, or of the time budget."""
    if minutes is not None:
        return f"{done:,} in a {minutes:g}-minute budget"
    if cap is not None and done < iterations:
        text = f"{done:,} / {iterations:,} (the {cap:g}-minute cap came first"
        if done < iterations * SHORT_RUN_SHARE:
            # docs/results.md, "The defaults at a float32 host's speed": the demo
            # localized 94.2% at half the fast recipe's steps, 12.5% at a quarter
            text += (
                "; with under half its steps the demo localized far worse "
                "(docs/results.md): a larger --cap-minutes runs more"
            )
        return text + ")"
    return f"{done:,} / {iterations:,}"


def _default(name: str, label: str = "default", none: str | None = None) -> str:
    """``(paper: 600000; fast: 9000)``: the option's default (``label`` says whose it is;
    ``none`` words a default of None) and the value of every recipe that sets another,
    all read from training.config, where each is written once."""
    value = option_default(name)
    parts = [f"{label}: {none if value is None and none is not None else _value_text(name, value)}"]
    for recipe in RECIPES:
        preset = recipe_overrides(recipe)
        if name in preset and preset[name] != value:
            iterations = preset.get("iterations") if name == "lr_milestones" else None
            parts.append(f"{recipe}: {_value_text(name, preset[name], iterations)}")
    return "(" + "; ".join(parts) + ")"


def _percent(fractions: tuple[float, ...]) -> str:
    return "/".join(f"{100 * m:g}" for m in fractions) + "%"


_TORCH_DEFAULT = "torch's"
_LR_DECAY = option_default("lr_decay")
_DECAY_TEXT = "halved" if _LR_DECAY == 0.5 else f"multiplied by {_LR_DECAY:g}"
_PAPER_TEXT = (
    f"Adam, lr {option_default('lr'):g} {_DECAY_TEXT} at "
    f"{_percent(option_default('lr_milestones'))} of --iterations "
    f"({_steps(option_default('iterations'))}), batch {option_default('batch_size')}, "
    f"{option_default('image_height')} px high input, random shifts of up to "
    f"{option_default('max_shift')} px, "
    + ("no gradient clipping" if option_default("grad_clip_norm") is None else "gradient clipping")
)

HELP = f"""Train a scene coordinate network from RGB images and poses only.

Defaults are the paper's 7-Scenes settings (--recipe paper): {_PAPER_TEXT}. --recipe paper-cambridge: the paper's Cambridge schedule (450K iterations, lr halved every 50K after 250K). --recipe fast sets a CPU-friendly preset that is not the paper's method (its triangulated warm start supervises with sparse SfM points; see docs/training.md); any option given explicitly wins over the recipe.

The run folder gets checkpoint.pt, config.json and metrics.jsonl. Ctrl-C or SIGTERM (kill, timeout, a job scheduler) finishes the current step and saves a checkpoint (exit code 130); --resume continues the run exactly.

Data-parallel: --nproc N starts N processes on this machine with torchrun (DDP; gloo on the CPU, nccl on CUDA, one GPU per process), or run `torchrun --nproc-per-node N -m reloc_cli train ...` yourself (several machines: docs/training.md). --batch-size is per process: the global batch is N x --batch-size; only rank 0 writes the run folder.

Architectures (output stride 8) and their parameter counts: {_ARCHS_TEXT}.

Example: reloc train scene.h5 --out run/ --loss ang+multi --arch half --image-height 240 --iterations 20000 --device cpu --threads 2
"""


def parse_crop_size(text: str | None) -> tuple[int, int] | None:
    """``160x120`` -> (160, 120) (width x height)."""
    if text is None:
        return None
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise ConfigError(f"--crop-size must look like 160x120 (width x height), got {text!r}")
    return int(parts[0]), int(parts[1])


def register(app: typer.Typer) -> None:
    @app.command("train", help=HELP)
    @handle_errors
    def train_cmd(
        ctx: typer.Context,
        scene: SceneFileArgument,
        out: Annotated[Path, typer.Option("--out", help="Run folder to write.", file_okay=False)],
        loss: Annotated[
            str | None,
            typer.Option(
                "--loss",
                help=f"Loss spec, one of {', '.join(LOSS_SPECS)} ({LOSS_SPEC_HELP}). {_default('loss')}",
            ),
        ] = None,
        arch: Annotated[
            str | None,
            typer.Option(
                "--arch", help=f"Network: {', '.join(ARCHS)}. {_default('arch', 'paper')}"
            ),
        ] = None,
        iterations: Annotated[
            int | None,
            typer.Option(
                "--iterations", help=f"Optimiser steps. {_default('iterations', 'paper')}"
            ),
        ] = None,
        lr: Annotated[
            float | None, typer.Option("--lr", help=f"Learning rate. {_default('lr', 'paper')}")
        ] = None,
        lr_schedule: Annotated[
            str | None,
            typer.Option(
                "--lr-schedule",
                help=f"step ({_DECAY_TEXT} at {_percent(option_default('lr_milestones'))} of "
                f"--iterations, or --lr-milestones) or cosine. {_default('lr_schedule', 'paper')}",
            ),
        ] = None,
        lr_milestones: Annotated[
            str | None,
            typer.Option(
                "--lr-milestones",
                help=f"step schedule: where the lr is multiplied by {_LR_DECAY:g}, as fractions of "
                "--iterations (0.3,0.6) or iteration numbers (180000,360000). "
                f"{_default('lr_milestones', 'paper')}",
            ),
        ] = None,
        grad_clip_norm: Annotated[
            float | None,
            typer.Option(
                "--grad-clip-norm",
                help="Clip the global gradient norm to this value (the paper clips nothing). "
                f"{_default('grad_clip_norm')}",
            ),
        ] = None,
        warmup_iterations: Annotated[
            int | None,
            typer.Option(
                "--warmup-iterations",
                help=f"Linear lr warm-up steps. {_default('warmup_iterations', 'paper')}",
            ),
        ] = None,
        batch_size: Annotated[
            int | None,
            typer.Option(
                "--batch-size", help=f"Frames per step. {_default('batch_size', 'paper')}"
            ),
        ] = None,
        crop_size: Annotated[
            str | None,
            typer.Option(
                "--crop-size",
                help=f"Random crops WxH (multiples of 8), e.g. 160x120. {_default('crop_size', 'paper')}",
            ),
        ] = None,
        crops_per_frame: Annotated[
            int | None,
            typer.Option(
                "--crops-per-frame",
                help=f"Crops per frame per step. {_default('crops_per_frame', 'paper')}",
            ),
        ] = None,
        max_shift: Annotated[
            int | None,
            typer.Option(
                "--max-shift",
                help="Largest random shift of the training images in pixels, each way "
                f"(DSAC++'s augmentation; 0: none). {_default('max_shift', 'paper')}",
            ),
        ] = None,
        augment_scale: Annotated[
            float | None,
            typer.Option(
                "--augment-scale",
                help="Zoom each sample by a factor drawn log-uniformly from [1/A, A], the "
                f"focal length with it (not in the paper; 1: off). {_default('augment_scale', 'paper')}",
            ),
        ] = None,
        augment_rotation: Annotated[
            float | None,
            typer.Option(
                "--augment-rotation",
                help="Rotate each sample's camera about its optical axis by up to this many "
                f"degrees, the pose with it (not in the paper; 0: off). {_default('augment_rotation', 'paper')}",
            ),
        ] = None,
        photo_stride: Annotated[
            int | None,
            typer.Option(
                "--photo-stride",
                help="Input pixels per pixel of the photometric term's images (+photo): 8 "
                "compares at the prediction grid, 4, 2 or 1 finer images against the grid "
                f"upsampled bilinearly (not in the paper). {_default('photo_stride', 'paper')}",
            ),
        ] = None,
        image_height: Annotated[
            int | None,
            typer.Option(
                "--image-height",
                help="Training input height (multiple of 8); K is scaled. "
                f"{_default('image_height', 'paper')}",
            ),
        ] = None,
        height_from_scene: Annotated[
            bool | None,
            typer.Option(
                "--height-from-scene/--fixed-height",
                help="Halve --image-height for a scene with fewer than one corresponded "
                "keypoint per output cell there (the run's summary says which); an explicit "
                f"--image-height fixes it. {_default('height_from_scene', 'paper')}",
            ),
        ] = None,
        coarse_height: Annotated[
            int | None,
            typer.Option(
                "--coarse-height",
                help="Progressive resizing (not in the paper): train on whole images of this "
                "height (multiple of 8) for the first --coarse-until of the schedule, then at "
                f"--image-height. {_default('coarse_height')}",
            ),
        ] = None,
        coarse_until: Annotated[
            float | None,
            typer.Option(
                "--coarse-until",
                help=f"Share of the schedule at --coarse-height. {_default('coarse_until')}",
            ),
        ] = None,
        init_iterations: Annotated[
            int | None,
            typer.Option(
                "--init-iterations",
                help="rep+init: constant-depth steps. "
                f"{_default('init_iterations', none='a third of --iterations')}",
            ),
        ] = None,
        rep_init_handling: Annotated[
            str | None,
            typer.Option(
                "--rep-init-handling",
                help="rep+init after its constant-depth stage: dsacpp (errors clamped at "
                "100 px, gradients at 500 px/m, as DSAC++) or dsacstar (invalid predictions "
                f"pulled to their constant-depth targets). {_default('rep_init_handling')}",
            ),
        ] = None,
        proxy_depth: Annotated[
            str | None,
            typer.Option(
                "--proxy-depth",
                help="Not in the paper: pull predictions behind the camera or run away "
                "along their rays to this depth (metres, or auto: the median depth of the "
                f"scene's triangulated points). {_default('proxy_depth')}",
            ),
        ] = None,
        proxy_bound: Annotated[
            float | None,
            typer.Option(
                "--proxy-bound",
                help="With --proxy-depth: predictions nearer than the proxy depth over this "
                "factor or beyond this factor of it count as invalid (50 catches runaways; "
                f"2-3 is a depth prior from the scene). {_default('proxy_bound')}",
            ),
        ] = None,
        init_depth: Annotated[
            float | None,
            typer.Option(
                "--init-depth",
                help=f"rep+init target depth, metres. {_default('init_depth')}",
            ),
        ] = None,
        lambda_multi: Annotated[
            float | None,
            typer.Option(
                "--lambda-multi",
                help=f"Weight of the multi-view term. {_default('lambda_multi', 'paper')}",
            ),
        ] = None,
        lambda_photo: Annotated[
            float | None,
            typer.Option(
                "--lambda-photo",
                help=f"Weight of the photometric term. {_default('lambda_photo', 'paper')}",
            ),
        ] = None,
        warm_iterations: Annotated[
            int | None,
            typer.Option(
                "--warm-iterations",
                help="Triangulated warm start (not in the paper): first N steps of a +multi loss "
                "also pull keypoint predictions to their points triangulated by prepare. "
                f"{_default('warm_iterations', none='off')}",
            ),
        ] = None,
        lambda_tri: Annotated[
            float | None,
            typer.Option(
                "--lambda-tri",
                help=f"Warm start weight, pixels per metre. {_default('lambda_tri')}",
            ),
        ] = None,
        max_minutes: Annotated[
            float | None,
            typer.Option(
                "--max-minutes",
                help="Stop with a checkpoint after this many minutes of training.",
            ),
        ] = None,
        minutes: Annotated[
            float | None,
            typer.Option(
                "--minutes",
                help="Time budget: run the lr schedule over this many minutes of training "
                f"instead of over --iterations, and stop when it is spent. {_default('minutes')}",
            ),
        ] = None,
        cap_minutes: Annotated[
            float | None,
            typer.Option(
                "--cap-minutes",
                help="Time cap on the --iterations schedule: if the training time runs "
                "ahead of the steps, the lr schedule follows the time and training ends "
                "when this many minutes are spent (dropped when --iterations or --minutes "
                f"is given). {_default('cap_minutes', none='none')}",
            ),
        ] = None,
        val_frames: Annotated[
            int | None,
            typer.Option(
                "--val-frames",
                help="Hold back this many training frames (whole blocks of 5 consecutive "
                "frames) and localize them every --val-every steps; best.pt keeps the best. "
                f"{_default('val_frames')}",
            ),
        ] = None,
        val_every: Annotated[
            int | None,
            typer.Option("--val-every", help=f"Steps between validations. {_default('val_every')}"),
        ] = None,
        val_fold_at: Annotated[
            float | None,
            typer.Option(
                "--val-fold-at",
                help="Fraction of the schedule after which the validation frames join "
                f"training. {_default('val_fold_at', none='never')}",
            ),
        ] = None,
        keep_checkpoints: Annotated[
            bool | None,
            typer.Option(
                "--keep-checkpoints",
                help="Also keep every checkpoint as snapshots/iter-N.pt (accuracy curves).",
            ),
        ] = None,
        output_scale: Annotated[
            float | None,
            typer.Option(
                "--output-scale",
                help=f"Metres per raw network output unit. {_default('output_scale')}",
            ),
        ] = None,
        precision: Annotated[
            str | None,
            typer.Option(
                "--precision",
                help="fp32; bf16: network forward/backward under a bfloat16 autocast "
                "(weights, last layer and losses float32); auto: bf16 where the CPU "
                "(AVX512-BF16, AMX) or GPU runs it natively. "
                f"{_default('precision', 'paper')}",
            ),
        ] = None,
        memory_format: Annotated[
            str | None,
            typer.Option(
                "--memory-format",
                help="Tensor layout: auto (channels_last), channels_last or contiguous; "
                f"only the speed differs. {_default('memory_format')}",
            ),
        ] = None,
        recipe: Annotated[
            str | None,
            typer.Option(
                "--recipe",
                help=f"Preset: {', '.join(RECIPES)}. (default: {option_default('recipe')}; on "
                "--resume: the run's)",
            ),
        ] = None,
        device: DeviceOption = None,  # type: ignore[assignment]
        seed: SeedOption = None,  # type: ignore[assignment]
        threads: Annotated[
            int | None,
            typer.Option(
                "--threads",
                help=f"Torch CPU threads. {_default('threads', none=_TORCH_DEFAULT)}",
            ),
        ] = None,
        log_every: Annotated[
            int | None,
            typer.Option(
                "--log-every",
                help=f"Steps between metrics.jsonl lines. {_default('log_every')}",
            ),
        ] = None,
        checkpoint_every: Annotated[
            int | None,
            typer.Option(
                "--checkpoint-every",
                help=f"Steps between checkpoints. {_default('checkpoint_every')}",
            ),
        ] = None,
        resume: Annotated[
            bool,
            typer.Option("--resume", help="Continue the run in --out (its options unless given)."),
        ] = False,
        plots: Annotated[
            bool,
            typer.Option(
                "--plots/--no-plots",
                help="Write curves.png (loss terms, lr, accuracy) in the run folder at each "
                "checkpoint (needs matplotlib).",
            ),
        ] = True,
        nproc: Annotated[
            int | None,
            typer.Option(
                "--nproc",
                help="Train data-parallel with this many processes on this machine "
                "(starts torchrun; --batch-size is per process). (default: one process)",
            ),
        ] = None,
        dist_timeout: Annotated[
            float,
            typer.Option(
                "--dist-timeout",
                help="Data-parallel runs: seconds a process waits for the others in a "
                "collective before it gives up (must exceed a validation or checkpoint write).",
            ),
        ] = 600.0,
        quiet: QuietOption = False,
    ) -> None:
        from reloc_cli.training.distributed import joined, launched_by_torchrun
        from reloc_cli.training.loop import train

        if nproc is not None and launched_by_torchrun():
            raise ConfigError("--nproc starts torchrun itself; under torchrun leave it out")
        if nproc is not None and nproc < 1:
            raise ConfigError(f"--nproc must be at least 1, got {nproc}")
        config = build_config(
            scene,
            out,
            recipe=recipe,
            resume=resume,
            loss=loss,
            arch=arch,
            iterations=iterations,
            lr=lr,
            lr_schedule=lr_schedule,
            lr_milestones=lr_milestones,
            grad_clip_norm=grad_clip_norm,
            rep_init_handling=rep_init_handling,
            proxy_depth=proxy_depth,
            proxy_bound=proxy_bound,
            warmup_iterations=warmup_iterations,
            batch_size=batch_size,
            crop_size=parse_crop_size(crop_size),
            crops_per_frame=crops_per_frame,
            photo_stride=photo_stride,
            max_shift=max_shift,
            augment_scale=augment_scale,
            augment_rotation=augment_rotation,
            image_height=image_height,
            height_from_scene=height_from_scene,
            coarse_height=coarse_height,
            coarse_until=coarse_until,
            init_iterations=init_iterations,
            init_depth=init_depth,
            lambda_multi=lambda_multi,
            lambda_photo=lambda_photo,
            warm_iterations=warm_iterations,
            lambda_tri=lambda_tri,
            keep_checkpoints=keep_checkpoints or None,
            max_minutes=max_minutes,
            minutes=minutes,
            cap_minutes=cap_minutes,
            val_frames=val_frames,
            val_every=val_every,
            val_fold_at=val_fold_at,
            output_scale=output_scale,
            precision=precision,
            memory_format=memory_format,
            device=device,
            seed=seed,
            threads=threads,
            log_every=log_every,
            checkpoint_every=checkpoint_every,
        )
        if nproc is not None:  # the options are checked once here, then N processes start
            _launch(ctx, nproc, config.run.device, threads, scene, out)
            return
        main = True
        try:
            with joined(config.run.device, dist_timeout) as ranks:
                main = ranks.is_main
                with TrainingBars(enabled=not quiet and main) as progress:
                    result = train(
                        config,
                        progress,
                        on_checkpoint=curves_writer(out, plots),  # called on rank 0 only
                        ranks=ranks,
                    )
        except KeyboardInterrupt:
            if main:
                err_console.print(
                    f"[yellow]interrupted[/]; {RunFolder(out).checkpoint}, if there is one, is "
                    "the last saved state",
                    highlight=False,
                )
            raise typer.Exit(code=INTERRUPTED_EXIT) from None
        if not main:  # rank 0 reports for all
            raise typer.Exit(code=INTERRUPTED_EXIT if result.interrupted else 0)
        console.print(summary_table(result))
        if result.interrupted:
            saved = result.checkpoint_iteration
            again = f" --nproc {result.world_size}" if result.world_size > 1 else ""
            err_console.print(
                f"[yellow]interrupted at iteration {result.iteration}[/]; checkpoint at iteration "
                f"{saved} in {result.checkpoint}; continue with: reloc train {scene} --out {out} "
                f"--resume{again}",
                highlight=False,
                soft_wrap=True,
            )
            raise typer.Exit(code=INTERRUPTED_EXIT)


def curves_writer(run_dir: Path, enabled: bool = True) -> Callable[[int], None] | None:
    """The checkpoint hook that redraws run_dir/curves.png, or None (--no-plots).

    Without matplotlib it says how to install it at the first checkpoint, once; a
    failing plot warns once and training goes on."""
    if not enabled:
        return None
    from reloc_cli.evaluation.plots import INSTALL_HINT, matplotlib_available

    failed = False

    def write(iteration: int) -> None:
        nonlocal failed
        if failed:
            return
        if not matplotlib_available():
            failed = True
            err_console.print(
                f"note: no {RunFolder(run_dir).curves_file}: it needs matplotlib, which is not "
                f"installed: {INSTALL_HINT} (--no-plots silences this)",
                markup=False,
                highlight=False,
                soft_wrap=True,
            )
            return
        from reloc_cli.evaluation.curves import write_training_curves

        try:
            write_training_curves(run_dir)
        except (OSError, ValueError, RuntimeError, RelocError) as exc:
            failed = True
            err_console.print(
                f"warning: could not write {RunFolder(run_dir).curves_file} at iteration "
                f"{iteration} ({exc}); training goes on without it",
                markup=False,
                highlight=False,
                soft_wrap=True,
            )

    return write


def _launch(
    ctx: typer.Context, nproc: int, device: str, threads: int | None, scene: Path, out: Path
) -> None:
    """`--nproc N`: run this command under torchrun with N processes; exit as they did."""
    from reloc_cli.cli.torchrun import given_args, run_torchrun, torchrun_command, torchrun_env
    from reloc_cli.devices import resolve_device

    if resolve_device(device).type == "cuda":
        import torch

        if nproc > torch.cuda.device_count():
            raise ConfigError(
                f"--nproc {nproc} on CUDA needs {nproc} GPUs; torch sees {torch.cuda.device_count()}"
            )
    command = torchrun_command(nproc, ["train", *given_args(ctx, skip=("nproc",))])
    launch = run_torchrun(command, torchrun_env(nproc, threads))
    if launch.code == 0:
        return
    if launch.interrupted:  # rank 0 has said where the checkpoint is
        raise typer.Exit(code=INTERRUPTED_EXIT)
    what = launch.failure or f"torchrun exit code {launch.code}"
    raise RelocError(
        f"data-parallel training failed: {what}; {_last_checkpoint(out)}; continue with: "
        f"reloc train {scene} --out {out} --resume --nproc {nproc}"
    )


def _last_checkpoint(out: Path) -> str:
    from reloc_cli.training.checkpoint import read_checkpoint

    checkpoint = RunFolder(out).checkpoint
    try:
        iteration = int(read_checkpoint(checkpoint)["iteration"])
    except RelocError:
        return "no checkpoint was written"
    return f"the last checkpoint (iteration {iteration}) in {checkpoint} is kept"


def summary_table(result: TrainResult) -> Table:
    """The run's summary as a rich table."""
    c, m = result.config, result.final_metrics
    table = Table(title="reloc train", show_header=False)
    table.add_column("", style="bold")
    table.add_column("")
    w, h = result.image_size
    sw, sh = result.sample_size
    notes = []
    if result.validation_frames:
        notes.append(f"{result.validation_frames} held out for validation")
    if result.frames_left_out:
        notes.append(f"{result.frames_left_out} without neighbours left out")
    frames = f"{result.num_train_frames}" + (f" ({'; '.join(notes)})" if notes else "")
    rows = [
        ("run folder", str(result.run_dir)),
        ("loss / recipe", f"{c.loss} / {c.recipe}"),
        ("network", f"{c.model.arch} ({result.num_parameters:,} parameters, {result.precision})"),
        ("input", f"{w}x{h}" + ("" if (sw, sh) == (w, h) else f", crops {sw}x{sh}")),
        ("training frames", frames),
        (
            "iterations",
            _iterations_text(
                result.iteration, c.optim.iterations, c.optim.minutes, c.optim.cap_minutes
            ),
        ),
        (
            "this run",
            f"{result.steps_this_run:,} steps in {result.wall_s:.1f} s "
            f"({result.iterations_per_s:.2f} it/s)",
        ),
    ]
    if result.input_note:
        rows.append(("input height", f"{result.input_note} (--image-height fixes it)"))
    if "loss" in m:
        rows.append(("final loss", f"{m['loss']:.4g}"))
    if "valid_share" in m:
        rows.append(("valid share", f"{100 * m['valid_share']:.1f}% (in front, within 10 px)"))
    if "median_reprojection_px" in m:
        rows.append(("median reprojection", f"{m['median_reprojection_px']:.1f} px"))
    if result.world_size > 1:
        b = c.sampler.batch_size
        rows.append(
            ("processes", f"{result.world_size} x batch {b} = global batch {result.world_size * b}")
        )
    rows.append(("checkpoint", str(result.checkpoint)))
    for name, value in rows:
        table.add_row(name, value, style=None)
    return table

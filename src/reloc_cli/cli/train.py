"""`reloc train`: options from the config's groups into a TrainConfig, train(), a summary."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated, Any

import typer

from reloc_cli.cli.common import console, err_console, handle_errors
from reloc_cli.cli.fields import with_options
from reloc_cli.cli.options import QuietOption, SceneFileArgument
from reloc_cli.cli.progress import TrainingBars
from reloc_cli.cli.train_summary import curves_writer, summary_table
from reloc_cli.errors import ConfigError
from reloc_cli.losses.options import LossOptions
from reloc_cli.model.archs import ARCHS
from reloc_cli.options import OptionSpec, show, spec_of
from reloc_cli.training.config import RECIPES, TrainConfig, build_config, option_field
from reloc_cli.training.options import ModelOptions, OptimOptions, RunOptions, SamplerOptions
from reloc_cli.training.run_folder import RunFolder

INTERRUPTED_EXIT = 130

_GROUPS = (
    (TrainConfig, "Loss and recipe"),
    (ModelOptions, "Network"),
    (SamplerOptions, "Sampler"),
    (LossOptions, "Loss terms"),
    (OptimOptions, "Optimiser and schedule"),
    (RunOptions, "Run"),
)


def _default(f: dataclasses.Field, spec: OptionSpec) -> str:
    """``(paper: 600000; fast: 16000)``: the default and every recipe that sets another."""
    label = "paper" if spec.paper else "default"
    parts = [f"{label}: {show(spec, f.default)}"]
    for recipe, preset in RECIPES.items():
        if f.name in preset and preset[f.name] != f.default:
            parts.append(f"{recipe}: {show(spec, preset[f.name])}")
    return "(" + "; ".join(parts) + ")"


def _d(name: str) -> str:
    """An option's default as the help writes it."""
    f = option_field(name)
    return show(spec_of(f) or OptionSpec(""), f.default)


HELP = f"""Train a scene coordinate network from RGB images and poses only.

Defaults are the paper's 7-Scenes settings (--recipe paper): Adam, lr {_d("lr")} multiplied by {_d("lr_decay")} at {_d("lr_milestones")} of --iterations ({_d("iterations")}), batch {_d("batch_size")}, {_d("image_height")} px high input, random shifts of up to {_d("max_shift")} px. --recipe paper-cambridge: the paper's Cambridge schedule (450K iterations, lr halved every 50K after 250K). --recipe fast sets a CPU-friendly preset that is not the paper's method (its triangulated warm start supervises with sparse SfM points; docs/training.md); any option given explicitly wins over the recipe.

The run folder gets checkpoint.pt, config.json and metrics.jsonl. Ctrl-C or SIGTERM finishes the current step and saves a checkpoint (exit code 130); --resume continues the run exactly.

Data-parallel: --nproc N starts N processes on this machine with torchrun (DDP), or run `torchrun --nproc-per-node N -m reloc_cli train ...` yourself (docs/training.md). --batch-size is per process; only rank 0 writes the run folder.

Architectures (output stride 8): {"; ".join(f"{a.name}: {a.description}" for a in ARCHS.values())}.

Example: reloc train scene.h5 --out run/ --loss ang+multi --recipe fast
"""


def register(app: typer.Typer) -> None:
    @app.command("train", help=HELP)
    @handle_errors
    @with_options(*_GROUPS, describe_default=_default)
    def train_cmd(
        ctx: typer.Context,
        scene: SceneFileArgument,
        out: Annotated[Path, typer.Option("--out", help="Run folder to write.", file_okay=False)],
        options: dict[str, Any],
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
        from reloc_cli.cli.torchrun import launch_train
        from reloc_cli.training.checkpoint import stored_config
        from reloc_cli.training.distributed import joined, launched_by_torchrun
        from reloc_cli.training.loop import train
        from reloc_cli.training.setup import check_before_launch

        if nproc is not None and launched_by_torchrun():
            raise ConfigError("--nproc starts torchrun itself; under torchrun leave it out")
        if nproc is not None and nproc < 1:
            raise ConfigError(f"--nproc must be at least 1, got {nproc}")
        stored = stored_config(out) if options.get("resume") else None
        config = build_config(scene, out, stored=stored, **options)
        if nproc is not None:  # the options and inputs are checked once here, then N start
            check_before_launch(config)
            launch_train(ctx, nproc, config.run.device, config.run.threads, scene, out)
            return
        main = True
        try:
            with joined(config.run.device, dist_timeout) as ranks:
                main = ranks.is_main
                with TrainingBars(enabled=not quiet and main) as progress:
                    hook = curves_writer(out, plots)  # called on rank 0 only
                    result = train(config, progress, on_checkpoint=hook, ranks=ranks)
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
            again = f" --nproc {result.world_size}" if result.world_size > 1 else ""
            err_console.print(
                f"[yellow]interrupted at iteration {result.iteration}[/]; checkpoint at iteration "
                f"{result.checkpoint_iteration} in {result.checkpoint}; continue with: "
                f"reloc train {scene} --out {out} --resume{again}",
                highlight=False,
                soft_wrap=True,
            )
            raise typer.Exit(code=INTERRUPTED_EXIT)

"""What `reloc train` prints and draws: the summary table and the curves written at checkpoints."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from rich.table import Table

from reloc_cli.cli.common import err_console
from reloc_cli.errors import RelocError
from reloc_cli.evaluation import plots
from reloc_cli.evaluation.curves import write_training_curves
from reloc_cli.training.run_folder import RunFolder

if TYPE_CHECKING:
    from reloc_cli.training.result import TrainResult
    from reloc_cli.training.validation import ValidationResult

SHORT_RUN_SHARE = 0.5
"""A capped run that reached less than this share of its steps says so in its summary."""


def iterations_text(
    done: int,
    iterations: int,
    minutes: float | None,
    cap: float | None,
    validation: ValidationResult | None = None,
) -> str:
    """The summary's iterations row: of the steps asked for, or of the time budget; a
    run the cap cut short says so, with what its validation frames reached then."""
    if minutes is not None:
        return f"{done:,} in a {minutes:g}-minute budget"
    if cap is not None and done < iterations:
        text = f"{done:,} / {iterations:,} (the {cap:g}-minute cap came first"
        if validation is not None:
            text += (
                f"; validation then {100 * validation.within_5cm_5deg:.0f}% within 5cm/5°, "
                f"median {100 * validation.median_t_m:.1f} cm"
            )
        if done < iterations * SHORT_RUN_SHARE:
            # docs/results.md, "The demo": with half the fast recipe's steps or fewer
            # the network's poses fall far from the refinement's reach
            text += "; with under half its steps a network localizes far worse"
        return text + "; a larger --cap-minutes runs more)"
    return f"{done:,} / {iterations:,}"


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
    optim = c.optim
    rows = [
        ("run folder", str(result.run_dir)),
        ("loss / recipe", f"{c.loss} / {c.recipe}"),
        ("network", f"{c.model.arch} ({result.num_parameters:,} parameters, {result.precision})"),
        ("input", f"{w}x{h}" + ("" if (sw, sh) == (w, h) else f", crops {sw}x{sh}")),
        ("training frames", frames),
        (
            "iterations",
            iterations_text(
                result.iteration,
                optim.iterations,
                optim.minutes,
                optim.cap_minutes,
                result.last_validation,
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
    if result.depth_note:
        rows.append(("dense warm start", result.depth_note))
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


def curves_writer(run_dir: Path, enabled: bool = True) -> Callable[[int], None] | None:
    """The checkpoint hook that redraws run_dir/curves.png, or None (--no-plots).

    Without matplotlib it says how to install it at the first checkpoint, once; a
    failing plot warns once and training goes on."""
    if not enabled:
        return None

    failed = False

    def write(iteration: int) -> None:
        nonlocal failed
        if failed:
            return
        if not plots.matplotlib_available():
            failed = True
            err_console.print(
                f"note: no {RunFolder(run_dir).curves_file}: it needs matplotlib, which is not "
                f"installed: {plots.INSTALL_HINT} (--no-plots silences this)",
                markup=False,
                highlight=False,
                soft_wrap=True,
            )
            return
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

"""`reloc localize`: parse options into a LocalizeConfig, call localize(), render a summary."""

from __future__ import annotations

import dataclasses
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.table import Table

from reloc_cli.cli.common import console, handle_errors, loaders
from reloc_cli.cli.fields import default_text, split_options, with_options
from reloc_cli.cli.options import QuietOption
from reloc_cli.cli.progress import LocalizeBars
from reloc_cli.localization.config import SIFT_THRESHOLD_PX, LocalizeConfig
from reloc_cli.options import OptionSpec
from reloc_cli.solver.base import SolverOptions

if TYPE_CHECKING:
    from reloc_cli.localization.summary import LocalizeSummary

HELP = """Estimate the camera pose of images with a trained network and RANSAC.

The network predicts a world coordinate for every 8x8 block of the image, resized to the height the model was trained at (K alike). RANSAC draws --hypotheses P3P hypotheses from sets of 4 correspondences (the fourth checks them), scores each by its inlier count under --threshold pixels of the resized image, and refines the best on its inliers, then on those within a threshold taken from their own residuals (--fixed-refine: not).

Writes one line per image (name qw qx qy qz tx ty tz inliers ms status: cam_from_world, quaternion w first, metres) and a JSON side file <out>.json with the model, solver, options and timings. A frame that cannot be solved is written as failed with its reason.

--method sift runs the classical localizer instead (SIFT of each image matched to the points prepare triangulated, pycolmap PnP-RANSAC), so `reloc report` can show the two side by side.

Examples: reloc localize --scene scene.h5 --split test --model run/ --out poses.txt | reloc localize 'img/*.png' --focal 525 --model run/ --out poses.txt --solver opencv | reloc localize --scene scene.h5 --method sift --out sift.txt | reloc localize new-photos/ --model run/ --out poses.txt (the camera and refinement references of the scene the run was trained on; --camera, --K, --focal and --references override them)
"""


def render_summary(summary: LocalizeSummary) -> Table:
    table = Table(title="reloc localize", show_edge=False)
    for col in ("images", "localized", "not localized", "median network ms", "median solver ms"):
        table.add_column(col, justify="right")
    table.add_row(
        str(summary.num_images),
        str(summary.num_solved),
        str(summary.num_failed),
        f"{summary.median_network_ms:.1f}",
        f"{summary.median_solver_ms:.1f}",
    )
    return table


def _default(f: dataclasses.Field, spec: OptionSpec) -> str:
    text = default_text(f, spec)
    if f.name == "threshold_px":  # the one default that depends on another option
        return text[:-1] + f"; --method sift: {SIFT_THRESHOLD_PX:g})"
    return text


def register(app: typer.Typer) -> None:
    @app.command("localize", help=HELP)
    @handle_errors
    @with_options(
        (LocalizeConfig, "Input and output"), (SolverOptions, "Solver"), describe_default=_default
    )
    def localize_cmd(
        ctx: typer.Context,
        images: Annotated[
            list[str] | None,
            typer.Argument(
                help="Image files, folders or globs (quote globs); or use --scene.",
                show_default=False,
            ),
        ] = None,
        out: Annotated[
            Path, typer.Option("--out", help="Pose file to write.", dir_okay=False)
        ] = ...,  # type: ignore[assignment]
        options: dict[str, Any] | None = None,
        quiet: QuietOption = False,
    ) -> None:
        from reloc_cli.localization.localize import localize

        given = dict(options or {})
        if given.get("method") == "sift" and "threshold_px" not in given:
            given["threshold_px"] = SIFT_THRESHOLD_PX
        solver, rest = split_options(given, SolverOptions)
        config = LocalizeConfig(
            out=out, images=tuple(images or ()), solver_options=SolverOptions(**solver), **rest
        )
        stand_ins = loaders(ctx)
        with LocalizeBars(enabled=not quiet) as progress:
            summary = localize(
                config, progress, model_loader=stand_ins.model, image_loader=stand_ins.image
            )
        if not quiet:
            console.print(render_summary(summary))
            reasons = Counter(f.reason for f in summary.frames if not f.record.ok)
            for reason, n in reasons.most_common():
                console.print(f"  not localized ({reason}): {n}", highlight=False)
        for frame in summary.unreadable:  # named even with -q: the input needs a look
            console.print(
                f"  cannot read {frame.record.name}: {frame.detail} (written as failed)",
                markup=False, highlight=False, soft_wrap=True,
            )  # fmt: skip
        console.print(f"wrote {summary.out} and {summary.side_file}", highlight=False)

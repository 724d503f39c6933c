"""`reloc localize`: parse options into a LocalizeConfig, call localize(), render a summary."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.table import Table

from reloc_cli.cli.common import console, handle_errors, loaders
from reloc_cli.cli.options import DeviceOption, OverwriteOption, QuietOption, SeedOption
from reloc_cli.cli.progress import LocalizeBars
from reloc_cli.solver.base import SOLVERS, SolverOptions

if TYPE_CHECKING:
    from reloc_cli.localization.localize import LocalizeSummary

HELP = """Estimate the camera pose of images with a trained network and RANSAC.

The network predicts a world coordinate for every 8x8 block of the image, resized to the height the model was trained at (K alike). RANSAC draws --hypotheses P3P hypotheses from sets of 4 correspondences (the fourth checks them), scores each by its inlier count under --threshold pixels of the resized image, and refines the best on its inliers, then on those within a threshold taken from their own residuals (--fixed-refine: not).

Writes one line per image (name qw qx qy qz tx ty tz inliers ms status: cam_from_world, quaternion w first, metres) and a JSON side file <out>.json with the model, solver, options and timings. A frame that cannot be solved is written as failed with its reason.

--method sift runs the classical localizer instead (SIFT of each image matched to the points prepare triangulated, pycolmap PnP-RANSAC), so `reloc report` can show the two side by side.

Examples: reloc localize --scene scene.h5 --split test --model run/ --out poses.txt | reloc localize 'img/*.png' --focal 525 --model run/ --out poses.txt --solver opencv | reloc localize --scene scene.h5 --method sift --out sift.txt | reloc localize new-photos/ --camera my-scene/ --model run/ --out poses.txt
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


def register(app: typer.Typer) -> None:
    @app.command("localize", help=HELP)
    @handle_errors
    def localize_cmd(
        ctx: typer.Context,
        images: Annotated[
            list[str] | None,
            typer.Argument(
                help="Image files, folders or globs (quote globs); or use --scene.",
                show_default=False,
            ),
        ] = None,
        model: Annotated[
            Path | None,
            typer.Option(
                "--model",
                help="Run folder (or checkpoint.pt, best.pt) of `reloc train`; "
                "not used by --method sift.",
            ),
        ] = None,
        out: Annotated[
            Path, typer.Option("--out", help="Pose file to write.", dir_okay=False)
        ] = ...,  # type: ignore[assignment]
        scene: Annotated[
            Path | None,
            typer.Option("--scene", help="Scene file of `reloc prepare`.", dir_okay=False),
        ] = None,
        split: Annotated[str, typer.Option("--split", help="Split of --scene.")] = "test",
        focal: Annotated[
            float | None,
            typer.Option(
                "--focal",
                help="Focal length (px) of loose images; principal point at the image centre.",
            ),
        ] = None,
        intrinsics: Annotated[
            str | None, typer.Option("--K", help="fx,fy,cx,cy of loose images (pixels).")
        ] = None,
        method: Annotated[
            str,
            typer.Option(
                "--method",
                help="network: the learned localizer (--model); sift: the classical "
                "SIFT + PnP baseline built from prepare's COLMAP work folder, for comparison.",
            ),
        ] = "network",
        workdir: Annotated[
            Path | None,
            typer.Option(
                "--workdir",
                help="--method sift: prepare's COLMAP work folder (default: the one the "
                "scene file recorded).",
            ),
        ] = None,
        photometric: Annotated[
            bool,
            typer.Option(
                "--photometric/--no-photometric",
                help="Refine each pose by aligning the image to nearby training frames, "
                "with the dense depth prepare computed (not in the paper); on when the "
                "scene (--scene or --references) has it.",
            ),
        ] = True,
        references: Annotated[
            Path | None,
            typer.Option(
                "--references",
                help="Scene file whose training frames refine the poses of loose images "
                "(default: --scene).",
                dir_okay=False,
            ),
        ] = None,
        camera: Annotated[
            Path | None,
            typer.Option(
                "--camera",
                help="Loose images from the camera of a `reloc map` dataset: its "
                "calibration, images undistorted as the map's were.",
                file_okay=False,
            ),
        ] = None,
        solver: Annotated[
            str, typer.Option("--solver", help=f"Pose solver: {', '.join(SOLVERS)}.")
        ] = "ours",
        hypotheses: Annotated[
            int, typer.Option("--hypotheses", help="RANSAC hypotheses (the paper: 256).")
        ] = 256,
        threshold: Annotated[
            float | None,
            typer.Option(
                "--threshold",
                help="Inlier threshold in pixels of the network input, i.e. the image "
                "resized to the model's training height (e.g. 320x240 for the fast "
                "recipe; the paper's 10 px are at 640x480). --method sift: native "
                "pixels. (default: 10; sift: 8)",
            ),
        ] = None,
        refine_rounds: Annotated[
            int,
            typer.Option(
                "--refine-rounds",
                help="Refine / re-collect-inliers rounds after RANSAC (ours).",
            ),
        ] = SolverOptions().refine_rounds,
        early_stop: Annotated[
            bool,
            typer.Option(
                "--early-stop/--no-early-stop",
                help="Stop drawing hypotheses once the best inlier ratio makes more "
                "unlikely to help (ours; --no-early-stop scores all --hypotheses, as "
                "the paper).",
            ),
        ] = SolverOptions().early_stop,
        adaptive_refine: Annotated[
            bool,
            typer.Option(
                "--adaptive-refine/--fixed-refine",
                help="After refining at --threshold, refine again on the correspondences "
                "within 2x the inliers' median residual (ours; not in the paper; "
                "--fixed-refine refines at --threshold only, as the paper).",
            ),
        ] = SolverOptions().adaptive_refine,
        batch_size: Annotated[
            int, typer.Option("--batch-size", help="Images per network forward.")
        ] = 1,
        device: DeviceOption = "auto",
        seed: SeedOption = 0,
        overwrite: OverwriteOption = False,
        quiet: QuietOption = False,
    ) -> None:
        from reloc_cli.localization.inputs import parse_intrinsics
        from reloc_cli.localization.localize import LocalizeConfig, localize
        from reloc_cli.localization.sift_baseline import DEFAULT_THRESHOLD_PX

        if threshold is None:
            threshold = DEFAULT_THRESHOLD_PX if method == "sift" else 10.0

        config = LocalizeConfig(
            model=model,
            out=out,
            images=tuple(images or ()),
            scene=scene,
            split=split,
            focal=focal,
            intrinsics=parse_intrinsics(intrinsics) if intrinsics is not None else None,
            camera=camera,
            solver=solver,
            solver_options=SolverOptions(
                hypotheses=hypotheses,
                threshold_px=threshold,
                refine_rounds=refine_rounds,
                early_stop=early_stop,
                adaptive_refine=adaptive_refine,
            ),
            method=method,
            workdir=workdir,
            photometric=photometric,
            references=references,
            device=device,
            seed=seed,
            batch_size=batch_size,
            overwrite=overwrite,
        )
        given = loaders(ctx)
        with LocalizeBars(enabled=not quiet) as progress:
            summary = localize(config, progress, model_loader=given.model, image_loader=given.image)
        if not quiet:
            console.print(render_summary(summary))
            reasons = Counter(f.reason for f in summary.frames if not f.record.ok)
            for reason, n in reasons.most_common():
                console.print(f"  failed ({reason}): {n}", highlight=False)
        console.print(f"wrote {summary.out} and {summary.side_file}", highlight=False)

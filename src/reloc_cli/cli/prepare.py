"""`reloc prepare`: a dataset folder -> one HDF5 scene file (thin over scene.prepare)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from reloc_cli.cli.common import console, err_console, handle_errors
from reloc_cli.cli.options import DatasetFormatOption, QuietOption
from reloc_cli.cli.progress import prepare_bars
from reloc_cli.scene.tracks import DEFAULT_MAX_OBSERVATIONS

HELP = "\n\n".join(
    [
        "Read a dataset and write everything training and evaluation need into one HDF5 "
        "scene file: the frames (paths, K, poses, splits), neighbour lists for the "
        "photometric loss (training frames of the same sequence within --neighbours frame "
        "numbers), and co-visibility for the multi-view loss: for each training image, its "
        "keypoints whose 3D point other training images see, and where they see it.",
        "Co-visibility comes from COLMAP (SIFT, matching, triangulation with the known poses "
        "held fixed; cached in --workdir and reused when nothing changed), from an existing "
        "model in the dataset (--covis model: a COLMAP model or Cambridge's "
        "reconstruction.nvm), or is left empty (--covis none).",
        "Example: reloc prepare data/chess --out chess.h5 --matcher sequential --neighbours 10",
        "Example: reloc prepare data/KingsCollege --out kings.h5 --covis model --target-height 480",
    ]
)


def _render(summary) -> None:
    for message in summary.messages:
        err_console.print(f"[yellow]note:[/] {escape(message)}", highlight=False, soft_wrap=True)
    table = Table(title=f"Prepared {escape(str(summary.out))}", show_header=False)
    table.add_column("what")
    table.add_column("value", justify="right")
    counts = summary.counts
    table.add_row("frames (train / test)", f"{summary.frames_train} / {summary.frames_test}")
    table.add_row("sequences", str(summary.sequences))
    table.add_row("co-visibility", summary.covis)
    if "sift_keypoints" in counts:
        table.add_row("SIFT keypoints (train)", str(counts["sift_keypoints"]))
        table.add_row("verified image pairs", str(counts.get("verified_pairs", 0)))
    table.add_row("triangulated points kept", str(summary.points))
    table.add_row(
        "keypoints with correspondences / train frame", f"{summary.keypoints_per_train_frame:.1f}"
    )
    table.add_row("observations", str(summary.observations))
    table.add_row(
        "observations dropped (reprojection)",
        str(counts.get("observations_dropped_reprojection", 0)),
    )
    if "dense_frames" in counts:
        table.add_row("training frames with dense depth", str(counts["dense_frames"]))
    for stage, seconds in summary.seconds.items():
        reused = " (reused)" if stage in summary.reused else ""
        table.add_row(f"time: {stage}{reused}", f"{seconds:.1f} s")
    console.print(table)


def register(app: typer.Typer) -> None:
    @app.command("prepare", help=HELP)
    @handle_errors
    def prepare(
        dataset: Annotated[
            Path,
            typer.Argument(
                help="Dataset folder (7-Scenes, Cambridge, COLMAP or DSAC* layout).",
                metavar="DATASET",
                show_default=False,
            ),
        ],
        out: Annotated[
            Path,
            typer.Option(
                "--out",
                "-o",
                help="Scene file to write (a scene file there is replaced atomically; "
                "another file only with --overwrite; a file of the dataset never).",
                dir_okay=False,
                metavar="SCENE.h5",
            ),
        ],
        fmt: DatasetFormatOption = "auto",
        covis: Annotated[
            str, typer.Option("--covis", help="Co-visibility source: colmap, model or none.")
        ] = "colmap",
        matcher: Annotated[
            str,
            typer.Option(
                "--matcher",
                help="COLMAP matching: sequential, spatial, exhaustive, or auto "
                "(exhaustive up to 30 training frames, else sequential + spatial).",
            ),
        ] = "auto",
        neighbours: Annotated[
            int,
            typer.Option(
                "--neighbours", help="Max frame-index distance of photometric neighbours."
            ),
        ] = 10,
        workdir: Annotated[
            Path | None,
            typer.Option(
                "--workdir",
                help="COLMAP database and model (default: <out stem>.colmap beside --out).",
                file_okay=False,
            ),
        ] = None,
        model: Annotated[
            Path | None,
            typer.Option(
                "--model", help="Model for --covis model (default: found in the dataset folder)."
            ),
        ] = None,
        focal: Annotated[
            float | None,
            typer.Option("--focal", help="Reader: override the focal length (pixels)."),
        ] = None,
        target_height: Annotated[
            int | None,
            typer.Option(
                "--target-height",
                help="Reader (Cambridge): frames describe images resized to this height.",
            ),
        ] = None,
        max_train_frames: Annotated[
            int | None,
            typer.Option(
                "--max-train-frames", help="Keep only the first N training frames (quick runs)."
            ),
        ] = None,
        max_observations: Annotated[
            int,
            typer.Option(
                "--max-observations",
                help="Observations kept per keypoint, spread evenly along its track (bounds the file).",
            ),
        ] = DEFAULT_MAX_OBSERVATIONS,
        threads: Annotated[int, typer.Option("--threads", help="CPU threads for COLMAP.")] = 2,
        sift_peak_threshold: Annotated[
            float | None,
            typer.Option(
                "--sift-peak-threshold",
                help="SIFT detection threshold; lower finds more keypoints (denser "
                "co-visibility, slower). (default: COLMAP's 0.0067)",
            ),
        ] = None,
        dense: Annotated[
            bool,
            typer.Option(
                "--dense/--no-dense",
                help="Plane-sweep depth of the training frames from their images and poses, "
                "which `localize` aligns each pose to (not in the paper; needs co-visibility).",
            ),
        ] = True,
        overwrite: Annotated[
            bool,
            typer.Option(
                "--overwrite",
                help="Discard the COLMAP work folder and rebuild it; also replace an --out "
                "file that is not a scene file.",
            ),
        ] = False,
        quiet: QuietOption = False,
    ) -> None:
        from reloc_cli.data.read import ReaderOptions
        from reloc_cli.scene.colmap_steps import ColmapOptions
        from reloc_cli.scene.prepare import PrepareConfig, prepare_scene

        config = PrepareConfig(
            dataset=dataset,
            out=out,
            format=fmt,
            covis=covis,
            model_path=model,
            neighbours=neighbours,
            workdir=workdir,
            overwrite=overwrite,
            reader=ReaderOptions(focal=focal, target_height=target_height),
            colmap=ColmapOptions(
                matcher=matcher, num_threads=threads, peak_threshold=sift_peak_threshold
            ),
            max_train_frames=max_train_frames,
            max_observations=max_observations,
            dense=dense,
        )
        with prepare_bars(enabled=not quiet) as progress:
            summary = prepare_scene(config, progress)
        _render(summary)

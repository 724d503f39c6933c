"""`reloc prepare`: a dataset folder -> one HDF5 scene file (thin over scene.prepare)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from reloc_cli.cli.common import console, err_console, handle_errors
from reloc_cli.cli.fields import split_options, with_options
from reloc_cli.cli.options import QuietOption
from reloc_cli.cli.progress import prepare_bars
from reloc_cli.data.options import ReaderOptions
from reloc_cli.scene.options import ColmapOptions, PrepareConfig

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
    @with_options(
        (PrepareConfig, "Scene file"), (ReaderOptions, "Dataset reader"), (ColmapOptions, "COLMAP")
    )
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
        options: dict[str, Any] | None = None,
        quiet: QuietOption = False,
    ) -> None:
        from reloc_cli.scene.prepare import prepare_scene

        reader, colmap, rest = split_options(options or {}, ReaderOptions, ColmapOptions)
        config = PrepareConfig(
            dataset=dataset,
            out=out,
            reader=ReaderOptions(**reader),
            colmap=ColmapOptions(**colmap),
            **rest,
        )
        with prepare_bars(enabled=not quiet) as progress:
            summary = prepare_scene(config, progress)
        _render(summary)

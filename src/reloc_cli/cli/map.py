"""`reloc map INPUT --out DATASET`: a video or photo folder -> a posed dataset (thin over mapping)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from reloc_cli.cli.common import console, err_console, handle_errors
from reloc_cli.cli.fields import split_options, with_options
from reloc_cli.cli.options import QuietOption
from reloc_cli.cli.progress import map_bars
from reloc_cli.mapping.config import MapConfig, SelectionOptions, SfmOptions

HELP = "\n\n".join(
    [
        "Reconstruct a scene from a video (anything OpenCV reads) or a folder of photos, "
        "with no poses, into a dataset that `reloc prepare` reads: undistorted PINHOLE "
        "images, the COLMAP model (sparse/0), a test split in time blocks "
        "(test_images.txt) and map.json (counts, cameras, units, timings).",
        "Video frames are chosen by measured motion and overlap (the sharpest of each "
        "1/10 s; a frame is kept when the share of the last kept frame's corners still "
        "tracked into view would fall under --keep-overlap), or at a fixed rate (--fps, "
        "--every N); blank and blurred (variance of the Laplacian under --blur-ratio x the "
        "clip's rolling median) frames are dropped, then thinned to --max-frames. The test "
        "split (time blocks) is chosen first and kept out of the map: pycolmap maps the "
        "training frames (SIFT, exhaustive matching up to 60 images, else sequential plus "
        "retrieval by visual words; incremental and, if needed, global mapping; a final "
        "bundle adjustment of the intrinsics), then the test frames are registered into "
        "the finished map, which they do not change; then undistortion. The map checks "
        "itself (pairs against the model, groups that do not connect, scale jumps along "
        "the sequence, reprojection error): a failed check, or fewer than half the "
        "training frames registered, is an error.",
        "Without --scale, --known-distance or --align-to the map is in arbitrary units "
        "and `reloc report` gives errors in map units. Every stage is kept in "
        "DATASET/map-work and a rerun resumes where it stopped.",
        "Example: reloc map walk.mp4 --out my-scene/ --known-distance frame-000012.png "
        "frame-000240.png 2.5",
        "Example: reloc map photos/ --out my-scene/ --camera-model OPENCV --mapper incremental",
        "Example: reloc map photos/ --out my-scene/ --K 495.6,495.5,269.5,169.2",
    ]
)


def render_summary(summary) -> Table:
    meta = summary.meta
    c = meta["counts"]
    model = meta["model"]
    table = Table(title=f"Mapped {escape(str(summary.out))}", show_header=False)
    table.add_column("what")
    table.add_column("value", justify="right")
    if meta["source"]["kind"] == "video":
        table.add_row("frames decoded / sampled", f"{c['decoded']} / {c['candidates']}")
        table.add_row(
            "rejected: blank / blurred / duplicate / thinned",
            f"{c['blank']} / {c['blurred']} / {c['duplicates']} / {c['thinned']}",
        )
    else:
        table.add_row("images / blank", f"{c['decoded']} / {c['blank']}")
    share = 100.0 * meta["registered_share"]
    table.add_row("frames kept / registered", f"{c['kept']} / {c['registered']} ({share:.0f}%)")
    failed = c.get("test_unregistered", 0)
    test = f"{c['test']}" + (f" (+{failed} not registered)" if failed else "")
    table.add_row("train / test (time blocks, registered after)", f"{c['train']} / {test}")
    table.add_row("matcher / pairs verified", f"{model['matcher']} / {c['verified_pairs']}")
    table.add_row("mapper / models found", f"{model['mapper']} / {model['models_found']}")
    table.add_row(
        "points / mean track length", f"{model['points3D']} / {model['mean_track_length']:.2f}"
    )
    table.add_row("mean reprojection error", f"{model['mean_reprojection_error_px']:.2f} px")
    checks = model.get("checks") or {}
    if checks:
        verdict = "passed" if not checks["problems"] else f"{len(checks['problems'])} FAILED"
        table.add_row(
            "checks: pairs off the model / groups",
            f"{checks['pairs_disagreeing']} of {checks['pairs_judged']} / "
            f"{checks['view_graph_groups'][:3]}: {verdict}",
        )
    adjusted = model.get("final_adjustment") or {}
    if adjusted:
        refined = "refined" if adjusted.get("principal_point") else f"kept ({adjusted['reason']})"
        table.add_row("principal point", refined)
    for cam in meta["cameras"]:
        params = ", ".join(f"{v:.4g}" for v in cam["params"])
        table.add_row(
            f"camera {cam['camera_id']} ({cam['images']} images)", f"{cam['model']} {params}"
        )
    scale = meta["scale"]
    units = "metres" if meta["units"] == "metres" else "arbitrary (map units)"
    table.add_row("scale", f"{scale['source']}: {units}")
    if "residuals" in scale:
        r = scale["residuals"]
        table.add_row("alignment residual rms / max", f"{r['rms_m']:.3f} / {r['max_m']:.3f} m")
    cpu = meta.get("cpu_seconds", {})
    for stage, seconds in meta["seconds"].items():
        reused = " (reused)" if stage in meta["reused"] else ""
        table.add_row(f"time: {stage}{reused}", f"{seconds:.1f} s ({cpu.get(stage, 0):.1f} s CPU)")
    return table


def register(app: typer.Typer) -> None:
    @app.command("map", help=HELP)
    @handle_errors
    @with_options(
        (MapConfig, "Cameras, scale and split"),
        (SelectionOptions, "Video frames"),
        (SfmOptions, "COLMAP"),
    )
    def map_cmd(
        input: Annotated[
            Path,
            typer.Argument(
                help="A video file or a folder of images.", metavar="INPUT", show_default=False
            ),
        ],
        out: Annotated[
            Path,
            typer.Option(
                "--out", "-o", help="Dataset folder to write (or resume).", file_okay=False
            ),
        ],
        options: dict[str, Any] | None = None,
        quiet: QuietOption = False,
    ) -> None:
        from reloc_cli.mapping.pipeline import map_scene

        selection, sfm, rest = split_options(options or {}, SelectionOptions, SfmOptions)
        config = MapConfig(
            input=input,
            out=out,
            selection=SelectionOptions(**selection),
            sfm=SfmOptions(**sfm),
            **rest,
        )
        with map_bars(enabled=not quiet) as bars:
            summary = map_scene(config, bars)
        for message in summary.messages:
            err_console.print(
                f"[yellow]note:[/] {escape(message)}", highlight=False, soft_wrap=True
            )
        if not quiet:
            console.print(render_summary(summary))
        console.print(
            f"wrote {summary.out} ({summary.registered} of {summary.kept} frames registered); "
            f"next: reloc prepare {summary.out} --out {Path(summary.out).name or 'scene'}.h5 "
            "--covis model",
            highlight=False,
            soft_wrap=True,
        )

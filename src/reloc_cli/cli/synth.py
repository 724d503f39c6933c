"""`reloc synth OUT`: render a synthetic indoor scene in the 7-Scenes layout."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from reloc_cli.cli.common import console, handle_errors
from reloc_cli.cli.fields import with_options
from reloc_cli.cli.options import OverwriteOption, QuietOption
from reloc_cli.cli.progress import SynthBars
from reloc_cli.synth.config import INFO_FILE, SynthConfig

HELP = """Render a synthetic textured room with exact poses and depth (7-Scenes layout).

Writes OUT/seq-XX/frame-XXXXXX.{color.png,depth.png,pose.txt}, TrainSplit.txt,
TestSplit.txt, intrinsics.txt (3x3 K) and synth.json. Sequences seq-01.. are
the training ones, then the test ones. The same seed gives the same bytes.

Example: reloc synth demo/ --frames 100 --width 320 --height 240 --seed 1
"""


def register(app: typer.Typer) -> None:
    @app.command("synth", help=HELP)
    @handle_errors
    @with_options((SynthConfig, "Scene"))
    def synth(
        out: Annotated[
            Path, typer.Argument(help="Folder to create (refused if it exists and is not empty).")
        ],
        options: dict[str, Any] | None = None,
        overwrite: OverwriteOption = False,
        quiet: QuietOption = False,
    ) -> None:
        from reloc_cli.synth.writer import render_dataset

        config = SynthConfig(**(options or {}))
        started = time.perf_counter()
        with SynthBars(enabled=not quiet) as progress:
            render_dataset(out, config, progress, overwrite=overwrite)
        if not quiet:
            console.print(summary_table(out, time.perf_counter() - started))


def summary_table(out: Path, seconds: float) -> Table:
    """What was written, read back from OUT/synth.json."""
    info = json.loads((out / INFO_FILE).read_text())
    K = info["K"]
    seqs = info["sequences"]
    n_train = sum(s["split"] == "train" for s in seqs)
    frames = sum(s["frames"] for s in seqs)
    stats = info["statistics"]
    near_t = stats["test_to_nearest_train_m"]["median"]
    near_r = stats["test_to_nearest_train_deg"]["median"]
    table = Table(title="reloc synth", show_header=False)
    table.add_column(style="bold")
    table.add_column()
    table.add_row("written to", str(out))
    table.add_row(
        "frames", f"{frames} ({seqs[0]['frames']} per sequence), {frames / seconds:.1f}/s"
    )
    table.add_row("sequences", f"{n_train} train, {len(seqs) - n_train} test")
    table.add_row("resolution", f"{info['width']} x {info['height']}")
    table.add_row(
        "intrinsics",
        f"fx {K[0][0]:.4g}, fy {K[1][1]:.4g}, cx {K[0][2]:.6g}, cy {K[1][2]:.6g}",
    )
    lx, ly, lz = info["room_size_m"]
    table.add_row("room", f"{lx:g} x {ly:g} x {lz:g} m, {len(info['objects'])} objects")
    table.add_row("depth", f"median {stats['depth_m']['median']:.2f} m")
    table.add_row("test to nearest train", f"median {near_t * 100:.1f} cm / {near_r:.1f} deg")
    table.add_row("time", f"{seconds:.1f} s")
    return table

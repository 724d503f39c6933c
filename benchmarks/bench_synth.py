"""The synthetic renderer's speed: scene build time, render and end-to-end frames/s.

Usage: .venv/bin/python benchmarks/bench_synth.py [--frames 20] [--sizes 640x480,320x240]

"render" is render_frame alone; "dataset" is render_dataset (PNG encoding and
pose files included, the scene built beforehand) on 2 train + 1 test sequences,
in a temporary folder; "total s" is the build plus the dataset.
Single process; numbers depend on what else runs on the machine.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

from reloc_cli.synth.config import SynthConfig, intrinsics
from reloc_cli.synth.render import build_scene, render_frame
from reloc_cli.synth.writer import plan_sequences, render_dataset


def measure(width: int, height: int, frames: int) -> dict[str, float]:
    config = SynthConfig(
        width=width, height=height, frames_per_sequence=frames, train_sequences=2, test_sequences=1
    )
    started = time.perf_counter()
    scene = build_scene(config)
    build_s = time.perf_counter() - started
    K = intrinsics(config)
    poses = plan_sequences(config)[0].world_from_cam_F44
    started = time.perf_counter()
    for world_from_cam in poses:
        render_frame(scene, world_from_cam, K, width, height)
    render_fps = len(poses) / (time.perf_counter() - started)
    with tempfile.TemporaryDirectory() as tmp:
        started = time.perf_counter()
        render_dataset(Path(tmp) / "scene", config, scene=scene)
        dataset_s = time.perf_counter() - started
    total = frames * config.total_sequences
    return {
        "build_s": build_s,
        "render_fps": render_fps,
        "dataset_fps": total / dataset_s,
        "dataset_s": dataset_s + build_s,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20, help="frames per sequence")
    parser.add_argument("--sizes", default="640x480,320x240", help="comma-separated WxH")
    args = parser.parse_args()
    table = Table(title=f"reloc synth ({args.frames} frames x 3 sequences)")
    for column in ("size", "scene build s", "render frames/s", "dataset frames/s", "total s"):
        table.add_column(column, justify="right")
    for size in args.sizes.split(","):
        width, height = (int(v) for v in size.lower().split("x"))
        m = measure(width, height, args.frames)
        table.add_row(
            size,
            f"{m['build_s']:.2f}",
            f"{m['render_fps']:.1f}",
            f"{m['dataset_fps']:.1f}",
            f"{m['dataset_s']:.1f}",
        )
    Console().print(table)


if __name__ == "__main__":
    main()

"""Seconds per frame of `prepare` (COLMAP co-visibility) on synthetic 640x480 frames.

Renders a synthetic room (2 training sequences + 1 test sequence; not timed),
runs prepare_scene with sequential matching into a fresh work folder, and prints
the time per stage, seconds per training frame, and the mean number of keypoints
with correspondences per training frame (the paper saw about 1000 per 640x480
image). Target: 0.5 s per frame or less.

    python benchmarks/bench_prepare.py                # 100 training frames (~2 min)
    python benchmarks/bench_prepare.py --frames 200   # the issue's full run (~4 min)
    python benchmarks/bench_prepare.py --data /tmp/bench-room   # keep the rendering
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

from reloc_cli.cli.progress import SynthBars
from reloc_cli.scene.options import ColmapOptions, PrepareConfig
from reloc_cli.scene.prepare import prepare_scene
from reloc_cli.synth.config import SynthConfig
from reloc_cli.synth.writer import INFO_FILE, render_dataset


def _dataset(folder: Path, frames: int, width: int, height: int) -> Path:
    per_sequence = (frames + 1) // 2
    config = SynthConfig(
        width=width,
        height=height,
        frames_per_sequence=per_sequence,
        train_sequences=2,
        test_sequences=1,
        seed=0,
    )
    info = folder / INFO_FILE
    wanted = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(config).items()}
    if info.is_file() and json.loads(info.read_text()).get("config") == wanted:
        return folder  # the same rendering: reuse it
    t0 = time.perf_counter()
    with SynthBars() as progress:
        render_dataset(folder, config, progress, overwrite=True)
    print(
        f"rendered {3 * per_sequence} frames in {time.perf_counter() - t0:.0f} s (not timed below)"
    )
    return folder


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--frames", type=int, default=100, help="training frames (two sequences)")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--matcher", default="sequential")
    parser.add_argument("--max-features", type=int, default=ColmapOptions.max_num_features)
    parser.add_argument(
        "--first-octave", type=int, default=None, help="SIFT first octave (default: auto)"
    )
    parser.add_argument("--overlap", type=int, default=ColmapOptions.sequential_overlap)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--data", type=Path, default=None, help="render into / reuse this folder")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="bench-prepare-") as tmp:
        data = _dataset(args.data or Path(tmp) / "room", args.frames, args.width, args.height)
        colmap = ColmapOptions(
            matcher=args.matcher,
            num_threads=args.threads,
            max_num_features=args.max_features,
            first_octave=args.first_octave,
            sequential_overlap=args.overlap,
        )
        config = PrepareConfig(
            dataset=data,
            out=Path(tmp) / "scene.h5",
            workdir=Path(tmp) / "work",
            colmap=colmap,
            max_train_frames=args.frames,
            overwrite=True,
        )
        cpu0 = time.process_time()  # all threads of this process: fair when the machine is shared
        summary = prepare_scene(config)
        cpu = time.process_time() - cpu0

    n = summary.frames_train
    stages = ", ".join(f"{k} {v:.1f} s" for k, v in summary.seconds.items() if k != "total")
    print(
        f"{n} training frames {args.width}x{args.height}, matcher {args.matcher}, "
        f"max features {args.max_features}, first octave {args.first_octave or 'auto'}, "
        f"overlap {args.overlap}, {args.threads} threads"
    )
    print(f"  stages: {stages}")
    wall = summary.seconds["total"]
    print(
        f"  wall {wall:.1f} s = {wall / n:.3f} s per frame (target <= 0.5); CPU {cpu / n:.3f} s per frame"
    )
    print(
        f"  SIFT keypoints / frame {summary.counts.get('sift_keypoints', 0) / n:.0f}; "
        f"verified pairs {summary.counts.get('verified_pairs', 0)}"
    )
    print(
        f"  keypoints with correspondences / frame {summary.keypoints_per_train_frame:.0f} (paper ~1000); "
        f"points {summary.points}; observations {summary.observations}"
    )


if __name__ == "__main__":
    main()

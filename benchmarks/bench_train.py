"""Training speed: iterations per second per arch and input size, and where a step goes.

For each arch and input size, a scene of random images with synthetic
co-visibility (content does not matter for timing) is trained for a few steps
with ``train_step``; the time is split into sample (data), forward, loss,
backward and optimizer. "outside" is the share of a step spent outside the
network's forward and backward (data + loss + optimiser), which should stay
under 15%.

Usage: python benchmarks/bench_train.py [--steps 3] [--loss ang+multi]
       [--archs dsacpp,dsacstar,half,tiny] [--sizes 640x480,320x240] [--threads 2]
       [--batch-size 1] [--crop-size 160x120 --crops-per-frame 1] [--precisions fp32,bf16]
       [--device cuda]
"""

from __future__ import annotations

import argparse
import itertools
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from reloc_cli.data.frame import Frame
from reloc_cli.geometry import rigid
from reloc_cli.scene.data import CovisibilityTable, SceneData
from reloc_cli.scene.io import save_scene
from reloc_cli.training.config import TrainConfig
from reloc_cli.training.loop import train_step
from reloc_cli.training.setup import setup_run

PARTS = ("sample", "forward", "loss", "backward", "optimizer")


def random_scene(
    folder: Path, width: int, height: int, frames: int = 8, keypoints: int = 2000
) -> Path:
    """Random images, poses on a small arc, keypoints observed in two other frames each."""
    rng = np.random.default_rng(0)
    K = np.array([[0.8 * width, 0, width / 2], [0, 0.8 * width, height / 2], [0, 0, 1]])
    records = []
    for i in range(frames):
        path = folder / f"{i:03d}.png"
        cv2.imwrite(str(path), rng.integers(0, 256, (height, width, 3), dtype=np.uint8))
        world_from_cam = rigid(np.eye(3), [0.05 * i, 0.0, 0.0])
        records.append(
            Frame(f"seq/{i:03d}", path, world_from_cam, K, width, height, "train", "seq", i)
        )
    kp_xy = rng.uniform(0, [width - 1, height - 1], (frames * keypoints, 2)).astype(np.float32)
    obs_frame = np.array(
        [(f + d) % frames for f in range(frames) for _ in range(keypoints) for d in (1, 2)],
        np.int64,
    )
    covis = CovisibilityTable(
        kp_offsets_F1=np.arange(frames + 1, dtype=np.int64) * keypoints,
        kp_xy_N2=kp_xy,
        kp_point_xyz_N3=np.zeros((len(kp_xy), 3), np.float32),
        obs_offsets_N1=np.arange(len(kp_xy) + 1, dtype=np.int64) * 2,
        obs_frame_M=obs_frame,
        obs_xy_M2=np.repeat(kp_xy, 2, axis=0),
    )
    nb_index = np.array(
        [j for i in range(frames) for j in (i - 1, i + 1) if 0 <= j < frames], np.int64
    )
    counts = [sum(1 for j in (i - 1, i + 1) if 0 <= j < frames) for i in range(frames)]
    nb_offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    scene = SceneData("bench", folder, records, nb_offsets, nb_index, covis)
    return save_scene(folder / "scene.h5", scene)


def bench(
    arch: str,
    width: int,
    height: int,
    loss: str,
    steps: int,
    threads: int | None,
    device: str = "cpu",
    **options: Any,
) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        scene_path = random_scene(Path(tmp), width, height)
        config = TrainConfig(
            scene_path=scene_path,
            out_dir=Path(tmp) / "run",
            loss=loss,
            arch=arch,
            image_height=height,
            iterations=steps + 2,
            device=device,
            threads=threads,
            **options,
        )
        previous = torch.get_num_threads()
        if threads is not None:
            torch.set_num_threads(threads)
        try:
            run = setup_run(config)
            for _ in range(2):  # warm-up: allocator, oneDNN primitive caches
                train_step(run)
            timings: dict[str, float] = {}
            t0 = time.perf_counter()
            for _ in range(steps):
                train_step(run, timings)
            wall = time.perf_counter() - t0
        finally:
            torch.set_num_threads(previous)
    network = timings["forward"] + timings["backward"]
    return {
        "it_s": steps / wall,
        "step_s": wall / steps,
        "outside": 1.0 - network / sum(timings.values()),
        **{p: timings[p] / steps for p in PARTS},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3, help="timed steps per configuration")
    parser.add_argument("--loss", default="ang+multi")
    parser.add_argument("--archs", default="dsacpp,dsacstar,half,tiny")
    parser.add_argument("--sizes", default="640x480,320x240")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--batch-size", type=int, default=1, help="frames per step")
    parser.add_argument("--crop-size", default=None, help="WxH crops, e.g. 160x120")
    parser.add_argument("--crops-per-frame", type=int, default=1)
    parser.add_argument("--precisions", default="fp32", help="comma list of fp32, bf16, auto")
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    args = parser.parse_args()
    crop = tuple(int(v) for v in args.crop_size.split("x")) if args.crop_size else None
    options = {
        "batch_size": args.batch_size,
        "crop_size": crop,
        "crops_per_frame": args.crops_per_frame,
    }
    threads = args.threads or torch.get_num_threads()
    print(
        f"loss {args.loss}, batch {args.batch_size}, crops {args.crop_size or 'none'} x "
        f"{args.crops_per_frame}, {args.steps} timed steps, torch threads {threads}, device {args.device}"
    )
    header = (
        f"{'arch':9} {'size':8} {'prec':5} {'it/s':>7} {'s/step':>7} {'outside':>8}  "
        + " ".join(f"{p:>9}" for p in PARTS)
    )
    print(header)
    for size in args.sizes.split(","):
        width, height = (int(v) for v in size.split("x"))
        for arch, precision in itertools.product(args.archs.split(","), args.precisions.split(",")):
            r = bench(
                arch, width, height, args.loss, args.steps, args.threads,
                device=args.device, precision=precision, **options,
            )  # fmt: skip
            parts = " ".join(f"{1000 * r[p]:8.1f}ms" for p in PARTS)
            print(
                f"{arch:9} {size:8} {precision:5} {r['it_s']:7.2f} {r['step_s']:7.3f} {100 * r['outside']:7.1f}%  {parts}",
                flush=True,
            )


if __name__ == "__main__":
    main()

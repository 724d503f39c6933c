"""Data-parallel throughput: steps/s and samples/s on 1 and 2 (or more) ranks.

Each rank count is launched with torchrun (``--standalone``), one thread per rank
(``OMP_NUM_THREADS`` and ``--threads``), on the CPU with gloo or on CUDA with nccl
(one GPU per rank). ``--batch-size`` is per rank, so the global batch grows with
the ranks (weak scaling): ideal scaling doubles samples/s from 1 to 2 ranks at
the same steps/s. Every rank runs what the training loop runs per step
(``train_step``: its slice of the global batch, forward, backward with DDP's
gradient all-reduce, Adam, plus the loop's stop/time agreement); ``--warmup``
steps are left out, then ``--steps`` are timed between two barriers. The scene is
bench_train's random scene (content does not matter for timing).

Usage: python benchmarks/bench_ddp.py [--ranks 1,2] [--arch half] [--size 320x240]
       [--batch-size 2] [--crop-size 160x120] [--loss ang+multi] [--steps 20]
       [--warmup 3] [--device cpu]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

PARTS = ("sample", "forward", "loss", "backward", "optimizer")


def worker(args: argparse.Namespace) -> None:
    """One rank (under torchrun): time the steps, rank 0 prints one JSON line."""
    import torch
    import torch.distributed as dist

    from reloc_cli.training.config import TrainConfig
    from reloc_cli.training.distributed import joined
    from reloc_cli.training.loop import train_step
    from reloc_cli.training.setup import setup_run

    crop = tuple(int(v) for v in args.crop_size.split("x")) if args.crop_size else None
    height = int(args.size.split("x")[1])
    torch.set_num_threads(1 if args.device == "cpu" else torch.get_num_threads())
    with joined(args.device) as ranks:
        config = TrainConfig(
            scene_path=Path(args.scene),
            out_dir=Path(args.scene).parent / f"run-{ranks.world_size}",
            loss=args.loss,
            arch=args.arch,
            image_height=height,
            batch_size=args.batch_size,
            crop_size=crop,
            iterations=args.warmup + args.steps,
            device=args.device,
            threads=1,
        )
        run = setup_run(config, ranks=ranks)
        for _ in range(args.warmup):
            train_step(run)
            ranks.agree(0.0)
        timings: dict[str, float] = {}
        dist.barrier()
        t0 = time.perf_counter()
        for _ in range(args.steps):
            train_step(run, timings)
            ranks.agree(time.perf_counter() - t0)
        dist.barrier()
        wall = time.perf_counter() - t0
        if ranks.is_main:
            samples = run.sampler.samples_per_step  # the global batch's samples
            print(
                "RESULT "
                + json.dumps(
                    {
                        "ranks": ranks.world_size,
                        "steps_s": args.steps / wall,
                        "samples_s": args.steps * samples / wall,
                        "global_samples": samples,
                        **{p: timings.get(p, 0.0) / args.steps for p in PARTS},
                    }
                ),
                flush=True,
            )


def launch(args: argparse.Namespace, ranks: int, scene: Path) -> dict:
    command = [
        sys.executable, "-m", "torch.distributed.run", "--standalone",
        f"--nproc-per-node={ranks}", __file__, "--worker", "--scene", str(scene),
        "--arch", args.arch, "--size", args.size, "--batch-size", str(args.batch_size),
        "--loss", args.loss, "--steps", str(args.steps), "--warmup", str(args.warmup),
        "--device", args.device,
        *(["--crop-size", args.crop_size] if args.crop_size else []),
    ]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(command, env=env, capture_output=True, text=True, check=False)
    for line in done.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[len("RESULT ") :])
    raise SystemExit(f"{ranks} ranks failed:\n{done.stdout}\n{done.stderr}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ranks", default="1,2", help="comma list of rank counts")
    parser.add_argument("--arch", default="half")
    parser.add_argument("--size", default="320x240", help="training input WxH")
    parser.add_argument("--batch-size", type=int, default=2, help="frames per rank per step")
    parser.add_argument("--crop-size", default="160x120")
    parser.add_argument("--loss", default="ang+multi")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--scene", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker(args)
        return
    from bench_train import random_scene

    print(
        f"arch {args.arch}, input {args.size}, crops {args.crop_size or 'none'}, loss {args.loss}, "
        f"batch {args.batch_size} per rank, {args.steps} timed steps after {args.warmup}, "
        f"1 thread per rank, device {args.device}"
    )
    print(
        f"{'ranks':>5} {'global':>6} {'steps/s':>8} {'samples/s':>10} {'scaling':>8}  "
        + " ".join(f"{p:>9}" for p in PARTS)
    )
    width, height = (int(v) for v in args.size.split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        scene = random_scene(Path(tmp), width, height)
        base = None
        for n in (int(v) for v in args.ranks.split(",")):
            r = launch(args, n, scene)
            base = base or r["samples_s"]
            parts = " ".join(f"{1000 * r[p]:7.1f}ms" for p in PARTS)
            print(
                f"{n:5d} {r['global_samples']:6d} {r['steps_s']:8.2f} {r['samples_s']:10.2f} "
                f"{r['samples_s'] / base:7.2f}x  {parts}",
                flush=True,
            )


if __name__ == "__main__":
    main()

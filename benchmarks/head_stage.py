"""Measure the head stage (``training/head.py``) on a finished run, on its validation split.

    python benchmarks/head_stage.py RUN --steps 300,600 --frames 16 --lr 1e-3

Loads RUN's last checkpoint (the run must have been trained with --val-frames),
scores the validation frames as the run left them, then for each setting builds the
feature buffer, trains the head from the checkpoint's weights and scores again.
Prints one row per setting: steps, frames per step, lr, copies, buffer seconds,
head seconds, validation 5cm/5° and medians. Nothing is written to RUN.
"""

from __future__ import annotations

import argparse
import copy
import time
from pathlib import Path

import torch

from reloc_cli.training.checkpoint import stored_config
from reloc_cli.training.config import build_config
from reloc_cli.training.head import HeadOptions, build_buffer, train_head
from reloc_cli.training.setup import setup_run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--steps", default="300")
    parser.add_argument("--frames", default="16")
    parser.add_argument("--lr", default="1e-3")
    parser.add_argument("--copies", default="1")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scene", type=Path, help="the scene file (default: the run's own)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    stored = stored_config(args.run)
    config = build_config(args.scene or stored.scene_path, args.run, resume=True)
    run = setup_run(config)
    if run.validator is None:
        raise SystemExit(f"{args.run}: trained without --val-frames; nothing to score")
    start = copy.deepcopy(run.net.state_dict())
    stage = run.stage(config.optim.iterations - 1, 1.0 - 1e-9)
    before = run.validator(run.net)
    print(f"{args.run}: stage {stage}, iteration {run.iteration}")
    print(
        f"as trained: val {100 * before.within_5cm_5deg:.0f}% "
        f"{100 * before.median_t_m:.1f} cm / {before.median_r_deg:.2f} deg"
    )
    print("steps frames lr copies buffer_s head_s val_5cm5deg median_cm median_deg loss_end")
    for copies in (int(c) for c in args.copies.split(",")):
        gen = torch.Generator().manual_seed(args.seed)
        run.net.load_state_dict(start)
        t0 = time.perf_counter()
        buffer = build_buffer(run.net, run.sampler, copies, gen)
        t_buffer = time.perf_counter() - t0
        for steps in (int(s) for s in args.steps.split(",")):
            for frames in (int(f) for f in args.frames.split(",")):
                for lr in (float(v) for v in args.lr.split(",")):
                    run.net.load_state_dict(start)
                    options = HeadOptions(steps=steps, frames_per_step=frames, lr=lr, copies=copies)
                    t0 = time.perf_counter()
                    metrics = train_head(
                        run.net, run.sampler, buffer, config.spec, run.loss_options, stage,
                        options, torch.Generator().manual_seed(args.seed + 1),
                    )  # fmt: skip
                    t_head = time.perf_counter() - t0
                    after = run.validator(run.net)
                    print(
                        f"{steps} {frames} {lr:g} {copies} {t_buffer:.0f} {t_head:.0f} "
                        f"{100 * after.within_5cm_5deg:.0f}% {100 * after.median_t_m:.1f} "
                        f"{after.median_r_deg:.2f} {metrics.get('loss', float('nan')):.4g}",
                        flush=True,
                    )


if __name__ == "__main__":
    main()

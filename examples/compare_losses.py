"""The paper's claims at CPU scale: train each loss variant on one scene, same budget
and seed, localize the test frames with each, and write a results page.

For each loss (default: rep, rep+init, ang, ang+multi, ang+photo) it trains with the
`fast` recipe's network, input and optimiser but WITHOUT the triangulated warm start
(so that only the paper's losses differ between runs), localizes the test split,
then writes to --results: the side-by-side table of `reloc report`, the training
curves (loss and share of valid predictions against iterations) as a PNG, the
settings, the machine and the wall time.

Usage: python examples/compare_losses.py [--out cmp-out] [--scene scene.h5]
       [--iterations 1500] [--losses rep,rep+init,ang,ang+multi,ang+photo]
       [--results cmp-out/results.md] [--threads 2] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import torch

from reloc_cli.demo_scene import demo_scene
from reloc_cli.evaluation.render import render_report
from reloc_cli.evaluation.report import ReportConfig, build_report
from reloc_cli.localization.localize import LocalizeConfig, localize
from reloc_cli.training.config import build_config
from reloc_cli.training.loop import train


def run_name(loss: str) -> str:
    return loss.replace("+", "-")


def train_and_localize(args: argparse.Namespace, scene: Path, loss: str) -> tuple[Path, float]:
    run = args.out / run_name(loss)
    config = build_config(
        scene,
        run,
        recipe="fast",
        loss=loss,
        iterations=args.iterations,
        warm_iterations=0,  # the paper's losses only
        init_iterations=args.iterations // 3,
        seed=args.seed,
        threads=args.threads,
        device="cpu",
        arch=args.arch,
        log_every=max(1, args.iterations // 30),
        checkpoint_every=args.iterations,
    )
    t0 = time.perf_counter()
    if not (run / "checkpoint.pt").exists():
        train(config, progress=not args.quiet)
    wall = time.perf_counter() - t0
    poses = run / "poses.txt"
    localize(
        LocalizeConfig(model=run, out=poses, scene=scene, seed=args.seed, overwrite=True),
        progress=not args.quiet,
    )
    return poses, wall


def curves(args: argparse.Namespace, losses: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    for loss in losses:
        lines = (args.out / run_name(loss) / "metrics.jsonl").read_text().splitlines()
        records = [json.loads(line) for line in lines]
        it = [r["iteration"] for r in records]
        a.semilogy(it, [r["loss"] for r in records], label=loss)
        b.plot(it, [100 * r["valid_share"] for r in records], label=loss)
    a.set(xlabel="iteration", ylabel="training loss")
    b.set(xlabel="iteration", ylabel="valid predictions (%): in front, within 10 px")
    a.legend()
    b.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("cmp-out"))
    parser.add_argument("--scene", type=Path)
    parser.add_argument("--iterations", type=int, default=1500)
    parser.add_argument("--arch", default="half")
    parser.add_argument("--losses", default="rep,rep+init,ang,ang+multi,ang+photo")
    parser.add_argument("--results", type=Path)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    results = args.results or args.out / "results.md"
    losses = args.losses.split(",")
    t_start = time.perf_counter()
    scene = args.scene or demo_scene(args.out, progress=not args.quiet)
    walls = {}
    for loss in losses:
        _, walls[loss] = train_and_localize(args, scene, loss)
    report = build_report(
        ReportConfig(
            runs=tuple(args.out / run_name(loss) / "poses.txt" for loss in losses),
            scenes=(scene,),
            labels=tuple(losses),
        )
    )
    png = results.with_suffix(".png")
    curves(args, losses, png)
    table = render_report(report, "markdown")
    total = time.perf_counter() - t_start
    text = "\n".join(
        [
            "## Loss variants side by side",
            "",
            f"Scene `{scene}`; network `{args.arch}`, the fast recipe's input, crops and "
            f"optimiser without the warm start, {args.iterations} iterations each, seed "
            f"{args.seed}; `rep+init` spends a third of them on constant-depth targets.",
            f"Machine: {platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__},"
            f" {args.threads} threads. Wall time {total / 60:.1f} min in all; training per "
            "loss: " + ", ".join(f"{k} {v:.0f} s" for k, v in walls.items()) + ".",
            "",
            table,
            f"![training curves]({png.name})",
            "",
        ]
    )
    results.write_text(text)
    print(text)


if __name__ == "__main__":
    main()

"""The paper's claims at CPU scale: train each loss variant on one scene, same budget
and seed, localize the test frames with each, and write a results page.

For each loss (default: rep, rep+init, ang, ang+multi, ang+photo) it trains with a
recipe's input, crops and optimiser (--recipe: `fast`, the default, or `paper`), the
network --arch, and WITHOUT the triangulated warm start (so that only the paper's
losses differ between runs), localizes the test split,
then writes to --results: the side-by-side table of `reloc report`, the training
curves (loss, share of valid predictions, and the median scene-coordinate error of
the test frames against iterations) as a PNG, the settings, the machine and the
wall time. The scene-coordinate error needs depth (a synthetic scene has it); it
is measured on every 5th test frame of eight snapshots per run, never trained on.

Runs already trained in --out are localized again, not retrained, so several calls
with disjoint --losses can train side by side before one call writes the page.

With ``--seeds 0,1`` every loss is trained once per seed (runs in --out/seed-N/), and
the page gives each seed's figures and their mean and spread (max - min).

Usage: python examples/compare_losses.py [--out cmp-out] [--scene scene.h5]
       [--iterations 1500] [--losses rep,rep+init,ang,ang+multi,ang+photo]
       [--results cmp-out/results.md] [--threads 2] [--seeds 0,1] [--lr 3e-4]
       [--image-height 120] [--precision fp32]
       [--recipe paper]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

from reloc_cli.cli.progress import LocalizeBars, TrainingBars, prepare_bars
from reloc_cli.demo_scene import demo_scene
from reloc_cli.devices import PRECISION_CHOICES
from reloc_cli.evaluation.render import render_text
from reloc_cli.evaluation.report import ReportConfig, build_report
from reloc_cli.evaluation.scene_coords import scene_coordinate_errors
from reloc_cli.localization.localize import LocalizeConfig, localize
from reloc_cli.scene.io import load_scene
from reloc_cli.training.checkpoint import load_inference_model
from reloc_cli.training.config import RECIPES, build_config
from reloc_cli.training.loop import train
from reloc_cli.training.run_folder import RunFolder

SNAPSHOTS = 8  # per run, for the scene-coordinate error curve


def run_name(loss: str) -> str:
    return loss.replace("+", "-")


def shared_options(args: argparse.Namespace) -> dict:
    """The options every run of a comparison (and its starting point) has in common."""
    return dict(
        recipe=args.recipe,
        warm_iterations=0,  # the paper's losses only
        seed=args.seed,
        threads=args.threads,
        device="cpu",
        arch=args.arch,
        image_height=args.image_height,
        precision=args.precision,
    )


def train_and_localize(args: argparse.Namespace, scene: Path, loss: str) -> tuple[Path, float]:
    run = args.out / run_name(loss)
    config = build_config(
        scene,
        run,
        **shared_options(args),
        loss=loss,
        iterations=args.iterations,
        init_iterations=args.iterations // 3,
        lr=args.lr,
        log_every=max(1, args.iterations // 30),
        checkpoint_every=max(1, args.iterations // SNAPSHOTS),
        keep_checkpoints=True,
    )
    folder = RunFolder(run)
    if not folder.has_checkpoint():
        with TrainingBars(enabled=not args.quiet) as progress:
            train(config, progress)
    # from the run's own log, so a run trained by an earlier call reports its real time
    wall = float((folder.last_training_metrics() or {})["wall_s"])
    poses = run / "poses.txt"
    with LocalizeBars(enabled=not args.quiet) as progress:
        localize(
            LocalizeConfig(model=run, out=poses, scene=scene, seed=args.seed, overwrite=True),
            progress,
        )
    return poses, wall


def coordinate_errors(run: Path, scene: Path) -> dict[int, float]:
    """Iteration -> median scene-coordinate error (m) of every 5th test frame, per snapshot.

    Empty when the test frames have no depth."""
    frames = [f for f in load_scene(scene).frames if f.split == "test"][::5]
    if not frames or any(f.depth_path is None for f in frames):
        return {}
    errors = {}
    for snapshot in RunFolder(run).snapshots():
        model = load_inference_model(snapshot.path, torch.device("cpu"))
        errors[model.iteration] = float(
            np.median(scene_coordinate_errors(model, frames, torch.device("cpu")))
        )
    return errors


def start_error(args: argparse.Namespace, scene: Path) -> float | None:
    """The error of the shared initial weights (same seed for every run), after one
    `ang` step at the warm-up's tiny learning rate."""
    run = args.out / "start"
    config = build_config(
        scene, run, **shared_options(args), loss="ang", iterations=1, checkpoint_every=1,
        keep_checkpoints=True,
    )  # fmt: skip
    if not RunFolder(run).has_checkpoint():
        train(config)
    return next(iter(coordinate_errors(run, scene).values()), None)


def curves(
    args: argparse.Namespace, losses: list[str], errors: dict[str, dict[int, float]], path: Path
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b, c) = plt.subplots(1, 3, figsize=(15, 4))
    for loss in losses:
        records = [r for r in RunFolder(args.out / run_name(loss)).metrics() if "loss" in r]
        it = [r["iteration"] for r in records]
        a.semilogy(it, [r["loss"] for r in records], label=loss)
        b.plot(it, [100 * r["valid_share"] for r in records], label=loss)
        if errors.get(loss):
            c.semilogy(list(errors[loss]), list(errors[loss].values()), "o-", label=loss)
    a.set(xlabel="iteration", ylabel="training loss")
    b.set(xlabel="iteration", ylabel="valid predictions (%): in front, within 10 px")
    c.set(xlabel="iteration", ylabel="median scene-coordinate error, test (m)")
    for axis in (a, b, c):
        axis.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def seed_summary(
    losses: list[str], per_seed: dict[int, object], errors: dict[int, dict[str, dict[int, float]]]
) -> list[str]:
    """Markdown rows: each seed's 5cm/5° and final coordinate error, their mean and spread."""
    seeds = sorted(per_seed)
    head = (
        "| loss | "
        + " | ".join(f"5cm/5° seed {s}" for s in seeds)
        + " | mean | spread | "
        + " | ".join(f"coord err seed {s}" for s in seeds)
        + " | mean | spread |"
    )
    rows = [head, "|---" * (2 * len(seeds) + 5) + "|"]
    for i, loss in enumerate(losses):
        shares = [per_seed[s].runs[i].summary.complete.within_pct(0) for s in seeds]  # type: ignore[attr-defined]
        finals = [list(errors[s][loss].values())[-1] for s in seeds if errors[s].get(loss)]
        if len(finals) == len(seeds):
            coords = " | ".join(f"{e:.3g} m" for e in finals)
            coords += f" | {np.mean(finals):.3g} m | {max(finals) - min(finals):.3g} m"
        else:
            coords = " | ".join("—" for _ in range(len(seeds) + 2))
        cells = " | ".join(f"{v:.1f}%" for v in shares)
        rows.append(
            f"| {loss} | {cells} | {np.mean(shares):.1f}% | {max(shares) - min(shares):.1f} | "
            f"{coords} |"
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("cmp-out"))
    parser.add_argument("--scene", type=Path)
    parser.add_argument("--iterations", type=int, default=1500)
    parser.add_argument("--arch", default="half")
    parser.add_argument(
        "--recipe",
        default="fast",
        choices=RECIPES,
        help="fast (default) or paper: input, crops, optimiser",
    )
    parser.add_argument("--lr", type=float, help="peak learning rate (default: the recipe's)")
    parser.add_argument(
        "--image-height", type=int, help="network input height (default: the recipe's)"
    )
    parser.add_argument(
        "--precision",
        default="auto",
        choices=PRECISION_CHOICES,
        help="auto (bf16 where fast), fp32 or bf16",
    )
    parser.add_argument("--losses", default="rep,rep+init,ang,ang+multi,ang+photo")
    parser.add_argument("--results", type=Path)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0, help="one seed (runs in --out)")
    parser.add_argument("--seeds", help="several seeds, e.g. 0,1 (runs in --out/seed-N)")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    results = args.results or args.out / "results.md"
    losses = args.losses.split(",")
    t_start = time.perf_counter()
    scene = args.scene
    if scene is None:
        with prepare_bars(enabled=not args.quiet) as progress:
            scene = demo_scene(args.out, progress)
    seeds = [int(s) for s in args.seeds.split(",")] if args.seeds else [args.seed]
    root = args.out
    reports, all_errors, walls = {}, {}, {}
    for seed in seeds:
        args.seed = seed
        args.out = root / f"seed-{seed}" if args.seeds else root
        args.out.mkdir(parents=True, exist_ok=True)
        for loss in losses:
            _, walls[(seed, loss)] = train_and_localize(args, scene, loss)
        reports[seed] = build_report(
            ReportConfig(
                runs=tuple(args.out / run_name(loss) / "poses.txt" for loss in losses),
                scenes=(scene,),
                labels=tuple(losses),
            )
        )
        all_errors[seed] = {
            loss: coordinate_errors(args.out / run_name(loss), scene) for loss in losses
        }
    # the last seed's runs give the curves and the detailed tables
    report, errors = reports[seeds[-1]], all_errors[seeds[-1]]
    start = start_error(args, scene)
    png = results.with_suffix(".png")
    curves(args, losses, errors, png)
    table = render_text(report, "markdown")
    coord_rows = [
        "| loss | " + " | ".join(f"iter {i}" for i in next(iter(errors.values()), {})) + " |",
    ]
    coord_rows.append("|---" * (len(coord_rows[0].split("|")) - 2) + "|")
    coord_rows += [
        f"| {loss} | " + " | ".join(f"{e:.3g} m" for e in errors[loss].values()) + " |"
        for loss in losses
        if errors[loss]
    ]
    total = time.perf_counter() - t_start
    changed = [
        f"lr {args.lr:g}" if args.lr else "",
        f"input height {args.image_height}" if args.image_height else "",
        f"precision {args.precision}" if args.precision != "auto" else "",
    ]
    overrides = " (but " + ", ".join(c for c in changed if c) + ")" if any(changed) else ""
    text = "\n".join(
        [
            "## Loss variants side by side",
            "",
            f"Scene `{scene}`; network `{args.arch}`, the {args.recipe} recipe's input, crops and "
            f"optimiser without the warm start{overrides}, {args.iterations} iterations each, "
            f"seeds {', '.join(map(str, seeds))}; `rep+init` spends a third of them on "
            "constant-depth targets.",
            f"Machine: {platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__},"
            f" {args.threads} threads. This call took {total / 60:.1f} min; training time per "
            "run, from each run's log: "
            + ", ".join(f"{k[1]} (seed {k[0]}) {v:.0f} s" for k, v in walls.items())
            + ".",
            "",
            "Within 5cm/5° per seed, mean and spread:" if len(seeds) > 1 else "",
            "",
            *(seed_summary(losses, reports, all_errors) if len(seeds) > 1 else []),
            "",
            f"Seed {seeds[-1]} in detail:",
            "",
            table,
            "Median scene-coordinate error of the test frames (every 5th; against the "
            "synthetic depth, which training never sees) at each snapshot:",
            "",
            *(coord_rows if any(errors.values()) else ["(no depth: not measured)"]),
            "",
            f"At the start (the initial weights of seed {seeds[-1]}): {start:.3g} m."
            if start is not None
            else "",
            "",
            f"![training curves]({png.name})",
            "",
        ]
    )
    results.write_text(text)
    print(text)


if __name__ == "__main__":
    main()

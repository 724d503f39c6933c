"""Time to accuracy: test 5cm/5° share against training wall-clock time, per recipe.

Trains each recipe on the same prepared scene (the demo's synthetic scene by
default, rendered and prepared into --out when --scene is not given), keeps a
snapshot every --snapshot-every steps, then localizes the test split with each
snapshot nearest below the fixed wall-clock points and reports the 5cm/5° share,
the median pose errors and the median scene-coordinate error (the synthetic depth
is used only to measure; training never sees it).

Usage: python benchmarks/time_to_accuracy.py [--scene scene.h5] [--out tta/]
       [--recipes paper,fast,fast-paper-losses] [--minutes 15] [--points 1,2,5,10,15]
       [--loss ang+multi] [--threads 2] [--markdown results-section.md] [--plot curves.png]
       [--snapshot-every paper=10,fast=250] [--test-stride paper=4,fast=1]
       [--schedule time|steps]

A recipe name is `paper`, `fast`, or a variant: `fast-paper-losses` is the fast
recipe without its triangulated warm start (the paper's losses alone, with the fast
recipe's input and optimiser); `fast-paper-losses-bound` adds the scene's depth band
(`--proxy-depth auto --proxy-bound 3`, not in the paper: a prior of one number from
the SfM points, no per-point supervision) at lr 3e-4. ``--schedule time`` (the default) gives every recipe
the time budget as its schedule (``--minutes``: lr decay over wall time), ``steps``
keeps each recipe's own --iterations schedule and stops it after --minutes.
The scene may be any prepared scene with test depth (the synthetic demo's or
hololens-cafe's) for the scene-coordinate error; without depth that column is nan.

--snapshot-every and --test-stride take one number for all recipes or one per
recipe: the paper's full-size net makes about ten steps a minute here and needs
about 2 s per test frame, so it is snapshotted more often and may be evaluated on
every k-th test frame (the table says how many frames each row used).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scoring import score_test_split  # benchmarks/scoring.py, beside this script

from reloc_cli.cli.progress import TrainingBars
from reloc_cli.demo_scene import demo_scene
from reloc_cli.training.config import build_config
from reloc_cli.training.loop import train
from reloc_cli.training.run_folder import RunFolder


@dataclass(frozen=True)
class Point:
    recipe: str
    minutes: float
    iteration: int
    test_frames: int
    within_5: float  # share of test frames within 5 cm and 5 degrees
    median_t_m: float
    median_r_deg: float
    median_scene_coord_m: float


def wall_at_iteration(run: Path) -> dict[int, float]:
    records = RunFolder(run).metrics()
    return {int(d["iteration"]): float(d["wall_s"]) for d in records if "wall_s" in d}


def per_recipe(spec: str, recipe: str) -> int:
    """'250' for every recipe, or 'paper=10,fast=250'."""
    if "=" not in spec:
        return int(spec)
    values = dict(item.split("=", 1) for item in spec.split(","))
    if recipe not in values:
        recipe = VARIANTS.get(recipe, (recipe, {}))[0]  # a variant takes its recipe's value
    if recipe not in values:
        raise SystemExit(f"error: no value for recipe {recipe!r} in {spec!r}")
    return int(values[recipe])


VARIANTS = {
    "fast-paper-losses": ("fast", {"warm_iterations": 0}),
    "fast-paper-losses-bound": (
        "fast",
        {"warm_iterations": 0, "proxy_depth": "auto", "proxy_bound": 3.0, "lr": 3e-4},
    ),
}
"""Recipe variants: name -> (recipe, options)."""


def run_recipe(args: argparse.Namespace, scene: Path, recipe: str) -> list[Point]:
    run = args.out / f"run-{recipe}"
    base, extra = VARIANTS.get(recipe, (recipe, {}))
    budget = {"minutes": args.minutes} if args.schedule == "time" else {"max_minutes": args.minutes}
    config = build_config(
        scene,
        run,
        recipe=base,
        loss=args.loss,
        threads=args.threads,
        device="cpu",
        keep_checkpoints=True,
        checkpoint_every=per_recipe(args.snapshot_every, recipe),
        log_every=min(per_recipe(args.snapshot_every, recipe), 50),
        **budget,
        **extra,
    )
    if not RunFolder(run).has_checkpoint():
        with TrainingBars() as progress:
            train(config, progress)
    walls = wall_at_iteration(run)
    snapshots = RunFolder(run).snapshots()
    points = []
    for minutes in args.points:
        eligible = [s for s in snapshots if walls.get(s.iteration, 1e18) <= 60 * minutes]
        if not eligible:
            continue
        snap = eligible[-1]
        stride = per_recipe(args.test_stride, recipe)
        poses = run / "eval" / f"{snap.path.stem}.txt"
        sc = score_test_split(snap.path, scene, poses, every=stride)
        within, t, r, coord = (
            sc.within_5_pct / 100,
            sc.median_t_m,
            sc.median_r_deg,
            sc.median_coord_m,
        )
        points.append(Point(recipe, minutes, snap.iteration, sc.test_frames, within, t, r, coord))
        print(
            f"{recipe:6s} {minutes:5.1f} min  iter {points[-1].iteration:6d}  "
            f"5cm/5°: {within:6.1%}  t {t * 100:7.1f} cm  R {r:6.2f}°  coord {coord:.3f} m"
        )
    return points


def _median(value: float, unit: str, digits: int) -> str:
    # the median over all frames is infinite when half of them failed
    return f"{value:.{digits}f}{' ' if unit == 'cm' else ''}{unit}" if np.isfinite(value) else "—"


def markdown(points: list[Point]) -> str:
    rows = [
        "| recipe | minutes | iterations | test frames | 5cm/5° | median t | median R "
        "| median coord err |",
        "|---|---|---|---|---|---|---|---|",
    ]
    rows += [
        f"| {p.recipe} | {p.minutes:g} | {p.iteration} | {p.test_frames} | {p.within_5:.1%} | "
        f"{_median(p.median_t_m * 100, 'cm', 1)} | {_median(p.median_r_deg, '°', 2)} | "
        f"{p.median_scene_coord_m:.3f} m |"
        for p in points
    ]
    return "\n".join(rows) + "\n"


def plot(points: list[Point], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for recipe in sorted({p.recipe for p in points}):
        ps = [p for p in points if p.recipe == recipe]
        a.plot([p.minutes for p in ps], [100 * p.within_5 for p in ps], "o-", label=recipe)
        b.semilogy(
            [p.minutes for p in ps], [p.median_scene_coord_m for p in ps], "o-", label=recipe
        )
    a.set(xlabel="training minutes (this machine)", ylabel="test frames within 5cm/5° (%)")
    b.set(xlabel="training minutes (this machine)", ylabel="median scene-coordinate error (m)")
    a.legend()
    b.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", type=Path)
    parser.add_argument("--out", type=Path, default=Path("tta-out"))
    parser.add_argument("--recipes", default="paper,fast")
    parser.add_argument("--loss", default="ang+multi")
    parser.add_argument("--minutes", type=float, default=15.0)
    parser.add_argument("--points", default="1,2,5,10,15")
    parser.add_argument("--snapshot-every", default="paper=10,fast=250")
    parser.add_argument("--test-stride", default="paper=4,fast=1")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--schedule", choices=("time", "steps"), default="time")
    parser.add_argument("--markdown", type=Path)
    parser.add_argument("--plot", type=Path)
    args = parser.parse_args()
    args.points = [float(p) for p in args.points.split(",") if float(p) <= args.minutes]
    args.out.mkdir(parents=True, exist_ok=True)
    scene = args.scene or demo_scene(args.out)
    points = [p for r in args.recipes.split(",") for p in run_recipe(args, scene, r)]
    print(markdown(points))
    if args.markdown:
        args.markdown.write_text(markdown(points))
    if args.plot:
        plot(points, args.plot)


if __name__ == "__main__":
    main()

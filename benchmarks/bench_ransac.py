"""Our RANSAC next to cv2.solvePnPRansac (USAC) and pycolmap, on identical data.

For each outlier ratio, ``--trials`` problems of 4800 correspondences (an 80x60
grid's worth, 640x480, fx != fy, off-centre principal point, 1-6 m depth, 0.5 px
noise) are drawn once; every solver solves every problem with the same options
(256 hypotheses / iterations, 10 px). Solvers run interleaved per problem, so a
load spike on this shared machine hits them all alike. Reported: median and p90
time, the fastest problem's time (min: the least disturbed by other jobs), success
(< 1 cm and < 0.1 deg), median translation / rotation error, and
time ratios against ours ("paper" is ours without early stopping: exactly
256 hypotheses pass the fourth-point check, or 2048 sets were drawn).

On a machine shared with other jobs, run with OPENBLAS_NUM_THREADS=1: a
multi-threaded BLAS waiting for busy cores slows the small GEMMs of our scoring.

Usage: python benchmarks/bench_ransac.py [--trials 20] [--outliers 0.5,0.8] [--noise 0.5]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from reloc_cli.geometry import pose_errors
from reloc_cli.solver import SolverOptions, solve_pose

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the shared PnP problems
from helpers.pnp import make_correspondences

SOLVERS = {
    "ours": ("ours", SolverOptions()),
    "ours (paper)": ("ours", SolverOptions(early_stop=False)),
    "opencv usac": ("opencv", SolverOptions()),
    "pycolmap": ("pycolmap", SolverOptions()),
}


def run(outlier_ratio: float, trials: int, noise: float, seed: int) -> dict[str, dict]:
    problems = [
        make_correspondences(np.random.default_rng([seed, t]), 4800, outlier_ratio, noise)
        for t in range(trials)
    ]
    stats = {name: {"ms": [], "t": [], "r": []} for name in SOLVERS}
    for t, data in enumerate(problems):
        for name, (solver, options) in SOLVERS.items():
            rng = np.random.default_rng([seed, t, 1])
            t0 = time.perf_counter()
            est = solve_pose(data.xy_N2, data.xyz_N3, data.K_33, options, rng, solver)
            stats[name]["ms"].append((time.perf_counter() - t0) * 1e3)
            t_err, r_err = (
                pose_errors(est.cam_from_world, data.cam_from_world) if est.ok else (np.inf,) * 2
            )
            stats[name]["t"].append(t_err)
            stats[name]["r"].append(r_err)
    return stats


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--outliers", default="0.5,0.8")
    parser.add_argument("--noise", type=float, default=0.5, help="pixel noise (std)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    console = Console(width=130)
    console.print(
        f"4800 correspondences, 256 hypotheses, 10 px, noise {args.noise} px, "
        f"{args.trials} problems per row; OPENBLAS_NUM_THREADS="
        f"{os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}, load {os.getloadavg()[0]:.1f}"
    )
    # warm-up: imports, first-call costs
    run(0.5, 1, args.noise, args.seed + 1)
    table = Table(show_edge=False)
    for col in ("outliers", "solver", "median ms", "p90 ms", "min ms", "ms / ours", "success",
                "median t mm", "median R deg"):  # fmt: skip
        table.add_column(col, justify="right")
    for ratio in (float(x) for x in args.outliers.split(",")):
        stats = run(ratio, args.trials, args.noise, args.seed)
        ours_ms = np.median(stats["ours"]["ms"])
        for name, s in stats.items():
            t, r = np.array(s["t"]), np.array(s["r"])
            ok = (t < 0.01) & (r < 0.1)
            table.add_row(
                f"{ratio:.0%}",
                name,
                f"{np.median(s['ms']):.2f}",
                f"{np.percentile(s['ms'], 90):.2f}",
                f"{np.min(s['ms']):.2f}",
                f"{np.median(s['ms']) / ours_ms:.2f}",
                f"{ok.sum()}/{len(ok)}",
                f"{np.median(t) * 1e3:.3f}",
                f"{np.median(r):.4f}",
            )
        table.add_section()
    console.print(table)


if __name__ == "__main__":
    main()

"""Per-image localize time at 640x480 for each arch, split into network and solver.

Network: ``build_network(arch)`` with random weights, one 640x480 image, batch 1,
``--reps`` timed forwards after one warm-up (torch.inference_mode, CPU unless
``--device``). Solver: random weights give meaningless coordinates, so the solver
is timed on what a trained network gives: the 80x60 output grid (cell pixels
8c + 3.5, 8r + 3.5) with world points from a known pose, ``--outliers`` of them
wrong, 0.5 px noise; each solver, ``--solver-reps`` problems. The total is
network + our solver.

Usage: python benchmarks/bench_localize.py [--archs dsacpp,dsacstar,half,tiny]
       [--reps 3] [--threads 2] [--outliers 0.5] [--solver-reps 10]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
from rich.console import Console
from rich.table import Table

from reloc_cli.geometry import invert_rigid, pose_errors, transform_points, unproject
from reloc_cli.grid import cell_centres_pixels_np as cell_pixels
from reloc_cli.model.archs import ARCHS
from reloc_cli.model.networks import build_network, count_parameters
from reloc_cli.solver import SOLVERS, SolverOptions, solve_pose

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the shared PnP problems
from helpers.pnp import random_cam_from_world

WIDTH, HEIGHT = 640, 480
K = np.array([[525.0, 0.0, 319.5], [0.0, 525.0, 239.5], [0.0, 0.0, 1.0]])


def network_ms(arch: str, reps: int, device: torch.device) -> float:
    net = build_network(arch, generator=0).eval().to(device)
    image = torch.rand(1, 3, HEIGHT, WIDTH, generator=torch.Generator().manual_seed(0))
    image = image.to(device)
    times = []
    with torch.inference_mode():
        for i in range(reps + 1):
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            t0 = time.perf_counter()
            net(image)
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            if i:  # the first call is a warm-up
                times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times))


def grid_problem(rng: np.random.Generator, outliers: float):
    """An 80x60 grid of predictions as a trained network would give them."""
    xy = cell_pixels(HEIGHT // 8, WIDTH // 8)
    cam_from_world = random_cam_from_world(rng)
    depth = rng.uniform(1.0, 5.0, len(xy))
    xyz = transform_points(invert_rigid(cam_from_world), unproject(K, xy, depth))
    xy_obs = xy + rng.normal(scale=0.5, size=xy.shape)
    bad = rng.permutation(len(xy))[: int(outliers * len(xy))]
    xyz[bad] += rng.normal(scale=1.0, size=(len(bad), 3))  # wrong by ~1.7 m
    return xy_obs, xyz, cam_from_world


def solver_ms(solver: str, reps: int, outliers: float) -> tuple[float, int]:
    times, good = [], 0
    for r in range(reps + 1):
        xy, xyz, truth = grid_problem(np.random.default_rng([1, r]), outliers)
        t0 = time.perf_counter()
        est = solve_pose(xy, xyz, K, SolverOptions(), np.random.default_rng(r), solver)
        if r:
            times.append((time.perf_counter() - t0) * 1e3)
            if est.ok:
                t_err, r_err = pose_errors(est.cam_from_world, truth)
                good += t_err < 0.05 and r_err < 5.0
    return float(np.median(times)), good


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--archs", default=",".join(ARCHS))
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--outliers", type=float, default=0.5)
    parser.add_argument("--solver-reps", type=int, default=10)
    args = parser.parse_args()
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    console = Console(width=130)
    console.print(
        f"640x480, batch 1, device {device}, torch threads {torch.get_num_threads()}, "
        f"load {os.getloadavg()[0]:.1f}; solver on 80x60 = 4800 cells, "
        f"{args.outliers:.0%} outliers, 0.5 px noise"
    )
    solver_table = Table(title="solver per image", show_edge=False)
    for col in ("solver", "median ms", "within 5cm/5deg"):
        solver_table.add_column(col, justify="right")
    solver_times = {}
    for solver in SOLVERS:
        ms, good = solver_ms(solver, args.solver_reps, args.outliers)
        solver_times[solver] = ms
        solver_table.add_row(solver, f"{ms:.2f}", f"{good}/{args.solver_reps}")
    console.print(solver_table)
    table = Table(title="localize per image (network + our solver)", show_edge=False)
    for col in ("arch", "params", "network ms", "solver ms", "total ms", "solver share"):
        table.add_column(col, justify="right")
    for arch in args.archs.split(","):
        net = network_ms(arch, args.reps, device)
        sol = solver_times["ours"]
        params = count_parameters(build_network(arch))
        table.add_row(
            arch,
            f"{params / 1e6:.2f}M",
            f"{net:.1f}",
            f"{sol:.1f}",
            f"{net + sol:.1f}",
            f"{sol / (net + sol):.1%}",
        )
    console.print(table)


if __name__ == "__main__":
    main()

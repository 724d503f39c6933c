"""How well prepare's triangulated points agree with a dataset's depth maps, and why not.

For a scene file whose training frames have depth (a synthetic scene, or
hololens-cafe), prints:
- the median distance between each keypoint's triangulated point and the point
  the frame's depth map gives at that pixel, overall and by the track's widest
  triangulation angle;
- the signed per-frame bias (point depth minus depth-map depth) along the frames;
- the reprojection residual of the points at their own keypoints;
- how well the depth maps agree with each other through the poses (a depth map
  carried into a frame some steps later, against that frame's depth map).
Depth is used only to measure here; training never reads it.

Usage: python benchmarks/points_vs_depth.py scene.h5 [--gaps 1,3,6]
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np

from reloc_cli.data.frame import Frame
from reloc_cli.data.images import depth_intrinsics, load_depth_m
from reloc_cli.geometry import camera_center, project, transform_points, unproject
from reloc_cli.scene.data import SceneData
from reloc_cli.scene.io import load_scene

ANGLE_BINS_DEG = (0, 2, 4, 6, 8, 12, 20, 180)


def depth_points(frame: Frame, depth_HW: np.ndarray, uv_N2: np.ndarray):
    """(mask (N,), world points (M, 3), depth-map z (M,)) at the rounded pixels that have depth."""
    px = np.rint(uv_N2).astype(int)
    h, w = depth_HW.shape
    mask = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
    z = np.zeros(len(px))
    z[mask] = depth_HW[px[mask, 1], px[mask, 0]]
    mask &= z > 0
    cam = unproject(depth_intrinsics(frame), px[mask].astype(float), z[mask])
    return mask, transform_points(frame.world_from_cam, cam), z[mask]


def point_statistics(scene: SceneData) -> dict[str, np.ndarray]:
    """Per keypoint with depth: distance, widest track angle; per frame: signed bias."""
    centres = [camera_center(f.world_from_cam) for f in scene.frames]
    dist, angle, residual, bias = [], [], [], []
    for f in scene.split_indices("train"):
        frame, covis = scene.frames[int(f)], scene.covis.frame(int(f))
        if covis.num_keypoints == 0:
            continue
        points_K3 = covis.point_xyz_K3.astype(float)
        uv, _ = project(frame.K, frame.cam_from_world, points_K3)
        residual.append(np.linalg.norm(uv - covis.keypoints_xy_K2, axis=1))
        mask, world, z = depth_points(frame, load_depth_m(frame), covis.keypoints_xy_K2)
        points = points_K3[mask]
        dist.append(np.linalg.norm(world - points, axis=1))
        z_point = transform_points(frame.cam_from_world, points)[:, 2]
        bias.append((frame.index, float(np.median(z_point - z))))
        for k, point in zip(np.flatnonzero(mask), points, strict=True):
            a, b = covis.obs_offsets_K1[k], covis.obs_offsets_K1[k + 1]
            seen_from = [centres[int(f)]] + [centres[int(m)] for m in covis.obs_frame_M[a:b]]
            rays = point - np.asarray(seen_from)
            rays /= np.linalg.norm(rays, axis=1, keepdims=True)
            angle.append(np.degrees(np.arccos(np.clip((rays @ rays.T).min(), -1.0, 1.0))))
    return {
        "distance": np.concatenate(dist),
        "angle": np.asarray(angle),
        "residual": np.concatenate(residual),
        "bias": np.asarray(bias),
    }


def depth_consistency(scene: SceneData, gap: int, every: int = 15) -> float:
    """Median |z difference| (m) of depth maps carried `gap` frames on, over sampled pairs."""
    frames = {(f.sequence, f.index): f for f in scene.frames if f.depth_path is not None}
    diffs = []
    for (seq, index), a in sorted(frames.items())[::every]:
        b = frames.get((seq, index + gap))
        if b is None:
            continue
        depth_a, depth_b = load_depth_m(a), load_depth_m(b)
        v, u = np.mgrid[0 : depth_a.shape[0] : 4, 0 : depth_a.shape[1] : 4]
        _, world, _ = depth_points(a, depth_a, np.stack([u.ravel(), v.ravel()], 1))
        uv_b, z_b = project(depth_intrinsics(b), b.cam_from_world, world)
        inside, _, z_map = depth_points(b, depth_b, uv_b)
        d = z_b[inside] - z_map
        diffs.append(np.abs(d[np.abs(d) < 0.5]))  # larger: occlusion, not disagreement
    return float(np.median(np.concatenate(diffs))) if diffs else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scene", type=Path)
    parser.add_argument("--gaps", default="1,3,6")
    args = parser.parse_args()
    scene = load_scene(args.scene)
    stats = point_statistics(scene)
    dist, angle = stats["distance"], stats["angle"]
    print(
        f"keypoints with depth: {len(dist)}; median point-to-depth {100 * np.median(dist):.2f} cm"
    )
    for lo, hi in itertools.pairwise(ANGLE_BINS_DEG):
        sel = (angle >= lo) & (angle < hi)
        if sel.any():
            print(f"  widest angle {lo:3d}-{hi:3d} deg: {sel.sum():6d} keypoints, "
                  f"median {100 * np.median(dist[sel]):5.1f} cm")  # fmt: skip
    r = stats["residual"]
    print(
        f"reprojection residual: median {np.median(r):.2f} px, 90th pct {np.percentile(r, 90):.2f} px"
    )
    bias = stats["bias"]
    print("signed per-frame bias (point depth - depth map), every 10th frame:")
    print("  " + ", ".join(f"{int(i)}: {100 * b:+.1f} cm" for i, b in bias[::10]))
    for gap in (int(g) for g in args.gaps.split(",")):
        print(
            f"depth maps {gap} frame(s) apart agree to a median {100 * depth_consistency(scene, gap):.2f} cm"
        )


if __name__ == "__main__":
    main()

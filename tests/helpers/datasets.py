"""Tiny datasets written into a temporary folder, one builder per layout (reader tests).

Images are small random PNGs; poses are random rigid transforms from a seeded
generator, returned so that tests can check the round trip.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from reloc_cli.geometry import invert_rigid, matrix_to_quat_wxyz, quat_wxyz_to_matrix, rigid


def write_image(path: Path, width: int, height: int, rng: np.random.Generator) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), rng.integers(0, 256, (height, width, 3), dtype=np.uint8))


def write_depth_mm(path: Path, depth_mm: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), depth_mm.astype(np.uint16))


def write_matrix(path: Path, M: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(" ".join(repr(float(v)) for v in row) for row in M) + "\n")


def random_world_from_cam(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return rigid(quat_wxyz_to_matrix(q / np.linalg.norm(q)), rng.uniform(-3, 3, 3))


def make_7scenes(
    root: Path,
    train: tuple[str, ...] = ("seq-01",),
    test: tuple[str, ...] = ("seq-02",),
    frames: int = 2,
    size: tuple[int, int] = (64, 48),
    depth: bool = True,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """A 7-Scenes folder; returns frame name -> world_from_cam as written."""
    rng = np.random.default_rng(seed)
    poses = {}
    for split_name, seqs in (("TrainSplit.txt", train), ("TestSplit.txt", test)):
        lines = []
        for seq in seqs:
            lines.append(f"sequence{int(seq.split('-')[1])}")
            for i in range(frames):
                stem = root / seq / f"frame-{i:06d}"
                write_image(stem.with_name(stem.name + ".color.png"), *size, rng)
                world_from_cam = random_world_from_cam(rng)
                write_matrix(stem.with_name(stem.name + ".pose.txt"), world_from_cam)
                if depth:
                    d = rng.integers(500, 4000, (size[1], size[0]))
                    write_depth_mm(stem.with_name(stem.name + ".depth.png"), d)
                poses[f"{seq}/frame-{i:06d}"] = world_from_cam
        root.mkdir(parents=True, exist_ok=True)
        (root / split_name).write_text("\n".join(lines) + "\n")
    return poses


def make_dsac(
    root: Path,
    counts: tuple[int, int] = (3, 2),
    calibration: str = "K",
    size: tuple[int, int] = (40, 30),
    depth: bool = True,
    prefix: str = "",
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """A DSAC*/ACE folder with counts (train, test) frames; calibration 'K' or 'focal'."""
    rng = np.random.default_rng(seed)
    K = np.array([[50.0, 0, 18.25], [0, 51.0, 16.5], [0, 0, 1]])
    poses = {}
    for split, n in zip(("train", "test"), counts, strict=True):
        for i in range(n):
            name = f"{prefix}{i:05d}"
            write_image(root / split / "rgb" / f"{name}.png", *size, rng)
            world_from_cam = random_world_from_cam(rng)
            write_matrix(root / split / "poses" / f"{name}.txt", world_from_cam)
            calib = root / split / "calibration" / f"{name}.txt"
            if calibration == "K":
                write_matrix(calib, K)
            else:
                calib.parent.mkdir(parents=True, exist_ok=True)
                calib.write_text("50.5\n")
            if depth:
                d = rng.integers(0, 4000, (size[1], size[0]))
                write_depth_mm(root / split / "depth" / f"{name}.png", d)
            poses[f"{split}/{name}"] = world_from_cam
    return poses


def cambridge_line(name: str, world_from_cam: np.ndarray) -> str:
    """`name X Y Z W P Q R`: camera centre and the world-to-camera quaternion, w first."""
    centre = world_from_cam[:3, 3]
    q = matrix_to_quat_wxyz(world_from_cam[:3, :3].T)
    return " ".join([name, *(repr(float(v)) for v in (*centre, *q))])


def make_cambridge(
    root: Path, counts: tuple[int, int] = (3, 2), size: tuple[int, int] = (96, 54), seed: int = 0
) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """A Cambridge folder (split files, NVM with per-image focals, PNG images).

    Returns frame name (path without suffix) -> world_from_cam, and -> focal.
    """
    rng = np.random.default_rng(seed)
    poses, focals = {}, {}
    nvm_cameras = []
    for split, n in zip(("train", "test"), counts, strict=True):
        lines = ["Visual Landmark Dataset V1", "ImageFile, Camera Position [X Y Z W P Q R]", ""]
        for i in range(n):
            seq = f"seq{1 + (i % 2)}"
            name = f"{seq}/frame{i + (100 if split == 'test' else 0):05d}"
            write_image(root / f"{name}.png", *size, rng)
            world_from_cam = random_world_from_cam(rng)
            lines.append(cambridge_line(f"{name}.png", world_from_cam))
            focal = float(rng.uniform(60, 90))
            cam_from_world = invert_rigid(world_from_cam)
            q = matrix_to_quat_wxyz(cam_from_world[:3, :3])
            centre = world_from_cam[:3, 3]
            nvm_cameras.append(
                f"{name}.jpg {focal!r} {' '.join(repr(float(v)) for v in (*q, *centre))} 0 0"
            )
            poses[name], focals[name] = world_from_cam, focal
        (root / f"dataset_{split}.txt").write_text("\n".join(lines) + "\n")
    nvm = ["NVM_V3", "", str(len(nvm_cameras)), *nvm_cameras, "", "0", ""]
    (root / "reconstruction.nvm").write_text("\n".join(nvm))
    return poses, focals


def make_colmap_text(
    model: Path,
    image_dir: Path,
    camera_line: str = "1 PINHOLE 40 30 50 51 20 15",
    names: tuple[str, ...] = ("a.png", "b.png", "c.png"),
    size: tuple[int, int] = (40, 30),
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """A COLMAP text model with one camera and no points; returns name -> cam_from_world."""
    rng = np.random.default_rng(seed)
    model.mkdir(parents=True, exist_ok=True)
    (model / "cameras.txt").write_text(camera_line + "\n")
    lines, poses = [], {}
    for image_id, name in enumerate(names, start=1):
        write_image(image_dir / name, *size, rng)
        cam_from_world = random_world_from_cam(rng)
        q = matrix_to_quat_wxyz(cam_from_world[:3, :3])
        values = " ".join(repr(float(v)) for v in (*q, *cam_from_world[:3, 3]))
        lines += [f"{image_id} {values} 1 {name}", ""]
        poses[name] = cam_from_world
    (model / "images.txt").write_text("\n".join(lines) + "\n")
    (model / "points3D.txt").write_text("")
    return poses

"""Poses in the formats of other tools, and readers for the round trip.

Conventions of each format (docs/export.md); ours: ``cam_from_world``, OpenCV
camera axes (x right, y down, z forward), metres, quaternion (w, x, y, z),
top-left pixel centre at (0, 0).

- ``colmap``: a folder with ``cameras.txt`` (PINHOLE fx fy cx cy, COLMAP's
  principal point = ours + 0.5), ``images.txt`` (``IMAGE_ID QW QX QY QZ TX TY TZ
  CAMERA_ID NAME``: cam_from_world, quaternion w first, then an empty POINTS2D
  line) and an empty ``points3D.txt``. NAME is the image path relative to the
  images' common folder (written in a comment), or the frame name without images.
- ``nerfstudio``: ``transforms.json``: ``camera_model`` OPENCV with zero distortion,
  ``fl_x fl_y cx cy w h`` (cx, cy with nerfstudio's pixel-corner origin = ours +
  0.5; top level when all frames share them, else per frame) and per frame
  ``file_path`` (relative to the json's folder) and ``transform_matrix``:
  world_from_cam with OpenGL/Blender camera axes (x right, y up, z backward),
  i.e. ours times diag(1, -1, -1, 1). The world frame is the scene's, unchanged.
- ``7scenes``: a folder with ``<name>.pose.txt`` per frame (the frame name's
  folders kept, e.g. ``seq-01/frame-000000.pose.txt``): the 4x4 world_from_cam.
- ``ace``: the DSAC*/ACE results file, one line per frame: ``name qw qx qy qz tx
  ty tz r_err t_err inliers``: cam_from_world, quaternion w first; rotation error
  in degrees and translation error in metres against the ground truth (``nan``
  without one). DSAC*'s files have the same first ten columns.

Frames without a pose (failed) are left out of every format.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from reloc_cli.atomic import write_text_atomic
from reloc_cli.data.files import read_world_from_cam
from reloc_cli.errors import ConfigError, InputError
from reloc_cli.geometry import (
    invert_rigid,
    matrix_to_quat_wxyz,
    pose_errors,
    quat_wxyz_to_matrix,
    rigid,
)

POSE_FORMATS = ("colmap", "nerfstudio", "7scenes", "ace")
NEEDS_INTRINSICS = ("colmap", "nerfstudio")
COLMAP_FILES = ("cameras.txt", "images.txt", "points3D.txt")
OPENGL_FROM_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])
"""Right-multiplying world_from_cam (OpenCV axes) by this gives OpenGL camera axes."""
POSE_SUFFIX = ".pose.txt"


@dataclass(frozen=True)
class ExportFrame:
    """One posed frame to export.

    K: (3, 3) at the native (width, height), ours (pixel centre at 0); None when
    unknown (only colmap and nerfstudio need it). t_err_m / r_err_deg: against the
    ground truth, NaN when there is none.
    """

    name: str
    cam_from_world: np.ndarray
    K: np.ndarray | None = None
    width: int | None = None
    height: int | None = None
    image_path: Path | None = None
    inliers: int = 0
    t_err_m: float = math.nan
    r_err_deg: float = math.nan


def export_frames(records, frames_by_name: dict | None = None) -> tuple[list[ExportFrame], int]:
    """PoseRecords (and, when known, the scene's Frames by name) -> ExportFrames.

    Returns the posed frames and the number of failed records left out. A frame
    of the scene gives K, size, image and the errors against its true pose.
    """
    out: list[ExportFrame] = []
    failed = 0
    for rec in records:
        if rec.cam_from_world is None:
            failed += 1
            continue
        frame = (frames_by_name or {}).get(rec.name)
        if frame is None:
            out.append(ExportFrame(rec.name, rec.cam_from_world, inliers=rec.inliers))
            continue
        t_err, r_err = pose_errors(rec.cam_from_world, frame.cam_from_world)
        out.append(
            ExportFrame(
                rec.name,
                rec.cam_from_world,
                np.asarray(frame.K, float),
                int(frame.width),
                int(frame.height),
                Path(frame.image_path),
                rec.inliers,
                t_err,
                r_err,
            )
        )
    return out, failed


def _check_format(fmt: str) -> str:
    if fmt not in POSE_FORMATS:
        raise ConfigError(f"unknown pose format {fmt!r}: choose one of {', '.join(POSE_FORMATS)}")
    return fmt


def _need_intrinsics(frames: Sequence[ExportFrame], fmt: str) -> None:
    for f in frames:
        if f.K is None or f.width is None or f.height is None:
            raise ConfigError(
                f"--poses {fmt} needs intrinsics and image sizes: frame {f.name!r} is not in the "
                "scene (pass --scene, the scene file the poses are of)"
            )
        if abs(f.K[0, 1]) > 1e-12:
            raise ConfigError(f"frame {f.name!r} has a skewed K, which {fmt} cannot hold")


def _safe_relative(name: str) -> Path:
    rel = Path(name)
    if rel.is_absolute() or ".." in rel.parts or not rel.parts:
        raise ConfigError(f"frame name {name!r} cannot be used as a file path")
    return rel


def _check_free(paths: Sequence[Path], overwrite: bool) -> None:
    for p in paths:
        if p.exists() and not overwrite:
            raise ConfigError(f"{p} exists; pass --overwrite to replace it")


def output_paths(fmt: str, frames: Sequence[ExportFrame], out: Path) -> list[Path]:
    """The files a format writes for these frames."""
    out = Path(out)
    if fmt == "colmap":
        return [out / name for name in COLMAP_FILES]
    if fmt == "7scenes":
        return [out / (str(_safe_relative(f.name)) + POSE_SUFFIX) for f in frames]
    return [out]


def write_poses(
    fmt: str, frames: Sequence[ExportFrame], out: Path, overwrite: bool = False
) -> list[Path]:
    """Write ``frames`` in format ``fmt`` to ``out`` (a folder for colmap and 7scenes,
    a file otherwise); every file is written atomically. Returns the files written."""
    _check_format(fmt)
    out = Path(out)
    if not frames:
        raise ConfigError("no localized frames to export")
    if fmt in NEEDS_INTRINSICS:
        _need_intrinsics(frames, fmt)
    if fmt in ("colmap", "7scenes") and out.exists() and not out.is_dir():
        raise ConfigError(f"--poses {fmt} writes a folder, but {out} is a file")
    if fmt in ("nerfstudio", "ace") and out.is_dir():
        raise ConfigError(f"--poses {fmt} writes a file, but {out} is a folder")
    paths = output_paths(fmt, frames, out)
    _check_free(paths, overwrite)
    if fmt == "colmap":
        texts = _colmap_texts(frames)
        for path, text in zip(paths, texts, strict=True):
            write_text_atomic(path, text)
    elif fmt == "nerfstudio":
        write_text_atomic(out, json.dumps(_nerfstudio(frames, out.parent), indent=2) + "\n")
    elif fmt == "7scenes":
        for path, f in zip(paths, frames, strict=True):
            write_text_atomic(path, _matrix_text(invert_rigid(f.cam_from_world)))
    else:
        write_text_atomic(out, "".join(_ace_line(f) for f in frames))
    return paths


def _fmt(v: float) -> str:
    return "nan" if not math.isfinite(v) else f"{v:.17g}"


def _matrix_text(T_44: np.ndarray) -> str:
    return "".join(" ".join(f"{v:.12e}" for v in row) + "\n" for row in T_44)


def _image_names(frames: Sequence[ExportFrame]) -> tuple[list[str], Path | None]:
    """Image paths relative to their common folder (posix), or the frame names."""
    if any(f.image_path is None for f in frames):
        return [f.name for f in frames], None
    paths = [Path(f.image_path).resolve() for f in frames]  # type: ignore[arg-type]
    root = Path(os.path.commonpath([str(p.parent) for p in paths]))
    return [p.relative_to(root).as_posix() for p in paths], root


def _colmap_texts(frames: Sequence[ExportFrame]) -> tuple[str, str, str]:
    cameras: dict[tuple, int] = {}
    cam_lines = []
    img_lines = []
    names, root = _image_names(frames)
    for image_id, (f, name) in enumerate(zip(frames, names, strict=True), start=1):
        K = f.K
        params = (K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5)  # type: ignore[index]
        key = (f.width, f.height, *params)
        if key not in cameras:
            cameras[key] = len(cameras) + 1
            cam_lines.append(
                f"{cameras[key]} PINHOLE {f.width} {f.height} " + " ".join(_fmt(p) for p in params)
            )
        q = matrix_to_quat_wxyz(f.cam_from_world[:3, :3])
        t = f.cam_from_world[:3, 3]
        if any(ch.isspace() for ch in name):
            raise ConfigError(f"image name {name!r} has spaces, which images.txt cannot hold")
        img_lines.append(
            f"{image_id} {' '.join(_fmt(v) for v in (*q, *t))} {cameras[key]} {name}\n"
        )
    cams = (
        "# Camera list with one line of data per camera:\n"
        "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
        "# PINHOLE: fx fy cx cy, principal point with the top-left pixel's centre at (0.5, 0.5)\n"
        f"# Number of cameras: {len(cam_lines)}\n" + "".join(line + "\n" for line in cam_lines)
    )
    where = f"# Image names are relative to {root}\n" if root is not None else ""
    images = (
        "# Image list with two lines of data per image:\n"
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n"
        "#   POINTS2D[] as (X, Y, POINT3D_ID)\n"
        "# cam_from_world (world -> camera), quaternion w first, metres; written by reloc export\n"
        + where
        + f"# Number of images: {len(frames)}, mean observations per image: 0\n"
        + "".join(line + "\n" for line in img_lines)
    )
    points = (
        "# 3D point list with one line of data per point:\n"
        "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n"
        "# Number of points: 0, mean track length: 0\n"
    )
    return cams, images, points


def _intrinsics(f: ExportFrame) -> dict[str, float | int]:
    K = f.K
    return {
        "fl_x": float(K[0, 0]),  # type: ignore[index]
        "fl_y": float(K[1, 1]),  # type: ignore[index]
        "cx": float(K[0, 2]) + 0.5,  # type: ignore[index]
        "cy": float(K[1, 2]) + 0.5,  # type: ignore[index]
        "w": int(f.width),  # type: ignore[arg-type]
        "h": int(f.height),  # type: ignore[arg-type]
    }


def _nerfstudio(frames: Sequence[ExportFrame], folder: Path) -> dict:
    intrinsics = [_intrinsics(f) for f in frames]
    shared = all(i == intrinsics[0] for i in intrinsics)
    meta: dict = {"camera_model": "OPENCV"}
    if shared:
        meta.update(intrinsics[0])
    meta.update({"k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0})
    out_frames = []
    for f, intr in zip(frames, intrinsics, strict=True):
        world_from_cam_gl = invert_rigid(f.cam_from_world) @ OPENGL_FROM_OPENCV
        path = (
            Path(os.path.relpath(Path(f.image_path).resolve(), Path(folder).resolve())).as_posix()
            if f.image_path is not None
            else f.name
        )
        entry: dict = {"file_path": path, "transform_matrix": world_from_cam_gl.tolist()}
        if not shared:
            entry.update(intr)
        out_frames.append(entry)
    meta["frames"] = out_frames
    return meta


def _ace_line(f: ExportFrame) -> str:
    if any(ch.isspace() for ch in f.name):
        raise ConfigError(f"frame name {f.name!r} has spaces, which the ACE file cannot hold")
    q = matrix_to_quat_wxyz(f.cam_from_world[:3, :3])
    t = f.cam_from_world[:3, 3]
    values = " ".join(_fmt(v) for v in (*q, *t, f.r_err_deg, f.t_err_m))
    return f"{f.name} {values} {f.inliers}\n"


# ---- readers (round trip; also usable on files from the other tools) ------------------
def read_ace_poses(path: Path) -> dict[str, np.ndarray]:
    """name -> cam_from_world from a DSAC*/ACE results file (first 8 columns)."""
    path = Path(path)
    if not path.is_file():
        raise InputError("pose file not found", path)
    out: dict[str, np.ndarray] = {}
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        if len(parts) < 8:
            raise InputError(f"expected 'name qw qx qy qz tx ty tz ...', got {len(parts)} fields", path, lineno)  # fmt: skip
        try:
            v = np.array([float(x) for x in parts[1:8]])
            R = quat_wxyz_to_matrix(v[:4])
        except ValueError as exc:
            raise InputError(str(exc), path, lineno) from None
        out[parts[0]] = rigid(R, v[4:])
    return out


def read_nerfstudio(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """file_path -> (cam_from_world in OpenCV axes, K ours) from a transforms.json."""
    path = Path(path)
    try:
        meta = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"not a readable transforms.json ({exc})", path) from None
    out = {}
    for frame in meta.get("frames", []):
        intr = {k: frame.get(k, meta.get(k)) for k in ("fl_x", "fl_y", "cx", "cy")}
        if any(v is None for v in intr.values()):
            raise InputError(f"frame {frame.get('file_path')!r} lacks intrinsics", path)
        K = np.array(
            [
                [intr["fl_x"], 0.0, intr["cx"] - 0.5],
                [0.0, intr["fl_y"], intr["cy"] - 0.5],
                [0.0, 0.0, 1.0],
            ]
        )
        world_from_cam = np.asarray(frame["transform_matrix"], float) @ OPENGL_FROM_OPENCV
        out[frame["file_path"]] = (invert_rigid(world_from_cam), K)
    return out


def read_7scenes_poses(folder: Path) -> dict[str, np.ndarray]:
    """frame name -> cam_from_world from a folder of ``<name>.pose.txt`` files."""
    folder = Path(folder)
    out = {}
    for path in sorted(folder.rglob(f"*{POSE_SUFFIX}")):
        name = path.relative_to(folder).as_posix()[: -len(POSE_SUFFIX)]
        out[name] = invert_rigid(read_world_from_cam(path))
    return out

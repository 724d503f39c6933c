"""What `reloc localize` runs on: query images and their intrinsics.

Either loose images (files, folders, globs) with intrinsics from ``--focal`` or
``--K``, or the frames of one split of a prepared scene (intrinsics from the
scene). Every query carries its native size and K; the network's resizing
happens later (``localize.py``).
"""

from __future__ import annotations

import glob
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from reloc_cli.data.files import centre_K, image_size
from reloc_cli.errors import ConfigError, InputError
from reloc_cli.localization.run_scene import NO_SCENE, RunScene
from reloc_cli.mapping.camera import MapCamera, camera_for_size, map_cameras
from reloc_cli.scene.io import load_scene

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
_GLOB_CHARS = set("*?[")


@dataclass(frozen=True)
class QueryImage:
    """One image to localize.

    name: written to the pose file (a scene frame's name, or the path relative to
        the common folder of all loose images); no spaces.
    K: (3, 3) intrinsics of the image at its native (width, height), or, with a
        ``camera``, of the undistorted image (and width, height are its size).
    camera: a ``reloc_cli.mapping.camera.MapCamera`` the image is undistorted
        with after loading (``--camera DATASET``), or None.
    problem: why a loose image cannot be read ("" when it can): it is written to
        the pose file as failed (``unreadable-image``), the others are localized.
    """

    name: str
    path: Path
    K: np.ndarray = field(repr=False)
    width: int
    height: int
    camera: Any = field(default=None, repr=False, compare=False)
    problem: str = ""


def _unreadable(name: str, path: Path, exc: InputError) -> QueryImage:
    """A loose image whose header cannot be read: kept, to be written as failed."""
    return QueryImage(name, path, np.full((3, 3), np.nan), 0, 0, problem=exc.message)


def _is_image(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() in IMAGE_SUFFIXES


def expand_image_paths(patterns: list[str] | tuple[str, ...]) -> list[Path]:
    """Files, folders (searched recursively for images) and globs -> sorted unique paths."""
    found: list[Path] = []
    for pattern in patterns:
        path = Path(pattern)
        if path.is_dir():
            hits = sorted(p for p in path.rglob("*") if _is_image(p))
            if not hits:
                raise InputError(f"folder holds no images ({', '.join(IMAGE_SUFFIXES)})", path)
        elif path.is_file():
            hits = [path]
        elif _GLOB_CHARS & set(pattern):
            # glob.glob, not Path.glob: the pattern may be absolute.
            matches = glob.glob(pattern, recursive=True)  # noqa: PTH207
            hits = sorted(Path(p) for p in matches if _is_image(Path(p)))
            if not hits:
                raise InputError("pattern matches no images", pattern)
        else:
            raise InputError("image not found", path)
        found.extend(hits)
    unique: dict[Path, Path] = {}
    for p in found:
        unique.setdefault(p.resolve(), p)
    return sorted(unique.values(), key=lambda p: str(p.resolve()))


def _names(paths: list[Path]) -> list[str]:
    """Each path relative to the common folder of all of them (posix)."""
    resolved = [p.resolve() for p in paths]
    root = Path(os.path.commonpath([str(p.parent) for p in resolved]))
    names = [p.relative_to(root).as_posix() for p in resolved]
    for name, path in zip(names, paths, strict=True):
        if any(ch.isspace() for ch in name):
            raise InputError(
                "image names must not contain spaces (the pose file is space separated)", path
            )
    return names


def loose_images(
    patterns: list[str] | tuple[str, ...],
    focal: float | None,
    intrinsics: tuple[float, float, float, float] | None,
    camera_dataset: Path | None = None,
    run: RunScene = NO_SCENE,
) -> list[QueryImage]:
    """Loose images with intrinsics from ``--focal`` (principal point at the image
    centre, ((W - 1) / 2, (H - 1) / 2)), ``--K fx,fy,cx,cy`` (for every image) or
    ``--camera DATASET`` (the camera a `reloc map` estimated; images are undistorted);
    with none of them, from the scene the run was trained on (``run``:
    ``localization.run_scene``)."""
    given = sum(v is not None for v in (focal, intrinsics, camera_dataset))
    if given > 1:
        raise ConfigError("pass one of --focal, --K and --camera")
    if given == 0:
        if run.record is not None and run.record.cameras:
            return _camera_images(patterns, run.cameras, "the run's scene")
        if run.record is not None and run.record.intrinsics:
            return _run_intrinsics_images(patterns, run, run.record.intrinsics)
        why = (
            ""
            if run.record is None
            else f" (the model's scene {run.describe()} has no one camera to lend them)"
        )
        raise ConfigError(
            f"loose images need intrinsics{why}: pass --focal F or --K fx,fy,cx,cy, or "
            "--camera MAP_DATASET (or localize a prepared scene with --scene)"
        )
    if camera_dataset is not None:
        return _camera_images(patterns, map_cameras(Path(camera_dataset)), "--camera")
    if focal is not None and not (np.isfinite(focal) and focal > 0):
        raise ConfigError(f"--focal must be a positive number of pixels, got {focal}")
    paths = expand_image_paths(patterns)
    queries = []
    for name, path in zip(_names(paths), paths, strict=True):
        try:
            width, height = image_size(path)
        except InputError as exc:  # one bad photo does not cost the others
            queries.append(_unreadable(name, path, exc))
            continue
        if intrinsics is not None:
            fx, fy, cx, cy = intrinsics
            K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        else:
            K = centre_K(float(focal), width, height)  # type: ignore[arg-type]
        queries.append(QueryImage(name, path, K, width, height))
    return queries


def scene_images(scene_path: Path, split: str) -> tuple[list[QueryImage], str]:
    """The frames of one split of a prepared scene, and the scene's name."""
    scene = load_scene(scene_path)
    frames = [f for f in scene.frames if f.split == split]
    if not frames:
        splits = sorted({f.split for f in scene.frames})
        raise ConfigError(
            f"scene {scene.name!r} has no {split!r} frames (its splits: {', '.join(splits)})"
        )
    queries = [
        QueryImage(f.name, Path(f.image_path), np.asarray(f.K, float), f.width, f.height)
        for f in frames
    ]
    return queries, scene.name


def _camera_images(
    patterns: list[str] | tuple[str, ...], cameras: list[MapCamera], source: str
) -> list[QueryImage]:
    """Loose images taken with a map's camera: K and size of their undistorted version."""
    paths = expand_image_paths(patterns)
    queries = []
    for name, path in zip(_names(paths), paths, strict=True):
        try:
            width, height = image_size(path)
        except InputError as exc:
            queries.append(_unreadable(name, path, exc))
            continue
        camera = camera_for_size(cameras, width, height, path, source)
        u = camera.undistorted
        queries.append(QueryImage(name, path, u.K, u.width, u.height, camera))
    return queries


def _run_intrinsics_images(
    patterns: list[str] | tuple[str, ...], run: RunScene, intrinsics: list[dict[str, Any]]
) -> list[QueryImage]:
    """Loose images of the size of the run's training frames (``intrinsics``: their
    recorded width, height and K), with their shared K."""
    by_size: dict[tuple[int, int], list[np.ndarray]] = {}
    for entry in intrinsics:
        size = (int(entry["width"]), int(entry["height"]))
        by_size.setdefault(size, []).append(np.asarray(entry["K"], np.float64))
    paths = expand_image_paths(patterns)
    queries = []
    for name, path in zip(_names(paths), paths, strict=True):
        width, height = image_size(path)
        fits = by_size.get((width, height), [])
        if len(fits) != 1:
            sizes = ", ".join(f"{w}x{h}" for w, h in sorted(by_size))
            why = (
                f"the model's scene {run.describe()} has {len(fits)} cameras of that size"
                if fits
                else f"the model's scene {run.describe()} was trained on {sizes} frames"
            )
            raise InputError(
                f"image is {width}x{height}; {why}: pass --K fx,fy,cx,cy or --focal F", path
            )
        queries.append(QueryImage(name, path, fits[0], width, height))
    return queries

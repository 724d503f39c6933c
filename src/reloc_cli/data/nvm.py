"""VisualSFM NVM_V3 models (Cambridge Landmarks' ``reconstruction.nvm``).

Only the first model of a file is read:

    NVM_V3 [optional calibration]
    <C>
    <file> <focal> <qw qx qy qz> <cx cy cz> <radial distortion> 0      (C lines)
    <P>
    <x y z> <r g b> <n> (<camera index> <feature index> <x> <y>) * n   (P lines)

Quaternions are world-to-camera rotations, w first; (cx, cy, cz) is the camera
centre in world coordinates; 2D positions are relative to the image centre.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from reloc_cli.data.files import cam_from_world_from_quat_centre, parse_floats, read_text
from reloc_cli.errors import InputError


@dataclass(frozen=True)
class NvmModel:
    """An NVM model, arrays indexed by camera (C), point (P) and observation (O).

    image_names: file names as written in the NVM (e.g. ``seq1/frame00001.jpg``).
    focals: (C,) focal length in pixels of each camera.
    cam_from_world: (C, 4, 4) float64 rigid transforms.
    points_xyz: (P, 3) world points.
    obs_offsets: (P + 1,) int64; observations of point p are rows
        obs_offsets[p]:obs_offsets[p + 1] of the obs_* arrays.
    obs_camera: (O,) int64 camera index; obs_feature: (O,) int64 feature index.
    obs_xy: (O, 2) float64 position as in the file: pixels relative to the image centre.
    """

    image_names: list[str]
    focals: np.ndarray
    cam_from_world: np.ndarray
    points_xyz: np.ndarray
    obs_offsets: np.ndarray
    obs_camera: np.ndarray
    obs_feature: np.ndarray
    obs_xy: np.ndarray


def _lines(text: str) -> Iterator[tuple[int, list[str]]]:
    for number, raw in enumerate(text.splitlines(), start=1):
        tokens = raw.split()
        if tokens:
            yield number, tokens


def _count(lines: Iterator[tuple[int, list[str]]], path: Path, what: str) -> int:
    item = next(lines, None)
    if item is None:
        return 0
    number, tokens = item
    if len(tokens) != 1 or not tokens[0].isdigit():
        raise InputError(f"expected the number of {what}, got {' '.join(tokens)!r}", path, number)
    return int(tokens[0])


def _next(lines: Iterator[tuple[int, list[str]]], path: Path, what: str, total: int, i: int):
    item = next(lines, None)
    if item is None:
        raise InputError(f"file ends after {i} of {total} {what}", path)
    return item


def _read_cameras(lines, path: Path, count: int):
    names, focals, cam_from_world = [], np.empty(count), np.empty((count, 4, 4))
    for i in range(count):
        number, tokens = _next(lines, path, "cameras", count, i)
        if len(tokens) < 10:
            raise InputError(
                "camera line needs <file> <focal> <qw qx qy qz> <cx cy cz> <radial> 0", path, number
            )
        values = parse_floats(tokens[1:10], path, number)
        if values[0] <= 0:
            raise InputError(f"focal length {values[0]} is not positive", path, number)
        names.append(tokens[0])
        focals[i] = values[0]
        cam_from_world[i] = cam_from_world_from_quat_centre(values[1:5], values[5:8], path, number)
    return names, focals, cam_from_world


def _read_points(lines, path: Path, count: int, num_cameras: int):
    xyz = np.empty((count, 3))
    offsets = np.zeros(count + 1, np.int64)
    obs: list[np.ndarray] = []
    for p in range(count):
        number, tokens = _next(lines, path, "points", count, p)
        values = parse_floats(tokens, path, number)
        n = int(values[6]) if len(values) >= 7 and values[6] == int(values[6]) else -1
        if n < 0 or len(values) != 7 + 4 * n:
            raise InputError(
                "point line needs <x y z> <r g b> <n> and n x (<camera> <feature> <x> <y>)",
                path,
                number,
            )
        xyz[p] = values[:3]
        o = values[7:].reshape(n, 4)
        if n and (o[:, 0].min() < 0 or o[:, 0].max() >= num_cameras):
            raise InputError(
                f"observation names a camera outside 0..{num_cameras - 1}", path, number
            )
        obs.append(o)
        offsets[p + 1] = offsets[p] + n
    table = np.concatenate(obs) if obs else np.zeros((0, 4))
    return xyz, offsets, table


def read_nvm(path: Path) -> NvmModel:
    """Parse the first model of an NVM_V3 file exactly; errors name the file and line."""
    path = Path(path)
    lines = _lines(read_text(path, "NVM file"))
    first = next(lines, None)
    if first is None or not first[1][0].startswith("NVM_V3"):
        raise InputError("not an NVM file (first line must start with NVM_V3)", path, 1)
    if first[1][0] != "NVM_V3":
        raise InputError(f"unsupported NVM variant {first[1][0]} (only NVM_V3)", path, 1)
    num_cameras = _count(lines, path, "cameras")
    if num_cameras == 0:
        raise InputError("NVM model has no cameras", path)
    names, focals, cam_from_world = _read_cameras(lines, path, num_cameras)
    num_points = _count(lines, path, "points")
    xyz, offsets, table = _read_points(lines, path, num_points, num_cameras)
    return NvmModel(
        image_names=names,
        focals=focals,
        cam_from_world=cam_from_world,
        points_xyz=xyz,
        obs_offsets=offsets,
        obs_camera=table[:, 0].astype(np.int64),
        obs_feature=table[:, 1].astype(np.int64),
        obs_xy=table[:, 2:4].copy(),
    )

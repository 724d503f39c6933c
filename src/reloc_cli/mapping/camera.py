"""The cameras of a map: estimated by COLMAP, undistorted to PINHOLE, saved for queries.

`reloc map` estimates each camera with the chosen COLMAP model (radial models
include distortion), then undistorts the images to a PINHOLE camera with
pycolmap (``UndistortCameraOptions`` defaults: no blank pixels, so the
undistorted image may be larger or smaller than the input), so the rest of
reloc stays pinhole. The distorted camera and its undistorted counterpart are
saved in the map's ``map.json`` under ``cameras``; ``reloc localize --camera
DATASET`` undistorts query images taken with the same camera the same way.

Pixel convention: ``params`` are COLMAP's (top-left pixel centre at (0.5, 0.5));
``K`` returns ours (top-left pixel centre at (0, 0)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pycolmap

from reloc_cli.data.files import data_lines, parse_floats, read_text
from reloc_cli.data.map_dataset import MAP_FILE, read_map_file
from reloc_cli.errors import InputError

COLMAP_PIXEL_OFFSET = 0.5


@dataclass(frozen=True)
class PinholeCamera:
    width: int
    height: int
    params: tuple[float, ...]  # fx, fy, cx, cy (COLMAP pixel convention)

    @property
    def K(self) -> np.ndarray:
        fx, fy, cx, cy = self.params
        off = COLMAP_PIXEL_OFFSET
        return np.array([[fx, 0.0, cx - off], [0.0, fy, cy - off], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class MapCamera:
    """One estimated camera of a map and the PINHOLE camera its images were undistorted to."""

    camera_id: int
    model: str
    width: int
    height: int
    params: tuple[float, ...]
    undistorted: PinholeCamera
    images: int = 0

    def to_pycolmap(self):
        camera = pycolmap.Camera.create_from_model_name(
            self.camera_id, self.model, 1.0, self.width, self.height
        )
        camera.params = list(self.params)
        return camera

    def to_dict(self) -> dict[str, Any]:
        return {
            "camera_id": self.camera_id,
            "model": self.model,
            "width": self.width,
            "height": self.height,
            "params": list(self.params),
            "images": self.images,
            "undistorted": {
                "model": "PINHOLE",
                "width": self.undistorted.width,
                "height": self.undistorted.height,
                "params": list(self.undistorted.params),
            },
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MapCamera:
        u = d["undistorted"]
        return cls(
            camera_id=int(d["camera_id"]),
            model=str(d["model"]),
            width=int(d["width"]),
            height=int(d["height"]),
            params=tuple(float(v) for v in d["params"]),
            undistorted=PinholeCamera(
                int(u["width"]), int(u["height"]), tuple(float(v) for v in u["params"])
            ),
            images=int(d.get("images", 0)),
        )


def undistort_options():
    """The options every undistortion of a map uses (the dataset's and the queries')."""
    return pycolmap.UndistortCameraOptions()


def pinhole_of(undistorted_camera) -> PinholeCamera:
    """A pycolmap PINHOLE camera (what undistortion returns) as a PinholeCamera."""
    params = [float(v) for v in undistorted_camera.params]
    name = undistorted_camera.model.name
    if name == "SIMPLE_PINHOLE":
        params = [params[0], params[0], params[1], params[2]]
    elif name != "PINHOLE":
        raise ValueError(f"undistortion returned a {name} camera")
    return PinholeCamera(
        int(undistorted_camera.width), int(undistorted_camera.height), tuple(params)
    )


def undistort_rgb(camera: MapCamera, rgb_HW3: np.ndarray) -> np.ndarray:
    """A query image taken with ``camera`` undistorted as the map's images were (uint8 RGB)."""
    if rgb_HW3.shape[:2] != (camera.height, camera.width):
        raise ValueError(
            f"image is {rgb_HW3.shape[1]}x{rgb_HW3.shape[0]}, camera is {camera.width}x{camera.height}"
        )
    bitmap = pycolmap.Bitmap.from_array(np.ascontiguousarray(rgb_HW3, np.uint8))
    out, undistorted = pycolmap.undistort_image(undistort_options(), bitmap, camera.to_pycolmap())
    if (undistorted.width, undistorted.height) != (
        camera.undistorted.width,
        camera.undistorted.height,
    ):
        raise RuntimeError("undistortion gave another camera than the map's")  # pycolmap changed
    return np.asarray(out.to_array(), np.uint8).reshape(undistorted.height, undistorted.width, 3)


def camera_for_size(
    cameras: list[MapCamera], width: int, height: int, path: Path, source: str = "--camera"
) -> MapCamera:
    """The map camera of an image of this size; an error when none or several fit.
    ``source``: where the cameras came from, for the message."""
    fits = [c for c in cameras if (c.width, c.height) == (width, height)]
    if len(fits) == 1:
        return fits[0]
    sizes = ", ".join(sorted({f"{c.width}x{c.height}" for c in cameras}))
    if not fits:
        raise InputError(
            f"image is {width}x{height} but the map's camera is {sizes} ({source}): "
            "images need the camera (and size) the map was made with, or --K / --focal",
            path,
        )
    raise InputError(
        f"the map has {len(fits)} cameras of size {width}x{height} (per-image cameras, "
        f"{source}): which one took this image is not known; pass --K instead",
        path,
    )


def map_cameras(dataset: Path) -> list[MapCamera]:
    """The cameras a `reloc map` dataset saved in its ``map.json``."""
    meta = read_map_file(dataset)
    try:
        return [MapCamera.from_dict(d) for d in meta["cameras"]]
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{MAP_FILE} has no valid cameras ({exc})", Path(dataset)) from None


def read_calibration(path: Path) -> tuple[float, float, float, float]:
    """fx, fy, cx, cy from a 3x3 K (three rows of three numbers) or one line fx fy cx cy."""
    rows = [
        (number, parse_floats(line.replace(",", " ").split(), path, number))
        for number, line in data_lines(read_text(path, "calibration file"))
    ]
    values = [float(v) for _, r in rows for v in r]
    if len(rows) == 3 and all(len(r) == 3 for _, r in rows):
        K = values
        if abs(K[1]) > 1e-9 or abs(K[3]) > 1e-9 or K[6:] != [0.0, 0.0, 1.0]:
            raise InputError("a 3x3 calibration must be [[fx 0 cx] [0 fy cy] [0 0 1]]", path)
        fx, cx, fy, cy = K[0], K[2], K[4], K[5]
    elif len(rows) == 1 and len(values) == 4:
        fx, fy, cx, cy = values
    else:
        raise InputError("expected a 3x3 K (three rows) or one line fx fy cx cy", path)
    if not (fx > 0 and fy > 0 and all(map(math.isfinite, (fx, fy, cx, cy)))):
        raise InputError("focal lengths must be positive numbers", path)
    return (float(fx), float(fy), float(cx), float(cy))

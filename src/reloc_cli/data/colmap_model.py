"""A COLMAP model (cameras, images, points3D as .txt or .bin) plus its image folder.

The model folder is ROOT itself or ROOT/{sparse/0, sparse, reconstruction, model};
images are looked up in ``ReaderOptions.image_dir``, else ROOT/images, else
images/ beside the model folder.

Conventions converted here:
- COLMAP images hold cam_from_world; we store its inverse. The rotation is taken
  as a matrix from pycolmap (``Rigid3d.matrix()``), never via ``Rotation3d.quat``
  (x, y, z, w in pycolmap 4.x, unlike images.txt's QW QX QY QZ).
- COLMAP puts the top-left pixel's centre at (0.5, 0.5); ours is at (0, 0), so
  the principal point moves by -0.5 in x and y.
- Only undistorted pinhole cameras are accepted: SIMPLE_PINHOLE, PINHOLE, and
  SIMPLE_RADIAL / RADIAL / OPENCV / FULL_OPENCV when every distortion value is 0.

Split: names listed in ``split_file`` are test, the rest train; without one,
ROOT/test_images.txt when it exists (``SPLIT_FILE``: what `reloc map` writes),
else every ``test_every``-th image in name order (0, N, 2N, ...) is test. Sequence:
the image name's parent folder ('seq-0' when flat); index: order in it.
"""

from __future__ import annotations

from pathlib import Path, PurePosixPath
from typing import TYPE_CHECKING

import numpy as np
import pycolmap

from reloc_cli.data.files import checked_pose, data_lines, image_size, read_text
from reloc_cli.data.frame import Frame
from reloc_cli.errors import ConfigError, InputError
from reloc_cli.geometry import invert_rigid

if TYPE_CHECKING:
    from reloc_cli.data.options import ReaderOptions

SPLIT_FILE = "test_images.txt"
"""At the dataset root: test image names, one per line; read when no split_file is given."""
MODEL_SUBFOLDERS = (".", "sparse/0", "sparse", "reconstruction", "model")
_MODEL_FILES = ("cameras", "images", "points3D")
# model -> number of leading (focal / principal point) parameters; the rest are distortion.
_PINHOLE_PARAMS = {
    "SIMPLE_PINHOLE": 3,
    "PINHOLE": 4,
    "SIMPLE_RADIAL": 3,
    "RADIAL": 3,
    "OPENCV": 4,
    "FULL_OPENCV": 4,
}


def _is_model(folder: Path) -> bool:
    return any(
        all((folder / f"{name}{ext}").is_file() for name in _MODEL_FILES)
        for ext in (".txt", ".bin")
    )


def find_model(root: Path) -> Path | None:
    """The COLMAP model folder at or just under root, or None."""
    for sub in MODEL_SUBFOLDERS:
        folder = (root / sub).resolve()
        if folder.is_dir() and _is_model(folder):
            return folder
    return None


def _image_dir(root: Path, model: Path, options: ReaderOptions) -> Path:
    if options.image_dir is not None:
        if not options.image_dir.is_dir():
            raise InputError("image folder not found", options.image_dir)
        return options.image_dir.resolve()
    for candidate in (root / "images", model.parent / "images"):
        if candidate.is_dir():
            return candidate.resolve()
    raise InputError(f"no images/ folder in {root} or beside the model {model}", root)


def _load(model: Path):
    try:
        return pycolmap.Reconstruction(str(model))
    except Exception as exc:  # pycolmap raises several types for a bad model
        detail = " ".join(str(exc).split()) or type(exc).__name__
        raise InputError(f"cannot read COLMAP model: {detail}", model) from exc


def _camera_K(camera, model: Path) -> np.ndarray:
    name = camera.model.name
    params = np.asarray(camera.params, dtype=np.float64)
    if name not in _PINHOLE_PARAMS:
        raise InputError(
            f"camera {camera.camera_id} is {name}; only pinhole models are read: "
            "undistort the images first (colmap image_undistorter)",
            model,
        )
    n = _PINHOLE_PARAMS[name]
    if np.any(params[n:] != 0):
        raise InputError(
            f"camera {camera.camera_id} ({name}) has distortion {params[n:].tolist()}: "
            "undistort the images first (colmap image_undistorter)",
            model,
        )
    fx, fy = (params[0], params[0]) if n == 3 else (params[0], params[1])
    cx, cy = params[n - 2], params[n - 1]
    # COLMAP's pixel centres are at +0.5; ours at integers.
    return np.array([[fx, 0.0, cx - 0.5], [0.0, fy, cy - 0.5], [0.0, 0.0, 1.0]])


def _test_names(names: list[str], options: ReaderOptions, root: Path) -> set[str]:
    split_file = options.split_file
    if split_file is None and (root / SPLIT_FILE).is_file():
        split_file = root / SPLIT_FILE
    if split_file is None:
        if options.test_every < 2:
            raise ConfigError(f"test_every must be at least 2, got {options.test_every}")
        return {n for i, n in enumerate(sorted(names)) if i % options.test_every == 0}
    known, tests = set(names), set()
    for number, line in data_lines(read_text(split_file, "split file")):
        if line not in known:
            raise InputError(f"image {line!r} is not in the COLMAP model", split_file, number)
        tests.add(line)
    return tests


def _images_file(model: Path) -> Path:
    text = model / "images.txt"
    return text if text.is_file() else model / "images.bin"


def _cam_from_world(image) -> np.ndarray:
    rigid = image.cam_from_world
    rigid = rigid() if callable(rigid) else rigid  # a method in pycolmap 4.x, a property before
    T = np.eye(4)
    T[:3] = np.asarray(rigid.matrix(), dtype=np.float64)
    return T


def read_colmap(root: Path, options: ReaderOptions) -> list[Frame]:
    """Every posed image of the model; images without a pose have no ground truth and are left out."""
    model = find_model(root)
    if model is None:
        raise InputError("no COLMAP model (cameras/images/points3D .txt or .bin) found", root)
    image_dir = _image_dir(root, model, options)
    reconstruction = _load(model)
    images = sorted(
        (im for im in reconstruction.images.values() if getattr(im, "has_pose", True)),
        key=lambda im: im.name,
    )
    tests = _test_names([im.name for im in images], options, root)
    K_of = {cid: _camera_K(cam, model) for cid, cam in reconstruction.cameras.items()}
    counters: dict[str, int] = {}
    frames = []
    for im in images:
        camera = reconstruction.cameras[im.camera_id]
        image_path = image_dir / im.name
        width, height = image_size(image_path)
        if (width, height) != (camera.width, camera.height):
            raise InputError(
                f"image is {width}x{height} but camera {im.camera_id} of the model is "
                f"{camera.width}x{camera.height}",
                image_path,
            )
        K = K_of[im.camera_id].copy()
        if options.focal is not None:
            K[0, 0] = K[1, 1] = options.focal
        if options.principal_point is not None:
            K[0, 2], K[1, 2] = options.principal_point
        parent = str(PurePosixPath(im.name).parent)
        sequence = parent if parent != "." else "seq-0"
        index = counters.get(sequence, 0)
        counters[sequence] = index + 1
        cam_from_world = checked_pose(
            _cam_from_world(im), _images_file(model), label=f"pose of {im.name}"
        )
        world_from_cam = invert_rigid(cam_from_world)
        frames.append(
            Frame(
                name=im.name,
                image_path=image_path.absolute(),
                world_from_cam=world_from_cam,
                K=K,
                width=width,
                height=height,
                split="test" if im.name in tests else "train",
                sequence=sequence,
                index=index,
            )
        )
    return frames

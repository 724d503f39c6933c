"""Cambridge Landmarks layout.

    ROOT/dataset_train.txt, ROOT/dataset_test.txt
        three header lines, then `seqN/frameXXXXX.png X Y Z W P Q R` per image:
        X Y Z = camera centre in world coordinates, W P Q R = world-to-camera
        rotation as a quaternion, w first.
    ROOT/reconstruction.nvm   per-image focal length (lists the images as .jpg:
                              matched to the split files by path without suffix)
    ROOT/seqN/frameXXXXX.png  the images

The principal point is the image centre, ((W - 1) / 2, (H - 1) / 2) in our
pixel-centre convention. With ``target_height`` the frames describe the image
resized to that height (K scaled with geometry.scale_intrinsics); load their
pixels with ``images.load_frame_rgb``.
"""

from __future__ import annotations

from pathlib import PurePosixPath
from typing import TYPE_CHECKING

from reloc_cli.data.files import (
    cam_from_world_from_quat_centre,
    centre_K,
    image_size,
    parse_floats,
    read_text,
    trailing_int,
)
from reloc_cli.data.frame import Frame, Split
from reloc_cli.data.nvm import read_nvm
from reloc_cli.errors import ConfigError, InputError
from reloc_cli.geometry import invert_rigid, scale_intrinsics

if TYPE_CHECKING:
    from pathlib import Path

    from reloc_cli.data.options import ReaderOptions

SPLIT_FILES: dict[Split, str] = {"train": "dataset_train.txt", "test": "dataset_test.txt"}
NVM_FILE = "reconstruction.nvm"
HEADER_LINES = 3


def looks_like_cambridge(root: Path) -> bool:
    return any((root / name).is_file() for name in SPLIT_FILES.values())


def _key(name: str) -> str:
    """Image name without suffix, the key shared by split files (.png) and the NVM (.jpg)."""
    return str(PurePosixPath(name).with_suffix(""))


def _read_split(path: Path):
    """(line number, image name, cam_from_world) per image line."""
    rows = []
    for number, raw in enumerate(read_text(path, "Cambridge split file").splitlines(), 1):
        tokens = raw.split()
        if number <= HEADER_LINES or not tokens:
            continue
        if len(tokens) != 8:
            raise InputError(
                f"expected `seqN/frameXXXXX.png X Y Z W P Q R`, got {len(tokens)} fields",
                path,
                number,
            )
        values = parse_floats(tokens[1:], path, number)
        cam_from_world = cam_from_world_from_quat_centre(values[3:7], values[:3], path, number)
        rows.append((number, tokens[0], cam_from_world))
    return rows


def _focals(root: Path, options: ReaderOptions) -> dict[str, float]:
    if options.focal is not None:
        return {}
    nvm_path = root / NVM_FILE
    if not nvm_path.is_file():
        raise InputError(
            f"{NVM_FILE} not found: it holds the focal lengths (or pass a focal length)", nvm_path
        )
    model = read_nvm(nvm_path)
    return {_key(n): float(f) for n, f in zip(model.image_names, model.focals, strict=True)}


def _frame(root: Path, split: Split, split_path: Path, row, focals, options) -> Frame:
    number, name, cam_from_world = row
    image_path = (root / name).absolute()
    if not image_path.is_file():
        raise InputError(f"image {name} not found at {image_path}", split_path, number)
    width, height = image_size(image_path)
    key = _key(name)
    focal = options.focal if options.focal is not None else focals.get(key)
    if focal is None:
        raise InputError(f"image {name} has no camera in {NVM_FILE}", split_path, number)
    K = centre_K(focal, width, height)
    if options.principal_point is not None:
        K[0, 2], K[1, 2] = options.principal_point
    if options.target_height is not None:
        new_width = round(width * options.target_height / height)
        K = scale_intrinsics(K, new_width / width, options.target_height / height)
        width, height = new_width, options.target_height
    parent = PurePosixPath(name).parent
    index = trailing_int(PurePosixPath(name).stem)
    return Frame(
        name=key,
        image_path=image_path,
        world_from_cam=invert_rigid(cam_from_world),
        K=K,
        width=width,
        height=height,
        split=split,
        sequence=str(parent) if str(parent) != "." else "seq-0",
        index=index if index is not None else number,
    )


def read_cambridge(root: Path, options: ReaderOptions) -> list[Frame]:
    """Every image listed in dataset_train.txt / dataset_test.txt."""
    if options.target_height is not None and options.target_height <= 0:
        raise ConfigError(f"target height must be positive, got {options.target_height}")
    focals = _focals(root, options)
    frames = []
    for split, file_name in SPLIT_FILES.items():
        split_path = root / file_name
        for row in _read_split(split_path):
            frames.append(_frame(root, split, split_path, row, focals, options))
    return frames

"""The DSAC* / ACE scene layout.

    ROOT/{train,test}/rgb/NAME.png|jpg          colour images
    ROOT/{train,test}/poses/NAME.txt            4x4 world_from_cam, OpenCV axes, metres
    ROOT/{train,test}/calibration/NAME.txt      one number (focal; principal point at the
                                                image centre) or a 3x3 K
    ROOT/{train,test}/depth/NAME.png            optional: uint16 mm, 0 = invalid,
                                                registered to the colour image

Files of one frame share NAME up to its first dot (`seq-01-frame-000000.color.png`
pairs with `seq-01-frame-000000.pose.txt`); every folder must hold the same set of
names. Sequence: the split folder's name, unless names start with a `seq-XX`
prefix (ACE style `seq-01-frame-000000`); index: the last digits of the name.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from reloc_cli.data.files import (
    IMAGE_SUFFIXES,
    centre_K,
    checked_K,
    data_lines,
    image_size,
    parse_floats,
    read_text,
    read_world_from_cam,
    trailing_int,
)
from reloc_cli.data.frame import Frame, Split
from reloc_cli.errors import InputError

if TYPE_CHECKING:
    from reloc_cli.data.options import ReaderOptions

SPLITS: tuple[Split, ...] = ("train", "test")
_SEQ_PREFIX = re.compile(r"^(seq-?\d+)[-_]", re.IGNORECASE)


def looks_like_dsac(root: Path) -> bool:
    return any((root / split / "rgb").is_dir() for split in SPLITS)


def _key(path: Path) -> str:
    return path.name.split(".")[0]


def _files(folder: Path, suffixes: tuple[str, ...]) -> dict[str, Path]:
    """NAME -> file for the files of a folder with one of the suffixes."""
    if not folder.is_dir():
        raise InputError("folder not found", folder)
    out: dict[str, Path] = {}
    for path in sorted(folder.iterdir()):
        if path.is_file() and path.suffix.lower() in suffixes:
            key = _key(path)
            if key in out:
                raise InputError(f"two files for frame {key}: {out[key].name}, {path.name}", path)
            out[key] = path
    return out


def _check_same_names(rgb: dict[str, Path], other: dict[str, Path], folder: Path, what: str):
    if rgb.keys() == other.keys():
        return
    missing = sorted(rgb.keys() - other.keys())
    extra = sorted(other.keys() - rgb.keys())
    detail = (
        f"no {what} for image {rgb[missing[0]].name}"
        if missing
        else f"{other[extra[0]].name} has no image in rgb/"
    )
    raise InputError(f"{len(rgb)} images in rgb/ but {len(other)} {what} files: {detail}", folder)


def read_calibration(path: Path, width: int, height: int) -> np.ndarray:
    """One focal length (principal point at the image centre) or a full 3x3 K."""
    tokens, lines = [], []
    for number, line in data_lines(read_text(path, "calibration file")):
        values = parse_floats(line.split(), path, number)
        tokens.extend(values)
        lines.append(number)
    if len(tokens) == 1:
        if tokens[0] <= 0:
            raise InputError(f"focal length {tokens[0]} is not positive", path, lines[0])
        return centre_K(tokens[0], width, height)
    if len(tokens) == 9:
        return checked_K(np.array(tokens).reshape(3, 3), path)
    raise InputError(
        f"calibration needs one focal length or a 3x3 K, found {len(tokens)} numbers", path
    )


def _frame(split: Split, key: str, position: int, paths: dict, options: ReaderOptions) -> Frame:
    """One frame; names without digits are numbered by their position in name order."""
    image_path = paths["rgb"]
    width, height = image_size(image_path)
    if "calibration" in paths:
        K = read_calibration(paths["calibration"], width, height)
    else:
        K = centre_K(options.focal, width, height)
    if options.focal is not None:
        K[0, 0] = K[1, 1] = options.focal
    if options.principal_point is not None:
        K[0, 2], K[1, 2] = options.principal_point
    prefix = _SEQ_PREFIX.match(key)
    index = trailing_int(key[prefix.end() :] if prefix else key)
    depth = paths.get("depth")
    return Frame(
        name=f"{split}/{key}",
        image_path=image_path.absolute(),
        world_from_cam=read_world_from_cam(paths["poses"]),
        K=K,
        width=width,
        height=height,
        split=split,
        sequence=prefix.group(1) if prefix else split,
        index=index if index is not None else position,
        depth_path=depth.absolute() if depth is not None else None,
        depth_registered=True,
    )


def _read_split(root: Path, split: Split, options: ReaderOptions) -> list[Frame]:
    folder = root / split
    rgb = _files(folder / "rgb", IMAGE_SUFFIXES)
    tables = {"rgb": rgb, "poses": _files(folder / "poses", (".txt",))}
    if (folder / "calibration").is_dir():
        tables["calibration"] = _files(folder / "calibration", (".txt",))
    elif options.focal is None:
        raise InputError("calibration/ folder not found (or pass a focal length)", folder)
    if (folder / "depth").is_dir():
        tables["depth"] = _files(folder / "depth", IMAGE_SUFFIXES)
    for what, table in tables.items():
        _check_same_names(rgb, table, folder / what, what)
    return [
        _frame(split, key, position, {what: table[key] for what, table in tables.items()}, options)
        for position, key in enumerate(rgb)
    ]


def read_dsac(root: Path, options: ReaderOptions) -> list[Frame]:
    """Frames of train/ and test/; a missing split folder is an error."""
    frames = []
    for split in SPLITS:
        if not (root / split / "rgb").is_dir():
            raise InputError(f"{split}/rgb/ not found (DSAC*/ACE layout)", root / split)
        frames.extend(_read_split(root, split, options))
    return frames

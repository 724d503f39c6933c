"""Microsoft 7-Scenes layout (also written by `reloc synth`).

    ROOT/TrainSplit.txt, ROOT/TestSplit.txt   lines `sequenceN` -> folder seq-0N (or seq-N)
    ROOT/seq-XX/frame-XXXXXX.color.png|.jpg   colour image
    ROOT/seq-XX/frame-XXXXXX.pose.txt         4x4 world_from_cam, OpenCV axes, metres
    ROOT/seq-XX/frame-XXXXXX.depth.png        optional, uint16 mm, 65535 = invalid
    ROOT/intrinsics.txt                       optional (reloc extension): 3x3 colour K

Colour intrinsics are not part of 7-Scenes; the common choice is focal 525 and
principal point (320, 240) for 640x480 images, scaled for other sizes. The
published depth is the depth camera's image (focal 585), not registered to
colour, so frames get ``depth_registered=False`` -- unless ``intrinsics.txt``
exists: that marks a reloc synthetic scene, whose depth is rendered with the
colour camera (registered).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from reloc_cli.data.files import (
    checked_K,
    data_lines,
    image_size,
    read_matrix,
    read_text,
    read_world_from_cam,
)
from reloc_cli.data.frame import Frame, Split
from reloc_cli.errors import InputError
from reloc_cli.geometry import scale_intrinsics

if TYPE_CHECKING:
    from reloc_cli.data.options import ReaderOptions

DEFAULT_FOCAL = 525.0
DEFAULT_PRINCIPAL_POINT = (320.0, 240.0)
DEFAULT_SIZE = (640, 480)
SPLIT_FILES: dict[Split, str] = {"train": "TrainSplit.txt", "test": "TestSplit.txt"}
INTRINSICS_FILE = "intrinsics.txt"

_SPLIT_LINE = re.compile(r"^(?:sequence|seq-?)(\d+)$", re.IGNORECASE)
_FRAME_POSE = re.compile(r"^frame-(\d+)\.pose\.txt$")
_COLOR_SUFFIXES = (".color.png", ".color.jpg")


def looks_like_7scenes(root: Path) -> bool:
    if any((root / name).is_file() for name in SPLIT_FILES.values()):
        return True
    return any(next(d.glob("frame-*.pose.txt"), None) for d in root.glob("seq-*") if d.is_dir())


def _sequence_folder(root: Path, line: str, split_file: Path, number: int) -> Path:
    match = _SPLIT_LINE.match(line)
    if match is None:
        raise InputError(f"expected a line like 'sequence1', got {line!r}", split_file, number)
    n = int(match.group(1))
    for name in (f"seq-{n:02d}", f"seq-{n}"):
        if (root / name).is_dir():
            return root / name
    raise InputError(
        f"names sequence {n}, but neither seq-{n:02d}/ nor seq-{n}/ exists in {root}",
        split_file,
        number,
    )


def read_splits(root: Path) -> dict[Path, Split]:
    """Sequence folder -> split, from both split files (a sequence in both is an error)."""
    split_of: dict[Path, Split] = {}
    for split, file_name in SPLIT_FILES.items():
        split_file = root / file_name
        for number, line in data_lines(read_text(split_file, "7-Scenes split file")):
            folder = _sequence_folder(root, line, split_file, number)
            if split_of.get(folder, split) != split:
                raise InputError(f"{folder.name} is in both train and test splits", split_file)
            split_of[folder] = split
    return split_of


def _colour_K(root: Path, options: ReaderOptions, sizes: set[tuple[int, int]]) -> dict:
    """K per image size: intrinsics.txt or the 525 / (320, 240) defaults, then overrides."""
    intrinsics = root / INTRINSICS_FILE
    explicit = intrinsics.is_file() or options.focal is not None
    explicit = explicit or options.principal_point is not None
    if explicit and len(sizes) > 1:
        where = intrinsics if intrinsics.is_file() else root
        raise InputError(
            f"images have mixed sizes {sorted(sizes)}; one explicit K cannot fit them all", where
        )
    out = {}
    for width, height in sizes:
        if intrinsics.is_file():
            K = checked_K(read_matrix(intrinsics, 3, 3, "intrinsics file"), intrinsics)
        else:
            K = np.array(
                [
                    [DEFAULT_FOCAL, 0.0, DEFAULT_PRINCIPAL_POINT[0]],
                    [0.0, DEFAULT_FOCAL, DEFAULT_PRINCIPAL_POINT[1]],
                    [0.0, 0.0, 1.0],
                ]
            )
            K = scale_intrinsics(K, width / DEFAULT_SIZE[0], height / DEFAULT_SIZE[1])
        if options.focal is not None:
            K[0, 0] = K[1, 1] = options.focal
        if options.principal_point is not None:
            K[0, 2], K[1, 2] = options.principal_point
        out[(width, height)] = K
    return out


def _colour_image(folder: Path, stem: str) -> Path:
    for suffix in _COLOR_SUFFIXES:
        path = folder / f"{stem}{suffix}"
        if path.is_file():
            return path
    raise InputError(f"colour image missing (expected {stem}.color.png or .jpg)", folder / stem)


_FRAME_FILE_SUFFIXES = (".pose.txt", *_COLOR_SUFFIXES, ".depth.png")
_FRAME_STEM = re.compile(r"^frame-\d+$")


def _check_frame_names(folder: Path) -> None:
    """A frame file whose name is not ``frame-XXXXXX.<kind>`` (a space, another
    separator) is an error, never a frame silently left out."""
    for path in sorted(folder.iterdir()):
        suffix = next((s for s in _FRAME_FILE_SUFFIXES if path.name.endswith(s)), None)
        if suffix is None or _FRAME_STEM.match(path.name[: -len(suffix)]):
            continue
        stem = path.name[: -len(suffix)]
        why = "has a space" if any(ch.isspace() for ch in stem) else "is not frame-<number>"
        raise InputError(
            f"7-Scenes frame file name {path.name!r} {why} (expected frame-XXXXXX{suffix}): "
            "the frame would be left out; rename the file",
            path,
        )


def _read_sequence(folder: Path, split: Split, registered: bool) -> list[dict]:
    _check_frame_names(folder)
    poses = sorted(p for p in folder.iterdir() if _FRAME_POSE.match(p.name))
    colours = {p.name.split(".")[0] for p in folder.glob("frame-*.color.*")}
    stems = {p.name.split(".")[0] for p in poses}
    orphans = sorted(colours - stems)
    if orphans:
        raise InputError("pose file missing for this image", folder / f"{orphans[0]}.pose.txt")
    if not poses:
        raise InputError("sequence has no frame-XXXXXX.pose.txt files", folder)
    records = []
    for pose_path in poses:
        stem = pose_path.name.split(".")[0]
        image_path = _colour_image(folder, stem)
        depth_path = folder / f"{stem}.depth.png"
        records.append(
            {
                "name": f"{folder.name}/{stem}",
                "image_path": image_path.absolute(),
                "world_from_cam": read_world_from_cam(pose_path),
                "size": image_size(image_path),
                "split": split,
                "sequence": folder.name,
                "index": int(_FRAME_POSE.match(pose_path.name).group(1)),
                "depth_path": depth_path.absolute() if depth_path.is_file() else None,
                "depth_registered": registered,
            }
        )
    return records


def read_7scenes(root: Path, options: ReaderOptions) -> list[Frame]:
    """Every frame of the sequences named in TrainSplit.txt / TestSplit.txt.

    Sequence folders not named by either split file are not read.
    """
    registered = (root / INTRINSICS_FILE).is_file()
    records = []
    for folder, split in sorted(read_splits(root).items()):
        records.extend(_read_sequence(folder, split, registered))
    K_of_size = _colour_K(root, options, {r["size"] for r in records})
    frames = []
    for r in records:
        width, height = r.pop("size")
        frames.append(Frame(K=K_of_size[(width, height)].copy(), width=width, height=height, **r))
    return frames

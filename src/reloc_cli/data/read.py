"""One entry point for every dataset layout: ``read_dataset(root) -> list[Frame]``.

Layouts (docs/datasets.md): 7-Scenes ('7scenes'), Cambridge Landmarks
('cambridge'), a COLMAP model with its images ('colmap') and the DSAC*/ACE
layout ('dsac'). 'auto' detects which one a folder holds.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from pathlib import Path

from reloc_cli.data.cambridge import looks_like_cambridge, read_cambridge
from reloc_cli.data.colmap_model import find_model, read_colmap
from reloc_cli.data.dsac_layout import looks_like_dsac, read_dsac
from reloc_cli.data.frame import Frame
from reloc_cli.data.options import FORMATS, ReaderOptions
from reloc_cli.data.sevenscenes import looks_like_7scenes, read_7scenes
from reloc_cli.errors import ConfigError, InputError

_READERS: dict[str, Callable[[Path, ReaderOptions], list[Frame]]] = {
    "7scenes": read_7scenes,
    "cambridge": read_cambridge,
    "colmap": read_colmap,
    "dsac": read_dsac,
}

_EXPECTED = (
    "7scenes: TrainSplit.txt/TestSplit.txt and seq-XX/frame-XXXXXX.pose.txt; "
    "cambridge: dataset_train.txt/dataset_test.txt; "
    "colmap: cameras/images/points3D(.txt|.bin) at the root or in sparse/0, sparse, "
    "reconstruction or model; "
    "dsac: train/rgb, test/rgb with poses/ and calibration/"
)


def detect_format(root: Path) -> str:
    """Which layout a folder holds: '7scenes' | 'cambridge' | 'colmap' | 'dsac'.

    Raises InputError when none fits or when several do (then pass a format).
    """
    root = Path(root)
    if not root.is_dir():
        raise InputError("dataset folder not found", root)
    checks = {
        "7scenes": looks_like_7scenes,
        "cambridge": looks_like_cambridge,
        "colmap": lambda r: find_model(r) is not None,
        "dsac": looks_like_dsac,
    }
    found = [name for name, check in checks.items() if check(root)]
    if not found:
        raise InputError(f"unknown dataset layout; expected one of: {_EXPECTED}", root)
    if len(found) > 1:
        raise InputError(
            f"folder fits several layouts ({', '.join(found)}); choose one with --format", root
        )
    return found[0]


def _check(frames: list[Frame], root: Path, layout: str) -> None:
    counts = Counter(f.split for f in frames)
    for split in ("train", "test"):
        if counts[split] == 0:
            raise InputError(f"{layout} dataset has no {split} frames", root)
    duplicates = [name for name, n in Counter(f.name for f in frames).items() if n > 1]
    if duplicates:
        raise InputError(f"frame name {duplicates[0]!r} occurs more than once", root)


def read_dataset(
    root: Path, format: str = "auto", options: ReaderOptions | None = None
) -> list[Frame]:
    """Read a dataset folder into frames sorted by (sequence, index, name).

    Every frame has an absolute image path, a checked world_from_cam, a 3x3 K for
    its image size, and a split; the dataset has at least one train and one test
    frame. Any problem with the files raises an InputError naming the file.
    """
    if format not in FORMATS:
        raise ConfigError(f"unknown dataset format {format!r}; choose one of {', '.join(FORMATS)}")
    root = Path(root)
    if not root.is_dir():
        raise InputError("dataset folder not found", root)
    layout = detect_format(root) if format == "auto" else format
    options = options if options is not None else ReaderOptions()
    if options.focal is not None and not options.focal > 0:
        raise ConfigError(f"focal length must be positive, got {options.focal}")
    frames = _READERS[layout](root.resolve(), options)
    _check(frames, root, layout)
    return sorted(frames, key=lambda f: (f.sequence, f.index, f.name))

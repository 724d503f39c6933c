"""The dataset readers' options (``read.read_dataset``'s ``options``), one home that
``read.py`` and every reader import."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class ReaderOptions:
    """Options of the dataset readers; the defaults suit the published datasets.

    focal: override fx = fy in pixels of the native images (7-Scenes default 525).
    principal_point: override (cx, cy) in pixels, our convention (top-left pixel centre (0, 0)).
    target_height: Cambridge only: frames describe images resized to this height,
        K scaled (load pixels with ``images.load_frame_rgb``).
    split_file: COLMAP model: a list of test image names, one per line.
    test_every: COLMAP model without split_file: images 0, N, 2N, ... in name order are test.
    image_dir: COLMAP model: the image folder, if not images/ at the root or beside the model.
    """

    focal: float | None = None
    principal_point: tuple[float, float] | None = None
    target_height: int | None = None
    split_file: Path | None = None
    test_every: int = 8
    image_dir: Path | None = None

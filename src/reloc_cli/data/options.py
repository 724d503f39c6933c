"""The dataset readers' options (``read.read_dataset``'s ``options``), one home that
``read.py`` and every reader import."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from reloc_cli.options import at_least, option, positive, settle

FORMATS = ("auto", "7scenes", "cambridge", "colmap", "dsac")
"""The dataset layouts ``read.read_dataset`` reads ('auto' detects)."""


def _pair(value: Any, _: Any) -> tuple[float, float]:
    return tuple(float(v) for v in value)  # type: ignore[return-value]


@dataclass(frozen=True)
class ReaderOptions:
    """Options of the dataset readers; the defaults suit the published datasets."""

    focal: float | None = option(
        None, "Reader: override the focal length fx = fy (pixels of the native images; "
        "7-Scenes: 525).", check=positive, none="the dataset's",
    )  # fmt: skip
    principal_point: tuple[float, float] | None = option(
        None, "Override (cx, cy) in pixels (top-left pixel centre (0, 0)).", coerce=_pair,
        cli=False,
    )  # fmt: skip
    target_height: int | None = option(
        None, "Reader (Cambridge): frames describe images resized to this height, K scaled.",
        check=at_least(16), none="the images' own",
    )  # fmt: skip
    split_file: Path | None = option(
        None, "COLMAP model: a list of test image names, one per line.", cli=False
    )
    test_every: int = option(
        8, "COLMAP model without a split file: images 0, N, 2N, ... in name order are test.",
        check=at_least(2), cli=False,
    )  # fmt: skip
    image_dir: Path | None = option(
        None, "COLMAP model: the image folder, if not images/ at the root or beside the model.",
        cli=False,
    )  # fmt: skip

    def __post_init__(self) -> None:
        settle(self)

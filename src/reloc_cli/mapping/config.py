"""The options of `reloc map`: ``MapConfig`` and its groups (frame selection, the COLMAP
stages), one home that ``pipeline`` and its stages import.

Each field is one option (``reloc_cli.options``): its default, help, flag and check
are written here only; ``cli/map.py`` is built from these groups. No cv2, pycolmap
or torch here, so `reloc map --help` starts at once.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

from reloc_cli.errors import InputError
from reloc_cli.options import (
    Check,
    at_least,
    fraction,
    non_negative,
    one_of,
    option,
    positive,
    require,
    settle,
)

CAMERA_MODELS = (
    "SIMPLE_PINHOLE",
    "PINHOLE",
    "SIMPLE_RADIAL",
    "RADIAL",
    "OPENCV",
    "OPENCV_FISHEYE",
)
"""COLMAP camera models `reloc map` estimates; all are undistorted to PINHOLE."""
CAMERA_MODES = ("auto", "single", "per-image")
MAPPERS = ("incremental", "global")
MATCHERS = ("auto", "sequential", "exhaustive")
MIN_IMAGES = 3
"""Fewest images (or kept video frames) a map is attempted from."""
MIN_REGISTERED = 0.5
DEFAULT_FRACTION = 0.125
DEFAULT_BLOCKS = 4
DEFAULT_VIDEO_FPS = 3.0
"""A video's sampling rate when neither --fps nor --every is given."""

_FINITE_POSITIVE = Check(lambda v: math.isfinite(v) and v > 0, "a positive number")
_DISTANCE = Check(
    lambda v: len(v) == 3 and v[0] != v[1] and math.isfinite(float(v[2])) and float(v[2]) > 0,
    "two different images and a positive number of metres",
)


@dataclass(frozen=True)
class SelectionOptions:
    """Which frames of a video are reconstructed (``mapping.select`` says how)."""

    every: int | None = option(
        None, "Video: one frame of every N (instead of --fps).", check=at_least(1)
    )
    fps: float | None = option(
        None, "Video: frames sampled per second.", check=positive,
        none=f"{DEFAULT_VIDEO_FPS:g}",
    )  # fmt: skip
    max_frames: int | None = option(
        300, "Video: keep at most this many frames.", check=at_least(MIN_IMAGES)
    )
    blur_ratio: float = option(
        0.5, "Video: drop a frame whose sharpness is under this x the rolling median (0: off).",
        check=non_negative,
    )  # fmt: skip
    min_motion: float = option(
        0.01, "Video: drop frames that moved less than this x the image diagonal (0: off).",
        check=non_negative,
    )  # fmt: skip

    def __post_init__(self) -> None:
        settle(self)
        require(self.every is None or self.fps is None, "pass --fps or --every, not both")


@dataclass(frozen=True)
class SfmOptions:
    """Options of the COLMAP stages (recorded in map.json)."""

    num_threads: int = option(1, "CPU threads for COLMAP.", flag="--threads", check=at_least(1))
    max_num_features: int = option(
        2048, "SIFT keypoints per image at most.", flag="--features", check=at_least(1)
    )
    first_octave: int = option(
        0, "SIFT first octave: -1 also detects on the 2x upsampled image (more keypoints on "
        "small, low-texture frames, about 3x the time), 0 does not.", check=one_of((-1, 0)),
    )  # fmt: skip
    matcher: str = option(
        "auto", "auto (video: sequential; photos: exhaustive up to 60, else sequential), "
        "sequential or exhaustive.", check=one_of(MATCHERS),
    )  # fmt: skip
    overlap: int = option(
        8, "Sequential matching: each frame is matched with the next this many (plus i + 2^k).",
        check=at_least(1),
    )  # fmt: skip
    exhaustive_max_images: int = option(
        60, "Auto matching is exhaustive up to this many photos, sequential in name order "
        "beyond.", check=at_least(2), cli=False,
    )  # fmt: skip
    vocab_tree: Path | None = option(
        None, "COLMAP vocabulary tree file: adds loop detection (image retrieval) to "
        "sequential matching.",
    )  # fmt: skip
    mapper: str = option(
        "global", "Mapping: global (GLOMAP) or incremental.", check=one_of(MAPPERS)
    )
    refine_focal: bool = option(True, derived=True)
    """Refine the focal length in bundle adjustment (off when --focal gives it)."""
    seed: int = option(0, "Seed of COLMAP's random generator.", check=non_negative)

    def __post_init__(self) -> None:
        settle(self)


@dataclass(frozen=True)
class MapConfig:
    """Options of ``map_scene`` (docs/map.md).

    input: a video file or a folder of images. out: the dataset folder to write.
    scale / known_distance / align_to: at most one (``mapping.frame``).
    """

    input: Path
    out: Path
    selection: SelectionOptions = field(default_factory=SelectionOptions)
    sfm: SfmOptions = field(default_factory=SfmOptions)
    camera_model: str = option(
        "SIMPLE_RADIAL", "COLMAP camera model: " + ", ".join(CAMERA_MODELS) + " (radial ones "
        "are undistorted to PINHOLE).", check=one_of(CAMERA_MODELS),
    )  # fmt: skip
    camera_mode: str = option(
        "auto", "Photo folder: auto (one camera per size and EXIF focal), single, per-image. "
        "A video always has one camera.", check=one_of(CAMERA_MODES),
    )  # fmt: skip
    focal: float | None = option(
        None, "Known focal length (px, after --resize); kept fixed.", check=_FINITE_POSITIVE
    )
    resize: int | None = option(
        None, "Scale inputs to this many pixels on the longer side.", check=at_least(16)
    )
    scale: float | None = option(None, "Metres per map unit.", check=_FINITE_POSITIVE)
    known_distance: tuple[str, str, float] | None = option(
        None, "IMG_A IMG_B METRES: distance between two camera centres.",
        metavar="IMG_A IMG_B METRES", check=_DISTANCE,
    )  # fmt: skip
    align_to: Path | None = option(
        None, "Known camera positions (NAME X Y Z, or a reloc pose file): Sim3 fit."
    )
    gravity_up: bool = option(
        False, "Turn the world so the cameras' mean up is +z.", flag="--gravity-up"
    )
    test_fraction: float = option(
        DEFAULT_FRACTION, "Share of registered frames for testing.", check=fraction()
    )
    test_blocks: int = option(
        DEFAULT_BLOCKS, "Test frames come in this many time blocks.", check=at_least(1)
    )
    min_registered: float = option(
        MIN_REGISTERED, "Fewer registered frames than this share is an error.",
        check=Check(lambda v: 0 < v <= 1, "in (0, 1]"), cli=False,
    )  # fmt: skip
    overwrite: bool = option(False, "Rebuild outputs that already exist.", flag="--overwrite")

    def __post_init__(self) -> None:
        settle(self)
        given = [
            n
            for n, v in (
                ("--scale", self.scale),
                ("--known-distance", self.known_distance),
                ("--align-to", self.align_to),
            )
            if v is not None
        ]
        require(
            len(given) <= 1,
            f"pass one of --scale, --known-distance, --align-to (got {', '.join(given)})",
        )
        require(
            not (self.gravity_up and self.align_to is not None),
            "--gravity-up with --align-to: the positions file fixes the frame",
        )
        if self.sfm.vocab_tree is not None and not Path(self.sfm.vocab_tree).is_file():
            raise InputError("vocabulary tree file not found", self.sfm.vocab_tree)
        if self.sfm.refine_focal != (self.focal is None):  # a known focal is kept fixed
            object.__setattr__(
                self, "sfm", dataclasses.replace(self.sfm, refine_focal=self.focal is None)
            )

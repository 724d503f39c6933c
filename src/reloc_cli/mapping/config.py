"""The options of `reloc map`: ``MapConfig`` and its groups (frame selection, the COLMAP
stages), one home that ``pipeline`` and its stages import.

Each field is one option (``reloc_cli.options``): its default, help, flag and check
are written here only; ``cli/map.py`` is built from these groups. No cv2, pycolmap
or torch here, so `reloc map --help` starts at once.
"""

from __future__ import annotations

import dataclasses
import math
import os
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
    parse_intrinsics,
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
MAPPERS = ("auto", "incremental", "global")
MATCHERS = ("auto", "sequential", "exhaustive")
MIN_IMAGES = 3
"""Fewest images (or kept video frames) a map is attempted from."""
MIN_REGISTERED = 0.5
DEFAULT_FRACTION = 0.125
DEFAULT_BLOCKS = 4
CANDIDATE_FPS = 10.0
"""Without --fps or --every, a video's candidates: the sharpest frame of each 1/10 s;
the frames kept among them are chosen by measured motion and overlap (``select``)."""
SMALL_IMAGE_PIXELS = 640 * 480
"""Frames under this many pixels get SIFT's first octave -1 by default (as `prepare`)."""

_FINITE_POSITIVE = Check(lambda v: math.isfinite(v) and v > 0, "a positive number")
_DISTANCE = Check(
    lambda v: len(v) == 3 and v[0] != v[1] and math.isfinite(float(v[2])) and float(v[2]) > 0,
    "two different images and a positive number of metres",
)


@dataclass(frozen=True)
class SelectionOptions:
    """Which frames of a video are reconstructed (``mapping.select`` says how)."""

    every: int | None = option(
        None, "Video: one frame of every N, a fixed rate (instead of the motion-driven "
        "choice).", check=at_least(1),
    )  # fmt: skip
    fps: float | None = option(
        None, "Video: frames sampled per second, a fixed rate (instead of the motion-driven "
        "choice).", check=positive,
        none="chosen by motion and overlap",
    )  # fmt: skip
    keep_overlap: float = option(
        0.8, "Video, no --fps / --every: keep a frame when the share of the last kept "
        "frame's corners still tracked into view would fall under this.",
        check=Check(lambda v: 0 < v < 1, "in (0, 1)"),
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

    num_threads: int = option(
        os.cpu_count() or 1, "CPU threads for COLMAP.", flag="--threads", check=at_least(1),
        show=lambda v: "all cores",
    )  # fmt: skip
    max_num_features: int = option(
        4096, "SIFT keypoints per image at most.", flag="--features", check=at_least(1)
    )
    first_octave: int | None = option(
        None, "SIFT first octave: -1 also detects on the 2x upsampled image (more keypoints on "
        "small, low-texture frames, about 3x the time), 0 does not.", check=one_of((-1, 0)),
        none="-1 for frames under 640x480 pixels, else 0",
    )  # fmt: skip
    matcher: str = option(
        "auto", "auto (exhaustive up to 60 images, else sequential in time or name order "
        "plus --retrieval), sequential or exhaustive.", check=one_of(MATCHERS),
    )  # fmt: skip
    retrieval: int = option(
        20, "Sequential matching also matches each image with this many most similar ones "
        "(a bag of visual words from the scene's own SIFT: loops without a vocabulary tree; "
        "0: off).", check=non_negative,
    )  # fmt: skip
    overlap: int = option(
        8, "Sequential matching: each frame is matched with the next this many (plus i + 2^k).",
        check=at_least(1),
    )  # fmt: skip
    exhaustive_max_images: int = option(
        60, "Auto matching is exhaustive up to this many images, sequential (+ retrieval) "
        "beyond.", check=at_least(2), cli=False,
    )  # fmt: skip
    vocab_tree: Path | None = option(
        None, "COLMAP vocabulary tree file: adds loop detection (image retrieval) to "
        "sequential matching.",
    )  # fmt: skip
    mapper: str = option(
        "auto", "Mapping: incremental, global (GLOMAP), or auto: incremental, and global too "
        "when that registers under 90% of the frames or fails a check (the better kept).",
        check=one_of(MAPPERS),
    )  # fmt: skip
    refine_intrinsics: bool = option(
        True, "Refine the focal length, principal point and distortion in a final bundle "
        "adjustment, where the views constrain them (off with --K / --calibration).",
        flag="--refine-intrinsics/--fixed-principal-point",
    )  # fmt: skip
    refine_focal: bool = option(True, derived=True)
    """Refine the focal length in bundle adjustment (off when --focal or --K gives it)."""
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
    intrinsics: tuple[float, float, float, float] | None = option(
        None, "Known calibration fx,fy,cx,cy (pixels, after --resize; a pinhole camera, "
        "kept fixed).", flag="--K", coerce=parse_intrinsics, metavar="FX,FY,CX,CY",
    )  # fmt: skip
    calibration: Path | None = option(
        None, "Known calibration file: a 3x3 K (three rows) or one line fx fy cx cy "
        "(pixels); as --K.",
    )  # fmt: skip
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
        DEFAULT_FRACTION, "Share of the kept frames held out for testing (registered into "
        "the finished training map; 0: none).", check=fraction(closed_low=True),
    )  # fmt: skip
    test_blocks: int = option(
        DEFAULT_BLOCKS, "Test frames come in this many time blocks.", check=at_least(1)
    )
    min_registered: float = option(
        MIN_REGISTERED, "Fewer registered frames than this share is an error.",
        check=Check(lambda v: 0 < v <= 1, "in (0, 1]"), cli=False,
    )  # fmt: skip
    check: bool = option(
        True, "A map that fails its checks (docs/map.md) is an error; --no-check writes it "
        "with a warning.", flag="--check/--no-check",
    )  # fmt: skip
    overwrite: bool = option(False, "Rebuild outputs that already exist.", flag="--overwrite")

    def __post_init__(self) -> None:
        settle(self)
        require(
            sum(v is not None for v in (self.focal, self.intrinsics, self.calibration)) <= 1,
            "pass one of --focal, --K and --calibration",
        )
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
        if self.calibration is not None and not Path(self.calibration).is_file():
            raise InputError("calibration file not found", self.calibration)
        refine = self.focal is None and not self.known_calibration
        if self.sfm.refine_focal != refine:  # a known focal is kept fixed
            object.__setattr__(self, "sfm", dataclasses.replace(self.sfm, refine_focal=refine))

    @property
    def known_calibration(self) -> bool:
        """--K or --calibration: a pinhole camera, kept fixed."""
        return self.intrinsics is not None or self.calibration is not None

"""The options of `reloc prepare`: ``PrepareConfig`` and its groups (COLMAP, the dense
depth), one home that ``prepare`` and its stages import.

Each field is one option (``reloc_cli.options``): its default, help, flag and check
are written here only; ``cli/prepare.py`` is built from these groups with the
readers' ``data.options.ReaderOptions``. No torch, cv2 or pycolmap here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from reloc_cli.data.options import FORMATS, ReaderOptions
from reloc_cli.options import at_least, between, non_negative, one_of, option, positive, settle

COVIS_SOURCES = ("colmap", "model", "none")
MATCHERS = ("auto", "sequential", "spatial", "exhaustive")

DEFAULT_MAX_REPROJ_ERROR_PX = 4.0
"""Observations reprojecting further than this from their keypoint are dropped.

COLMAP's own triangulator merges and completes tracks at 4 px; the same bound
here catches observations a model's poses (or a pixel convention) disagree with.
"""

DEFAULT_MAX_OBSERVATIONS = 32
"""Observations kept per keypoint, spread evenly along its track (None: all): the
multi-view loss uses one randomly chosen other view per keypoint and step, so a
long video track gains little from more and would grow the file."""


@dataclass(frozen=True)
class ColmapOptions:
    """Options of the COLMAP stages (all recorded in the scene file's provenance)."""

    matcher: str = option(
        "auto", "COLMAP matching: sequential, spatial, exhaustive, or auto (exhaustive up to 30 "
        "training frames, else sequential + spatial).",
        check=one_of(MATCHERS),
    )  # fmt: skip
    num_threads: int = option(
        2, "CPU threads for SIFT, matching and triangulation.", flag="--threads",
        check=at_least(1),
    )  # fmt: skip
    max_num_features: int = option(
        4096, "SIFT keypoints kept per image.", check=at_least(1), cli=False
    )
    first_octave: int | None = option(
        None, "SIFT's first octave: -1 also detects on the image upsampled 2x (more features "
        "for more time), 0 does not.", check=one_of((-1, 0)),
        none="-1 for images under 640x480 pixels, else 0", cli=False,
    )  # fmt: skip
    sequential_overlap: int = option(
        5, "Sequential matching: each image with this many next ones in name order (plus "
        "COLMAP's quadratic overlap: i + 2^k).", check=at_least(1), cli=False,
    )  # fmt: skip
    spatial_neighbours: int = option(
        20, "Spatial matching: up to this many nearest camera centres ...", check=at_least(1),
        cli=False,
    )  # fmt: skip
    spatial_max_distance_m: float = option(
        100.0, "... within this distance (metres).", check=positive, cli=False
    )
    exhaustive_max_frames: int = option(
        30, "Auto matching is exhaustive up to this many training frames.", check=at_least(2),
        cli=False,
    )  # fmt: skip
    min_tri_angle_deg: float = option(
        1.5, "Smallest triangulation angle COLMAP accepts (degrees).", check=positive, cli=False
    )
    peak_threshold: float | None = option(
        None, "SIFT detection threshold on the difference-of-Gaussians peak; lower finds more "
        "(weaker) keypoints: denser co-visibility, slower.", flag="--sift-peak-threshold",
        check=positive, none="COLMAP's 0.0067",
    )  # fmt: skip

    def __post_init__(self) -> None:
        settle(self)


@dataclass(frozen=True)
class DenseOptions:
    """The plane sweep of the training frames' depth (``scene.dense``); the defaults'
    reasons: docs/results.md, "The refinement"."""

    scale: float = option(
        0.5, "Share of the native image size the depth is swept at.",
        check=between(0.01, 1.0), cli=False,
    )  # fmt: skip
    planes: int = option(32, "Depth planes of the sweep.", check=at_least(8), cli=False)
    neighbours: int = option(
        4, "Neighbouring training frames compared.", check=at_least(2), cli=False
    )

    def __post_init__(self) -> None:
        settle(self)


@dataclass(frozen=True)
class PrepareConfig:
    """Options of ``prepare_scene``.

    dataset: the dataset folder. out: the scene file to write (replaced atomically if
    it is a scene file; another existing file only with ``overwrite``, a file of the
    dataset never).
    """

    dataset: Path
    out: Path
    format: str = option(
        "auto", "Dataset layout: " + ", ".join(FORMATS) + ".", check=one_of(FORMATS)
    )
    covis: str = option(
        "colmap", "Co-visibility source: colmap (SIFT + matching + triangulation with the "
        "known poses), model (the tracks of an existing COLMAP model or .nvm) or none.",
        check=one_of(COVIS_SOURCES),
    )  # fmt: skip
    model_path: Path | None = option(
        None, "Model for --covis model.", flag="--model", none="found in the dataset folder"
    )
    neighbours: int = option(
        10, "Max frame-index distance of photometric neighbours.", check=non_negative
    )
    workdir: Path | None = option(
        None, "COLMAP database and model, reused when inputs and options are unchanged.",
        none="<out stem>.colmap beside --out",
    )  # fmt: skip
    overwrite: bool = option(
        False, "Discard the COLMAP work folder and rebuild it; also replace an --out file that "
        "is not a scene file.", flag="--overwrite",
    )  # fmt: skip
    reader: ReaderOptions = field(default_factory=ReaderOptions)
    colmap: ColmapOptions = field(default_factory=ColmapOptions)
    max_train_frames: int | None = option(
        None, "Keep only the first N training frames, in (sequence, index) order (quick runs).",
        check=at_least(1), none="all",
    )  # fmt: skip
    max_reproj_error_px: float = option(
        DEFAULT_MAX_REPROJ_ERROR_PX, "Observations further than this from the projection of "
        "their point with the frame's pose are dropped.", check=positive, cli=False,
    )  # fmt: skip
    max_observations: int | None = option(
        DEFAULT_MAX_OBSERVATIONS, "Observations kept per keypoint, spread evenly along its "
        "track (bounds the file).", check=at_least(1),
    )  # fmt: skip
    dense: bool = option(
        True, "Plane-sweep depth of the training frames from their images and poses, which "
        "`localize` aligns each pose to (not in the paper; needs co-visibility).",
        flag="--dense/--no-dense",
    )  # fmt: skip
    dense_options: DenseOptions = field(default_factory=DenseOptions)

    def __post_init__(self) -> None:
        settle(self)

    @property
    def resolved_workdir(self) -> Path:
        out = Path(self.out)
        return Path(self.workdir) if self.workdir is not None else out.parent / f"{out.stem}.colmap"

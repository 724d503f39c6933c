"""The options of `reloc map` (``MapConfig``), one home that ``pipeline`` and its stages import."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from reloc_cli.errors import ConfigError, InputError
from reloc_cli.mapping import select as S
from reloc_cli.mapping import sfm
from reloc_cli.mapping.camera import check_camera_model
from reloc_cli.mapping.source import MIN_IMAGES
from reloc_cli.mapping.split import DEFAULT_BLOCKS, DEFAULT_FRACTION

CAMERA_MODES = ("auto", "single", "per-image")
MIN_REGISTERED = 0.5


@dataclass(frozen=True)
class MapConfig:
    """Options of ``map_scene`` (the CLI's flags; docs/map.md).

    input: a video file or a folder of images. out: the dataset folder to write.
    camera_mode: a photo folder's cameras: auto (one per image size and EXIF
        focal), single, per-image. A video always has one camera.
    focal: known focal length in pixels of the input (after --resize scaling);
        it is then kept fixed. resize: scale inputs to this longer side (px).
    scale / known_distance / align_to: at most one (``mapping.frame``).
    """

    input: Path
    out: Path
    selection: S.SelectionOptions = field(default_factory=S.SelectionOptions)
    sfm: sfm.SfmOptions = field(default_factory=sfm.SfmOptions)
    camera_model: str = "SIMPLE_RADIAL"
    camera_mode: str = "auto"
    focal: float | None = None
    resize: int | None = None
    scale: float | None = None
    known_distance: tuple[str, str, float] | None = None
    align_to: Path | None = None
    gravity_up: bool = False
    test_fraction: float = DEFAULT_FRACTION
    test_blocks: int = DEFAULT_BLOCKS
    min_registered: float = MIN_REGISTERED
    overwrite: bool = False

    def __post_init__(self) -> None:
        check_camera_model(self.camera_model)
        if self.camera_mode not in CAMERA_MODES:
            raise ConfigError(
                f"unknown --camera-mode {self.camera_mode!r}; choose one of {', '.join(CAMERA_MODES)}"
            )
        if self.sfm.mapper not in sfm.MAPPERS:
            raise ConfigError(
                f"unknown --mapper {self.sfm.mapper!r}; choose one of {', '.join(sfm.MAPPERS)}"
            )
        if self.sfm.matcher not in sfm.MATCHERS:
            raise ConfigError(
                f"unknown --matcher {self.sfm.matcher!r}; choose one of {', '.join(sfm.MATCHERS)}"
            )
        sel = self.selection
        if sel.every is not None and sel.fps is not None:
            raise ConfigError("pass --fps or --every, not both")
        if sel.every is not None and sel.every < 1:
            raise ConfigError(f"--every must be at least 1, got {sel.every}")
        if sel.fps is not None and not sel.fps > 0:
            raise ConfigError(f"--fps must be positive, got {sel.fps}")
        if sel.max_frames is not None and sel.max_frames < MIN_IMAGES:
            raise ConfigError(f"--max-frames must be at least {MIN_IMAGES}, got {sel.max_frames}")
        if sel.blur_ratio < 0 or sel.min_motion < 0:
            raise ConfigError("--blur-ratio and --min-motion must be >= 0")
        if self.focal is not None and not (np.isfinite(self.focal) and self.focal > 0):
            raise ConfigError(f"--focal must be a positive number of pixels, got {self.focal}")
        if self.resize is not None and self.resize < 16:
            raise ConfigError(f"--resize must be at least 16 pixels, got {self.resize}")
        given = [
            n
            for n, v in (
                ("--scale", self.scale),
                ("--known-distance", self.known_distance),
                ("--align-to", self.align_to),
            )
            if v is not None
        ]
        if len(given) > 1:
            raise ConfigError(
                f"pass one of --scale, --known-distance, --align-to (got {', '.join(given)})"
            )
        if self.scale is not None and not (np.isfinite(self.scale) and self.scale > 0):
            raise ConfigError(
                f"--scale must be a positive number of metres per unit, got {self.scale}"
            )
        if self.gravity_up and self.align_to is not None:
            raise ConfigError("--gravity-up with --align-to: the positions file fixes the frame")
        if not 0.0 < self.min_registered <= 1.0:
            raise ConfigError(f"min_registered must be in (0, 1], got {self.min_registered}")
        if self.sfm.num_threads < 1:
            raise ConfigError(f"--threads must be at least 1, got {self.sfm.num_threads}")
        if self.sfm.vocab_tree is not None and not Path(self.sfm.vocab_tree).is_file():
            raise InputError("vocabulary tree file not found", self.sfm.vocab_tree)

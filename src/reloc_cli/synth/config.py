"""The synthetic scene's configuration and the intrinsics it renders with."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from reloc_cli.errors import ConfigError

REFERENCE_WIDTH = 640
REFERENCE_FOCAL = 525.0
"""7-Scenes' colour focal length at 640x480; scaled with the rendered width."""

REFERENCE_TEXELS_PER_METRE = 400.0
"""Texture density at 640 px width: one texel (2.5 mm) is about one pixel at 1.3 m."""

MAX_SEQUENCES = 99  # seq-XX names have two digits


@dataclass(frozen=True)
class SynthConfig:
    """Everything that defines a synthetic scene; equal configs render equal bytes.

    Attributes:
        width, height: rendered image size in pixels.
        frames_per_sequence: frames of each sequence; each sequence is one loop
            through the room, so the step between frames is about 3.8 m / frames.
        train_sequences, test_sequences: sequence counts (seq-01.. are train, then test).
        seed: seed of the room layout, textures and trajectories.
        room_size: inner size of the room (x, y, z), metres; z is up.
        objects: boxes placed along the walls (cabinets, crates, stacks, panels).
        focal_aspect: fy / fx; 1.0 for square pixels, e.g. 1.02 to exercise a full K.
        texels_per_metre: texture density; None scales 400/m with width / 640.
        view_spread: scale of the per-sequence deviations from the common loop
            (1.0: test views lie a median ~10 cm / ~7 degrees from a training view).
    """

    width: int = 640
    height: int = 480
    frames_per_sequence: int = 100
    train_sequences: int = 4
    test_sequences: int = 2
    seed: int = 0
    room_size: tuple[float, float, float] = (4.0, 3.5, 2.6)
    objects: int = 10
    focal_aspect: float = 1.0
    texels_per_metre: float | None = None
    view_spread: float = 1.0

    def __post_init__(self) -> None:
        _check(16 <= self.width <= 4096, f"width must be in [16, 4096], got {self.width}")
        _check(16 <= self.height <= 4096, f"height must be in [16, 4096], got {self.height}")
        _check(
            1 <= self.frames_per_sequence <= 100_000,
            f"frames per sequence must be in [1, 100000], got {self.frames_per_sequence}",
        )
        _check(self.train_sequences >= 1, "at least one train sequence is needed")
        _check(self.test_sequences >= 1, "at least one test sequence is needed")
        total = self.train_sequences + self.test_sequences
        _check(total <= MAX_SEQUENCES, f"at most {MAX_SEQUENCES} sequences, got {total}")
        _check(self.seed >= 0, f"seed must be >= 0, got {self.seed}")
        _check(
            len(self.room_size) == 3 and all(math.isfinite(s) for s in self.room_size),
            f"room size must be three finite numbers, got {self.room_size}",
        )
        lx, ly, lz = self.room_size
        _check(
            3.0 <= lx <= 12.0 and 3.0 <= ly <= 12.0 and 2.2 <= lz <= 5.0,
            f"room size must be within 3-12 m (x, y) and 2.2-5 m (z), got {self.room_size}",
        )
        _check(0 <= self.objects <= 40, f"objects must be in [0, 40], got {self.objects}")
        _check(
            0.5 <= self.focal_aspect <= 2.0,
            f"focal aspect must be in [0.5, 2], got {self.focal_aspect}",
        )
        if self.texels_per_metre is not None:
            _check(
                20.0 <= self.texels_per_metre <= 2000.0,
                f"texels per metre must be in [20, 2000], got {self.texels_per_metre}",
            )
        _check(
            0.0 <= self.view_spread <= 3.0,
            f"view spread must be in [0, 3], got {self.view_spread}",
        )

    @property
    def total_sequences(self) -> int:
        return self.train_sequences + self.test_sequences

    def scene_key(self) -> tuple:
        """The fields that build_scene depends on (not frames, sequences or image size)."""
        return (self.seed, self.room_size, self.objects, self.texture_density, self.view_spread)

    @property
    def texture_density(self) -> float:
        """Texels per metre actually used (the explicit value or the width-scaled default)."""
        if self.texels_per_metre is not None:
            return float(self.texels_per_metre)
        return max(64.0, REFERENCE_TEXELS_PER_METRE * self.width / REFERENCE_WIDTH)


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise ConfigError(message)


def rng_stream(seed: int, *key: int) -> np.random.Generator:
    """An independent random stream per (seed, key...), e.g. (seed, textures, surface, layer).

    Keyed streams keep each part of the scene fixed when another part changes
    (e.g. a texture layer left out at a low texture density).
    """
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=key)))


def intrinsics(config: SynthConfig) -> np.ndarray:
    """The 3x3 K of the rendered images.

    fx = 525 * width / 640, fy = fx * focal_aspect, and the principal point at the
    exact image centre in the integer-pixel-centre convention: ((W-1)/2, (H-1)/2).
    """
    fx = REFERENCE_FOCAL * config.width / REFERENCE_WIDTH
    return np.array(
        [
            [fx, 0.0, (config.width - 1) / 2.0],
            [0.0, fx * config.focal_aspect, (config.height - 1) / 2.0],
            [0.0, 0.0, 1.0],
        ]
    )

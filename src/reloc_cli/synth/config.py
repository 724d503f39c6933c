"""The synthetic scene's configuration and the intrinsics it renders with."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from reloc_cli.options import Check, at_least, between, non_negative, option, require, settle

REFERENCE_WIDTH = 640
REFERENCE_FOCAL = 525.0
"""7-Scenes' colour focal length at 640x480; scaled with the rendered width."""

REFERENCE_TEXELS_PER_METRE = 400.0
"""Texture density at 640 px width: one texel (2.5 mm) is about one pixel at 1.3 m."""

MAX_SEQUENCES = 99  # seq-XX names have two digits


INFO_FILE = "synth.json"
"""What a synthetic scene's folder holds about it (``synth.writer``)."""

_ROOM = Check(
    lambda v: (
        len(v) == 3
        and all(math.isfinite(s) for s in v)
        and 3.0 <= v[0] <= 12.0
        and 3.0 <= v[1] <= 12.0
        and 2.2 <= v[2] <= 5.0
    ),
    "three numbers within 3-12 m (x, y) and 2.2-5 m (z)",
)


@dataclass(frozen=True)
class SynthConfig:
    """Everything that defines a synthetic scene; equal configs render equal bytes.

    Each field is one option (``reloc_cli.options``) of `reloc synth`."""

    width: int = option(640, "Image width in pixels.", check=between(16, 4096))
    height: int = option(480, "Image height in pixels.", check=between(16, 4096))
    frames_per_sequence: int = option(
        100, "Frames per sequence; each sequence is one loop through the room, so the step "
        "between frames is about 3.8 m / frames.", flag="--frames", check=between(1, 100_000),
    )  # fmt: skip
    train_sequences: int = option(4, "Number of training sequences.", check=at_least(1))
    test_sequences: int = option(2, "Number of test sequences.", check=at_least(1))
    seed: int = option(0, "Seed of the room layout, textures and trajectories.", check=non_negative)
    room_size: tuple[float, float, float] = option(
        (4.0, 3.5, 2.6), "Inner size of the room (x, y, z), metres; z is up.",
        coerce=lambda v, _: tuple(float(x) for x in v), check=_ROOM, cli=False,
    )  # fmt: skip
    objects: int = option(
        10, "Boxes placed along the walls (cabinets, crates, stacks, panels).",
        check=between(0, 40), cli=False,
    )  # fmt: skip
    focal_aspect: float = option(
        1.0, "fy / fx; 1 for square pixels, e.g. 1.02 to exercise a full K.",
        check=between(0.5, 2.0), cli=False,
    )  # fmt: skip
    texels_per_metre: float | None = option(
        None, "Texture density; none: 400 per metre scaled with width / 640.",
        check=between(20.0, 2000.0), cli=False,
    )  # fmt: skip
    view_spread: float = option(
        1.0, "Scale of the per-sequence deviations from the common loop (1: test views lie "
        "a median ~10 cm / ~7 degrees from a training view).", check=between(0.0, 3.0),
        cli=False,
    )  # fmt: skip

    def __post_init__(self) -> None:
        settle(self)
        total = self.train_sequences + self.test_sequences
        require(total <= MAX_SEQUENCES, f"at most {MAX_SEQUENCES} sequences, got {total}")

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

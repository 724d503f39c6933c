"""The sampler's plan: which training frames a step draws and how each sample is cut.

Steps 1-3 and 5's choice of ``training.sampler``'s docstring: the frames in epochs
(a seeded permutation of the drawable frames, consumed in order, a new one when it
runs out), each frame's shift (dx, dy), each sample's crop offset (x0, y0) and its
zoom and roll, and each sample's photometric neighbour. No image or target tensor
is made here; ``training.sampler_tensors`` assembles the batch from the windows.

Every draw comes from the one seeded torch.Generator, lazily, in the order the
assembly asks for them: a step's frames first, then per frame its shift, per
sample its crop offset, its zoom and roll, then (in the assembly) its Eq. 4 views;
after the last sample the photometric neighbours. That order is the samples'
identity: changing it changes every batch of a seed.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from reloc_cli.errors import ConfigError
from reloc_cli.scene.data import SceneData
from reloc_cli.training.options import SamplerOptions


@dataclass(frozen=True)
class Window:
    """One sample of a step: the training frame at position ``frame`` of ``train_index``,
    shifted by (dx, dy) (step 2), then cut at (x0, y0) of the shifted image (step 3;
    (0, 0) without crops)."""

    frame: int
    dx: int
    dy: int
    x0: int
    y0: int


def neighbour_positions(
    scene: SceneData, train_index: np.ndarray, held_out: np.ndarray
) -> list[np.ndarray]:
    """Per training frame, its photometric neighbours as positions in ``train_index``;
    a held-out frame is nobody's neighbour."""
    position = {int(f): i for i, f in enumerate(train_index) if not held_out[i]}
    return [
        np.array(
            [position[int(n)] for n in scene.neighbours(int(f)) if int(n) in position], np.int64
        )
        for f in train_index
    ]


def drawable_frames(
    scene_name: str, held_out: np.ndarray, neighbours: Sequence[np.ndarray] | None
) -> np.ndarray:
    """Positions of the frames a step may draw: not held out and, when ``neighbours``
    is given (a photo loss), with at least one neighbour."""
    pool = np.flatnonzero(~held_out)
    if neighbours is not None:
        pool = np.array([i for i in pool if len(neighbours[i]) > 0], np.int64)
        if len(pool) == 0:
            raise ConfigError(
                f"the photo loss needs neighbours, but no training frame of scene "
                f"{scene_name!r} has one (re-run `reloc prepare` with neighbours)"
            )
    return pool


class SamplePlan:
    """The draws of ``FrameSampler``: frames in epochs over ``pool``, shifts, crop
    offsets, zoom and roll, neighbours (see the module docstring)."""

    def __init__(
        self,
        options: SamplerOptions,
        generator: torch.Generator,
        image_size: tuple[int, int],
        sample_size: tuple[int, int],
    ) -> None:
        """``image_size``: (width, height) of the training images; ``sample_size``: of
        each sample (the crop, or the whole image)."""
        self.options = options
        self.generator = generator
        self.image_size = image_size
        self.sample_size = sample_size
        self.pool = torch.empty(0, dtype=torch.int64)
        self._order = torch.empty(0, dtype=torch.int64)
        self._cursor = 0

    def use(self, pool: np.ndarray) -> None:
        """Draw from ``pool`` (positions in ``train_index``) from the next epoch on."""
        self.pool = torch.as_tensor(pool, dtype=torch.int64)

    def randint(self, low: int, high: int) -> int:
        """Uniform integer in [low, high]."""
        return int(torch.randint(low, high + 1, (1,), generator=self.generator))

    def next_frames(self) -> list[int]:
        """The next ``batch_size`` frames of the epoch order (a new order when it runs out)."""
        picked: list[int] = []
        while len(picked) < self.options.batch_size:
            if self._cursor >= len(self._order):
                perm = torch.randperm(len(self.pool), generator=self.generator)
                self._order = self.pool[perm]
                self._cursor = 0
            picked.append(int(self._order[self._cursor]))
            self._cursor += 1
        return picked

    def windows(self) -> Iterator[Window]:
        """One step's ``batch_size * crops_per_frame`` windows, each drawn when asked for."""
        o = self.options
        (width, height), (cw, ch) = self.image_size, self.sample_size
        for i in self.next_frames():
            dx = self.randint(-o.max_shift, o.max_shift) if o.max_shift else 0
            dy = self.randint(-o.max_shift, o.max_shift) if o.max_shift else 0
            for _ in range(o.crops_per_frame):
                x0 = self.randint(0, width - cw) if o.crop_size else 0
                y0 = self.randint(0, height - ch) if o.crop_size else 0
                yield Window(i, dx, dy, x0, y0)

    @property
    def augments(self) -> bool:
        """Whether samples are zoomed or rotated (``augment_scale``, ``augment_rotation``)."""
        return self.options.augment_scale != 1.0 or self.options.augment_rotation != 0.0

    def draw_zoom_and_roll(self) -> tuple[float, float]:
        """A sample's zoom factor, log-uniform in [1 / a, a] (a = ``augment_scale``), and
        roll in radians, uniform in [-r, r] (r = ``augment_rotation``)."""
        o = self.options
        u = torch.rand(2, generator=self.generator, dtype=torch.float64)
        scale = float(np.exp(np.log(o.augment_scale) * (2.0 * float(u[0]) - 1.0)))
        theta = float(np.radians(o.augment_rotation)) * (2.0 * float(u[1]) - 1.0)
        return scale, theta

    def neighbour_picks(self, neighbours: Sequence[np.ndarray], frames: Sequence[int]) -> list[int]:
        """One neighbour of each of ``frames``, uniformly (positions in ``train_index``)."""
        picks = []
        for i in frames:
            nb = neighbours[i]
            picks.append(int(nb[self.randint(0, len(nb) - 1)]))
        return picks

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {
            "generator": self.generator.get_state(),
            "order": self._order.clone(),
            "cursor": torch.tensor(self._cursor, dtype=torch.int64),
        }

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.generator.set_state(state["generator"])
        self._order = state["order"].clone()
        self._cursor = int(state["cursor"])

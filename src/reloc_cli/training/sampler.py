"""Training batches from a prepared scene: preload once, then cheap tensor work per step.

Preloading (once): every training frame's image is decoded, resized to the training
resolution H x W (H = ``image_height``, W from the aspect, rounded to a multiple of 8;
area interpolation; K scaled with ``geometry.scale_intrinsics``) and kept in memory
as uint8 (about 0.9 MB per 640x480 frame). Co-visibility is turned into tensors per
frame (keypoints mapped to H x W; observations in other *training* frames only, so
no test pose ever enters training), and each frame's photometric image at
H/s x W/s (s = ``photo_stride``, 8 by default: the output grid h x w) is precomputed.

Per step (``FrameSampler.sample``):

1. ``batch_size`` frames are drawn in epochs: a seeded permutation of the training
   frames, consumed in order, a new one when it runs out.
2. Random shift (DSAC++): the image content moves by (dx, dy), integers drawn
   uniformly from [-max_shift, max_shift]; the uncovered border is zero (black)
   and content pushed past the edge is cut. A pixel (u, v) of the frame lands at
   (u + dx, v + dy), so K's principal point becomes (cx + dx, cy + dy). Shifting
   by up to 8 px moves the 8x8 prediction grid over every sub-cell phase.
3. Optional crops (``crop_size``): ``crops_per_frame`` windows of w x h at random
   integer offsets (x0, y0) of the shifted image; K's principal point becomes
   (cx - x0, cy - y0). Without crops the sample is the whole shifted image.
   With ``augment_scale`` or ``augment_rotation`` (off by default) each window is
   instead the view of its camera zoomed and rolled (``training.augment``), with its
   own K and pose.
4. ``multi``: the frame's keypoints move with the shift and crop; those outside the
   sample ([-0.5, W - 0.5) x [-0.5, H - 0.5)) are dropped. For each kept keypoint
   one other observing view is drawn uniformly (the paper's efficient form of
   Eq. 4) and its K, pixel and cam_from_world are handed on, K and pixel scaled to
   the training resolution W x H (so every term of Eq. 4 is in training-input
   pixels; the loss then keeps one keypoint per output cell, ``grid.one_per_cell``).
5. ``photo``: a neighbour is drawn uniformly from ``scene.neighbours(f)`` (training
   frames only). The sample is resized by s x s average pooling, s = ``photo_stride``
   (8 by default: its output grid), so K is ``scale_intrinsics(K, 1/s)``; so is the
   neighbour, unshifted, and with
   crops the same window (x0, y0, w, h) of it (neighbours are a few frames apart,
   so the windows mostly overlap; points projecting outside simply do not count
   in the photometric loss). Frames without a neighbour are left out of sampling
   when the loss has a photo term (``frames_left_out`` counts them).

All randomness comes from one seeded torch.Generator; ``state_dict`` holds it and
the epoch order so a resumed run draws the same samples.

The plan of the draws (which frames, shifts, crop offsets, zoom and roll, neighbours)
is ``training.sampler_plan``'s; the preloaded tensors and the batch assembly are
``training.sampler_tensors``'; ``FrameSampler`` is the two together.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from reloc_cli.errors import ConfigError
from reloc_cli.losses.batch import TrainBatch
from reloc_cli.scene.data import SceneData
from reloc_cli.training.options import SamplerOptions
from reloc_cli.training.sampler_plan import SamplePlan, drawable_frames, neighbour_positions
from reloc_cli.training.sampler_tensors import FrameTensors


class FrameSampler(FrameTensors):
    """Builds TrainBatches for one scene (see the module docstring): its training frames'
    tensors (``FrameTensors``) and the plan of each step's draws (``plan``)."""

    def __init__(
        self,
        scene: SceneData,
        options: SamplerOptions,
        device: torch.device,
        generator: torch.Generator,
        on_frame_loaded: Callable[[], None] | None = None,
        held_out: np.ndarray | None = None,
    ) -> None:
        """``held_out``: scene indices of training frames kept out of training (the
        validation split) until ``fold_in``: never drawn, and their observations are
        not used as other views of Eq. 4 nor as photometric neighbours."""
        self.generator = generator
        train_index = scene.split_indices("train")
        if len(train_index) == 0:
            raise ConfigError(f"scene {scene.name!r} has no training frames")
        held = np.zeros(len(train_index), bool)
        if held_out is not None and len(held_out):
            held = np.isin(train_index, held_out)
        self.held_out = held
        self.validation_count = int(held.sum())  # held out at the start (fold_in keeps it)
        super().__init__(scene, options, device, train_index, on_frame_loaded)
        self.plan = SamplePlan(options, generator, (self.width, self.height), self.sample_size)
        self._scene = scene
        self._build_targets()

    def _build_targets(self) -> None:
        """Co-visibility, neighbours and the pool of drawable frames, for the frames in use."""
        scene, options = self._scene, self.options
        if options.multi:
            self.load_covis(scene, self.held_out)
        else:
            self.covis = None
        if options.points and self.points is None:
            self.load_points(scene)
        self.neighbours = (
            neighbour_positions(scene, self.train_index, self.held_out) if options.photo else None
        )
        pool = drawable_frames(scene.name, self.held_out, self.neighbours)
        self.plan.use(pool)
        self.frames_left_out = int((~self.held_out).sum()) - len(pool)

    @property
    def pool(self) -> torch.Tensor:
        """Positions in ``train_index`` of the frames a step may draw."""
        return self.plan.pool

    @property
    def augments(self) -> bool:
        return self.plan.augments

    @property
    def folded(self) -> bool:
        return not self.held_out.any()

    def fold_in(self) -> None:
        """Return the held-out frames to training (from the next epoch of draws on)."""
        if self.folded:
            return
        self.held_out = np.zeros(len(self.train_index), bool)
        self._build_targets()

    def _next_frames(self) -> list[int]:
        """The next step's frames (``SamplePlan.next_frames``; the schedule tests draw them)."""
        return self.plan.next_frames()

    def sample(self, position: float | None = None) -> TrainBatch:
        """One step's batch: ``samples_per_step`` samples of ``sample_size``.

        ``position`` (the run's place in its schedule) is for ``StagedSampler``; a plain
        sampler ignores it."""
        return self.assemble(self.plan.windows(), self.plan, self.neighbours)

    def whole_frames(self, frames: list[int], shifts: list[tuple[int, int]]) -> TrainBatch:
        """Whole frames (no crop), frame ``frames[b]`` shifted by ``shifts[b]`` = (dx, dy)
        as step 2 of the module docstring, with the targets the options ask for (other
        views of Eq. 4 drawn from this sampler's generator). Indices are positions in
        ``train_index``; the batch is (B, 3, H, W) at the training resolution."""
        return self.assemble_whole(frames, shifts, self.plan, self.neighbours)

    # ---- resume -----------------------------------------------------------------

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {**self.plan.state_dict(), "held_out": torch.as_tensor(self.held_out.copy())}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.plan.load_state_dict(state)
        if "held_out" in state:
            held = state["held_out"].numpy().astype(bool)
            if held.shape != self.held_out.shape:
                raise ValueError("the checkpoint's held-out frames do not fit this scene")
            if not np.array_equal(held, self.held_out):
                self.held_out = held
                self._build_targets()


class StagedSampler:
    """Progressive resizing (not in the paper): whole images at a coarse height for the
    first ``coarse_until`` of the schedule, then the main sampler.

    A coarse image has the same pixels as a few crops of the main size but shows the
    whole frame, so each output cell covers more of the scene and every step sees
    whole training images; the network, being fully convolutional, then continues at
    the main resolution for the fine fit. Both samplers share the held-out frames.
    The interface is FrameSampler's (the main one's sizes and frames)."""

    def __init__(self, main: FrameSampler, coarse: FrameSampler, coarse_until: float) -> None:
        self.main, self.coarse, self.coarse_until = main, coarse, coarse_until

    def __getattr__(self, name: str):
        return getattr(self.main, name)

    def active(self, position: float | None) -> FrameSampler:
        return self.coarse if position is not None and position < self.coarse_until else self.main

    def sample(self, position: float | None = None) -> TrainBatch:
        return self.active(position).sample()

    def fold_in(self) -> None:
        self.main.fold_in()
        self.coarse.fold_in()

    @property
    def folded(self) -> bool:
        return self.main.folded

    def state_dict(self) -> dict[str, torch.Tensor]:
        state = self.main.state_dict()
        state.update({f"coarse.{k}": v for k, v in self.coarse.state_dict().items()})
        return state

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.main.load_state_dict({k: v for k, v in state.items() if "." not in k})
        self.coarse.load_state_dict(
            {k.split(".", 1)[1]: v for k, v in state.items() if k.startswith("coarse.")}
        )

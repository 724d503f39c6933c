"""The head stage (not in the paper): the 1x1 head retrained on a buffer of features.

After the main schedule, the network's encoder (every layer with a spatial extent,
``CoordinateNet.encode``) is frozen and run once over every training frame; its
feature maps are the *buffer*. The head (``CoordinateNet.decode``: the 1x1 layers,
so each output cell's prediction depends on its own feature vector only) is then
trained on the buffer with the run's own loss terms, each step on the whole output
grids of ``frames_per_step`` frames drawn in epochs over all training frames. This
is ACE's buffer idea (Brachmann et al. 2023: a frozen encoder, a head trained on
decorrelated samples from every training image) with the encoder the main
schedule learned on this scene, not a pretrained one.

Why it is cheap: a step costs the head's forward and backward only (for the
``half`` net about a fifth of the forward cost per cell, and no encoder backward),
so a step can see many frames instead of the main schedule's few crops.

The buffer: copy 0 of each frame unshifted, copies 1.. each with one random shift
(dx, dy) in [-max_shift, max_shift] as the sampler draws them (the output grid
moves over sub-cell phases); stored as float16 (B, C, h, w) on the training device
(``FeatureBuffer.nbytes``). Validation frames held out of training stay out.

Loss: ``compute_loss`` with the run's spec, options and the stage the schedule
ended in (a ``fast`` run: its warm start is on to the end, so it stays on here).
Targets per step come from ``FrameSampler.whole_frames`` (Eq. 4's other views are
drawn anew each step). Optimiser: Adam on the head's parameters only, a linear
warm-up of ``warmup_steps`` then cosine decay to 0. All randomness from one
``torch.Generator``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from reloc_cli.devices import adam
from reloc_cli.errors import ConfigError
from reloc_cli.losses.combined import compute_loss
from reloc_cli.losses.options import LossOptions
from reloc_cli.losses.terms import LossSpec, Stage
from reloc_cli.model.networks import CoordinateNet
from reloc_cli.training.sampler import FrameSampler


@dataclass(frozen=True)
class HeadOptions:
    """The head stage's settings (``steps`` 0: no head stage)."""

    steps: int = 0
    """Head steps after the main schedule; 0: none."""
    frames_per_step: int = 16
    """Whole frames (their buffered feature grids) per head step."""
    lr: float = 1e-3
    """Peak learning rate of the head's Adam."""
    warmup_steps: int = 50
    """Linear warm-up steps, then cosine decay to 0."""
    copies: int = 1
    """Buffered copies of each frame: the unshifted one, plus copies - 1 shifted."""

    def __post_init__(self) -> None:
        if self.steps < 0:
            raise ConfigError(f"--head-steps must be >= 0, got {self.steps}")
        if self.frames_per_step < 1:
            raise ConfigError(f"--head-frames must be >= 1, got {self.frames_per_step}")
        if not self.lr > 0:
            raise ConfigError(f"--head-lr must be positive, got {self.lr}")
        if self.warmup_steps < 0:
            raise ConfigError(f"head warm-up steps must be >= 0, got {self.warmup_steps}")
        if self.copies < 1:
            raise ConfigError(f"--head-copies must be >= 1, got {self.copies}")

    def lr_at(self, step: int) -> float:
        """Learning rate of head step ``step`` (0-based)."""
        if step < self.warmup_steps:
            return self.lr * (step + 1) / self.warmup_steps
        span = max(1, self.steps - self.warmup_steps)
        return self.lr * 0.5 * (1.0 + math.cos(math.pi * (step - self.warmup_steps) / span))


@dataclass
class FeatureBuffer:
    """Encoder features of the training frames.

    features_NChw: float16, one entry per (frame, copy); frame_N: the entry's
    position in the sampler's ``train_index``; shift_N2: its (dx, dy) in pixels.
    """

    features_NChw: torch.Tensor
    frame_N: torch.Tensor
    shift_N2: torch.Tensor

    def __len__(self) -> int:
        return int(self.frame_N.shape[0])

    @property
    def nbytes(self) -> int:
        return self.features_NChw.numel() * self.features_NChw.element_size()


def build_buffer(
    net: CoordinateNet,
    sampler: FrameSampler,
    copies: int,
    generator: torch.Generator,
    chunk: int = 8,
    on_frames: Callable[[int], None] | None = None,
) -> FeatureBuffer:
    """Run the frozen encoder over every drawable training frame, ``copies`` times
    (module docstring); ``on_frames(n)`` after each chunk of n frames."""
    shift = sampler.options.max_shift
    entries: list[tuple[int, int, int]] = []
    for copy in range(copies):
        for i in sampler.pool.tolist():
            if copy == 0 or shift == 0:
                entries.append((i, 0, 0))
            else:
                d = torch.randint(-shift, shift + 1, (2,), generator=generator).tolist()
                entries.append((i, int(d[0]), int(d[1])))
    was_training = net.training
    net.eval()
    parts = []
    try:
        with torch.no_grad():
            for start in range(0, len(entries), chunk):
                part = entries[start : start + chunk]
                batch = sampler.whole_frames([e[0] for e in part], [(e[1], e[2]) for e in part])
                parts.append(net.encode(batch.image_B3HW).to(torch.float16))
                if on_frames is not None:
                    on_frames(len(part))
    finally:
        net.train(was_training)
    device = parts[0].device
    return FeatureBuffer(
        features_NChw=torch.cat(parts),
        frame_N=torch.tensor([e[0] for e in entries], dtype=torch.int64, device=device),
        shift_N2=torch.tensor([e[1:] for e in entries], dtype=torch.int64, device=device),
    )


def train_head(
    net: CoordinateNet,
    sampler: FrameSampler,
    buffer: FeatureBuffer,
    spec: LossSpec,
    loss_options: LossOptions,
    stage: Stage,
    options: HeadOptions,
    generator: torch.Generator,
    on_step: Callable[[int, dict[str, float]], None] | None = None,
) -> dict[str, float]:
    """Train ``net``'s head on ``buffer`` for ``options.steps`` steps (module docstring).

    The encoder's parameters are left untouched (their ``requires_grad`` is restored
    afterwards); ``on_step(step, metrics)`` after each step. Returns the last step's
    metrics (``compute_loss``'s, plus ``lr``)."""
    head = net.head_parameters()
    head_ids = {id(p) for p in head}
    frozen = [p for p in net.parameters() if id(p) not in head_ids]
    flags = [p.requires_grad for p in frozen]
    for p in frozen:
        p.requires_grad_(False)
    optimizer = adam(head, lr=options.lr)
    was_training = net.training
    net.eval()  # a BatchNorm layer keeps its running statistics
    order = torch.empty(0, dtype=torch.int64)
    cursor = 0
    metrics: dict[str, float] = {}
    try:
        for step in range(options.steps):
            picked = []
            while len(picked) < options.frames_per_step:
                if cursor >= len(order):
                    order = torch.randperm(len(buffer), generator=generator)
                    cursor = 0
                take = order[cursor : cursor + options.frames_per_step - len(picked)]
                picked.extend(take.tolist())
                cursor += len(take)
            index = torch.as_tensor(picked, dtype=torch.int64)
            frames = buffer.frame_N[index].tolist()
            shifts = [tuple(s) for s in buffer.shift_N2[index].tolist()]
            batch = sampler.whole_frames(frames, shifts)  # type: ignore[arg-type]
            features = buffer.features_NChw[index.to(buffer.features_NChw.device)].float()
            lr = options.lr_at(step)
            for group in optimizer.param_groups:
                group["lr"] = lr
            pred = net.decode(features)
            loss, metrics = compute_loss(spec, pred, batch, loss_options, stage)
            if not math.isfinite(metrics["loss"]):
                raise FloatingPointError(f"the head stage's loss became {metrics['loss']}")
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            metrics["lr"] = lr
            if on_step is not None:
                on_step(step, metrics)
    finally:
        for p, flag in zip(frozen, flags, strict=True):
            p.requires_grad_(flag)
        net.train(was_training)
    return metrics

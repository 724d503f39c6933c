"""`reloc train`'s option groups: the network, the sampler, the optimiser, the run.

Each field is one option (``reloc_cli.options``): its default, help, flag and check
are written here and nowhere else; the command line (``cli/train.py``), the help,
docs/cli.md and config.json all read them. The losses' group is
``losses.options.LossOptions``. Defaults are the paper's 7-Scenes settings (Section
4.2): Adam with lr 1e-4, batch 1, 600K iterations with the learning rate halved at
30, 60, 70, 80 and 90 percent, random shifts of up to 8 px, 640x480 input. No torch
here: ``reloc train --help`` starts at once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from reloc_cli.devices import DEVICE_CHOICES, MEMORY_FORMAT_CHOICES, PRECISION_CHOICES
from reloc_cli.errors import ConfigError
from reloc_cli.model.archs import ARCHS
from reloc_cli.options import (
    Check,
    at_least,
    between,
    fraction,
    multiple_of,
    non_negative,
    number_list,
    one_of,
    option,
    positive,
    require,
    settle,
    size_pair,
)

PHOTO_STRIDES = (1, 2, 4, 8)


@dataclass(frozen=True)
class ModelOptions:
    """The network (``model.networks.build_network``)."""

    arch: str = option(
        "dsacpp", f"Network: {', '.join(ARCHS)} (sizes: the command's help).",
        check=one_of(tuple(ARCHS)), paper=True,
    )  # fmt: skip
    output_scale: float = option(
        1.0, "Metres per raw network output unit; 1 suits rooms, larger outdoor scenes may "
        "want 10 (not in the paper).", check=positive,
    )  # fmt: skip

    def __post_init__(self) -> None:
        settle(self)


def _crop(value: Any, _: Any) -> tuple[int, int]:
    return size_pair(value, "--crop-size")


@dataclass(frozen=True)
class SamplerOptions:
    """What the sampler builds (``training.sampler`` says how); TrainConfig's ``sampler``."""

    image_height: int = option(
        480, "Training input height (a multiple of 8); the width follows the aspect, K is "
        "scaled.", check=multiple_of(8), paper=True,
    )  # fmt: skip
    height_from_scene: bool = option(
        False,
        "Halve --image-height for a scene with fewer than one corresponded keypoint per "
        "output cell there (``training.scene_defaults``; the run's summary says which); an "
        "explicit --image-height fixes it. Resolved when the run starts: the stored config "
        "holds the chosen height with this off.",
        flag="--height-from-scene/--fixed-height",
        paper=True,
    )
    batch_size: int = option(1, "Frames per step.", check=at_least(1), paper=True)
    crop_size: tuple[int, int] | None = option(
        None, "Random crops WxH (multiples of 8), e.g. 160x120; off: the whole shifted image.",
        coerce=_crop, check=Check(lambda v: all(s >= 8 and s % 8 == 0 for s in v),
                                  "multiples of 8 of at least 8x8"),
        show=lambda v: "x".join(str(s) for s in v), metavar="WxH", paper=True,
    )  # fmt: skip
    crops_per_frame: int = option(
        1, "Crops taken from each frame per step (needs --crop-size); a step sees "
        "batch x crops samples.", check=at_least(1), paper=True,
    )  # fmt: skip
    max_shift: int = option(
        8, "Largest random shift of the training images in pixels, each way (DSAC++'s "
        "augmentation; 0: none).", check=non_negative, paper=True,
    )  # fmt: skip
    augment_scale: float = option(
        1.0, "Zoom each sample by a factor drawn log-uniformly from [1/A, A], its focal "
        "length with it (not in the paper; 1: off).", check=between(1, 4, " (1: off)"), paper=True,
    )  # fmt: skip
    augment_rotation: float = option(
        0.0, "Rotate each sample's camera about its optical axis by up to this many degrees, "
        "the pose with it (not in the paper; 0: off).", check=between(0, 180, " degrees"),
        paper=True,
    )  # fmt: skip
    coarse_height: int | None = option(
        None, "Progressive resizing (not in the paper): train on whole images of this height "
        "(a multiple of 8 below --image-height) for the first --coarse-until of the schedule, "
        "then at --image-height with the crops.", check=multiple_of(8),
    )  # fmt: skip
    coarse_until: float = option(0.5, "Share of the schedule at --coarse-height.", check=fraction())
    photo_stride: int = option(
        8, "Input pixels per pixel of the photometric term's images (+photo): 8 compares at "
        "the prediction grid (the paper's resolution), 4, 2 or 1 finer images against the "
        "grid upsampled bilinearly (not in the paper).", check=one_of(PHOTO_STRIDES), paper=True,
    )  # fmt: skip
    multi: bool = option(False, derived=True)
    """Hand on co-visibility targets (a loss term reads ``multiview``; set from --loss)."""
    photo: bool = option(False, derived=True)
    """Hand on photometric neighbours (a loss term reads ``photometric``; set from --loss)."""
    points: bool = option(False, derived=True)
    """Hand on the dense warm start's points (a loss term reads ``points``)."""

    def __post_init__(self) -> None:
        settle(self)
        require(
            self.crop_size is not None or self.crops_per_frame == 1,
            "--crops-per-frame needs --crop-size",
        )
        require(
            self.coarse_height is None or self.coarse_height < self.image_height,
            f"--coarse-height must be a multiple of 8 below --image-height, got {self.coarse_height}",
        )


def _milestones(value: Any, group: OptimOptions) -> tuple[float, ...]:
    """Fractions of the run (0.3,0.6) or iteration numbers (180000,360000), stored as
    fractions of ``iterations``."""
    values = number_list(value, "--lr-milestones")
    if all(0 < v < 1 for v in values):
        return tuple(sorted(values))
    if all(v >= 1 and float(v).is_integer() for v in values):
        if any(v >= group.iterations for v in values):
            raise ConfigError(
                f"--lr-milestones {value} must lie below --iterations ({group.iterations})"
            )
        return tuple(sorted(v / group.iterations for v in values))
    raise ConfigError(
        f"--lr-milestones takes fractions in (0, 1) or whole iteration numbers, not a mix: {value!r}"
    )


def _percent(fractions: tuple[float, ...]) -> str:
    return "/".join(f"{100 * m:g}" for m in fractions) + "%"


@dataclass(frozen=True)
class OptimOptions:
    """Adam, the learning-rate schedule (``training.schedule``) and the run's length."""

    iterations: int = option(
        600_000, "Optimiser steps.", check=at_least(1), paper=True, resumable=True
    )
    minutes: float | None = option(
        None,
        "A time budget: the lr schedule (and the stage boundaries, fractions of "
        "--iterations) runs over this many minutes of training instead of over steps, and "
        "training stops when it is spent; the warm-up stays in steps. Not reproducible step "
        "for step.", check=positive, resumable=True,
    )  # fmt: skip
    cap_minutes: float | None = option(
        None,
        "A time cap on the --iterations schedule: if the training time runs ahead of the "
        "steps (as a share of this many minutes), the lr schedule follows the time from then "
        "on and training ends when either is spent; dropped when --iterations or --minutes "
        "is given. A machine fast enough to finish within the cap runs step for step.",
        check=positive, none="none", resumable=True,
    )  # fmt: skip
    lr: float = option(1e-4, "Initial learning rate (after warm-up).", check=positive, paper=True)
    lr_schedule: str = option(
        "step", "step (multiply by --lr-decay at each of --lr-milestones: the paper's "
        "schedule) or cosine (cosine decay to zero after the warm-up).",
        check=one_of(("step", "cosine")), paper=True,
    )  # fmt: skip
    lr_milestones: tuple[float, ...] = option(
        (0.3, 0.6, 0.7, 0.8, 0.9), "The step schedule's milestones, as fractions of "
        "--iterations (0.3,0.6) or iteration numbers (180000,360000).", coerce=_milestones,
        check=Check(lambda v: all(0 < m < 1 for m in v), "fractions in (0, 1)"), show=_percent,
        paper=True,
    )  # fmt: skip
    lr_decay: float = option(0.5, "The step schedule's factor.", check=positive, cli=False)
    warmup_iterations: int = option(
        0, "Linear lr warm-up from 0 over this many steps.", check=non_negative, paper=True
    )
    grad_clip_norm: float | None = option(
        None, "Clip the global gradient norm to this value (the paper clips nothing).",
        check=positive, paper=True,
    )  # fmt: skip
    adam_betas: tuple[float, float] = option(
        (0.9, 0.999), "Adam's betas.", coerce=lambda v, _: tuple(float(b) for b in v), cli=False
    )
    adam_eps: float = option(1e-8, "Adam's epsilon.", check=positive, cli=False)

    def __post_init__(self) -> None:
        settle(self)


@dataclass(frozen=True)
class RunOptions:
    """Where and how the run executes, logs, checkpoints and validates."""

    device: str = option(
        "auto", "Torch device: auto (cuda when available), cpu or cuda.",
        check=Check(lambda v: v in DEVICE_CHOICES or str(v).startswith("cuda:"),
                    "auto, cpu, cuda or cuda:N"), resumable=True,
    )  # fmt: skip
    seed: int = option(0, "Seeds the network initialisation and the sampler.", check=non_negative)
    threads: int | None = option(
        None, "Torch CPU threads.", check=at_least(1), none="torch's", resumable=True
    )
    precision: str = option(
        "fp32",
        "fp32; bf16: the network's forward and backward under a bfloat16 autocast (weights, "
        "optimiser, last layer and losses float32), faster on a CPU with AVX512-BF16 or AMX "
        "and on GPU tensor cores; auto: bf16 where the device runs it natively, else fp32.",
        check=one_of(PRECISION_CHOICES), paper=True,
    )  # fmt: skip
    memory_format: str = option(
        "auto", "Tensor layout: auto (channels_last), channels_last or contiguous; only the "
        "speed differs.", check=one_of(MEMORY_FORMAT_CHOICES), resumable=True,
    )  # fmt: skip
    log_every: int = option(
        100, "Steps between metrics.jsonl lines.", check=at_least(1), resumable=True
    )
    checkpoint_every: int = option(
        5000,
        "Steps between checkpoints (one is always written at the end).",
        check=at_least(1),
        resumable=True,
    )
    resume: bool = option(
        False,
        "Continue the run in --out (its options unless given).",
        flag="--resume",
        resumable=True,
    )
    keep_checkpoints: bool = option(
        False, "Also keep every checkpoint as snapshots/iter-N.pt (accuracy curves).",
        flag="--keep-checkpoints", resumable=True,
    )  # fmt: skip
    max_minutes: float | None = option(
        None, "Stop with a checkpoint after this many minutes of training (the lr schedule "
        "still follows --iterations).", check=positive, resumable=True,
    )  # fmt: skip
    val_frames: int = option(
        0, "Hold back this many training frames (whole blocks of 5 consecutive frames) and "
        "localize them every --val-every steps (metrics.jsonl val_*); best.pt keeps the best.",
        check=non_negative,
    )  # fmt: skip
    val_every: int = option(1000, "Steps between validations.", check=at_least(1), resumable=True)
    val_fold_at: float | None = option(
        None, "Fraction of the schedule after which the validation frames join training.",
        check=fraction(closed_low=True), none="never",
    )  # fmt: skip

    def __post_init__(self) -> None:
        settle(self)

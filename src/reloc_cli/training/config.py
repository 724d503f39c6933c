"""The training configuration: one frozen TrainConfig made of the parts its consumers take whole.

``TrainConfig`` holds what a run trains (``loss``, the ``recipe`` it came from, the scene
and run folder) and five groups, each a frozen dataclass whose field defaults are the
only place those defaults are written (the CLI help and docs/cli.md read them):

- ``model``: ``ModelOptions`` (``model.networks.build_network``);
- ``sampler``: ``training.sampler.SamplerOptions`` (the batches);
- ``losses``: ``losses.combined.LossOptions`` (weights, thresholds, stage lengths);
- ``optim``: ``OptimOptions`` (Adam, the lr schedule, the length of the run);
- ``run``: ``RunOptions`` (device, seed, logging, checkpoints, validation).

Every option also has a flat name, unique across the groups (``lr``, ``batch_size``,
...): the CLI's ``--lr``, the recipes' keys, and the layout of config.json files written
before the groups existed. ``TrainConfig(scene, out, lr=1e-3)`` and
``dataclasses.replace(config, lr=1e-3)`` take flat names; ``config.option("lr")`` reads
one; ``OPTION_GROUPS`` says which group holds each.

The defaults are the paper's 7-Scenes settings (Section 4.2): Adam with lr 1e-4,
betas 0.9 / 0.999, eps 1e-8, batch 1, 600K iterations with the learning rate
halved at 30, 60, 70, 80 and 90 percent, random shifts of up to 8 px, 640x480
input (height 480). ``recipe_overrides`` names presets that set several options
together; explicit options always win over a recipe.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from reloc_cli.devices import MEMORY_FORMAT_CHOICES, PRECISION_CHOICES
from reloc_cli.errors import ConfigError
from reloc_cli.losses.combined import LossOptions, LossPlan
from reloc_cli.losses.spec import LossSpec, parse_loss_spec
from reloc_cli.training.sampler import SamplerOptions

RECIPES = ("paper", "paper-cambridge", "fast")

# Options that may differ between a run and its resumption without changing what
# is computed (where and how fast it runs, how often it logs). ``iterations`` may
# change too: it extends or shortens the run (and rescales the lr schedule).
RUNTIME_FIELDS = frozenset(
    {
        "scene_path",
        "out_dir",
        "device",
        "threads",
        "log_every",
        "checkpoint_every",
        "resume",
        "keep_checkpoints",
        "max_minutes",
        "val_every",
        "memory_format",
    }
)
RESUMABLE_CHANGES = RUNTIME_FIELDS | {"iterations", "minutes", "cap_minutes"}


@dataclass(frozen=True)
class ModelOptions:
    """The network (``model.networks.build_network``)."""

    arch: str = "dsacpp"
    """Network architecture (``reloc_cli.model.networks.ARCHS``)."""
    output_scale: float = 1.0
    """Metres per raw network output unit; 1 suits rooms, larger outdoor scenes may want 10."""


@dataclass(frozen=True)
class OptimOptions:
    """Adam, the learning-rate schedule (``training.schedule``) and the run's length."""

    iterations: int = 600_000
    """Optimiser steps in total."""
    minutes: float | None = None
    """A time budget: the schedule (lr decay, and the stage boundaries, read as fractions
    of ``iterations``) runs over this much training wall time instead of over steps, and
    training ends when it is spent, however many steps that took (``iterations`` is then
    only the base of those fractions). The linear warm-up stays in steps. A run on a
    slower or busier machine still ends with its lr decayed; it is not reproducible step
    for step."""
    cap_minutes: float | None = None
    """A time cap on a step schedule: the run follows ``iterations`` as usual unless its
    training wall time is further along, as a share of this many minutes, than its steps
    are of ``iterations``; from then on the schedule (lr, stages) follows the time, and
    training ends when either is spent. On a machine fast enough to finish the steps
    within the cap nothing changes, step for step. Ignored when ``minutes`` is set."""
    lr: float = 1e-4
    """Initial learning rate (after warm-up)."""
    adam_betas: tuple[float, float] = (0.9, 0.999)
    adam_eps: float = 1e-8
    lr_schedule: str = "step"
    """``step`` (multiply by ``lr_decay`` at each of ``lr_milestones``, fractions of
    ``iterations``: the paper's schedule) or ``cosine`` (cosine decay to zero after the
    warm-up)."""
    lr_milestones: tuple[float, ...] = (0.3, 0.6, 0.7, 0.8, 0.9)
    lr_decay: float = 0.5
    warmup_iterations: int = 0
    """Linear warm-up from 0 to ``lr`` over this many steps (0: none)."""
    grad_clip_norm: float | None = None
    """Clip the global gradient norm to this value (None: no clipping)."""


@dataclass(frozen=True)
class RunOptions:
    """Where and how the run executes, logs, checkpoints and validates."""

    device: str = "auto"
    """``auto``, ``cpu`` or ``cuda``."""
    seed: int = 0
    """Seeds the network initialisation and the sampler."""
    threads: int | None = None
    """Torch CPU threads inside train() (None: torch's default)."""
    precision: str = "fp32"
    """``fp32``; ``bf16``: the network's forward and backward under a bfloat16 autocast
    (weights, optimiser, last layer and losses stay float32), faster on a CPU with
    AVX512-BF16 (docs/results.md) and what tensor cores want on a GPU; ``auto``: bf16
    where the device runs it natively, else fp32 (``devices.resolve_precision``)."""
    memory_format: str = "auto"
    """Tensor layout of the network and its input (``devices.resolve_memory_format``):
    ``auto`` (channels_last), ``channels_last`` or ``contiguous``; results agree to float
    rounding, only the speed differs."""
    log_every: int = 100
    """Iterations between lines of metrics.jsonl."""
    checkpoint_every: int = 5000
    """Iterations between checkpoints (one is always written at the end)."""
    resume: bool = False
    """Continue from ``out_dir/checkpoint.pt``."""
    keep_checkpoints: bool = False
    """Also keep a copy of every checkpoint as ``snapshots/iter-NNNNNNN.pt`` (for
    accuracy-against-time curves)."""
    max_minutes: float | None = None
    """Stop (with a checkpoint) once this call has trained this long; the lr schedule
    still follows ``iterations``."""
    val_frames: int = 0
    """Hold back this many training frames, in whole blocks of consecutive frames
    (``training.validation``), and localize them every ``val_every`` steps (metrics.jsonl
    ``val_*``; ``best.pt`` keeps the best checkpoint). 0: off."""
    val_every: int = 1000
    """Steps between validations."""
    val_fold_at: float | None = None
    """Fraction of the schedule after which the validation frames join training
    (validation then stops); None: never."""


GROUPS: dict[str, type] = {
    "model": ModelOptions,
    "sampler": SamplerOptions,
    "losses": LossOptions,
    "optim": OptimOptions,
    "run": RunOptions,
}
"""TrainConfig's groups: attribute name -> options class."""

_TOP_LEVEL = ("scene_path", "out_dir", "loss", "recipe")


def _group_options(cls: type) -> list[dataclasses.Field]:
    """A group's fields that are options (not derived from the loss spec)."""
    return [f for f in dataclasses.fields(cls) if not f.metadata.get("from_loss_spec")]


def _option_groups() -> dict[str, str]:
    owner: dict[str, str] = {}
    for group, cls in GROUPS.items():
        for f in _group_options(cls):
            if f.name in owner or f.name in _TOP_LEVEL:
                raise AssertionError(f"option {f.name} is in two groups")  # a programming error
            owner[f.name] = group
    return owner


OPTION_GROUPS: dict[str, str] = _option_groups()
"""Flat option name -> the group that holds it (``lr`` -> ``optim``)."""


def option_default(name: str) -> Any:
    """The default of an option, read from the one place it is written."""
    if name in OPTION_GROUPS:
        (f,) = (f for f in dataclasses.fields(GROUPS[OPTION_GROUPS[name]]) if f.name == name)
    else:
        (f,) = (f for f in dataclasses.fields(TrainConfig) if f.name == name)
    if f.default is dataclasses.MISSING:
        raise KeyError(f"option {name} has no default")
    return f.default


@dataclass(frozen=True, init=False)
class TrainConfig:
    """Everything `reloc train` needs. Paths are kept as given.

    scene_path: the scene file written by `reloc prepare`.
    out_dir: the run folder (checkpoint.pt, config.json, metrics.jsonl).
    loss: a loss spec such as ``ang+multi`` (``reloc_cli.losses.spec``), stored in its
        canonical spelling; ``spec`` is it parsed (once) and ``loss_plan`` the terms it
        trains with, their weights and steps.
    recipe: the preset the options came from (recorded, not interpreted by train()).
    model, sampler, losses, optim, run: the groups (module docstring). The sampler's
        ``multi`` and ``photo`` follow the loss spec.
    """

    scene_path: Path
    out_dir: Path
    loss: str = "ang"
    recipe: str = "paper"
    model: ModelOptions = field(default_factory=ModelOptions)
    sampler: SamplerOptions = field(default_factory=SamplerOptions)
    losses: LossOptions = field(default_factory=LossOptions)
    optim: OptimOptions = field(default_factory=OptimOptions)
    run: RunOptions = field(default_factory=RunOptions)

    def __init__(
        self,
        scene_path: Path,
        out_dir: Path,
        loss: str | None = None,
        recipe: str | None = None,
        model: ModelOptions | None = None,
        sampler: SamplerOptions | None = None,
        losses: LossOptions | None = None,
        optim: OptimOptions | None = None,
        run: RunOptions | None = None,
        **options: Any,
    ) -> None:
        """Groups whole (None: their defaults) and/or single options by flat name, which
        win over the groups. Raises ConfigError for options that cannot work."""
        unknown = sorted(set(options) - set(OPTION_GROUPS))
        if unknown:
            raise TypeError(f"unknown training options: {', '.join(unknown)}")
        given = {"model": model, "sampler": sampler, "losses": losses, "optim": optim, "run": run}
        groups = {name: given[name] or cls() for name, cls in GROUPS.items()}
        flat = {name: getattr(groups[group], name) for name, group in OPTION_GROUPS.items()}
        flat.update(options)
        flat["loss"] = option_default("loss") if loss is None else loss
        flat["recipe"] = option_default("recipe") if recipe is None else recipe
        # the one parse of the loss spec: `--loss ANG`, ` ang ` and `ang` are one loss
        spec = parse_loss_spec(flat["loss"])
        flat["loss"] = str(spec)
        validate(SimpleNamespace(**flat))
        object.__setattr__(self, "scene_path", scene_path)
        object.__setattr__(self, "out_dir", out_dir)
        object.__setattr__(self, "loss", flat["loss"])
        object.__setattr__(self, "recipe", flat["recipe"])
        for name, cls in GROUPS.items():
            values = {f.name: flat[f.name] for f in _group_options(cls)}
            if cls is SamplerOptions:
                values.update(multi=spec.multi, photo=spec.photo)
            object.__setattr__(self, name, cls(**values))
        object.__setattr__(self, "_spec", spec)

    @property
    def spec(self) -> LossSpec:
        """The loss spec, parsed when the config was made."""
        return self._spec  # type: ignore[attr-defined]

    @property
    def loss_plan(self) -> LossPlan:
        """Every loss term this config trains with, its weight and the steps it is active in."""
        return LossPlan.build(self.spec, self.losses, self.optim.iterations)

    def option(self, name: str) -> Any:
        """One option by its flat name (``config.option("lr")`` is ``config.optim.lr``)."""
        if name in OPTION_GROUPS:
            return getattr(getattr(self, OPTION_GROUPS[name]), name)
        if name in _TOP_LEVEL:
            return getattr(self, name)
        raise KeyError(f"unknown training option {name!r}")

    def loss_terms(self) -> list[dict[str, Any]]:
        """Every loss term this config trains with: name, what it is, weight and the steps
        it is active in ([first, last) as iterations; with ``minutes`` the same fractions
        of the time budget). The triangulated warm start is listed by name."""
        return self.loss_plan.records()

    def to_dict(self) -> dict[str, Any]:
        """JSON-native and grouped: {scene_path, out_dir, loss, recipe, model: {...}, ...}."""
        d: dict[str, Any] = {
            "scene_path": str(self.scene_path),
            "out_dir": str(self.out_dir),
            "loss": self.loss,
            "recipe": self.recipe,
        }
        for name, cls in GROUPS.items():
            group = getattr(self, name)
            d[name] = {f.name: _json_value(getattr(group, f.name)) for f in _group_options(cls)}
        return d

    def options(self) -> dict[str, Any]:
        """Every option by flat name, JSON-native (``flat_options(self.to_dict())``)."""
        return flat_options(self.to_dict())

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        """A config from ``to_dict``'s grouped layout or from the flat layout that
        config.json and checkpoints had before the groups (every option at the top)."""
        if not isinstance(d, dict):
            raise ConfigError(f"a training config must be a JSON object, not {type(d).__name__}")
        unknown = sorted(set(d) - set(_TOP_LEVEL) - set(GROUPS) - set(OPTION_GROUPS))
        for group, cls_ in GROUPS.items():
            values = d.get(group)
            if isinstance(values, dict):
                known = {f.name for f in _group_options(cls_)}
                unknown += [f"{group}.{k}" for k in sorted(set(values) - known)]
        if unknown:
            raise ConfigError(f"unknown training options: {', '.join(unknown)}")
        flat = flat_options(d)
        for name in ("scene_path", "out_dir"):
            if name not in flat:
                raise ConfigError(f"the training config lacks {name}")
        options = {k: tuple(v) if isinstance(v, list) else v for k, v in flat.items()}
        scene_path, out_dir = Path(options.pop("scene_path")), Path(options.pop("out_dir"))
        return cls(scene_path, out_dir, **options)


def _json_value(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def flat_options(d: dict[str, Any]) -> dict[str, Any]:
    """A stored config (grouped, or flat as older runs wrote it) as one flat dict of
    option names -> values, unchecked: what a report reads from any config.json."""
    flat = {k: v for k, v in d.items() if k not in GROUPS or not isinstance(v, dict)}
    for group in GROUPS:
        if isinstance(d.get(group), dict):
            flat.update(d[group])
    return flat


def _positive_number(text: str) -> bool:
    try:
        return float(text) > 0
    except ValueError:
        return False


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise ConfigError(message)


def validate(c: SimpleNamespace) -> None:
    """Raise ConfigError, naming the CLI option, for options that cannot work.

    ``c``: every option by flat name (checked when a TrainConfig is built, before its
    groups, so the message names ``--init-depth`` rather than a field)."""
    from reloc_cli.model.networks import ARCHS

    _require(c.arch in ARCHS, f"unknown architecture {c.arch!r}; choose one of {', '.join(ARCHS)}")
    _require(c.iterations >= 1, f"--iterations must be at least 1, got {c.iterations}")
    _require(c.lr > 0, f"--lr must be positive, got {c.lr}")
    _require(
        c.lr_schedule in ("step", "cosine"),
        f"lr_schedule must be step or cosine, got {c.lr_schedule!r}",
    )
    _require(all(0 < m < 1 for m in c.lr_milestones), "lr_milestones must be fractions in (0, 1)")
    _require(c.warmup_iterations >= 0, "--warmup-iterations must be >= 0")
    _require(
        c.grad_clip_norm is None or c.grad_clip_norm > 0, "gradient clip norm must be positive"
    )
    _require(c.batch_size >= 1, f"--batch-size must be at least 1, got {c.batch_size}")
    _require(c.crops_per_frame >= 1, "--crops-per-frame must be at least 1")
    _require(
        c.crop_size is not None or c.crops_per_frame == 1,
        "--crops-per-frame needs --crop-size",
    )
    if c.crop_size is not None:
        w, h = c.crop_size
        _require(
            w >= 8 and h >= 8 and w % 8 == 0 and h % 8 == 0,
            f"--crop-size must be multiples of 8 of at least 8x8, got {w}x{h}",
        )
    _require(
        c.image_height >= 8 and c.image_height % 8 == 0,
        f"--image-height must be a positive multiple of 8, got {c.image_height}",
    )
    _require(c.max_shift >= 0, f"max_shift must be >= 0, got {c.max_shift}")
    _require(
        1.0 <= c.augment_scale <= 4.0,
        f"--augment-scale must lie in [1, 4] (1: off), got {c.augment_scale}",
    )
    _require(
        0.0 <= c.augment_rotation <= 180.0,
        f"--augment-rotation must lie in [0, 180] degrees (0: off), got {c.augment_rotation}",
    )
    _require(
        c.photo_stride in (1, 2, 4, 8),
        f"--photo-stride must be 1, 2, 4 or 8, got {c.photo_stride}",
    )
    _require(
        c.coarse_height is None
        or (c.coarse_height >= 8 and c.coarse_height % 8 == 0 and c.coarse_height < c.image_height),
        f"--coarse-height must be a multiple of 8 below --image-height, got {c.coarse_height}",
    )
    _require(0.0 < c.coarse_until < 1.0, f"--coarse-until must lie in (0, 1), got {c.coarse_until}")
    _require(c.init_iterations is None or c.init_iterations >= 0, "--init-iterations must be >= 0")
    _require(c.init_depth > 0, f"--init-depth must be positive, got {c.init_depth}")
    _require(
        c.proxy_depth is None or c.proxy_depth == "auto" or _positive_number(str(c.proxy_depth)),
        f"--proxy-depth must be auto or a positive number of metres, got {c.proxy_depth!r}",
    )
    _require(c.proxy_bound > 1.0, f"--proxy-bound must exceed 1, got {c.proxy_bound}")
    _require(
        c.rep_init_handling in ("dsacpp", "dsacstar"),
        f"--rep-init-handling must be dsacpp or dsacstar, got {c.rep_init_handling!r}",
    )
    _require(
        c.lambda_multi >= 0 and c.lambda_photo >= 0 and c.lambda_tri >= 0,
        "loss weights must be >= 0",
    )
    _require(c.max_minutes is None or c.max_minutes > 0, "--max-minutes must be positive")
    _require(c.minutes is None or c.minutes > 0, f"--minutes must be positive, got {c.minutes}")
    _require(
        c.cap_minutes is None or c.cap_minutes > 0,
        f"--cap-minutes must be positive, got {c.cap_minutes}",
    )
    _require(c.val_frames >= 0, f"--val-frames must be >= 0, got {c.val_frames}")
    _require(c.val_every >= 1, f"--val-every must be at least 1, got {c.val_every}")
    _require(
        c.val_fold_at is None or 0.0 <= c.val_fold_at < 1.0,
        f"--val-fold-at must be a fraction in [0, 1), got {c.val_fold_at}",
    )
    _require(c.warm_iterations >= 0, "--warm-iterations must be >= 0")
    _require(c.output_scale > 0, f"--output-scale must be positive, got {c.output_scale}")
    _require(
        c.precision in PRECISION_CHOICES,
        f"--precision must be one of {', '.join(PRECISION_CHOICES)}, got {c.precision!r}",
    )
    _require(
        c.memory_format in MEMORY_FORMAT_CHOICES,
        f"--memory-format must be one of {', '.join(MEMORY_FORMAT_CHOICES)}, got {c.memory_format!r}",
    )
    _require(c.threads is None or c.threads >= 1, f"--threads must be at least 1, got {c.threads}")
    _require(c.log_every >= 1, "--log-every must be at least 1")
    _require(c.checkpoint_every >= 1, "--checkpoint-every must be at least 1")
    _require(
        c.recipe in RECIPES, f"unknown recipe {c.recipe!r}; choose one of {', '.join(RECIPES)}"
    )


FAST_CAP_MINUTES = 14.0
"""The fast recipe's time cap: its 16000 steps, or as many as 14 minutes of training
allow on a slower machine (a float32-only CPU runs fewer steps a second than one
with native bfloat16), the schedule decayed either way."""

# The fast recipe: the best measured on this CPU so far (docs/results.md, "Fast
# training"). It never changes the loss spec; it adds the triangulated warm start
# (not in the paper) for the whole run, because without it depth runs away.
_FAST: dict[str, Any] = {
    "arch": "quarter",
    "image_height": 240,
    "height_from_scene": True,
    "iterations": 16000,
    "cap_minutes": FAST_CAP_MINUTES,
    "lr": 1e-3,
    "warmup_iterations": 200,
    "lr_schedule": "cosine",
    "batch_size": 2,
    "crop_size": (160, 120),
    "crops_per_frame": 1,
    "warm_iterations": 16000,
    # the single-view term 100x heavier against the multi-view term and the warm
    # start than at the paper's 60 and 1e4 (Adam ignores the loss's overall scale)
    "lambda_multi": 0.6,
    "lambda_tri": 100.0,
    "precision": "auto",
    "checkpoint_every": 1000,
    "log_every": 50,
}


# The paper's Cambridge Landmarks schedule (Sec. 4.2): "450K iterations, we halve the
# learning rate every 50K iterations after 250K iterations, and we perform no gradient
# clipping"; otherwise DSAC++'s settings, which are the paper recipe's (lr 1e-4, Adam,
# batch 1, 480 px high input, the DSAC++ network). The halvings fall at 250K, 300K,
# 350K and 400K, as DSAC++'s own code halves at its first interval boundary.
CAMBRIDGE_ITERATIONS = 450_000
_PAPER_CAMBRIDGE: dict[str, Any] = {
    "iterations": CAMBRIDGE_ITERATIONS,
    "lr_milestones": tuple(k / CAMBRIDGE_ITERATIONS for k in (250_000, 300_000, 350_000, 400_000)),
    "grad_clip_norm": None,
}


def recipe_overrides(name: str) -> dict[str, Any]:
    """The options a recipe sets, as flat option names -> values.

    ``paper`` is the dataclass defaults (the paper's 7-Scenes settings) and sets
    nothing; ``paper-cambridge`` its Cambridge schedule.
    """
    if name == "paper":
        return {}
    if name == "paper-cambridge":
        return dict(_PAPER_CAMBRIDGE)
    if name == "fast":
        return dict(_FAST)
    raise ConfigError(f"unknown recipe {name!r}; choose one of {', '.join(RECIPES)}")


def build_config(
    scene_path: Path,
    out_dir: Path,
    recipe: str | None = None,
    resume: bool = False,
    **explicit: Any,
) -> TrainConfig:
    """A config from a recipe plus explicit options (which win; None values are ignored).

    A new run starts from ``recipe`` (default ``paper``). With ``resume`` the base is
    the config stored in ``out_dir``'s checkpoint (plus ``recipe``'s options when one
    is named), so ``--resume`` alone continues a run as it was started.
    """
    given = {k: v for k, v in explicit.items() if v is not None}
    if resume:
        from reloc_cli.training.checkpoint import stored_config

        base = stored_config(Path(out_dir)).options()
        base.update(_recipe_options(recipe, given) if recipe else given)
        if _asks_for_length(given):
            base["cap_minutes"] = None  # a resumed run lengthened runs that length
        if recipe:
            base["recipe"] = recipe
        base.update(scene_path=str(scene_path), out_dir=str(out_dir), resume=True)
        return TrainConfig.from_dict(base)
    recipe = recipe or "paper"
    options = _recipe_options(recipe, given)
    return TrainConfig(scene_path=Path(scene_path), out_dir=Path(out_dir), recipe=recipe, **options)


def _asks_for_length(given: dict[str, Any]) -> bool:
    """An explicit --iterations or --minutes without --cap-minutes: a recipe's (or a
    stored run's) time cap does not apply to it."""
    return bool({"iterations", "minutes"} & given.keys()) and "cap_minutes" not in given


def _recipe_options(recipe: str, given: dict[str, Any]) -> dict[str, Any]:
    """The recipe's options overridden by the given ones."""
    preset = recipe_overrides(recipe)
    options = {**preset, **given}
    if isinstance(options.get("lr_milestones"), str):  # --lr-milestones as typed
        iterations = int(options.get("iterations", option_default("iterations")))
        options["lr_milestones"] = parse_milestones(options["lr_milestones"], iterations)
    if (
        "iterations" in given
        and "warm_iterations" not in given
        and preset.get("warm_iterations", 0) > 0
        and preset["warm_iterations"] == preset.get("iterations")
    ):
        # a recipe that warm-starts its whole run keeps doing so when the run is longer
        options["warm_iterations"] = given["iterations"]
    if _asks_for_length(given):
        options.pop("cap_minutes", None)  # the length asked for is the length run
    if "image_height" in given and "height_from_scene" not in given:
        options["height_from_scene"] = False  # the height asked for is the height used
    return options


def parse_milestones(text: str, iterations: int) -> tuple[float, ...]:
    """``--lr-milestones``: comma-separated fractions of the run (0.3,0.6) or iteration
    numbers (180000,360000), stored as fractions of ``iterations``."""
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        values = []
    if not values:
        raise ConfigError(f"--lr-milestones must be numbers separated by commas, got {text!r}")
    if all(0 < v < 1 for v in values):
        return tuple(sorted(values))
    if all(v >= 1 and float(v).is_integer() for v in values):
        if any(v >= iterations for v in values):
            raise ConfigError(f"--lr-milestones {text} must lie below --iterations ({iterations})")
        return tuple(sorted(v / iterations for v in values))
    raise ConfigError(
        f"--lr-milestones takes fractions in (0, 1) or whole iteration numbers, not a mix: {text!r}"
    )


def config_changes(stored: TrainConfig, new: TrainConfig) -> list[str]:
    """Flat names of the options that differ between two configs."""
    a, b = stored.options(), new.options()
    return sorted(k for k in a if a[k] != b.get(k))

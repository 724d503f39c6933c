"""The training configuration: one frozen TrainConfig made of the groups its consumers take whole.

``TrainConfig`` holds what a run trains (``loss``, the ``recipe`` it came from, the scene
and run folder) and five groups, each a frozen dataclass of options
(``reloc_cli.options``: a field's default, help, flag and check are written once, there):

- ``model``: ``ModelOptions`` (``model.networks.build_network``);
- ``sampler``: ``SamplerOptions`` (the batches, ``training.sampler``);
- ``losses``: ``losses.options.LossOptions`` (weights, thresholds, stage lengths);
- ``optim``: ``OptimOptions`` (Adam, the lr schedule, the length of the run);
- ``run``: ``RunOptions`` (device, seed, logging, checkpoints, validation).

Every option's name is unique across the groups (``lr``, ``batch_size``, ...): the
CLI's ``--lr``, the recipes' keys, and the layout of config.json files written before
the groups existed. ``TrainConfig(scene, out, lr=1e-3)`` and
``dataclasses.replace(config, lr=1e-3)`` take these names; ``config.option("lr")``
reads one; ``OPTION_GROUPS`` says which group holds each. ``RECIPES`` are presets
that set several options together; explicit options always win over a recipe.
No torch here.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from reloc_cli.errors import ConfigError
from reloc_cli.losses.options import LossOptions
from reloc_cli.losses.terms import LOSS_SPEC_HELP, LOSS_SPECS, LossPlan, LossSpec, parse_loss_spec
from reloc_cli.options import option, option_fields
from reloc_cli.training.options import ModelOptions, OptimOptions, RunOptions, SamplerOptions

GROUPS: dict[str, type] = {
    "model": ModelOptions,
    "sampler": SamplerOptions,
    "losses": LossOptions,
    "optim": OptimOptions,
    "run": RunOptions,
}
"""TrainConfig's groups: attribute name -> options class."""

_TOP_LEVEL = ("scene_path", "out_dir", "loss", "recipe")


def _option_groups() -> dict[str, str]:
    owner: dict[str, str] = {}
    for group, cls in GROUPS.items():
        for f, _ in option_fields(cls):
            if f.name in owner or f.name in _TOP_LEVEL:
                raise AssertionError(f"option {f.name} is in two groups")  # a programming error
            owner[f.name] = group
    return owner


OPTION_GROUPS: dict[str, str] = _option_groups()
"""Option name -> the group that holds it (``lr`` -> ``optim``)."""

RESUMABLE_CHANGES = frozenset(
    {"scene_path", "out_dir"}
    | {f.name for cls in GROUPS.values() for f, spec in option_fields(cls) if spec.resumable}
)
"""Options that may differ between a run and its resumption (``OptionSpec.resumable``)."""


def option_field(name: str) -> dataclasses.Field:
    """The field that declares an option (its default, help and check)."""
    cls = GROUPS[OPTION_GROUPS[name]] if name in OPTION_GROUPS else TrainConfig
    (f,) = (f for f in dataclasses.fields(cls) if f.name == name)
    return f


def option_default(name: str) -> Any:
    """The default of an option, read from the one place it is written."""
    f = option_field(name)
    if f.default is dataclasses.MISSING:
        raise KeyError(f"option {name} has no default")
    return f.default


@dataclass(frozen=True, init=False)
class TrainConfig:
    """Everything `reloc train` needs. Paths are kept as given.

    scene_path: the scene file written by `reloc prepare`.
    out_dir: the run folder (checkpoint.pt, config.json, metrics.jsonl).
    loss: a loss spec such as ``ang+multi`` (``losses.terms``), stored in its canonical
        spelling; ``spec`` is it parsed (once) and ``loss_plan`` the terms it trains
        with, their weights and steps.
    recipe: the preset the options came from (recorded, not interpreted by train()).
    model, sampler, losses, optim, run: the groups (module docstring). The sampler's
        ``multi`` and ``photo`` follow the loss spec's terms.
    """

    scene_path: Path
    out_dir: Path
    loss: str = option(
        "ang", f"Loss spec: {LOSS_SPEC_HELP}. One of {', '.join(LOSS_SPECS)}.", paper=True
    )
    recipe: str = option(
        "paper", "Preset: paper (the paper's 7-Scenes settings), paper-cambridge, fast (a CPU "
        "recipe with the triangulated warm start, not the paper's method). On --resume: the run's.",
    )  # fmt: skip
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
        """Groups whole (None: their defaults) and/or single options by name, which win
        over the groups. Raises ConfigError, naming the flag, for options that cannot work."""
        unknown = sorted(set(options) - set(OPTION_GROUPS))
        if unknown:
            raise TypeError(f"unknown training options: {', '.join(unknown)}")
        # the one parse of the loss spec: `--loss ANG`, ` ang ` and `ang` are one loss
        spec = parse_loss_spec(option_default("loss") if loss is None else loss)
        recipe = option_default("recipe") if recipe is None else recipe
        if recipe not in RECIPES:
            raise ConfigError(f"unknown recipe {recipe!r}; choose one of {', '.join(RECIPES)}")
        given = {"model": model, "sampler": sampler, "losses": losses, "optim": optim, "run": run}
        for name in ("losses", *(g for g in GROUPS if g != "losses")):  # the sampler reads it
            cls = GROUPS[name]
            changes = {k: v for k, v in options.items() if OPTION_GROUPS[k] == name}
            if cls is SamplerOptions:
                built = {f: spec.reads(f, self.losses) for f in ("multiview", "photometric")}
                changes.update(
                    multi=built["multiview"],
                    photo=built["photometric"],
                    points=spec.reads("points", self.losses),
                )
            group = given[name]
            group = cls(**changes) if group is None else dataclasses.replace(group, **changes)
            object.__setattr__(self, name, group)
        object.__setattr__(self, "scene_path", scene_path)
        object.__setattr__(self, "out_dir", out_dir)
        object.__setattr__(self, "loss", str(spec))
        object.__setattr__(self, "recipe", recipe)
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
        """One option by its name (``config.option("lr")`` is ``config.optim.lr``)."""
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
            d[name] = {f.name: _json_value(getattr(group, f.name)) for f, _ in option_fields(cls)}
        return d

    def options(self) -> dict[str, Any]:
        """Every option by name, JSON-native (``flat_options(self.to_dict())``)."""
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
                known = {f.name for f, _ in option_fields(cls_)}
                unknown += [f"{group}.{k}" for k in sorted(set(values) - known)]
        if unknown:
            raise ConfigError(f"unknown training options: {', '.join(unknown)}")
        options = flat_options(d)
        for name in ("scene_path", "out_dir"):
            if name not in options:
                raise ConfigError(f"the training config lacks {name}")
        scene_path, out_dir = Path(options.pop("scene_path")), Path(options.pop("out_dir"))
        return cls(scene_path, out_dir, **options)


def _json_value(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def flat_options(d: dict[str, Any]) -> dict[str, Any]:
    """A stored config (grouped, or flat as older runs wrote it) as one dict of option
    names -> values, unchecked: what a report reads from any config.json."""
    flat = {k: v for k, v in d.items() if k not in GROUPS or not isinstance(v, dict)}
    for group in GROUPS:
        if isinstance(d.get(group), dict):
            flat.update(d[group])
    return flat


FAST_CAP_MINUTES = 14.0
"""The fast recipe's time cap: its 48000 steps, or as many as 14 minutes of training
allow on a slower machine, the schedule decayed either way (a run cut short says so)."""

RECIPES: dict[str, dict[str, Any]] = {
    # the paper's 7-Scenes settings are the options' defaults
    "paper": {},
    # The paper's Cambridge Landmarks schedule (Sec. 4.2): "450K iterations, we halve the
    # learning rate every 50K iterations after 250K iterations, and we perform no gradient
    # clipping"; otherwise DSAC++'s settings, which are the paper recipe's. The halvings
    # fall at 250K, 300K, 350K and 400K, as DSAC++'s own code halves at its first
    # interval boundary.
    "paper-cambridge": {
        "iterations": 450_000,
        "lr_milestones": tuple(k / 450_000 for k in (250_000, 300_000, 350_000, 400_000)),
        "grad_clip_norm": None,
    },
    # A CPU recipe, not the paper's method (docs/training.md's recipe table; why each
    # value: docs/results.md, "The `fast` recipe's settings"). It never changes the loss
    # spec; it adds the triangulated warm start (sparse SfM points as supervision, not in
    # the paper) for the whole run, because without it depth runs away, and the dense
    # warm start (prepare's plane-sweep depth, from the images and poses) beside it.
    "fast": {
        "arch": "quarter",
        "image_height": 240,
        "height_from_scene": True,
        "iterations": 48000,
        "cap_minutes": FAST_CAP_MINUTES,
        "lr": 1e-3,
        "warmup_iterations": 200,
        "lr_schedule": "cosine",
        "batch_size": 2,
        "crop_size": (160, 120),
        "crops_per_frame": 1,
        "warm_iterations": 48000,
        # the single-view term weighs 100x more against the multi-view term than at the
        # paper's lambda of 60, and 10x more against the warm start than at its default
        # of 1000 (Adam ignores the loss's overall scale)
        "lambda_multi": 0.6,
        "lambda_tri": 100.0,
        # the dense warm start (prepare's plane-sweep depth as supervision, not in the
        # paper) beside the sparse one, at the sparse one's weight
        "lambda_depth": 100.0,
        "depth_from_scene": True,
        "precision": "auto",
        "checkpoint_every": 1000,
        "log_every": 50,
    },
}
"""Presets by name: the options each sets, by option name."""


def recipe_overrides(name: str) -> dict[str, Any]:
    """The options a recipe sets (``paper`` sets none: its settings are the defaults)."""
    if name not in RECIPES:
        raise ConfigError(f"unknown recipe {name!r}; choose one of {', '.join(RECIPES)}")
    return dict(RECIPES[name])


def build_config(
    scene_path: Path,
    out_dir: Path,
    recipe: str | None = None,
    stored: TrainConfig | None = None,
    **explicit: Any,
) -> TrainConfig:
    """A config from a recipe plus explicit options (which win; None values are ignored).

    A new run starts from ``recipe`` (default ``paper``). A resumed run (``resume``)
    starts from ``stored``, the config of its checkpoint (plus ``recipe``'s options when
    one is named), so ``--resume`` alone continues a run as it was started.
    """
    given = {k: v for k, v in explicit.items() if v is not None}
    if given.get("resume"):
        if stored is None:
            raise ValueError("resuming needs the stored config")  # a programming error
        base = stored.options()
        base.update(_recipe_options(recipe, given) if recipe else given)
        if _asks_for_length(given):
            base["cap_minutes"] = None  # a resumed run lengthened runs that length
        if recipe:
            base["recipe"] = recipe
        base.update(scene_path=str(scene_path), out_dir=str(out_dir), resume=True)
        return TrainConfig.from_dict(base)
    recipe = recipe or option_default("recipe")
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
    if "lambda_depth" in given and "depth_from_scene" not in given:
        options["depth_from_scene"] = False  # the weight asked for needs the depth
    return options


def config_changes(stored: TrainConfig, new: TrainConfig) -> list[str]:
    """Names of the options that differ between two configs."""
    a, b = stored.options(), new.options()
    return sorted(k for k in a if a[k] != b.get(k))

"""Options declared once: a dataclass field that carries its flag, help and check.

Every option of a command is one field of a frozen options group (``TrainConfig``'s
``model``, ``sampler``, ``losses``, ``optim``, ``run``; localize's solver and
refinement; ``reloc map``'s groups). ``option()`` makes the field; its metadata
(``OptionSpec``) holds what the command line and the checks need, so the default is
written once (the field's), the help once (``help``), the rule once (``check``):

    lr: float = option(1e-4, "Initial learning rate (after warm-up).", check=positive)

A group calls ``settle(self)`` in ``__post_init__``: each value is coerced (a string
from the command line, a list from JSON) and checked, and a value that cannot work
raises ConfigError naming the flag (``--lr must be positive, got 0.0``). Rules that
tie several fields stay in that ``__post_init__``, after ``settle``.
``cli/fields.py`` turns the groups into Typer options. This module imports neither
torch nor typer, so ``reloc --help`` starts at once.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from reloc_cli.errors import ConfigError


@dataclass(frozen=True)
class Check:
    """A rule for one value: ``ok(value)``, worded for the error (``must be <what>``)."""

    ok: Callable[[Any], bool]
    what: str

    def __call__(self, value: Any) -> bool:
        try:
            return bool(self.ok(value))
        except TypeError:  # a value of the wrong type cannot pass
            return False


positive = Check(lambda v: v > 0, "positive")
non_negative = Check(lambda v: v >= 0, ">= 0")


def at_least(n: float) -> Check:
    return Check(lambda v: v >= n, f"at least {n:g}")


def between(lo: float, hi: float, note: str = "") -> Check:
    """lo <= v <= hi."""
    return Check(lambda v: lo <= v <= hi, f"in [{lo:g}, {hi:g}]{note}")


def fraction(closed_low: bool = False) -> Check:
    """A share of the run: (0, 1), or [0, 1) with ``closed_low``."""
    if closed_low:
        return Check(lambda v: 0 <= v < 1, "a fraction in [0, 1)")
    return Check(lambda v: 0 < v < 1, "a fraction in (0, 1)")


def one_of(choices: Sequence[Any]) -> Check:
    return Check(lambda v: v in choices, "one of " + ", ".join(str(c) for c in choices))


def multiple_of(k: int, minimum: int | None = None) -> Check:
    low = k if minimum is None else minimum
    return Check(lambda v: v >= low and v % k == 0, f"a multiple of {k} of at least {low}")


@dataclass(frozen=True)
class OptionSpec:
    """What a field's metadata says about it as an option.

    help: the one description (CLI help, docs/cli.md).
    flag: the command-line flag(s), e.g. ``--height-from-scene/--fixed-height``
        (default: ``--`` and the name with dashes; bools get ``--x/--no-x``).
    check: the rule a value must pass (None values pass: None is "off").
    coerce: ``coerce(value, group)`` turns what a user or a JSON file gives (a string,
        a list) into the field's type; may raise ConfigError.
    cli: False for options a config file may set but the command line does not show.
    none: how the help words a default of None ("off", "never").
    paper: the default is the paper's setting (the help says so).
    show: how the help writes a value (default: ``value_text``).
    metavar: the placeholder in the help (TEXT, INTEGER, ... by default).
    resumable: may differ between a run and its resumption (where and how fast it
        runs, how often it logs, how long it goes on) without changing what is computed.
    """

    help: str
    flag: str | None = None
    check: Check | None = None
    coerce: Callable[[Any, Any], Any] | None = None
    cli: bool = True
    none: str = "off"
    paper: bool = False
    show: Callable[[Any], str] | None = None
    metavar: str | None = None
    resumable: bool = False


_KEY = "reloc_option"


def option(
    default: Any = dataclasses.MISSING,
    help: str = "",
    *,
    derived: bool = False,
    **spec: Any,
) -> Any:
    """A dataclass field that is an option (see ``OptionSpec`` for ``spec``).

    ``derived``: set by its owner from another option (not an option itself)."""
    metadata = {} if derived else {_KEY: OptionSpec(help, **spec)}
    if isinstance(default, list | dict | set):
        raise TypeError("an option's default must be immutable (use a tuple)")
    return dataclasses.field(default=default, metadata=metadata)


def spec_of(f: dataclasses.Field) -> OptionSpec | None:
    return f.metadata.get(_KEY)


def option_fields(cls: type) -> Iterator[tuple[dataclasses.Field, OptionSpec]]:
    """A group's option fields with their specs, in declaration order."""
    for f in dataclasses.fields(cls):
        spec = spec_of(f)
        if spec is not None:
            yield f, spec


def flags(f: dataclasses.Field, spec: OptionSpec) -> str:
    """The field's flag as the command line spells it."""
    return spec.flag or "--" + f.name.replace("_", "-")


def flag_name(f: dataclasses.Field, spec: OptionSpec) -> str:
    """What a message calls the option: its positive flag (``--height-from-scene``), or
    for an option the command line does not show, its name in config.json."""
    return flags(f, spec).split("/")[0] if spec.cli else f.name


def value_text(value: Any) -> str:
    """A value as the help writes it: on/off, 1e-04 -> 0.0001, tuples with commas."""
    if value is None or value is False:
        return "off"
    if value is True:
        return "on"
    if isinstance(value, tuple):
        return ",".join(value_text(v) for v in value)
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def show(spec: OptionSpec, value: Any) -> str:
    if value is None:
        return spec.none
    return spec.show(value) if spec.show is not None else value_text(value)


def settle(group: Any) -> None:
    """Coerce and check every option of a frozen dataclass instance, in place.

    Raises ConfigError naming the flag of the first value that cannot work."""
    for f, spec in option_fields(type(group)):
        value = getattr(group, f.name)
        if value is None:
            continue
        if spec.coerce is not None:
            value = spec.coerce(value, group)
            object.__setattr__(group, f.name, value)
        if spec.check is not None and not spec.check(value):
            raise ConfigError(f"{flag_name(f, spec)} must be {spec.check.what}, got {value!r}")


def require(ok: bool, message: str) -> None:
    """A rule that ties several options: ConfigError(message) unless ``ok``."""
    if not ok:
        raise ConfigError(message)


def number_list(text: Any, what: str) -> tuple[float, ...]:
    """``0.3,0.6`` (or a list from JSON) -> (0.3, 0.6)."""
    if isinstance(text, list | tuple):
        return tuple(float(v) for v in text)
    try:
        values = tuple(float(v) for v in str(text).split(",") if v.strip())
    except ValueError:
        values = ()
    if not values:
        raise ConfigError(f"{what} must be numbers separated by commas, got {text!r}")
    return values


def parse_intrinsics(text: Any, _: Any = None) -> tuple[float, float, float, float]:
    """``fx,fy,cx,cy`` (``--K``) -> four floats; a ConfigError naming the expected form."""
    if isinstance(text, list | tuple):
        text = ",".join(str(v) for v in text)
    try:
        values = tuple(float(p.strip()) for p in str(text).split(","))
    except ValueError:
        values = ()
    if len(values) != 4 or not all(map(math.isfinite, values)) or min(values[:2]) <= 0:
        raise ConfigError(f"--K must be fx,fy,cx,cy with positive focal lengths, got {text!r}")
    return values  # type: ignore[return-value]


def size_pair(text: Any, what: str) -> tuple[int, int]:
    """``160x120`` (or [160, 120] from JSON) -> (160, 120): width x height."""
    if isinstance(text, list | tuple) and len(text) == 2:
        return int(text[0]), int(text[1])
    parts = str(text).lower().split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise ConfigError(f"{what} must look like 160x120 (width x height), got {text!r}")
    return int(parts[0]), int(parts[1])

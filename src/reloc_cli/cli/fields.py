"""Typer options made from option groups: each field of a group becomes one ``--flag``.

``with_options(GROUP, ...)`` decorates a command: the options of the groups' fields
(``reloc_cli.options``) are added to its signature, each defaulting to None (not
given), and the command receives the ones given as ``options``, a dict of option
name -> value as typed. The groups check and coerce them (a ``--crop-size 160x120``
string becomes (160, 120) in ``SamplerOptions``), so this adapter only spells them.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import types
import typing
from collections.abc import Callable, Sequence
from typing import Annotated, Any

import typer

from reloc_cli.options import OptionSpec, flags, option_fields, show


def _cli_type(cls: type, f: dataclasses.Field, spec: OptionSpec) -> type:
    """What Typer parses the flag as: the field's type without None (a fixed tuple:
    that many values); text when the group coerces it (sizes, lists, 'auto or metres')."""
    hint = typing.get_type_hints(cls)[f.name]
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    base = args[0] if typing.get_origin(hint) in (typing.Union, types.UnionType) else hint
    fixed_tuple = typing.get_origin(base) is tuple and ... not in typing.get_args(base)
    if len(args) == 1 and spec.coerce is None and fixed_tuple:
        return base  # N values after the flag (--known-distance A B METRES)
    if len(args) > 1 or spec.coerce is not None or typing.get_origin(base) is not None:
        return str
    return base


def default_text(f: dataclasses.Field, spec: OptionSpec) -> str:
    """``(paper: 480)`` or ``(default: off)``: the field's default as the help words it."""
    label = "paper" if spec.paper else "default"
    return f"({label}: {show(spec, f.default)})"


def option_parameters(
    groups: Sequence[tuple[type, str]],
    skip: Sequence[str] = (),
    describe_default: Callable[[dataclasses.Field, OptionSpec], str] = default_text,
) -> list[inspect.Parameter]:
    """One keyword parameter per CLI option of ``groups`` ((class, help panel) pairs)."""
    parameters = []
    for cls, panel in groups:
        for f, spec in option_fields(cls):
            if not spec.cli or f.name in skip:
                continue
            help_text = f"{spec.help} {describe_default(f, spec)}"
            info = typer.Option(
                *flags(f, spec).split(" "),
                help=help_text,
                show_default=False,
                metavar=spec.metavar,
                rich_help_panel=panel,
            )
            annotation = Annotated[_cli_type(cls, f, spec) | None, info]  # type: ignore[valid-type]
            parameters.append(
                inspect.Parameter(
                    f.name, inspect.Parameter.KEYWORD_ONLY, default=None, annotation=annotation
                )
            )
    return parameters


def with_options(
    *groups: tuple[type, str],
    skip: Sequence[str] = (),
    describe_default: Callable[[dataclasses.Field, OptionSpec], str] = default_text,
) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Add the options of ``groups`` to a command; it receives the given ones as ``options``.

    The command's own parameters come first (its arguments and the options that are
    not fields of a group); it must take ``options: dict[str, Any]``."""

    def decorate(command: Callable[..., Any]) -> Callable[..., Any]:
        own = inspect.signature(command)
        hints = typing.get_type_hints(command, include_extras=True)
        kept = [
            p.replace(annotation=hints.get(p.name, p.annotation))
            for p in own.parameters.values()
            if p.name != "options"
        ]
        added = option_parameters(groups, skip, describe_default)
        names = [p.name for p in added]

        @functools.wraps(command)
        def run(*args: Any, **kwargs: Any) -> Any:
            given = {name: kwargs.pop(name) for name in names}
            options = {name: value for name, value in given.items() if value is not None}
            return command(*args, options=options, **kwargs)

        parameters = kept + added
        run.__signature__ = own.replace(parameters=parameters)  # type: ignore[attr-defined]
        run.__annotations__ = {p.name: p.annotation for p in parameters}
        return run

    return decorate


def split_options(options: dict[str, Any], *groups: type) -> list[dict[str, Any]]:
    """``options`` (name -> value) shared out among ``groups`` by their fields' names,
    in the order given, then a last dict of the rest."""
    parts: list[dict[str, Any]] = []
    rest = dict(options)
    for cls in groups:
        names = {f.name for f, _ in option_fields(cls)}
        parts.append({k: rest.pop(k) for k in list(rest) if k in names})
    return [*parts, rest]

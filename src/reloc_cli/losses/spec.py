"""The one parser for loss specs such as ``ang+multi`` (``--loss``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from reloc_cli.errors import ConfigError

LOSS_SPECS: tuple[str, ...] = (
    "rep",
    "rep+init",
    "ang",
    "ang+multi",
    "ang+photo",
    "ang+multi+photo",
)
"""Every valid spec, in canonical spelling (for help texts and error messages)."""

LOSS_SPEC_HELP = (
    "rep: Eq. 1 from scratch; rep+init: DSAC++ (constant-depth init, then rep); "
    "ang: Eq. 2; ang+multi: Eq. 4; ang+photo: Eq. 7; ang+multi+photo: both terms"
)


@dataclass(frozen=True)
class LossSpec:
    """A parsed loss spec: the single-view base loss and the terms added to it."""

    base: Literal["rep", "ang"]
    init: bool = False
    multi: bool = False
    photo: bool = False

    def __str__(self) -> str:
        parts = [self.base]
        parts += [name for name, on in (("init", self.init), ("multi", self.multi)) if on]
        parts += ["photo"] if self.photo else []
        return "+".join(parts)


def parse_loss_spec(text: str) -> LossSpec:
    """Parse e.g. ``ang+multi`` (terms in any order, case and spaces ignored).

    >>> parse_loss_spec("ang+photo+multi")
    LossSpec(base='ang', init=False, multi=True, photo=True)
    """
    parts = [part.strip().lower() for part in str(text).split("+")]
    bases = [part for part in parts if part in ("rep", "ang")]
    extras = set(parts) - set(bases)
    if len(bases) == 1 and len(set(parts)) == len(parts) and extras <= {"init", "multi", "photo"}:
        spec = LossSpec(bases[0], "init" in extras, "multi" in extras, "photo" in extras)  # type: ignore[arg-type]
        if str(spec) in LOSS_SPECS:
            return spec
    raise ConfigError(f"unknown loss spec {text!r}; valid specs: {', '.join(LOSS_SPECS)}")

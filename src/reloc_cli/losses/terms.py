"""The loss terms as data: ``TERMS``, the loss spec (a set of their names), the run's plan.

A loss spec such as ``ang+multi`` is a set of names from ``TERMS``: one base term
(``rep``: Eq. 1, ``ang``: Eq. 2) and the terms added to it, each allowed only with
the bases it names. Everything else derives from the table: ``LOSS_SPECS`` (every
valid spec), ``LOSS_SPEC_HELP``, the parser's rules, the stages a run has and which
terms are active in each (``LossPlan``; config.json's ``loss_terms``), and
``losses.combined.compute_loss``, which sums the active terms in table order.

Each term's ``compute`` names its function (``module:function``: it takes the step's
shared quantities, ``losses.combined.LossStep``, and returns the mean term), so this
module, and with it ``reloc train --help``, needs no torch. A new term is one entry
here, its function beside its siblings in ``losses/combined.py``, and a test.

Per-cell terms are averaged over the h*w cells and the batch, so every term is "per
prediction" and lambda_multi / lambda_photo weigh them as in Eq. 4 and 7.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Literal

from reloc_cli.errors import ConfigError
from reloc_cli.losses.options import LossOptions

Stage = Literal["init", "warm", "main"]
STAGES: tuple[Stage, ...] = ("init", "warm", "main")
"""A run's stages in order: 'init' (rep+init's constant-depth targets), 'warm' (the
triangulated warm start), 'main' (the loss proper)."""

_AFTER_INIT = frozenset({"warm", "main"})


@dataclass(frozen=True)
class Term:
    """One entry of ``TERMS``.

    name: its name in a loss spec (``init`` in ``rep+init``) and in the plan.
    role: ``base`` (a spec has exactly one), ``extra`` (added by name) or ``implied``
        (on whenever the terms in ``needs`` are and its weight is not 0: the warm
        start's terms, whose steps an option sets).
    needs: extra: the bases it combines with; implied: the names that switch it on.
    what: one line for config.json, the report and the --loss help.
    metric: its name in metrics.jsonl (``single`` for the base, whichever it is).
    stages: the stages it is active in.
    weight: the LossOptions field that weighs it (None: 1).
    reads: the TrainBatch field it needs from the sampler (None: the image and pose only).
    compute: ``module:function`` of its mean over one step.
    """

    name: str
    role: Literal["base", "extra", "implied"]
    what: str
    compute: str
    needs: tuple[str, ...] = ()
    metric: str = ""
    stages: frozenset[str] = _AFTER_INIT
    weight: str | None = None
    reads: Literal["multiview", "photometric", "points"] | None = None

    def __post_init__(self) -> None:
        if not self.metric:
            object.__setattr__(self, "metric", self.name)

    def applies(self, spec: LossSpec, options: LossOptions) -> bool:
        if self.role == "implied":
            return all(name in spec for name in self.needs) and self.weight_in(options) != 0
        return self.name in spec

    def weight_in(self, options: LossOptions) -> float:
        return 1.0 if self.weight is None else float(getattr(options, self.weight))


_C = "reloc_cli.losses.combined"  # where the term functions live (any module may hold one)

TERMS: tuple[Term, ...] = (
    Term("init", "extra", "DSAC++ constant-depth targets", f"{_C}:init_term",
         needs=("rep",), stages=frozenset({"init"})),
    Term("rep", "base", "rep (Eq. 1)", f"{_C}:rep_term", metric="single"),
    Term("ang", "base", "ang (Eq. 2)", f"{_C}:ang_term", metric="single"),
    Term("multi", "extra", "multi-view (Eq. 4)", f"{_C}:multi_term", needs=("ang",),
         weight="lambda_multi", reads="multiview"),
    Term("tri", "implied", "triangulated warm start (sparse SfM points; not in the paper)",
         f"{_C}:tri_term", needs=("multi",), stages=frozenset({"warm"}), weight="lambda_tri",
         reads="multiview"),
    Term("depth", "implied", "dense warm start (prepare's plane-sweep depth of the training "
         "frames, from their images and poses; not in the paper)", f"{_C}:depth_term",
         needs=("ang",), stages=frozenset({"warm"}), weight="lambda_depth", reads="points"),
    Term("photo", "extra", "photometric (Eq. 5-7)", f"{_C}:photo_term", needs=("ang",),
         weight="lambda_photo", reads="photometric"),
)  # fmt: skip
"""Every loss term, in the order they are summed."""

_BY_NAME = {t.name: t for t in TERMS}
_BASES = tuple(t for t in TERMS if t.role == "base")
_EXTRAS = tuple(t for t in TERMS if t.role == "extra")


@dataclass(frozen=True)
class LossSpec:
    """A parsed loss spec: a base term and the extras added to it (names of ``TERMS``).

    >>> "multi" in parse_loss_spec("ang+multi")
    True
    """

    names: frozenset[str]

    def __contains__(self, name: object) -> bool:
        return name in self.names

    @property
    def base(self) -> str:
        (base,) = (t.name for t in _BASES if t.name in self.names)
        return base

    def reads(self, field: str, options: LossOptions) -> bool:
        """Whether a term of this spec needs the batch's ``field`` (multiview,
        photometric, points)."""
        return any(t.reads == field and t.applies(self, options) for t in TERMS)

    def __str__(self) -> str:
        """The canonical spelling: the base, then the extras in table order."""
        extras = [t.name for t in _EXTRAS if t.name in self.names]
        return "+".join([self.base, *extras])


def _valid_specs() -> tuple[str, ...]:
    specs = []
    for base in _BASES:
        extras = [t.name for t in _EXTRAS if base.name in t.needs]
        for k in range(len(extras) + 1):
            for chosen in itertools.combinations(extras, k):
                specs.append(str(LossSpec(frozenset((base.name, *chosen)))))
    return tuple(specs)


LOSS_SPECS: tuple[str, ...] = _valid_specs()
"""Every valid spec, in canonical spelling (help texts and error messages)."""

LOSS_SPEC_HELP = (
    " or ".join(t.what for t in _BASES)
    + ", plus "
    + ", ".join(f"+{t.name} (with {'/'.join(t.needs)}): {t.what}" for t in _EXTRAS)
)
"""One line on each name a spec is made of."""


def parse_loss_spec(text: str) -> LossSpec:
    """Parse e.g. ``ang+multi`` (terms in any order, case and spaces ignored).

    >>> str(parse_loss_spec("photo+ang+multi"))
    'ang+multi+photo'
    """
    parts = [part.strip().lower() for part in str(text).split("+")]
    names = frozenset(parts)
    bases = [t for t in _BASES if t.name in names]
    known = {t.name for t in (*_BASES, *_EXTRAS)}
    if len(bases) == 1 and len(names) == len(parts) and names <= known:
        extras = [_BY_NAME[n] for n in names - {bases[0].name}]
        if all(bases[0].name in t.needs for t in extras):
            return LossSpec(names)
    raise ConfigError(f"unknown loss spec {text!r}; valid specs: {', '.join(LOSS_SPECS)}")


def active_terms(spec: LossSpec, options: LossOptions, stage: str) -> list[Term]:
    """The entries of ``TERMS`` that ``spec`` trains with in ``stage``."""
    return [t for t in TERMS if stage in t.stages and t.applies(spec, options)]


def has_stage(spec: LossSpec, options: LossOptions, stage: str) -> bool:
    """'main' always; 'init' / 'warm' when a term of ``spec`` is active in that stage alone."""
    return stage == "main" or any(t.stages == {stage} and t.applies(spec, options) for t in TERMS)


@dataclass(frozen=True)
class PlannedTerm:
    """A term of a run: its weight and the steps [first, last) it is active in."""

    name: str
    what: str
    weight: float
    first: int
    last: int

    def record(self) -> dict[str, object]:
        return {"term": self.name, "what": self.what, "weight": self.weight,
                "iterations": [self.first, self.last]}  # fmt: skip


def describe(term: Term, spec: LossSpec, options: LossOptions) -> str:
    """What ``term`` computes in ``spec``: the base term's variant is named."""
    if term.name == "rep" and "init" in spec:
        who = "DSAC++" if options.rep_init_handling == "dsacpp" else "DSAC*"
        return f"{term.what} with {who}'s handling of invalid predictions"
    if term.name == "ang" and "multi" in spec:
        return f"{term.what} on cells without correspondences (Eq. 4's P_i^-)"
    return term.what


@dataclass(frozen=True)
class LossPlan:
    """A loss spec laid over a run: which terms are active, with which weights, in which
    steps. Stage 'init' covers [0, init_end) (rep+init only), stage 'warm'
    [init_end, warm_end) (+multi with a warm start only), 'main' the rest; with a time
    budget the same fractions of the budget."""

    spec: LossSpec
    options: LossOptions
    iterations: int
    init_end: int
    warm_end: int

    @staticmethod
    def init_steps(options: LossOptions, iterations: int) -> int:
        """rep+init's constant-depth steps: ``init_iterations``, or a third of the run."""
        if options.init_iterations is not None:
            return options.init_iterations
        return iterations // 3

    @classmethod
    def build(cls, spec: LossSpec, options: LossOptions, iterations: int) -> LossPlan:
        init_end = cls.init_steps(options, iterations) if has_stage(spec, options, "init") else 0
        warm = options.warm_iterations if has_stage(spec, options, "warm") else 0
        return cls(spec, options, iterations, init_end, max(init_end, min(warm, iterations)))

    def stage(self, at: float) -> Stage:
        """The stage at ``at``, a fraction of the run (steps, or the time budget)."""
        if has_stage(self.spec, self.options, "init") and at < self.init_end / self.iterations:
            return "init"
        if (
            has_stage(self.spec, self.options, "warm")
            and at < self.options.warm_iterations / self.iterations
        ):
            return "warm"
        return "main"

    def _windows(self) -> dict[str, tuple[int, int]]:
        """The stages this run has, each as steps [first, last)."""
        windows = {"main": (self.warm_end, self.iterations)}
        if has_stage(self.spec, self.options, "init"):
            windows["init"] = (0, self.init_end)
        if has_stage(self.spec, self.options, "warm") and self.options.warm_iterations > 0:
            windows["warm"] = (self.init_end, self.warm_end)
        return windows

    @property
    def terms(self) -> tuple[PlannedTerm, ...]:
        """Every term of the run, each with the steps of the stages it is active in."""
        windows = self._windows()
        planned = []
        for term in TERMS:
            spans = [windows[s] for s in STAGES if s in term.stages and s in windows]
            if spans and term.applies(self.spec, self.options):
                first, last = min(a for a, _ in spans), max(b for _, b in spans)
                what = describe(term, self.spec, self.options)
                planned.append(
                    PlannedTerm(term.metric, what, term.weight_in(self.options), first, last)
                )
        return tuple(planned)

    def records(self, time_budget: bool = False) -> list[dict[str, object]]:
        """config.json's ``loss_terms``: term, what, weight, ``share_of_run`` [first, last)
        as fractions of the schedule, and iterations [first, last). With ``time_budget``
        (a ``--minutes`` run, whose stages follow wall time) the step numbers are only
        nominal, so they are left out and the shares are of the time budget."""
        records = []
        for t in self.terms:
            record = t.record()
            record["share_of_run"] = [
                round(t.first / self.iterations, 4),
                round(t.last / self.iterations, 4),
            ]
            if time_budget:
                del record["iterations"]
            records.append(record)
        return records

"""The CLI's progress bars: rich drawings of the library's progress events
(``reloc_cli.progress``). Each command's bars are one class or factory below, used as
``with TrainingBars(enabled=not quiet) as progress: train(config, progress)``;
disabled, a sink draws nothing (``--quiet``). ``console``: where to draw (default:
stderr, but ``reloc synth``'s bars go to stdout as they always have).
"""

from __future__ import annotations

from types import TracebackType
from typing import Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    Task,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from reloc_cli.cli.common import console as stdout_console
from reloc_cli.cli.common import err_console
from reloc_cli.progress import Count


class RichBars:
    """A ProgressSink that draws each task as a row of one rich Progress, live inside
    ``with``. A task's row shows its name, or the ``label`` an event carries;
    ``defaults`` are the rich fields each row starts with (those its columns show),
    ``fields`` turns an event's info into rich fields (subclasses)."""

    def __init__(
        self,
        *columns: ProgressColumn,
        console: Console,
        transient: bool = False,
        enabled: bool = True,
        defaults: dict[str, Any] | None = None,
    ) -> None:
        self.defaults = dict(defaults or {})
        self._columns = columns
        self._console = console
        self._transient = transient
        self._enabled = enabled
        self._bar: Progress | None = None
        self._inside = False
        self._ids: dict[str, TaskID] = {}

    def __enter__(self) -> RichBars:
        self._inside = self._enabled
        return self

    def _live(self) -> Progress | None:
        """The rich Progress, started at the first task: a command that fails before
        any (bad input) prints its one error line and no empty bar."""
        if self._bar is None and self._inside:
            self._bar = Progress(*self._columns, console=self._console, transient=self._transient)
            self._bar.__enter__()
        return self._bar

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._inside = False
        if self._bar is not None:
            self._bar.__exit__(exc_type, exc, tb)
            self._bar = None

    def fields(self, task: str, info: dict[str, Any]) -> dict[str, Any]:
        return {}

    def start(self, task: str, total: Count, done: float = 0, **info: Any) -> None:
        bar = self._live()
        if bar is None:
            return
        self._ids[task] = bar.add_task(
            str(info.get("label", task)),
            total=total,
            completed=done,
            **{**self.defaults, **self.fields(task, info)},
        )

    def update(
        self, task: str, advance: float = 0, done: Count = None, total: Count = None, **info: Any
    ) -> None:
        if self._live() is None:
            return
        if task not in self._ids:
            self.start(task, total, **info)
        change: dict[str, Any] = {}
        if advance:
            change["advance"] = advance
        if done is not None:
            change["completed"] = done
        if total is not None:
            change["total"] = total
        if "label" in info:
            change["description"] = str(info["label"])
        self._bar.update(self._ids[task], **change, **self.fields(task, info))

    def end(self, task: str) -> None:
        pass

    def _task(self, task: str) -> Task:
        if self._bar is None:
            raise RuntimeError(f"progress task {task!r} used outside its bar")
        return next(t for t in self._bar.tasks if t.id == self._ids[task])


_EMA = 0.05


class TrainingBars(RichBars):
    """``reloc train``: iteration, loss, valid share, it/s and ETA. Loss and valid
    share are exponential moving averages (factor 0.05): a single step's values
    jump too much to read. A time-budgeted run counts per mille of its budget."""

    def __init__(self, enabled: bool = True, console: Console | None = None) -> None:
        super().__init__(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("loss {task.fields[loss]}"),
            TextColumn("valid {task.fields[valid]}"),
            TextColumn("{task.fields[rate]}"),
            TimeRemainingColumn(),
            console=console or err_console,
            enabled=enabled,
            defaults={"loss": "-", "valid": "-", "rate": ""},
        )
        self._ema: dict[str, float] = {}
        self._timed = False

    def start(self, task: str, total: Count, done: float = 0, **info: Any) -> None:
        minutes = info.get("budget_minutes")
        if task == "training" and minutes is not None:
            self._timed = True
            steps = info.get("budget_steps")
            budget = f"{minutes:g} min" if steps is None else f"{steps:,} steps or {minutes:g} min"
            info = {**info, "label": f"training ({budget} budget, per mille)"}
        super().start(task, total, done, **info)

    def fields(self, task: str, info: dict[str, Any]) -> dict[str, Any]:
        if task != "training" or ("loss" not in info and "valid_share" not in info):
            return {}
        for key in ("loss", "valid_share"):
            if key in info:
                old = self._ema.get(key)
                new = float(info[key])
                self._ema[key] = new if old is None else (1 - _EMA) * old + _EMA * new
        speed = None if self._timed else self._task(task).speed  # per mille/s says nothing
        return {
            "loss": f"{self._ema.get('loss', float('nan')):.4g}",
            "valid": f"{100 * self._ema.get('valid_share', float('nan')):.0f}%",
            "rate": f"{speed:.2f} it/s" if speed else "",
        }


class LocalizeBars(RichBars):
    """``reloc localize``: frames done, frames solved and ETA; the summary table
    replaces it (transient), and an error stays one line."""

    def __init__(self, enabled: bool = True, console: Console | None = None) -> None:
        super().__init__(
            TextColumn("[bold]localize"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("solved {task.fields[solved]}"),
            TimeRemainingColumn(),
            console=console or err_console,
            transient=True,
            enabled=enabled,
            defaults={"solved": 0},
        )

    def fields(self, task: str, info: dict[str, Any]) -> dict[str, Any]:
        return {"solved": info["solved"]} if "solved" in info else {}


def prepare_bars(enabled: bool = True, console: Console | None = None) -> RichBars:
    """``reloc prepare``: one row per stage, with its elapsed time."""
    return RichBars(
        TextColumn("[bold]{task.description:<12}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console or err_console,
        enabled=enabled,
    )


def map_bars(enabled: bool = True, console: Console | None = None) -> RichBars:
    """``reloc map``: one row per stage (scan video, frames, features, matching, mapping,
    undistort, write), with its elapsed time."""
    return RichBars(
        TextColumn("[bold]{task.description:<10}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console or err_console,
        enabled=enabled,
    )


class SynthBars(RichBars):
    """``reloc synth``: building textures, then the frames rendered, frames/s and ETA."""

    def __init__(self, enabled: bool = True, console: Console | None = None) -> None:
        super().__init__(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[fps]}"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=console or stdout_console,
            enabled=enabled,
            defaults={"fps": ""},
        )

    def fields(self, task: str, info: dict[str, Any]) -> dict[str, Any]:
        fps = info.get("frames_per_s")
        return {"fps": f"{fps:.1f} frames/s"} if fps is not None else {}


def predict_bars(name: str, enabled: bool = True, console: Console | None = None) -> RichBars:
    """``reloc export --ply`` (``predict``) and ``reloc report --model`` (``point cloud``):
    frames predicted, gone when done."""
    return RichBars(
        TextColumn(f"[bold]{name}"),
        BarColumn(),
        MofNCompleteColumn(),
        console=console or err_console,
        transient=True,
        enabled=enabled,
    )

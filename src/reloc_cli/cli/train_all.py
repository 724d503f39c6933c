"""`reloc train-all`: many scene files, one `reloc train` process per device or job slot."""

from __future__ import annotations

import shlex
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from reloc_cli.cli.common import console, err_console, handle_errors
from reloc_cli.cli.options import QuietOption
from reloc_cli.errors import ConfigError
from reloc_cli.training.many import SceneJob, SceneOutcome, plan, train_many

INTERRUPTED_EXIT = 130
# chosen per scene by train-all itself
_RESERVED = ("--out", "--device", "--resume", "--nproc", "--quiet", "-q")

HELP = """Train many scene files: one `reloc train` process per device or job slot.

Each scene trains in OUT/<scene file name>/ (its output in OUT/logs/<name>.log) with the same --train-args. A failed scene is reported and the others go on; rerunning the same command skips finished scenes and resumes unfinished ones. One summary table at the end; exit code 1 if a scene failed, 130 if interrupted (Ctrl-C: every running scene writes a checkpoint).

Slots: --devices cuda:0,cuda:1 runs one process per GPU (each sees only its GPU); --jobs K runs K processes at once, spread over the devices (default: one per device); CPU processes share the cores.

Example: reloc train-all chess.h5 fire.h5 heads.h5 --out runs/ --devices cuda:0,cuda:1 --train-args "--loss ang+multi"

Example: reloc train-all scenes/*.h5 --out runs/ --jobs 2 --devices cpu --train-args "--recipe fast"
"""


def register(app: typer.Typer) -> None:
    @app.command("train-all", help=HELP)
    @handle_errors
    def train_all_cmd(
        scenes: Annotated[
            list[Path],
            typer.Argument(help="Scene files written by `reloc prepare`.", dir_okay=False),
        ],
        out: Annotated[
            Path, typer.Option("--out", help="Folder of the run folders.", file_okay=False)
        ],
        devices: Annotated[
            str,
            typer.Option(
                "--devices", help="Comma-separated devices of the slots: cpu, cuda, cuda:0,cuda:1."
            ),
        ] = "auto",
        jobs: Annotated[
            int | None,
            typer.Option("--jobs", help="Processes at once. (default: one per device)"),
        ] = None,
        train_args: Annotated[
            str | None,
            typer.Option(
                "--train-args",
                help='Options of `reloc train` for every scene, quoted: "--loss ang+multi '
                '--recipe fast" (not --out, --device, --resume, --nproc).',
            ),
        ] = None,
        quiet: QuietOption = False,
    ) -> None:

        device_list = [d.strip() for d in devices.split(",") if d.strip()]
        args, iterations = _check_train_args(app, train_args or "", scenes[0], out)
        planned = plan(scenes, out)
        slots = jobs if jobs is not None else len(device_list)
        with _SweepProgress(len(planned), enabled=not quiet) as progress:
            outcomes = train_many(
                planned, device_list, slots, args, iterations, on_event=progress.event
            )
        console.print(summary_table(outcomes))
        if any(o.status in ("interrupted", "not started") for o in outcomes):
            err_console.print(
                "[yellow]interrupted[/]; run the same command again to resume", highlight=False
            )
            raise typer.Exit(code=INTERRUPTED_EXIT)
        failed = [o for o in outcomes if o.status == "failed"]
        if failed:
            err_console.print(
                f"[bold red]error:[/] {len(failed)} of {len(outcomes)} scenes failed "
                f"(logs in {out / 'logs'})",
                highlight=False,
            )
            raise typer.Exit(code=1)


def _check_train_args(
    app: typer.Typer, text: str, scene: Path, out: Path
) -> tuple[list[str], int | None]:
    """Split --train-args and parse them as `reloc train` would (one error, up front)."""
    try:
        args = shlex.split(text)
    except ValueError as exc:
        raise ConfigError(f"--train-args: {exc}") from None
    for arg in args:
        if arg.split("=", 1)[0] in _RESERVED:
            raise ConfigError(
                f"--train-args may not hold {arg.split('=', 1)[0]}: train-all sets it per scene"
            )
    command = typer.main.get_command(app).commands["train"]  # type: ignore[attr-defined]
    try:
        ctx = command.make_context("train", [str(scene), "--out", str(out), *args])
    except Exception as exc:  # click's usage errors: their own message, as one line
        format_message = getattr(exc, "format_message", None)
        message = format_message() if callable(format_message) else str(exc)
        raise ConfigError(f"--train-args: {message}") from None
    iterations = ctx.params.get("iterations")
    return args, int(iterations) if iterations is not None else None


class _SweepProgress:
    """A bar over the scenes and one line per finished scene (nothing when disabled)."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.enabled = enabled
        self.progress = Progress(
            TextColumn("[bold]scenes"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[running]}"),
            TimeElapsedColumn(),
            console=err_console,
            disable=not enabled,
        )
        self.task = self.progress.add_task("scenes", total=total, running="")
        self.running: list[str] = []

    def __enter__(self) -> _SweepProgress:
        self.progress.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.progress.__exit__(*exc)

    def event(self, kind: str, job: SceneJob, outcome: SceneOutcome | None) -> None:
        name = job.run_dir.name
        if kind == "start":
            self.running.append(name)
        else:
            if name in self.running:
                self.running.remove(name)
            self.progress.advance(self.task)
            if self.enabled and outcome is not None:
                note = f": {outcome.message}" if outcome.message else ""
                self.progress.console.print(f"{name}: {outcome.status}{note}", highlight=False)
        shown = ", ".join(self.running)
        self.progress.update(self.task, running=f"running: {shown}" if shown else "")


def summary_table(outcomes: list[SceneOutcome]) -> Table:
    table = Table(title="reloc train-all")
    for column in ("scene", "status", "device", "iterations", "time", "final loss", "val 5cm/5°"):
        table.add_column(column, justify="right" if column in ("iterations", "time") else "left")
    table.add_column("note", overflow="fold")
    for o in outcomes:
        status = o.status + (" (resumed)" if o.resumed and o.status == "done" else "")
        style = {"failed": "red", "interrupted": "yellow", "not started": "yellow"}.get(o.status)
        table.add_row(
            o.job.run_dir.name,
            status,
            o.device or "-",
            "-" if o.iterations is None else f"{o.iterations:,}",
            f"{o.seconds:.0f} s" if o.seconds else "-",
            "-" if o.final_loss is None else f"{o.final_loss:.4g}",
            "-" if o.val_5cm5deg is None else f"{100 * o.val_5cm5deg:.1f}%",
            o.message if o.status != "done" else str(o.job.run_dir),
            style=style,
        )
    return table

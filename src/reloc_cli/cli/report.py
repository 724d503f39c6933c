"""`reloc report`: score pose files against ground truth, as in the paper's Table 1."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from reloc_cli.cli.common import console, err_console, handle_errors, loaders
from reloc_cli.cli.options import DeviceOption
from reloc_cli.cli.progress import predict_bars
from reloc_cli.cli.report_table import FORMATS, check_format, render_report, rich_table
from reloc_cli.errors import CheckpointError, ConfigError
from reloc_cli.evaluation.plots import check_plot_path, write_error_plot
from reloc_cli.evaluation.render import notes
from reloc_cli.evaluation.report import Report, ReportConfig, build_report
from reloc_cli.evaluation.runs import discover_run, side_file
from reloc_cli.evaluation.summary import looks_like_threshold, parse_thresholds
from reloc_cli.outputs import check_output_file
from reloc_cli.training.run_folder import checkpoint_path

if TYPE_CHECKING:
    from reloc_cli.localization.localize import ModelLoader

HELP = """Score localized poses against ground truth: per scene the share of frames within
5cm and 5° with the median errors, e.g. `95.1% (2cm, 0.6°)`, and a Complete row over
all frames of all scenes pooled; one column per run. Failed frames and frames missing
from a run count as failures.

Example: reloc report runA/ runB/poses.txt --scene chess.h5 --scene fire.h5
--thresholds 2cm,2deg --format markdown --plot errors.png

HTML page: reloc report run/poses.txt --scene scene.h5 --html report.html --model run/
"""


def split_run_tokens(tokens: list[Path], thresholds_given: bool) -> tuple[list[Path], list[str]]:
    """Take threshold-shaped tokens that are not paths out of the RUN arguments.

    `--thresholds 2cm,2deg 10cm,10deg` leaves `10cm,10deg` among the RUNs (an option
    takes one value); it is a threshold when --thresholds was given.
    """
    runs: list[Path] = []
    extra: list[str] = []
    for token in tokens:
        if looks_like_threshold(str(token)) and not token.exists():
            if not thresholds_given:
                raise ConfigError(
                    f"{str(token)!r} looks like a threshold: pass it with --thresholds"
                )
            extra.append(str(token))
        else:
            runs.append(token)
    if not runs:
        raise ConfigError("no runs to report: give at least one pose file or run folder")
    return runs, extra


def register(app: typer.Typer) -> None:
    @app.command("report", help=HELP)
    @handle_errors
    def report(
        ctx: typer.Context,
        runs: Annotated[
            list[Path],
            typer.Argument(
                help="Pose files written by `reloc localize`, or run folders of them "
                "(one <scene>.txt per scene).",
                metavar="RUN",
                show_default=False,
            ),
        ],
        scene: Annotated[
            list[Path] | None,
            typer.Option(
                "--scene",
                help="Scene file written by `reloc prepare` (repeat for several scenes).",
                metavar="SCENE.h5",
                dir_okay=False,
            ),
        ] = None,
        gt: Annotated[
            list[Path] | None,
            typer.Option(
                "--gt",
                help="Ground-truth pose file (cam_from_world, pose-file format); "
                "the scene is named by its stem. Repeatable.",
                metavar="POSES.txt",
                dir_okay=False,
            ),
        ] = None,
        split: Annotated[
            str, typer.Option("--split", help="Split of the scene files to score.")
        ] = "test",
        thresholds: Annotated[
            list[str] | None,
            typer.Option(
                "--thresholds",
                help="Extra thresholds after 5cm,5deg, e.g. --thresholds 2cm,2deg 10cm,10deg.",
                metavar="DIST,ANGLE",
            ),
        ] = None,
        fmt: Annotated[
            str, typer.Option("--format", help=f"Output: {', '.join(FORMATS)}.")
        ] = "table",
        plot: Annotated[
            Path | None,
            typer.Option(
                "--plot", help="Write cumulative error curves (needs matplotlib).", dir_okay=False
            ),
        ] = None,
        labels: Annotated[
            str | None, typer.Option("--labels", help="Column labels, comma-separated: a,b.")
        ] = None,
        allow_extra: Annotated[
            bool,
            typer.Option("--allow-extra", help="Ignore run frames not in the ground truth."),
        ] = False,
        html: Annotated[
            Path | None,
            typer.Option(
                "--html",
                help="Also write one self-contained HTML page: tables, error curves, scene "
                "views, per-frame table, settings and training curves (docs/report.md).",
                dir_okay=False,
                metavar="REPORT.html",
            ),
        ] = None,
        model: Annotated[
            Path | None,
            typer.Option(
                "--model",
                help="With --html: run folder (or checkpoint) whose predicted scene coordinates "
                "of a few test frames (the final poses' inliers) are drawn in the scene views.",
            ),
        ] = None,
        cloud_frames: Annotated[
            int,
            typer.Option("--cloud-frames", help="With --model: test frames in the point cloud."),
        ] = 4,
        device: DeviceOption = "auto",
    ) -> None:
        check_format(fmt)
        if model is not None and html is None:
            raise ConfigError("--model draws the point cloud of the HTML page: pass --html too")
        if cloud_frames < 1:
            raise ConfigError(f"--cloud-frames must be at least 1, got {cloud_frames}")
        if html is not None and html.is_dir():
            raise ConfigError(f"--html {html} is a folder; give a file name")
        if model is not None and not model.exists():  # before any work
            raise CheckpointError("model not found (expected a run folder or a checkpoint)", model)
        run_paths, extra_tokens = split_run_tokens(runs, bool(thresholds))
        if plot is not None:
            check_plot_path(plot)  # fail before any work when matplotlib is missing
        if plot is not None or html is not None:
            inputs = report_inputs(run_paths, scene or (), gt or (), model)
            for path, option in ((plot, "--plot"), (html, "--html")):
                if path is not None:  # never over an input; writable before any work
                    check_output_file(path, option, inputs=inputs, overwrite=True)
        if plot is not None and html is not None and same_file_name(plot, html):
            raise ConfigError(f"--plot and --html both name {html}: give two files")
        preloaded = None
        if model is not None:  # a broken run folder is one line before any work
            preloaded = preload_model(model, device, loaders(ctx).model)
        config = ReportConfig(
            runs=tuple(run_paths),
            scenes=tuple(scene or ()),
            gt_files=tuple(gt or ()),
            split=split,
            extra_thresholds=tuple(parse_thresholds([*(thresholds or []), *extra_tokens])),
            labels=tuple(labels.split(",")) if labels is not None else None,
            allow_extra=allow_extra,
        )
        result = build_report(config, scene_loader=loaders(ctx).scene)
        if fmt == "table" and console.is_terminal:
            console.print(rich_table(result))
            for line in notes(result):
                console.print(line, markup=False, highlight=False, soft_wrap=True, style="dim")
        else:
            typer.echo(render_report(result, fmt), nl=False)
        if plot is not None:
            write_error_plot(result, plot)
            err_console.print(f"wrote {plot}", markup=False, highlight=False)
        if html is not None:
            loader = (lambda path, dev: preloaded) if model is not None else None
            write_html_page(result, html, model, cloud_frames, device, loader)


def report_inputs(
    runs: list[Path], scenes: Sequence[Path], gts: Sequence[Path], model: Path | None
) -> list[tuple[str, Path]]:
    """Every file `reloc report` reads, as (role, path): the pose files of each RUN and
    their side files, the scene files (given, or named by the side files), the
    ground-truth files and the model's checkpoint (``outputs.refuse_inputs``)."""
    inputs: list[tuple[str, Path]] = []
    for run in runs:
        for source in discover_run(run):
            inputs += [("pose file", source.path), ("side file", side_file(source.path))]
            named = source.meta.get("scene")
            if not scenes and named:
                inputs.append(("scene file named by a side file", Path(named)))
    inputs += [("scene file", Path(p)) for p in scenes]
    inputs += [("ground-truth file", Path(p)) for p in gts]
    if model is not None:
        inputs.append(("model checkpoint", checkpoint_path(Path(model))))
    return inputs


def same_file_name(a: Path, b: Path) -> bool:
    """Two output paths that name one file (existing or not)."""
    return Path(a).resolve() == Path(b).resolve()


def preload_model(model: Path, device: str, model_loader: ModelLoader | None) -> Any:
    """The network of ``--model``, read before any work (a broken run folder is one line)."""
    from reloc_cli.devices import resolve_device
    from reloc_cli.localization.step import load_model

    return load_model(model, resolve_device(device), model_loader)


def write_html_page(
    result: Report,
    html: Path,
    model: Path | None,
    cloud_frames: int,
    device: str,
    model_loader: ModelLoader | None = None,
) -> None:
    """The HTML page, with the point cloud of ``model`` (a progress bar while it predicts)."""
    from reloc_cli.evaluation.html import write_html
    from reloc_cli.evaluation.model_cloud import model_cloud

    points = None
    if model is not None:
        with predict_bars("point cloud") as progress:
            points = model_cloud(
                result, model, frames=cloud_frames, device=device, progress=progress,
                model_loader=model_loader,
            )  # fmt: skip
    write_html(result, html, points=points)
    err_console.print(f"wrote {html}", markup=False, highlight=False, soft_wrap=True)

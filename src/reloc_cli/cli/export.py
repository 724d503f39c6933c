"""`reloc export`: poses for COLMAP / nerfstudio / 7-Scenes / ACE, scene coordinates as PLY."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from reloc_cli.cli.common import err_console, handle_errors, loaders
from reloc_cli.cli.options import DeviceOption, OverwriteOption, QuietOption
from reloc_cli.cli.progress import predict_bars
from reloc_cli.errors import ConfigError
from reloc_cli.evaluation.runs import (
    check_scene_file,
    discover_run,
    read_side_file,
    scene_paths_from_side_files,
    side_file,
)
from reloc_cli.export.ply import write_ply
from reloc_cli.localization.pose_file import read_pose_file
from reloc_cli.outputs import check_output_file, refuse_input_folders, refuse_inputs
from reloc_cli.scene.io import load_scene
from reloc_cli.solver.base import SolverOptions
from reloc_cli.training.run_folder import checkpoint_path

if TYPE_CHECKING:
    from reloc_cli.localization.localize import ModelLoader

HELP = """Export results to the tools people already use (conventions: docs/export.md).

--poses FORMAT OUT writes the poses of a pose file written by `reloc localize` as: colmap (a folder with cameras.txt, images.txt, points3D.txt, readable by COLMAP and pycolmap), nerfstudio (transforms.json), 7scenes (a folder of <frame>.pose.txt, world_from_cam) or ace (the DSAC*/ACE results file: name qw qx qy qz tx ty tz r_err t_err inliers). Frames that failed are left out. Intrinsics, images and true poses come from the scene file (--scene, or the one the pose file's side file names).

--ply OUT writes the scene coordinates that the network of --model predicts for chosen frames of --scene, coloured by the image, keeping only the inliers of each frame's final pose (--all-points keeps every prediction).

Examples: reloc export run/poses.txt --poses colmap run/colmap | reloc export --model run/ --scene scene.h5 --ply run/points.ply --every 10
"""


def _scene_for(poses: Path | None, scene: Path | None) -> Path | None:
    """--scene, else the scene file that the pose file's side file names."""
    if scene is not None or poses is None:
        return scene

    sources = discover_run(poses)
    if not any(s.meta.get("scene") for s in sources):
        return None
    found = scene_paths_from_side_files(sources)
    return found[0] if found else None


def register(app: typer.Typer) -> None:
    @app.command("export", help=HELP)
    @handle_errors
    def export_cmd(
        ctx: typer.Context,
        poses: Annotated[
            Path | None,
            typer.Argument(
                help="Pose file written by `reloc localize` (for --poses).",
                metavar="POSES.txt",
                dir_okay=False,
                show_default=False,
            ),
        ] = None,
        poses_out: Annotated[
            tuple[str, Path] | None,
            typer.Option(
                "--poses",
                help="Write the poses as FORMAT (colmap, nerfstudio, 7scenes, ace) to OUT "
                "(a folder for colmap and 7scenes, a file otherwise).",
                metavar="FORMAT OUT",
            ),
        ] = None,
        ply: Annotated[
            Path | None,
            typer.Option("--ply", help="Write predicted scene coordinates as PLY.", dir_okay=False),
        ] = None,
        model: Annotated[
            Path | None,
            typer.Option("--model", help="Run folder (or checkpoint.pt) of `reloc train` (--ply)."),
        ] = None,
        scene: Annotated[
            Path | None,
            typer.Option("--scene", help="Scene file of `reloc prepare`.", dir_okay=False),
        ] = None,
        split: Annotated[str, typer.Option("--split", help="Split of --scene (--ply).")] = "test",
        frames: Annotated[
            str | None,
            typer.Option("--frames", help="--ply: these frames only, comma-separated names."),
        ] = None,
        every: Annotated[
            int, typer.Option("--every", help="--ply: every N-th frame of the split.")
        ] = 10,
        all_points: Annotated[
            bool,
            typer.Option("--all-points", help="--ply: keep every prediction, not only inliers."),
        ] = False,
        device: DeviceOption = "auto",
        overwrite: OverwriteOption = False,
        quiet: QuietOption = False,
    ) -> None:
        if poses_out is None and ply is None:
            raise ConfigError("nothing to export: pass --poses FORMAT OUT and/or --ply FILE")
        if poses_out is not None and poses is None:
            raise ConfigError("--poses needs a pose file written by `reloc localize`")
        scene_path = _scene_for(poses, scene)
        inputs = export_inputs(poses, scene_path, model if ply is not None else None)
        if ply is not None:  # every output checked before the first is written
            if model is None or scene_path is None:
                raise ConfigError("--ply needs --model and --scene (the frames to predict)")
            if poses_out is not None and same_target(ply, poses_out[1]):
                raise ConfigError(f"--ply and --poses both name {ply}: give two files")
            if ply.exists() and not overwrite:
                raise ConfigError(f"{ply} exists; pass --overwrite to replace it")
            check_output_file(ply, "--ply", inputs=inputs, overwrite=True)
        if poses_out is not None:
            _export_poses(poses, poses_out[0], poses_out[1], scene_path, overwrite, inputs)
        if ply is not None:
            _export_ply(
                ply, model, scene_path, split, frames, every, all_points, poses, device,
                quiet, loaders(ctx).model,
            )  # fmt: skip


def export_inputs(
    poses: Path | None, scene: Path | None, model: Path | None
) -> list[tuple[str, Path]]:
    """The files `reloc export` reads, as (role, path) (``outputs.refuse_inputs``)."""
    inputs: list[tuple[str, Path]] = []
    if poses is not None:
        inputs += [("pose file", poses), ("side file", side_file(poses))]
    if scene is not None:
        inputs.append(("scene file", scene))
    if model is not None:
        inputs.append(("model checkpoint", checkpoint_path(model)))
    return inputs


def same_target(a: Path, b: Path) -> bool:
    """Two output paths that name one file (existing or not)."""
    return Path(a).resolve() == Path(b).resolve()


def _export_poses(
    poses: Path,
    fmt: str,
    out: Path,
    scene: Path | None,
    overwrite: bool,
    inputs: list[tuple[str, Path]],
) -> None:
    from reloc_cli.export.poses import POSE_FORMATS, export_frames, output_paths, write_poses

    if fmt not in POSE_FORMATS:
        raise ConfigError(f"unknown pose format {fmt!r}: choose one of {', '.join(POSE_FORMATS)}")
    records = read_pose_file(poses)
    by_name, dataset = None, []
    if scene is not None:
        check_scene_file(scene)
        data = load_scene(scene)
        by_name = {f.name: f for f in data.frames}
        dataset = [("dataset the scene file was prepared from", Path(data.root))]
    frames, failed = export_frames(records, by_name)
    for path in output_paths(fmt, frames, out) if frames else []:
        # never over an input, --overwrite or not (nor over a file of the scene's dataset)
        refuse_inputs(path, f"--poses {fmt}", inputs)
        refuse_input_folders(path, f"--poses {fmt}", dataset)
    written = write_poses(fmt, frames, out, overwrite=overwrite)
    left_out = f" ({failed} failed frames left out)" if failed else ""
    where = out if len(written) > 1 else written[0]
    err_console.print(
        f"wrote {len(frames)} poses as {fmt} to {where}{left_out}",
        markup=False,
        highlight=False,
        soft_wrap=True,
    )


def _export_ply(
    ply: Path,
    model: Path,
    scene: Path,
    split: str,
    frames: str | None,
    every: int,
    all_points: bool,
    poses: Path | None,
    device: str,
    quiet: bool,
    model_loader: ModelLoader | None = None,
) -> None:
    from reloc_cli.export.points import predict_scene_points, stack_points

    check_scene_file(scene)
    side = read_side_file(poses) if poses is not None else {}
    options = SolverOptions(**side["solver_options"]) if side.get("solver_options") else None
    names = [n.strip() for n in frames.split(",") if n.strip()] if frames else None
    with predict_bars("predict", enabled=not quiet) as progress:
        predicted = predict_scene_points(
            model, scene, split, frames=names, every=every, device=device,
            solver=str(side.get("solver") or "ours"), solver_options=options,
            seed=int(side.get("seed") or 0), progress=progress,
            model_loader=model_loader,
        )  # fmt: skip
    xyz, rgb = stack_points(predicted, inliers_only=not all_points)
    failed = sum(p.cam_from_world is None for p in predicted)
    kept = "all finite predictions" if all_points else "inliers of the final pose"
    comment = f"reloc export: {len(predicted)} frames of {scene} ({split}), {kept}; metres, world"
    write_ply(ply, xyz, rgb, comment=comment)
    note = f"; {failed} frames not localized (no inliers)" if failed and not all_points else ""
    err_console.print(
        f"wrote {len(xyz):,} points of {len(predicted)} frames ({kept}) to {ply}{note}",
        markup=False,
        highlight=False,
        soft_wrap=True,
    )

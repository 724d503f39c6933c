"""What `reloc localize` is asked to do (``LocalizeConfig``) and the checks made of it
before any input is read; ``localize.py`` runs it."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from reloc_cli.errors import ConfigError
from reloc_cli.options import (
    at_least,
    non_negative,
    one_of,
    option,
    parse_intrinsics,
    positive,
    settle,
)
from reloc_cli.solver.base import SOLVERS, SolverOptions

METHODS = ("network", "sift")
SIFT_THRESHOLD_PX = 8.0
"""--method sift's inlier threshold when --threshold is not given (native pixels)."""


@dataclass(frozen=True)
class LocalizeConfig:
    """Everything `reloc localize` needs; each field but the pose file and the images
    is one option (``reloc_cli.options``), the solver's are ``SolverOptions``.

    images: files, folders or globs of loose images (with ``focal``,
        ``intrinsics`` = (fx, fy, cx, cy) or ``camera``: a `reloc map` dataset whose
        camera took them, so they are undistorted); or ``scene`` + ``split``, not both.
    out: the pose file; the side file is ``<out>.json`` (e.g. poses.txt.json).
    """

    out: Path
    model: Path | None = option(
        None, "Run folder (or checkpoint.pt, best.pt) of `reloc train`; not used by --method sift."
    )
    images: tuple[str, ...] = ()
    scene: Path | None = option(
        None, "Scene file of `reloc prepare`; localize its --split. Another scene than the "
        "model's is refused (see --other-scene).",
    )  # fmt: skip
    other_scene: bool = option(
        False, "Localize --scene even when it is not the scene the model was trained on.",
        flag="--other-scene",
    )  # fmt: skip
    split: str = option("test", "Split of --scene.")
    focal: float | None = option(
        None, "Focal length (px) of loose images; principal point at the image centre.",
        check=positive,
    )  # fmt: skip
    intrinsics: tuple[float, float, float, float] | None = option(
        None, "fx,fy,cx,cy of loose images (pixels).", flag="--K", coerce=parse_intrinsics,
        metavar="FX,FY,CX,CY",
    )  # fmt: skip
    camera: Path | None = option(
        None, "Loose images from the camera of a `reloc map` dataset: its calibration, images "
        "undistorted as the map's were.", none="the camera of the model's scene",
    )  # fmt: skip
    method: str = option(
        "network", "network: the learned localizer (--model); sift: the classical SIFT + PnP "
        "baseline built from prepare's COLMAP work folder, for comparison.",
        check=one_of(METHODS),
    )  # fmt: skip
    workdir: Path | None = option(
        None, "--method sift: prepare's COLMAP work folder.", none="the one the scene recorded"
    )
    photometric: bool = option(
        True, "Refine each pose by aligning the image to nearby training frames, with the "
        "dense depth prepare computed (not in the paper); on when the scene (--scene or "
        "--references) has it.", flag="--photometric/--no-photometric",
    )  # fmt: skip
    references: Path | None = option(
        None, "Scene file whose training frames refine the poses of loose images.",
        none="--scene, else the scene the model was trained on",
    )  # fmt: skip
    solver: str = option("ours", "Pose solver: " + ", ".join(SOLVERS) + ".", check=one_of(SOLVERS))
    solver_options: SolverOptions = field(default_factory=SolverOptions)
    batch_size: int = option(1, "Images per network forward.", check=at_least(1))
    device: str = option("auto", "Torch device: auto, cpu or cuda.")
    seed: int = option(0, "Seed of RANSAC's random generator.", check=non_negative)
    overwrite: bool = option(False, "Replace the pose file if it exists.", flag="--overwrite")
    every: int = option(
        1, "With --scene, localize every k-th frame of the split only (quick checks).",
        check=at_least(1), cli=False,
    )  # fmt: skip

    def __post_init__(self) -> None:
        settle(self)


def side_file_path(out: Path) -> Path:
    """``poses.txt`` -> ``poses.txt.json`` (what `reloc report` looks for)."""
    out = Path(out)
    return out.with_name(out.name + ".json")


def check_config(config: LocalizeConfig) -> None:
    """What the inputs must hold before any is read (the options checked themselves)."""
    if config.method == "network" and config.model is None:
        raise ConfigError("--model is required (a run folder or checkpoint of `reloc train`)")
    if config.method == "sift" and config.scene is None:
        raise ConfigError("--method sift localizes the frames of a prepared scene: pass --scene")
    if Path(config.out).is_dir():
        raise ConfigError(f"--out {config.out} is a folder; give a pose file name")
    for path in (Path(config.out), side_file_path(config.out)):
        if path.exists() and not config.overwrite:
            raise ConfigError(f"{path} exists; pass --overwrite to replace it")

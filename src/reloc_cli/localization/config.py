"""What `reloc localize` is asked to do (``LocalizeConfig``) and the checks made of it
before any input is read; ``localize.py`` runs it."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from reloc_cli.errors import ConfigError
from reloc_cli.solver.base import SOLVERS, SolverOptions


@dataclass(frozen=True)
class LocalizeConfig:
    """Everything `reloc localize` needs.

    images: files, folders or globs of loose images (with ``focal``,
        ``intrinsics`` = (fx, fy, cx, cy) or ``camera``: a `reloc map` dataset whose
        camera took them, so they are undistorted); or ``scene`` + ``split``, not both.
    out: the pose file; the side file is ``<out>.json`` (e.g. poses.txt.json).
    batch_size: images per network forward (images of one input size only).
    every: with ``scene``, localize every k-th frame of the split only (quick checks).
    method: ``network`` (the learned localizer, ``model``), or ``sift``: the classical
        SIFT + PnP baseline over `prepare`'s COLMAP work folder (``workdir``, default
        the one the scene recorded; ``localization.sift_baseline``), no model needed.
    photometric: refine each network pose by aligning the image to nearby training
        frames (``localization.photometric``; not in the paper) when ``references``
        (default: ``scene``) is a scene file with dense depth (``prepare --dense``).
    references: the prepared scene whose training frames refine the poses of loose
        images (default: ``scene``).
    """

    model: Path | None
    out: Path
    images: tuple[str, ...] = ()
    scene: Path | None = None
    split: str = "test"
    focal: float | None = None
    intrinsics: tuple[float, float, float, float] | None = None
    camera: Path | None = None
    solver: str = "ours"
    solver_options: SolverOptions = field(default_factory=SolverOptions)
    device: str = "auto"
    seed: int = 0
    batch_size: int = 1
    overwrite: bool = False
    every: int = 1
    method: str = "network"
    workdir: Path | None = None
    photometric: bool = True
    references: Path | None = None


def side_file_path(out: Path) -> Path:
    """``poses.txt`` -> ``poses.txt.json`` (what `reloc report` looks for)."""
    out = Path(out)
    return out.with_name(out.name + ".json")


METHODS = ("network", "sift")


def check_config(config: LocalizeConfig) -> None:
    """The checks made before any input is read (ConfigError)."""
    if config.method not in METHODS:
        raise ConfigError(f"unknown method {config.method!r}; choose one of {', '.join(METHODS)}")
    if config.method == "network" and config.model is None:
        raise ConfigError("--model is required (a run folder or checkpoint of `reloc train`)")
    if config.method == "sift" and config.scene is None:
        raise ConfigError("--method sift localizes the frames of a prepared scene: pass --scene")
    if config.solver not in SOLVERS:
        raise ConfigError(f"unknown solver {config.solver!r}; choose one of {', '.join(SOLVERS)}")
    if config.every < 1:
        raise ConfigError(f"every must be at least 1, got {config.every}")
    if config.batch_size < 1:
        raise ConfigError(f"--batch-size must be at least 1, got {config.batch_size}")
    if Path(config.out).is_dir():
        raise ConfigError(f"--out {config.out} is a folder; give a pose file name")
    for path in (Path(config.out), side_file_path(config.out)):
        if path.exists() and not config.overwrite:
            raise ConfigError(f"{path} exists; pass --overwrite to replace it")

"""Finding a run's pose files and the ground truth they are scored against.

A RUN is a pose file, or a folder of pose files (one per scene, e.g.
``run/chess.txt``, ``run/fire.txt``, or just ``run/poses.txt``). In a folder, a
pose file is a ``*.txt`` that starts with the ``# reloc poses`` header that
``reloc localize`` writes, or that has a JSON side file ``<file>.json``; other
text files (logs) are skipped. The side file, when present, says which scene
and split the poses are of.

Ground truth comes from prepared scene files (``--scene``: the frames of one
split) or from plain pose files (``--gt``: cam_from_world per frame, the scene
named by the file stem); with neither, from the scene files that the runs' side
files name.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from reloc_cli.errors import ConfigError, InputError, SceneFileError
from reloc_cli.evaluation.errors import line_of
from reloc_cli.filekind import read_text_input
from reloc_cli.localization.pose_file import read_pose_file
from reloc_cli.scene.io import load_scene

POSE_HEADER_PREFIX = "# reloc poses"
SIDE_SUFFIX = ".json"


@dataclass(frozen=True)
class PoseSource:
    """One pose file of a run and its side file's content ({} when it has none)."""

    path: Path
    meta: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class GroundTruth:
    """True cam_from_world of the evaluated frames of one scene.

    other_splits: name -> split of the scene's frames outside the evaluated
    split, to explain a run that lists them.
    frames: every Frame of the scene file (all splits; images, K, training
        cameras for the HTML report); empty for a ground-truth pose file.
    units: 'metres', or 'arbitrary' for a scene prepared from a `reloc map`
        dataset without a scale (its provenance says so).
    """

    scene: str
    source: Path
    split: str | None
    cam_from_world: dict[str, np.ndarray]
    other_splits: dict[str, str] = field(default_factory=dict)
    frames: tuple[Any, ...] = ()
    units: str = "metres"


def side_file(pose_path: Path) -> Path:
    return pose_path.with_name(pose_path.name + SIDE_SUFFIX)


def read_side_file(pose_path: Path) -> dict[str, Any]:
    """The JSON side file of a pose file, {} when there is none."""
    path = side_file(pose_path)
    if not path.is_file():
        return {}
    try:
        meta = json.loads(read_text_input(path, "side file"))
    except json.JSONDecodeError as exc:
        raise InputError(f"side file is not valid JSON ({exc})", path) from None
    if not isinstance(meta, dict):
        raise InputError("side file must hold a JSON object", path)
    return meta


def _is_pose_file(path: Path) -> bool:
    if side_file(path).is_file():
        return True
    try:
        with path.open(encoding="utf-8", errors="replace") as fh:
            return fh.readline().startswith(POSE_HEADER_PREFIX)
    except OSError:
        return False


def discover_run(run: Path) -> list[PoseSource]:
    """The pose files of a RUN (a pose file or a folder of them), sorted by name."""
    run = Path(run)
    if run.is_file():
        paths = [run]
    elif run.is_dir():
        paths = sorted(p for p in run.glob("*.txt") if p.is_file() and _is_pose_file(p))
        if not paths:
            raise InputError(
                "no pose files in run folder (looked for *.txt written by `reloc localize`: "
                f"a '{POSE_HEADER_PREFIX}' header or a .txt.json side file)",
                run,
            )
    else:
        raise InputError("run not found (expected a pose file or a folder of pose files)", run)
    return [PoseSource(p, read_side_file(p)) for p in paths]


def run_labels(runs: Sequence[Path], labels: Sequence[str] | None = None) -> list[str]:
    """Labels for runs: given ones, else the folder name or file stem (with its parent
    folder when two runs would share a label)."""
    if labels is not None:
        labels = [label.strip() for label in labels]
        if len(labels) != len(runs):
            raise ConfigError(f"--labels gives {len(labels)} labels for {len(runs)} runs")
        if any(not label for label in labels):
            raise ConfigError("--labels has an empty label")
        if len(set(labels)) != len(labels):
            raise ConfigError(f"--labels are not unique: {', '.join(labels)}")
        return list(labels)

    def short(p: Path) -> str:
        return p.name if p.is_dir() else p.stem

    def long(p: Path) -> str:
        parent = p.resolve().parent.name
        return f"{parent}/{short(p)}" if parent else short(p)

    out = [short(p) for p in runs]
    clashing = {s for s in out if out.count(s) > 1}
    out = [long(p) if s in clashing else s for p, s in zip(runs, out, strict=True)]
    if len(set(out)) != len(out):
        raise ConfigError(f"runs share a label ({', '.join(out)}): name them with --labels")
    return out


def load_pose_ground_truth(path: Path) -> GroundTruth:
    """Ground truth from a plain pose file (cam_from_world); the scene is its stem."""
    path = Path(path)
    records = read_pose_file(path)
    gt: dict[str, np.ndarray] = {}
    for rec in records:
        if rec.cam_from_world is None:
            raise InputError(
                f"ground-truth frame {rec.name!r} has no pose ({rec.status})",
                path,
                line_of(path, rec.name),
            )
        if rec.name in gt:
            raise InputError(
                f"frame {rec.name!r} is listed twice", path, line_of(path, rec.name, 2)
            )
        gt[rec.name] = rec.cam_from_world
    if not gt:
        raise InputError("ground-truth pose file lists no frames", path)
    return GroundTruth(path.stem, path, None, gt)


SceneLoader = Callable[[Path], Any]


def default_scene_loader(path: Path) -> Any:
    """``reloc_cli.scene.io.load_scene``."""
    return load_scene(path)


def check_scene_file(path: Path) -> None:
    """Fail early, in one line, on a scene path that is missing or not HDF5 at all."""
    path = Path(path)
    if not path.is_file():
        raise InputError("scene file not found", path)
    if not h5py.is_hdf5(path):
        raise SceneFileError(
            "not an HDF5 file (expected a scene file written by `reloc prepare`)", path
        )


def load_scene_ground_truth(
    path: Path, split: str, loader: SceneLoader | None = None
) -> GroundTruth:
    """Ground truth of one split of a prepared scene (SceneData frames' world_from_cam)."""
    path = Path(path)
    check_scene_file(path)
    scene = (loader or default_scene_loader)(path)
    gt: dict[str, np.ndarray] = {}
    others: dict[str, str] = {}
    for frame in scene.frames:
        if frame.split == split:
            gt[frame.name] = frame.cam_from_world
        else:
            others[frame.name] = frame.split
    if not gt:
        splits = sorted(set(others.values()))
        raise ConfigError(
            f"scene {scene.name!r} has no {split!r} frames (its splits: {', '.join(splits) or 'none'})",
            path,
        )
    units = str((getattr(scene, "provenance", None) or {}).get("units", "metres"))
    return GroundTruth(scene.name, path, split, gt, others, tuple(scene.frames), units)


def scene_paths_from_side_files(sources: Sequence[PoseSource]) -> list[Path]:
    """The scene files the side files name, in first-seen order, each resolved once.

    A relative path is taken relative to the working directory, then to the pose
    file's folder (the first that exists).
    """
    out: list[Path] = []
    for src in sources:
        value = src.meta.get("scene")
        if not value:
            raise ConfigError(
                "no ground truth: pass --scene or --gt (the run's side file names no scene)",
                src.path,
            )
        candidates = (
            [Path(value)] if Path(value).is_absolute() else [Path(value), src.path.parent / value]
        )
        found = next((c for c in candidates if c.is_file()), None)
        if found is None:
            raise InputError(
                f"scene file {value!r} named by the side file not found; pass --scene",
                side_file(src.path),
            )
        if all(found.resolve() != p.resolve() for p in out):
            out.append(found)
    return out


def assign_scenes(
    sources: Sequence[PoseSource], gts: Sequence[GroundTruth]
) -> dict[str, PoseSource]:
    """Which pose file of a run holds which scene: scene name -> PoseSource.

    A single pose file and a single scene go together; otherwise the side file's
    scene path or scene name, or the file stem, must name one of the scenes.
    Scenes without a pose file are absent from the result (all their frames missing).
    """
    names = [gt.scene for gt in gts]
    if len(sources) == 1 and len(gts) == 1:
        return {gts[0].scene: sources[0]}
    out: dict[str, PoseSource] = {}
    for src in sources:
        scene = _scene_of(src, gts)
        if scene is None:
            raise ConfigError(
                f"cannot tell which scene this pose file holds (scenes: {', '.join(names)}): "
                "name it <scene>.txt or give it a side file with scene_name",
                src.path,
            )
        if scene in out:
            raise ConfigError(
                f"two pose files hold scene {scene!r}: {out[scene].path} and {src.path}"
            )
        out[scene] = src
    return out


def _scene_of(src: PoseSource, gts: Sequence[GroundTruth]) -> str | None:
    scene_path = src.meta.get("scene")
    if scene_path:
        for gt in gts:
            for cand in (Path(scene_path), src.path.parent / scene_path):
                if cand.is_file() and cand.resolve() == gt.source.resolve():
                    return gt.scene
    for key in (src.meta.get("scene_name"), src.path.stem):
        for gt in gts:
            if key == gt.scene:
                return gt.scene
    return None

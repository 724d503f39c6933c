"""``prepare``: a dataset folder -> one HDF5 scene file (frames, neighbours, co-visibility).

``prepare_scene(PrepareConfig(...))`` is what ``reloc prepare`` calls and what
tests call directly. Stages: read the frames, build neighbour lists, build
co-visibility (COLMAP, an existing model, or none), write the file atomically.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pycolmap

from reloc_cli import __version__
from reloc_cli.data.frame import Frame
from reloc_cli.data.map_dataset import UNITS_ARBITRARY, dataset_units
from reloc_cli.data.read import detect_format, read_dataset
from reloc_cli.errors import ConfigError, InputError
from reloc_cli.progress import SILENT, ProgressSink
from reloc_cli.scene import preflight
from reloc_cli.scene.covis_colmap import colmap_tracks
from reloc_cli.scene.covis_model import model_tracks
from reloc_cli.scene.data import SceneData
from reloc_cli.scene.dense import dense_depth
from reloc_cli.scene.io import save_scene
from reloc_cli.scene.neighbours import build_neighbours
from reloc_cli.scene.options import PrepareConfig
from reloc_cli.scene.tracks import Tracks, TrackStats, covis_from_tracks


@dataclass(frozen=True)
class PrepareSummary:
    """What prepare wrote; the counts are those of the file."""

    out: Path
    frames_train: int
    frames_test: int
    sequences: int
    covis: str
    keypoints: int
    keypoints_per_train_frame: float
    observations: int
    points: int
    seconds: dict[str, float]
    counts: dict[str, int] = field(default_factory=dict)
    reused: tuple[str, ...] = ()
    messages: tuple[str, ...] = ()


class _Stages:
    """Each stage a progress task (named by the stage), and the time of each."""

    def __init__(self, progress: ProgressSink):
        self.progress = progress
        self.seconds: dict[str, float] = {}

    def update(self, stage: str, done: int, total: int) -> None:
        self.progress.update(stage, done=done, total=total)

    @contextmanager
    def stage(self, name: str, total: int = 1) -> Iterator[None]:
        self.update(name, 0, total)
        t0 = time.perf_counter()
        yield
        self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t0
        self.update(name, total, total)
        self.progress.end(name)


def _read_frames(config: PrepareConfig) -> tuple[list[Frame], str]:
    dataset = Path(config.dataset)
    if not dataset.is_dir():
        raise InputError("dataset folder not found", dataset)
    layout = detect_format(dataset) if config.format == "auto" else config.format
    frames = read_dataset(dataset, layout, config.reader)
    if config.max_train_frames is not None:
        train = [f for f in frames if f.split == "train"][: config.max_train_frames]
        keep = {id(f) for f in train}
        frames = [f for f in frames if f.split == "test" or id(f) in keep]
    return frames, layout


@dataclass(frozen=True)
class _Covis:
    """What a co-visibility source gave: its tracks, and what the file and summary say of it."""

    tracks: Tracks
    messages: tuple[str, ...] = ()
    counts: dict[str, int] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)
    """Time of each COLMAP stage (the other sources are timed as one prepare stage)."""
    provenance: dict[str, Any] = field(default_factory=dict)
    """Entries for the scene file's provenance (the model read, or the work folder)."""
    reused: tuple[str, ...] = ()
    """COLMAP stages taken from the work folder."""


def _tracks(config: PrepareConfig, frames: list[Frame], stages: _Stages) -> _Covis:
    if config.covis == "none":
        return _Covis(Tracks.empty())
    if config.covis == "model":
        with stages.stage("read model"):
            result = model_tracks(frames, Path(config.dataset).resolve(), config.model_path)
        return _Covis(
            result.tracks,
            tuple(result.messages),
            dict(result.counts),
            provenance={"model_path": str(result.model_path), "model_kind": result.kind},
        )
    result = colmap_tracks(
        frames,
        config.resolved_workdir,
        config.colmap,
        overwrite=config.overwrite,
        progress=stages.update,
    )
    return _Covis(
        result.tracks,
        tuple(result.messages),
        dict(result.counts),
        dict(result.seconds),
        provenance={
            "reused": list(result.reused),
            "workdir": stored_workdir(config.resolved_workdir, Path(config.out)),
        },
        reused=tuple(result.reused),
    )


def stored_workdir(workdir: Path, scene_file: Path) -> str:
    """The work folder as the scene file records it: relative to the scene file's folder
    (posix) when it lies inside it, so that the two move together, else absolute;
    never relative to the folder prepare happened to run in."""
    workdir, home = Path(workdir).resolve(), Path(scene_file).resolve().parent
    try:
        return workdir.relative_to(home).as_posix()
    except ValueError:
        return str(workdir)


def _dropped_message(stats: TrackStats, threshold: float) -> tuple[str, ...]:
    """A note when most observations were dropped for their reprojection error (or none)."""
    total = stats.observations_dropped_reprojection + stats.keypoints
    if total and stats.observations_dropped_reprojection > 0.5 * total:
        return (
            f"{stats.observations_dropped_reprojection} observations reproject more than {threshold:g} px "
            "from their point with the frames' poses: is the model in the dataset's world frame?",
        )
    return ()


def _units(dataset: Path) -> tuple[str, tuple[str, ...]]:
    """'metres', or 'arbitrary' for a `reloc map` dataset mapped without a scale (with a note)."""
    units = dataset_units(dataset)
    if units == UNITS_ARBITRARY:
        return units, (
            "the dataset is a map in arbitrary units (no --scale, --known-distance or "
            "--align-to given to `reloc map`): `reloc report` gives errors in map units",
        )
    return units, ()


def _provenance(
    config: PrepareConfig, layout: str, counts: dict[str, int], covis: _Covis, units: str
) -> dict:
    options = asdict(config)
    return {
        "source_dataset": str(Path(config.dataset).resolve()),
        "format": layout,
        "covis": config.covis,
        "neighbours": config.neighbours,
        "options": options,
        "pycolmap_version": pycolmap.__version__,
        "reloc_version": __version__,
        "counts": counts,
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "units": units,
        **covis.provenance,
    }


def _check_outputs(config: PrepareConfig) -> None:
    """Where prepare writes, checked before any work (scene/preflight.py)."""
    inputs = [
        ("model", config.model_path),
        ("split file", config.reader.split_file),
    ]
    preflight.check_scene_output(
        Path(config.out), Path(config.dataset), inputs, overwrite=config.overwrite
    )
    if config.covis == "colmap":
        preflight.check_workdir(
            config.resolved_workdir, Path(config.dataset), option_given=config.workdir is not None
        )


def prepare_scene(config: PrepareConfig, progress: ProgressSink = SILENT) -> PrepareSummary:
    """Read ``config.dataset``, build neighbours and co-visibility, write ``config.out``.

    progress: one task a stage (``read``, ``images``, ``neighbours``, the COLMAP or
    model stages, ``covis``, ``write``), each started by its first update."""
    out = Path(config.out)
    if not Path(config.dataset).is_dir():
        raise InputError("dataset folder not found", config.dataset)
    if out.is_dir():
        raise ConfigError("--out is a folder; give a file name such as scene.h5", out)
    _check_outputs(config)
    t_start = time.perf_counter()
    stages = _Stages(progress)
    built = _build(config, stages)
    with stages.stage("write"):
        save_scene(out, built.scene)
    stages.seconds["total"] = time.perf_counter() - t_start
    return built.summary(out, stages.seconds)


@dataclass(frozen=True)
class _Built:
    """The scene prepare is about to write, and what its summary reports beyond the file."""

    scene: SceneData
    stats: TrackStats
    counts: dict[str, int]
    covis_source: str
    covis: _Covis
    messages: tuple[str, ...]

    def summary(self, out: Path, seconds: dict[str, float]) -> PrepareSummary:
        frames, table = self.scene.frames, self.scene.covis
        train = [i for i, f in enumerate(frames) if f.split == "train"]
        per_frame = np.diff(table.kp_offsets_F1)[train] if train else np.zeros(0)
        return PrepareSummary(
            out=out,
            frames_train=len(train),
            frames_test=len(frames) - len(train),
            sequences=len({f.sequence for f in frames}),
            covis=self.covis_source,
            keypoints=self.stats.keypoints,
            keypoints_per_train_frame=float(per_frame.mean()) if len(per_frame) else 0.0,
            observations=self.stats.observations,
            points=self.stats.points_kept,
            seconds=dict(seconds),
            counts=self.counts,
            reused=self.covis.reused,
            messages=self.messages,
        )


def _build(config: PrepareConfig, stages: _Stages) -> _Built:
    """Every stage of prepare but the write: frames, neighbours, co-visibility, provenance."""
    with stages.stage("read"):
        frames, layout = _read_frames(config)
    units, unit_messages = _units(Path(config.dataset))
    preflight.check_names(frames, Path(config.dataset))
    with stages.stage("images", total=len(frames)):
        preflight.verify_images(
            frames,
            config.colmap.num_threads,
            lambda done, total: stages.update("images", done, total),
        )
    with stages.stage("neighbours"):
        offsets, index = build_neighbours(frames, config.neighbours)
    covis = _tracks(config, frames, stages)
    stages.seconds.update(covis.seconds)
    with stages.stage("covis"):
        table, stats = covis_from_tracks(
            frames, covis.tracks, config.max_reproj_error_px, config.max_observations
        )
    num_train = sum(f.split == "train" for f in frames)
    counts = {
        "frames": len(frames),
        "frames_train": num_train,
        "frames_test": len(frames) - num_train,
        "neighbour_links": len(index),
        "keypoints": stats.keypoints,
        "observations": stats.observations,
        "points": stats.points_kept,
        "track_points_in": stats.points_in,
        "observations_dropped_reprojection": stats.observations_dropped_reprojection,
        "duplicate_observations": stats.duplicate_observations,
        **covis.counts,
    }
    scene = SceneData(
        name=Path(config.dataset).resolve().name,
        root=Path(config.dataset).resolve(),
        frames=frames,
        neighbour_offsets_F1=offsets,
        neighbour_index=index,
        covis=table,
        provenance=_provenance(config, layout, counts, covis, units),
    )
    if config.dense and config.covis != "none":
        train = [i for i, f in enumerate(frames) if f.split == "train"]
        with stages.stage("dense", total=2 * len(train)):
            dense = dense_depth(
                frames, table, train, config.dense_options,
                lambda done, total: stages.update("dense", done, total),
            )  # fmt: skip
        counts["dense_frames"] = len(dense.frames_F)
        scene = replace(scene, dense=dense)
    messages = unit_messages + covis.messages + _dropped_message(stats, config.max_reproj_error_px)
    return _Built(scene, stats, counts, config.covis, covis, messages)

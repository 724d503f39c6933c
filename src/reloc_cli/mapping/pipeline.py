"""`reloc map` as a library call: ``map_scene(MapConfig(...), progress) -> MapSummary``.

``progress`` is a ``reloc_cli.progress.ProgressSink``: one task per stage below
(``scan``, labelled "scan video", while a video is decoded first), each updated
with ``done`` and ``total`` (None where not known yet).

Stages, each recorded in ``map-work/stages.json`` with the fingerprint of its
inputs (``reloc_cli.stage_cache``), so a rerun skips what is done and unchanged
and an interrupted stage continues:

1. frames      video: scan every frame (sharpness), choose (``select``), write the
               kept ones; folder: check, copy (or resize) the images.
               Files are written atomically; existing ones are kept on resume.
2. features    import the images with their camera priors, SIFT (COLMAP skips
               images that have keypoints).
3. matching    pairs (sequential, + loop detection with a vocabulary tree, or
               exhaustive), matched and verified in chunks (COLMAP skips
               matched pairs).
4. mapping     incremental or global mapping; the largest model is kept.
5. undistort   pycolmap's undistorter: PINHOLE images and model.
6. write       scale and frame, the dataset files, map.json last.

A model that registers fewer than ``min_registered`` of the frames is an
error (MapError) that says what to try; the work folder stays for a rerun.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from reloc_cli.data import map_dataset as D
from reloc_cli.data.colmap_model import SPLIT_FILE
from reloc_cli.errors import ConfigError, InputError
from reloc_cli.mapping import frame as F
from reloc_cli.mapping import sfm
from reloc_cli.mapping.config import CAMERA_MODELS, MapConfig
from reloc_cli.mapping.frames_stage import frames_stage
from reloc_cli.mapping.run_state import STAGES, STAGES_FILE, MapError, MapRun
from reloc_cli.mapping.sfm_stages import (
    check_registered,
    features_stage,
    mapping_stage,
    matching_stage,
    undistort_stage,
)
from reloc_cli.mapping.write_stage import write_dataset
from reloc_cli.progress import SILENT, ProgressSink
from reloc_cli.scene.colmap_steps import COLMAP_SILENT, colmap_log_level
from reloc_cli.stage_cache import StageCache


@dataclass
class MapSummary:
    """What map wrote; ``meta`` is map.json's content."""

    out: Path
    meta: dict[str, Any]
    messages: list[str] = field(default_factory=list)

    @property
    def registered(self) -> int:
        return int(self.meta["counts"]["registered"])

    @property
    def kept(self) -> int:
        return int(self.meta["counts"]["kept"])


# --------------------------------------------------------------------- output folder


def _check_out(config: MapConfig) -> None:
    out = Path(config.out)
    if out.exists() and not out.is_dir():
        raise ConfigError("--out exists and is not a folder", out)
    if Path(config.input).exists() and out.resolve() == Path(config.input).resolve():
        raise ConfigError("--out must differ from the input", out)
    if not out.is_dir() or not any(out.iterdir()):
        return
    ours = (out / D.WORK_DIR).is_dir() or (out / D.MAP_FILE).is_file()
    if not ours:
        raise ConfigError(
            f"--out exists, is not empty and holds no {D.MAP_FILE} or {D.WORK_DIR}/: "
            "not a `reloc map` dataset, refusing to write into it",
            out,
        )
    inside = Path(config.input).resolve()
    if out.resolve() in inside.parents:
        raise ConfigError("the input lies inside --out", out)


def _clear(out: Path) -> None:
    for name in (D.WORK_DIR, D.IMAGES_DIR, "sparse"):
        shutil.rmtree(out / name, ignore_errors=True)
    for name in (D.MAP_FILE, SPLIT_FILE, D.FRAMES_FILE, D.UNREGISTERED_FILE):
        (out / name).unlink(missing_ok=True)


def map_scene(config: MapConfig, progress: ProgressSink = SILENT) -> MapSummary:
    """Run (or resume) every stage and write the dataset; see the module docstring."""
    _check_out(config)
    out = Path(config.out)
    if config.align_to is not None and not Path(config.align_to).is_file():
        raise InputError("positions file not found", config.align_to)
    if config.align_to is not None:
        F.read_positions(config.align_to)  # a bad line is one error before any work
    if config.overwrite and out.is_dir():
        _clear(out)
    run = MapRun(config, progress)
    run.work.mkdir(parents=True, exist_ok=True)
    run.cache = StageCache(run.work / STAGES_FILE)
    is_video = Path(config.input).is_file()
    t_start = time.perf_counter()
    with colmap_log_level(COLMAP_SILENT):  # a failed map is worded by reloc, in one line
        with run.timed("frames"):
            frames, counts, source, h = frames_stage(run)
        with run.timed("features"):
            h = features_stage(run, frames, is_video, h)
        with run.timed("matching"):
            matcher = sfm.resolve_matcher(config.sfm, is_video, len(frames))
            h, match_counts = matching_stage(run, h, matcher, len(frames))
        with run.timed("mapping"):
            raw, models, h = mapping_stage(run, h, len(frames))
        check_registered(run, int(raw.num_reg_images()), len(frames), models["model_sizes"])
        with run.timed("undistort"):
            undistorted, h = undistort_stage(run, h)
        run.report("write", 0, 1)
        meta = write_dataset(
            run, frames, counts, source, match_counts, matcher, raw, undistorted, models, t_start
        )
        run.report("write", 1, 1)
    return MapSummary(out, meta, run.messages)


__all__ = ["CAMERA_MODELS", "STAGES", "MapConfig", "MapError", "MapSummary", "map_scene"]

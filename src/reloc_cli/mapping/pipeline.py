"""`reloc map` as a library call: ``map_scene(MapConfig(...), progress) -> MapSummary``.

``progress`` is a ``reloc_cli.progress.ProgressSink``: one task per stage below
(``scan``, labelled "scan video", while a video is decoded first), each updated
with ``done`` and ``total`` (None where not known yet).

Stages, each recorded in ``map-work/stages.json`` with the fingerprint of its
inputs (``reloc_cli.stage_cache``), so a rerun skips what is done and unchanged
and an interrupted stage continues:

1. frames      video: scan every frame (sharpness), choose (``select``: by measured
               motion and overlap, or a fixed rate), write the kept ones; folder:
               check, copy (or resize) the images. Files are written atomically;
               existing ones are kept on resume. Then the test split, in time blocks
               of the kept frames (``split``), before any mapping.
2. features    import the training frames with their camera priors, SIFT (COLMAP
               skips images that have keypoints).
3. matching    pairs (exhaustive, or sequential + retrieval, + loop detection with a
               vocabulary tree), matched and verified in chunks (COLMAP skips
               matched pairs).
4. mapping     incremental or global mapping; the largest model is kept; its final
               bundle adjustment (``refine``); then the model's checks (``checks``).
5. register    the test frames, registered into the finished map without changing
               it (``register``): leak-free by construction.
6. undistort   pycolmap's undistorter: PINHOLE images and model.
7. write       scale and frame, the dataset files, map.json last.

A model that registers fewer than ``min_registered`` of the training frames, or
fails a check, is an error (MapError) that says what to try (``--no-check``:
a warning); the work folder stays for a rerun.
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
from reloc_cli.mapping.checks import ModelChecks
from reloc_cli.mapping.config import CAMERA_MODELS, MapConfig
from reloc_cli.mapping.frames_stage import frames_stage
from reloc_cli.mapping.register import MODEL_DIR, register_stage
from reloc_cli.mapping.run_state import STAGES, STAGES_FILE, KeptFrame, MapError, MapRun
from reloc_cli.mapping.sfm_stages import (
    camera_priors,
    check_registered,
    features_stage,
    mapping_stage,
    matching_stage,
    octave_of,
    undistort_stage,
)
from reloc_cli.mapping.split import block_test_positions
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


def test_names(frames: list[KeptFrame], fraction: float, blocks: int) -> set[str]:
    """The test frames: time blocks of the kept frames (none with fraction 0)."""
    if fraction <= 0:
        return set()
    return {frames[i].name for i in block_test_positions(len(frames), fraction, blocks)}


def _judge(run: MapRun, checks: ModelChecks) -> None:
    """A map that fails a check is an error (with --no-check, a warning); either way it
    is recorded in map.json under ``model.checks``."""
    if checks.ok:
        return
    if run.config.check:
        raise MapError(
            "the map fails its checks: "
            + "; ".join(checks.problems)
            + f". Stages done so far are kept in {run.work} and reused; --no-check writes "
            "the map anyway",
            run.config.input,
        )
    run.messages.extend(f"WARNING, the map fails a check: {p}" for p in checks.problems)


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
        test = test_names(frames, config.test_fraction, config.test_blocks)
        train = [f for f in frames if f.name not in test]
        with run.timed("features"):
            h = features_stage(run, train, is_video, h)
        with run.timed("matching"):
            matcher = sfm.resolve_matcher(config.sfm, is_video, len(train))
            h, match_counts = matching_stage(run, h, matcher, len(train))
        with run.timed("mapping"):
            raw, models, checks, h = mapping_stage(run, h, len(train), [f.name for f in train])
        check_registered(run, int(raw.num_reg_images()), len(train), models["model_sizes"])
        _judge(run, checks)
        with run.timed("register"):
            order = [f.name for f in frames]
            priors = camera_priors(run, frames, is_video)
            tests = [f.name for f in frames if f.name in test]
            train_names = [f.name for f in train]
            octave = octave_of(run, frames)
            model, registration, h = register_stage(
                run, h, raw, train_names, tests, order, priors, octave
            )
        with run.timed("undistort"):
            undistorted, h = undistort_stage(run, h, run.work / MODEL_DIR)
        run.report("write", 0, 1)
        models = {**models, "checks": checks.to_dict(), "registration": registration}
        meta = write_dataset(
            run, frames, counts, source, match_counts, matcher, model, undistorted, models, t_start
        )
        run.report("write", 1, 1)
    return MapSummary(out, meta, run.messages)


__all__ = ["CAMERA_MODELS", "STAGES", "MapConfig", "MapError", "MapSummary", "map_scene"]

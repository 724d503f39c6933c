"""Render a whole synthetic dataset in the official 7-Scenes layout.

The dataset is written into a hidden temporary folder beside ``out`` and
renamed into place at the end, so an interrupted run never leaves something
that looks like a complete scene.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from reloc_cli.atomic import folder_mode, write_error
from reloc_cli.errors import ConfigError, OutputError
from reloc_cli.progress import SILENT, ProgressSink, running
from reloc_cli.synth.config import INFO_FILE, SynthConfig, intrinsics, rng_stream
from reloc_cli.synth.render import Scene, build_scene, render_frame
from reloc_cli.synth.trajectories import loop_shape, nearest_view_errors, sequence_world_from_cam

TRAJECTORY_KEY = 3
FORMAT_NAME = "reloc-synth"
FORMAT_VERSION = 1
WRITER_THREADS = 2


@dataclass(frozen=True)
class SequencePlan:
    name: str  # seq-XX
    number: int  # XX, as the split files name it (sequenceXX)
    split: str  # train or test
    world_from_cam_F44: np.ndarray


def plan_sequences(config: SynthConfig) -> list[SequencePlan]:
    """All sequences' poses: seq-01.. are the train ones, then the test ones (no rendering)."""
    loop = loop_shape(config.room_size, config.view_spread)
    plans = []
    for k in range(config.total_sequences):
        rng = rng_stream(config.seed, TRAJECTORY_KEY, k)
        poses = sequence_world_from_cam(loop, config.frames_per_sequence, config.view_spread, rng)
        split = "train" if k < config.train_sequences else "test"
        plans.append(SequencePlan(f"seq-{k + 1:02d}", k + 1, split, poses))
    return plans


def check_target(out: Path, overwrite: bool) -> None:
    """Refuse an existing non-empty ``out`` unless asked, and never replace a non-scene."""
    if not out.exists():
        return
    if not out.is_dir():
        raise ConfigError("exists and is not a folder", path=out)
    if not any(out.iterdir()):
        return
    if not overwrite:
        raise ConfigError("exists and is not empty; pass --overwrite to replace it", path=out)
    if not (out / INFO_FILE).is_file():
        raise ConfigError(
            f"refusing to overwrite: the folder has no {INFO_FILE}, so it is not a synthetic scene",
            path=out,
        )


def format_matrix(M: np.ndarray) -> str:
    """Rows of space-separated numbers at full (round-trip) precision."""
    return "".join(" ".join(repr(float(v)) for v in row) + "\n" for row in M)


def _write_frame(
    folder: Path, index: int, rgb: np.ndarray, depth_m: np.ndarray, T: np.ndarray
) -> None:
    stem = folder / f"frame-{index:06d}"
    depth_mm = np.clip(np.round(depth_m * 1000.0), 0, 65535).astype(np.uint16)
    for suffix, image in ((".color.png", rgb[..., ::-1]), (".depth.png", depth_mm)):
        path = Path(f"{stem}{suffix}")
        if not cv2.imwrite(str(path), np.ascontiguousarray(image)):
            raise OutputError("could not write the image (disk full or not writable?)", path=path)
    Path(f"{stem}.pose.txt").write_text(format_matrix(T))


def render_dataset(
    out: Path,
    config: SynthConfig,
    progress: ProgressSink = SILENT,
    overwrite: bool = False,
    scene: Scene | None = None,
) -> Path:
    """Render the scene of ``config`` into ``out`` (7-Scenes layout); returns ``out``.

    Writes ``seq-XX/frame-XXXXXX.{color.png,depth.png,pose.txt}`` (RGB PNG,
    uint16 depth in millimetres registered to colour, 4x4 world_from_cam with
    OpenCV camera axes in metres), ``TrainSplit.txt`` / ``TestSplit.txt``,
    ``intrinsics.txt`` (3x3 K) and ``synth.json`` (config and scene description).
    An existing non-empty ``out`` is replaced only with ``overwrite`` and only if
    it is a synthetic scene itself. ``scene`` reuses a ``build_scene(config)``.
    progress: tasks ``building textures`` and ``rendering`` (one unit a frame, info
    ``frames_per_s``; its ``label`` names the sequence being rendered).
    """
    if scene is not None and scene.config.scene_key() != config.scene_key():
        raise ValueError("the scene was built from a config with another room or textures")
    given = Path(out)
    check_target(given, overwrite)
    out = given.resolve()  # "." or "a/.." have no usable name or parent otherwise
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    except OSError as exc:
        raise write_error(exc, given) from exc
    try:
        tmp.chmod(folder_mode(out))  # mkdtemp's 0700 would hide the scene from the group
        info = _render_into(tmp, config, progress, scene)
        (tmp / INFO_FILE).write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")
        _move_into_place(tmp, out)
    except OSError as exc:  # disk full, permissions: one line, the old folder kept
        shutil.rmtree(tmp, ignore_errors=True)
        raise write_error(exc, given) from exc
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return given


def _move_into_place(tmp: Path, out: Path) -> None:
    if out.exists() and not any(out.iterdir()):
        out.rmdir()
    if not out.exists():
        tmp.rename(out)
        return
    trash = out.with_name(f".{out.name}.old-{os.getpid()}")
    out.rename(trash)
    tmp.rename(out)
    shutil.rmtree(trash, ignore_errors=True)


def _render_into(
    folder: Path, config: SynthConfig, progress: ProgressSink, scene: Scene | None
) -> dict:
    K = intrinsics(config)
    total = config.frames_per_sequence * config.total_sequences
    with running(progress, "building textures", None):
        scene = build_scene(config) if scene is None else scene
        progress.update("building textures", done=1, total=1)
    plans = plan_sequences(config)
    with running(progress, "rendering", total):
        depth_samples = []
        render_started = time.perf_counter()
        done = 0
        # PNG encoding (cv2 releases the GIL) overlaps the next frame's rendering.
        pool = ThreadPoolExecutor(max_workers=WRITER_THREADS)
        try:
            pending: deque[Future] = deque()
            for plan in plans:
                seq_folder = folder / plan.name
                seq_folder.mkdir()
                progress.update("rendering", label=f"rendering {plan.name} ({plan.split})")
                for i, world_from_cam in enumerate(plan.world_from_cam_F44):
                    rgb, depth = render_frame(scene, world_from_cam, K, config.width, config.height)
                    pending.append(
                        pool.submit(_write_frame, seq_folder, i, rgb, depth, world_from_cam)
                    )
                    while len(pending) > 2 * WRITER_THREADS:
                        pending.popleft().result()
                    depth_samples.append(
                        depth[:: max(1, config.height // 24), :: max(1, config.width // 32)]
                    )
                    done += 1
                    fps = done / max(time.perf_counter() - render_started, 1e-9)
                    progress.update("rendering", advance=1, frames_per_s=fps)
            while pending:
                pending.popleft().result()
        finally:
            # on an interrupt (SIGTERM, Ctrl-C) the queued frames are dropped, not
            # written, and the running ones finish before the caller removes the folder
            pool.shutdown(wait=True, cancel_futures=True)
    _write_splits(folder, plans)
    (folder / "intrinsics.txt").write_text(format_matrix(K))
    return describe(config, scene, plans, K, np.concatenate([d.ravel() for d in depth_samples]))


def _write_splits(folder: Path, plans: list[SequencePlan]) -> None:
    for split, name in (("train", "TrainSplit.txt"), ("test", "TestSplit.txt")):
        lines = [f"sequence{p.number}\n" for p in plans if p.split == split]
        (folder / name).write_text("".join(lines))


def view_statistics(plans: list[SequencePlan]) -> dict:
    """Step lengths and how far each test view is from its nearest training view."""
    steps = np.concatenate(
        [np.linalg.norm(np.diff(p.world_from_cam_F44[:, :3, 3], axis=0), axis=1) for p in plans]
    )
    train = np.concatenate([p.world_from_cam_F44 for p in plans if p.split == "train"])
    test = np.concatenate([p.world_from_cam_F44 for p in plans if p.split == "test"])
    t_err, r_err = nearest_view_errors(test, train)

    def q(x: np.ndarray) -> dict:
        return {
            k: round(float(np.percentile(x, p)), 4)
            for k, p in (("p10", 10), ("median", 50), ("p90", 90))
        }

    return {
        "step_m": q(steps) if len(steps) else None,
        "test_to_nearest_train_m": q(t_err),
        "test_to_nearest_train_deg": q(r_err),
    }


def describe(
    config: SynthConfig, scene: Scene, plans: list[SequencePlan], K: np.ndarray, depth_N: np.ndarray
) -> dict:
    """The contents of synth.json: config, camera, scene description and statistics."""
    layout = scene.layout
    return {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "config": {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(config).items()},
        "conventions": (
            "world z up, room spans [0, Lx] x [0, Ly] x [0, Lz] metres; pose files hold "
            "world_from_cam (4x4) with OpenCV camera axes (x right, y down, z forward); "
            "depth.png is z-depth in uint16 millimetres registered to colour; pixel centres "
            "at integer coordinates"
        ),
        "width": config.width,
        "height": config.height,
        "K": K.tolist(),
        "texels_per_metre": config.texture_density,
        "room_size_m": list(layout.room_size),
        "objects": [
            {
                "kind": b.kind,
                "centre_m": [round(c, 6) for c in b.centre],
                "size_m": [round(2 * h, 6) for h in b.half],
                "yaw_deg": round(float(np.degrees(b.yaw)), 4),
                "resting_on": b.resting_on,
            }
            for b in layout.boxes
        ],
        "surfaces": len(layout.surfaces),
        "lights": [asdict(light) for light in scene.lights],
        "sequences": [
            {"name": p.name, "split": p.split, "frames": len(p.world_from_cam_F44)} for p in plans
        ],
        "statistics": {
            **view_statistics(plans),
            "depth_m": {
                k: round(float(np.percentile(depth_N, p)), 4)
                for k, p in (("min", 0), ("p5", 5), ("median", 50), ("p95", 95), ("max", 100))
            },
        },
    }

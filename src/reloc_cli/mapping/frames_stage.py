"""Stage 1 of `reloc map` (``mapping.pipeline``): the kept frames, written to the work folder.

Video: scan every frame (sharpness), choose (``mapping.select``), write the kept
ones. Folder: check, link or copy (or resize) the images. Files are written
atomically; existing ones are kept on resume.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from reloc_cli.atomic import atomic_path, write_text_atomic
from reloc_cli.errors import InputError
from reloc_cli.mapping import select as S
from reloc_cli.mapping.config import MIN_IMAGES
from reloc_cli.mapping.run_state import STAGES_FILE, KeptFrame, MapRun
from reloc_cli.mapping.source import (
    probe_video,
    read_bgr,
    resized_size,
    scan_folder,
    video_frames,
)
from reloc_cli.stage_cache import StageCache, digest, file_stamp

JPEG_QUALITY = 95


def _write_image(path: Path, bgr: np.ndarray) -> None:
    """Atomically (a killed run leaves no half image under the final name)."""
    params = (
        [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY] if path.suffix.lower() in (".jpg", ".jpeg") else []
    )
    with atomic_path(path) as tmp:
        ok, data = cv2.imencode(path.suffix, bgr, params)
        if not ok:
            raise InputError("cannot encode image", path)
        tmp.write_bytes(data.tobytes())


def _resize(bgr: np.ndarray, long_side: int | None) -> np.ndarray:
    h, w = bgr.shape[:2]
    size = resized_size(w, h, long_side)
    if size == (w, h):
        return bgr
    return cv2.resize(bgr, size, interpolation=cv2.INTER_AREA)


def _video_frames(run: MapRun) -> tuple[list[KeptFrame], dict[str, int], dict[str, Any]]:
    config, sel = run.config, run.config.selection
    info = probe_video(config.input)
    if sel.fps is not None and info.fps <= 0:
        raise InputError("video has no frame rate: pass --every N instead of --fps", config.input)
    total = info.frame_count
    best: dict[int, S.Candidate] = {}
    decoded = 0
    for index, ts, bgr in video_frames(config.input, info.fps):
        decoded += 1
        value, blank = S.sharpness(bgr)
        key = S.interval_of(index, ts, sel, timed=info.fps > 0)
        held = best.get(key)
        if held is None or (value > held.sharpness and not blank) or (held.blank and not blank):
            best[key] = S.Candidate(index, ts, value, blank, S.thumbnail(bgr))
        if decoded % 10 == 0:
            run.report("scan", decoded, max(total, decoded))
    run.report("scan", decoded, decoded)
    candidates = [best[k] for k in sorted(best)]
    chosen, counts = S.choose(candidates, sel)
    counts.decoded = decoded
    if counts.blank == len(candidates):
        raise InputError(
            f"all {len(candidates)} sampled frames of the video are blank (black, white or "
            "uniform): nothing to map",
            config.input,
        )
    if len(chosen) < MIN_IMAGES:
        raise InputError(
            f"only {len(chosen)} frames kept of {decoded} decoded ({counts.blank} blank, "
            f"{counts.blurred} blurred, {counts.duplicates} near-duplicates); at least "
            f"{MIN_IMAGES} are needed: record longer or with more camera motion, or lower "
            "--min-motion / --blur-ratio",
            config.input,
        )
    keep = {candidates[i].index: candidates[i] for i in chosen}
    frames = [
        KeptFrame(f"frame-{c.index:06d}.png", str(c.index), c.timestamp_s, c.sharpness)
        for c in keep.values()
    ]
    written = 0
    names = {c.index: f.name for c, f in zip(keep.values(), frames, strict=True)}
    for index, _ts, bgr in video_frames(config.input, info.fps):
        if index in names:
            path = run.frames_dir / names[index]
            if not path.is_file():
                _write_image(path, _resize(bgr, config.resize))
            written += 1
            run.report("frames", written, len(frames))
        if written == len(frames):
            break
    if written != len(frames):
        raise InputError("the video decoded differently the second time (truncated?)", config.input)
    source = {
        "kind": "video",
        "fps": info.fps,
        "frame_count": info.frame_count,
        "width": info.width,
        "height": info.height,
        "sampling": asdict(sel),
        "selection": "fixed rate"
        if sel.fps is not None or sel.every is not None
        else "motion and overlap",
    }
    return frames, counts.as_dict(), source


def _link_or_copy(src: Path, dst: Path) -> None:
    if dst.is_file():
        return
    with atomic_path(dst) as tmp:
        tmp.unlink()
        try:
            os.link(src, tmp)
        except OSError:
            shutil.copyfile(src, tmp)


def _folder_frames(run: MapRun) -> tuple[list[KeptFrame], dict[str, int], dict[str, Any]]:
    config = run.config
    info = scan_folder(config.input, allow_mixed_sizes=config.resize is not None)
    frames, blank = [], []
    for i, path in enumerate(info.images):
        bgr = read_bgr(path)
        value, is_blank = S.sharpness(bgr)
        if is_blank:
            blank.append(path.name)
            continue
        target = run.frames_dir / path.name
        if config.resize is None or resized_size(*info.sizes[i], config.resize) == info.sizes[i]:
            _link_or_copy(path, target)
        elif not target.is_file():
            _write_image(target, _resize(bgr, config.resize))
        frames.append(KeptFrame(path.name, path.name, None, value))
        run.report("frames", i + 1, len(info.images))
    if len(frames) < MIN_IMAGES:
        raise InputError(
            f"{len(blank)} of {len(info.images)} images are blank (black, white or uniform, "
            f"e.g. {blank[0] if blank else '-'}); fewer than {MIN_IMAGES} remain",
            config.input,
        )
    if blank:
        run.messages.append(f"{len(blank)} blank images left out (e.g. {blank[0]})")
    counts = {
        "decoded": len(info.images),
        "candidates": len(info.images),
        "blank": len(blank),
        "blurred": 0,
        "duplicates": 0,
        "thinned": 0,
        "kept": len(frames),
    }
    return frames, counts, {"kind": "folder", "images": len(info.images)}


def frames_stage(run: MapRun) -> tuple[list[KeptFrame], dict[str, int], dict[str, Any], str]:
    config = run.config
    path = Path(config.input)
    is_video = path.is_file()
    if not path.exists():
        raise InputError("input not found (expected a video file or a folder of images)", path)
    stamp = (
        file_stamp(path)
        if is_video
        else [[p.name, *file_stamp(p)] for p in sorted(path.iterdir()) if p.is_file()]
    )
    h = digest(
        {
            "input": str(path.resolve()),
            "stamp": stamp,
            "selection": asdict(config.selection) if is_video else None,
            "resize": config.resize,
        }
    )
    record = run.work / "frames.json"
    cache = run.stage_cache()
    if cache.is_done("frames", h) and record.is_file():
        saved = json.loads(record.read_text())
        run.reused.append("frames")
        run.report("frames", 1, 1)
        frames = [KeptFrame(**f) for f in saved["frames"]]
        return frames, saved["counts"], saved["source"], h
    if not cache.same_inputs("frames", h):
        # Other input or selection: everything downstream is stale.
        shutil.rmtree(run.work, ignore_errors=True)
        run.work.mkdir(parents=True)
        cache = run.cache = StageCache(run.work / STAGES_FILE)
    cache.mark("frames", h, done=False)
    run.frames_dir.mkdir(parents=True, exist_ok=True)
    frames, counts, source = _video_frames(run) if is_video else _folder_frames(run)
    keep = {f.name for f in frames}
    for stale in run.frames_dir.iterdir():
        if stale.name not in keep:
            stale.unlink()
    write_text_atomic(
        record,
        json.dumps(
            {"frames": [asdict(f) for f in frames], "counts": counts, "source": source}, indent=1
        )
        + "\n",
    )
    cache.mark("frames", h, done=True)
    return frames, counts, source, h

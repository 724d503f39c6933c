"""What `reloc map` reads: a video file or a folder of images, checked before any work.

A video is anything OpenCV's ``VideoCapture`` opens (mp4, mov, avi, ...). A
folder holds images directly (not in sub-folders) with one of
``IMAGE_SUFFIXES``; they are taken in name order, which is also their "time"
order for the test split. Every problem is an InputError naming the file.
"""

from __future__ import annotations

import os
import sys
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from reloc_cli.data.files import IMAGE_SUFFIXES, image_size
from reloc_cli.errors import InputError
from reloc_cli.mapping.config import MIN_IMAGES


@dataclass(frozen=True)
class VideoInfo:
    """A video's header. frame_count and fps are what the container claims (may be 0)."""

    path: Path
    width: int
    height: int
    fps: float
    frame_count: int


@dataclass(frozen=True)
class FolderInfo:
    """A photo folder: its images in name order, all of one size unless resizing."""

    path: Path
    images: tuple[Path, ...]
    sizes: tuple[tuple[int, int], ...]


def is_video(path: Path) -> bool:
    return Path(path).is_file()


@contextmanager
def native_stderr_silenced() -> Iterator[None]:
    """The process's C-level stderr (fd 2) sent to /dev/null inside the block: FFmpeg,
    inside OpenCV, prints its own lines there on a file it cannot open, before reloc's
    one line says so. Kept short (an open): whatever Python writes there meanwhile is
    lost too."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no fd 2 to redirect
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


def open_video(path: Path) -> cv2.VideoCapture:
    """An opened capture, or an InputError saying the file is not a readable video."""
    path = Path(path)
    if not path.exists():
        raise InputError("input not found (expected a video file or a folder of images)", path)
    if path.suffix.lower() in IMAGE_SUFFIXES:
        raise InputError("input is a single image: give a video or a folder of images", path)
    with native_stderr_silenced():  # FFmpeg's "moov atom not found" and the like
        capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        capture.release()
        raise InputError("cannot open as a video (not a format OpenCV can read, or corrupt)", path)
    return capture


def probe_video(path: Path) -> VideoInfo:
    """Open the video and decode its first frame: a file that opens but holds no frame is an error."""
    capture = open_video(path)
    try:
        ok, frame = capture.read()
        if not ok or frame is None:
            raise InputError("video holds no frames that can be decoded", path)
        fps = float(capture.get(cv2.CAP_PROP_FPS) or 0.0)
        count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        return VideoInfo(
            Path(path),
            int(frame.shape[1]),
            int(frame.shape[0]),
            fps if np.isfinite(fps) and fps > 0 else 0.0,
            max(count, 0),
        )
    finally:
        capture.release()


def video_frames(path: Path, fps: float) -> Iterator[tuple[int, float, np.ndarray]]:
    """(frame index, timestamp in seconds, BGR image) of every decodable frame, in order.

    The timestamp is the container's (CAP_PROP_POS_MSEC), or index / fps where the
    container gives none.
    """
    capture = open_video(path)
    try:
        index = 0
        while True:
            ok, frame = capture.read()
            if not ok or frame is None:
                return
            msec = float(capture.get(cv2.CAP_PROP_POS_MSEC) or 0.0)
            if index > 0 and msec <= 0.0 and fps > 0:
                msec = 1000.0 * index / fps
            yield index, msec / 1000.0, frame
            index += 1
    finally:
        capture.release()


def scan_folder(path: Path, allow_mixed_sizes: bool) -> FolderInfo:
    """The images of a folder, checked: at least MIN_IMAGES, readable headers, one size
    (unless ``allow_mixed_sizes``), no whitespace in names (pose files are space separated)."""
    path = Path(path)
    images = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if len(images) < MIN_IMAGES:
        found = f"{len(images)} image{'s' if len(images) != 1 else ''}"
        raise InputError(
            f"folder holds {found} ({', '.join(IMAGE_SUFFIXES)}); at least {MIN_IMAGES} are "
            "needed to map a scene",
            path,
        )
    for image in images:
        if any(ch.isspace() for ch in image.name):
            raise InputError(
                "image names must not contain spaces (pose files are space separated)", image
            )
    sizes = tuple(image_size(p) for p in images)
    if not allow_mixed_sizes:
        check_one_size(images, sizes, path)
    return FolderInfo(path, tuple(images), sizes)


def check_one_size(
    images: list[Path] | tuple[Path, ...], sizes: tuple[tuple[int, int], ...], folder: Path
) -> None:
    """An InputError naming the images whose size differs from the most common one."""
    counts = Counter(sizes)
    if len(counts) == 1:
        return
    (common, n_common), *_ = counts.most_common()
    odd = [p.name for p, s in zip(images, sizes, strict=True) if s != common]
    shown = ", ".join(
        f"{p.name} ({s[0]}x{s[1]})" for p, s in zip(images, sizes, strict=True) if s != common
    )
    if len(odd) > 5:
        shown = ", ".join(shown.split(", ")[:5]) + f", ... ({len(odd)} in all)"
    raise InputError(
        f"images differ in size: {n_common} are {common[0]}x{common[1]}, but {shown}; "
        "pass --resize N to scale every image to N pixels on its longer side",
        folder,
    )


def read_bgr(path: Path) -> np.ndarray:
    """An image file as uint8 BGR (EXIF orientation ignored, as everywhere in reloc)."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if image is None:
        raise InputError("cannot decode image (corrupt or not an image)", path)
    return image


def resized_size(width: int, height: int, long_side: int | None) -> tuple[int, int]:
    """(w, h) scaled so that the longer side is ``long_side`` (never enlarged; None: unchanged)."""
    if long_side is None or max(width, height) <= long_side:
        return width, height
    s = long_side / max(width, height)
    return max(1, round(width * s)), max(1, round(height * s))

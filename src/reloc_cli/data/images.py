"""Loading colour and depth images of frames, in the project's conventions.

- Colour: uint8 (H, W, 3) RGB, EXIF orientation ignored (K describes the stored
  pixels, as every dataset's calibration does).
- Depth: float32 (H, W) metres, 0 = invalid (7-Scenes' 65535 and DSAC*'s 0 both
  become 0), at the depth image's own resolution.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from reloc_cli.data.files import image_size
from reloc_cli.data.frame import Frame
from reloc_cli.data.imagecheck import decode_image
from reloc_cli.errors import InputError
from reloc_cli.geometry import scale_intrinsics

SEVENSCENES_DEPTH_K = np.array([[585.0, 0.0, 320.0], [0.0, 585.0, 240.0], [0.0, 0.0, 1.0]])
"""7-Scenes' depth camera (Kinect v1) for its 640x480 depth images; not the colour camera."""

_INVALID_DEPTH_U16 = 65535


def load_rgb(path: Path) -> np.ndarray:
    """An image file -> uint8 (H, W, 3) RGB. Missing, truncated or undecodable files raise
    InputError (``imagecheck.decode_image``)."""
    bgr = decode_image(Path(path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def load_frame_rgb(frame: Frame) -> np.ndarray:
    """A frame's colour image at (frame.height, frame.width).

    Equal to ``load_rgb(frame.image_path)`` unless the reader resized the frame
    (Cambridge ``target_height``), in which case the image is resized here with
    area interpolation to match the frame's K.
    """
    rgb = load_rgb(frame.image_path)
    if rgb.shape[:2] != (frame.height, frame.width):
        rgb = cv2.resize(rgb, (frame.width, frame.height), interpolation=cv2.INTER_AREA)
    return rgb


def gray_at(frame: Frame, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """The frame's grey image (H, W) float32 in [0, 1] at ``scale`` and its K (3, 3)."""
    rgb = load_frame_rgb(frame)
    w, h = max(1, round(frame.width * scale)), max(1, round(frame.height * scale))
    small = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
    gray = cv2.cvtColor(small, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    return gray, scale_intrinsics(frame.K, w / frame.width, h / frame.height)


def load_depth_m(frame: Frame) -> np.ndarray:
    """A frame's depth image -> float32 (H, W) metres, 0 where invalid.

    The image keeps its own resolution and camera: use ``depth_intrinsics(frame)``
    for its K (7-Scenes depth is not registered to colour).
    """
    path = frame.depth_path
    if path is None:
        raise InputError(f"frame {frame.name} has no depth image", frame.image_path)
    if not path.is_file():
        raise InputError("depth image not found", path)
    raw = decode_image(path, cv2.IMREAD_UNCHANGED | cv2.IMREAD_IGNORE_ORIENTATION)
    if raw.ndim != 2:
        raise InputError(f"depth image has {raw.shape[2]} channels, expected 1", path)
    if raw.dtype == np.uint16:
        depth = raw.astype(np.float32)
        depth[raw == _INVALID_DEPTH_U16] = 0.0
    elif raw.dtype in (np.float32, np.float64):
        depth = raw.astype(np.float32)
        depth[~np.isfinite(depth) | (depth < 0)] = 0.0
    else:
        raise InputError(f"depth image is {raw.dtype}, expected 16-bit (millimetres)", path)
    return depth / np.float32(frame.depth_scale)


def depth_intrinsics(frame: Frame) -> np.ndarray:
    """K of a frame's depth image: the colour K when registered, else 7-Scenes' depth camera.

    Unregistered depth only comes from the 7-Scenes layout; its K is scaled from
    640x480 when the depth image has another size.
    """
    if frame.depth_path is None:
        raise InputError(f"frame {frame.name} has no depth image", frame.image_path)
    width, height = image_size(frame.depth_path)
    if frame.depth_registered:
        if (width, height) == (frame.width, frame.height):
            return frame.K.copy()
        return scale_intrinsics(frame.K, width / frame.width, height / frame.height)
    return scale_intrinsics(SEVENSCENES_DEPTH_K, width / 640.0, height / 480.0)

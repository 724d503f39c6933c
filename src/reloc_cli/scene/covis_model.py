"""``--covis model``: tracks read from an existing model instead of rebuilt.

Two sources: a COLMAP model folder (cameras/images/points3D, .txt or .bin, read
by pycolmap) and a VisualSFM ``.nvm`` file (Cambridge Landmarks'
``reconstruction.nvm``, read by ``reloc_cli.data.nvm.read_nvm``). Model images
are mapped to frames by name without extension (Cambridge's model says
``.jpg`` where its images are ``.png``), matching the longest trailing part of
the path, so ``seq1/frame00001.jpg`` finds ``<root>/seq1/frame00001.png``.

Pixel conventions: COLMAP's top-left pixel centre is (0.5, 0.5), ours (0, 0);
NVM positions are relative to the image centre, which we take to be the
frame's principal point (VisualSFM assumes it there), scaled by the ratio of
the frame's focal to the model's when the images were resized.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

import numpy as np
import pycolmap

from reloc_cli.data.colmap_model import find_model as find_colmap_model
from reloc_cli.data.frame import Frame
from reloc_cli.data.nvm import read_nvm
from reloc_cli.errors import InputError
from reloc_cli.scene.tracks import Tracks

COLMAP_PIXEL_OFFSET = 0.5


@dataclass
class ModelTracks:
    tracks: Tracks
    model_path: Path
    kind: str  # "colmap" or "nvm"
    messages: list[str] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)


def _is_colmap_dir(path: Path) -> bool:
    return path.is_dir() and any((path / f"cameras.{ext}").is_file() for ext in ("txt", "bin"))


def find_model(root: Path) -> Path:
    """The model inside a dataset folder: ``reconstruction.nvm`` (or the only ``.nvm``),
    else a COLMAP model folder where the COLMAP reader looks for one."""
    root = Path(root)
    if (root / "reconstruction.nvm").is_file():
        return root / "reconstruction.nvm"
    nvms = sorted(root.glob("*.nvm"))
    if len(nvms) == 1:
        return nvms[0]
    colmap = find_colmap_model(root)
    if colmap is not None:
        return colmap
    hint = f" ({len(nvms)} .nvm files: pick one)" if nvms else ""
    raise InputError(
        f"no model found for --covis model{hint}: pass --model PATH (a COLMAP model "
        "folder or an .nvm file), or use --covis colmap",
        root,
    )


def _keys(path: str) -> list[str]:
    """Trailing sub-paths without extension, longest first: a/b/c.png -> a/b/c, b/c, c."""
    parts = PurePosixPath(path.replace("\\", "/")).with_suffix("").parts
    return ["/".join(parts[i:]) for i in range(len(parts))]


class FrameMatcher:
    """Model image name -> frame index, by the longest trailing path without extension."""

    def __init__(self, frames: list[Frame], root: Path):
        self.index: dict[str, int] = {}
        ambiguous: set[str] = set()
        for i, frame in enumerate(frames):
            try:
                rel = Path(frame.image_path).relative_to(root).as_posix()
            except ValueError:
                rel = Path(frame.image_path).as_posix()
            for key in {*_keys(rel), *_keys(frame.name)}:
                if key in self.index and self.index[key] != i:
                    ambiguous.add(key)
                self.index[key] = i
        for key in ambiguous:
            del self.index[key]

    def __call__(self, name: str) -> int:
        for key in _keys(name):
            if key in self.index:
                return self.index[key]
        return -1


def tracks_from_reconstruction(
    reconstruction,
    frame_index_of_image: dict[int, int],
    scale_of_image: dict[int, tuple[float, float]] | None = None,
) -> Tracks:
    """Tracks of a pycolmap Reconstruction, pixels converted to our convention.

    frame_index_of_image: image_id -> frame index (images not in it map to -1).
    scale_of_image: image_id -> (sx, sy), frame size over model camera size (default 1).
    """
    xy_of_image: dict[int, np.ndarray] = {}
    for image_id, image in reconstruction.images.items():
        sx, sy = (scale_of_image or {}).get(int(image_id), (1.0, 1.0))
        xy = np.array([p.xy for p in image.points2D], np.float64).reshape(-1, 2)
        xy_of_image[int(image_id)] = xy * [sx, sy] - COLMAP_PIXEL_OFFSET
    xyz, lengths, frame_T, xy_T = [], [], [], []
    # In point-id order: the map iterates in no fixed order, and a re-run must write the same file.
    for _, point in sorted(reconstruction.points3D.items(), key=lambda item: item[0]):
        elements = point.track.elements
        xyz.append(point.xyz)
        lengths.append(len(elements))
        for el in elements:
            image_id = int(el.image_id)
            frame_T.append(frame_index_of_image.get(image_id, -1))
            xy_T.append(xy_of_image[image_id][int(el.point2D_idx)])
    offsets = np.zeros(len(lengths) + 1, np.int64)
    offsets[1:] = np.cumsum(lengths)
    return Tracks(
        point_xyz_P3=np.array(xyz, np.float64).reshape(-1, 3),
        offsets_P1=offsets,
        frame_T=np.array(frame_T, np.int64),
        xy_T2=np.array(xy_T, np.float64).reshape(-1, 2),
    )


def _unmatched_message(names: Iterable[str], frame_T: list[int]) -> list[str]:
    names = list(names)
    missing = [n for n, f in zip(names, frame_T, strict=True) if f < 0]
    if not missing:
        return []
    return [
        f"{len(missing)} of {len(names)} model images match no frame (e.g. {missing[0]}): their observations are ignored"
    ]


def _colmap_model_tracks(path: Path, frames: list[Frame], matcher: FrameMatcher) -> ModelTracks:
    try:
        reconstruction = pycolmap.Reconstruction(path)
    except Exception as exc:  # pycolmap raises plain RuntimeError/ValueError on bad files
        raise InputError(
            f"cannot read the COLMAP model: {str(exc).splitlines()[0] if str(exc) else exc}", path
        ) from exc
    frame_index, scale = {}, {}
    names, matched = [], []
    for image_id, image in reconstruction.images.items():
        f = matcher(image.name)
        names.append(image.name)
        matched.append(f)
        if f >= 0:
            frame_index[int(image_id)] = f
            camera = reconstruction.cameras[image.camera_id]
            scale[int(image_id)] = (
                frames[f].width / camera.width,
                frames[f].height / camera.height,
            )
    _require_some(matched, path)
    tracks = tracks_from_reconstruction(reconstruction, frame_index, scale)
    return ModelTracks(
        tracks,
        path,
        "colmap",
        _unmatched_message(names, matched),
        {"model_images": len(names), "model_points3D": tracks.num_points},
    )


def _require_some(matched: list[int], path: Path) -> None:
    if not any(f >= 0 for f in matched):
        raise InputError("no image of the model matches a frame of the dataset (by name)", path)


def nvm_tracks(model, frames: list[Frame], matcher: FrameMatcher) -> tuple[Tracks, list[int]]:
    """Tracks of an ``NvmModel``: positions relative to the image centre -> frame pixels."""
    matched = [matcher(name) for name in model.image_names]
    cam_T = np.asarray(model.obs_camera, np.int64)
    frame_of_cam = np.array(matched, np.int64)
    frame_T = frame_of_cam[cam_T] if len(cam_T) else np.zeros(0, np.int64)
    xy_T = np.asarray(model.obs_xy, np.float64).reshape(-1, 2).copy()
    for c, f in enumerate(matched):
        if f < 0:
            continue
        rows = cam_T == c
        K = frames[f].K
        s = K[0, 0] / float(model.focals[c])  # images resized since the model was built
        xy_T[rows] = xy_T[rows] * s + K[:2, 2]
    tracks = Tracks(
        point_xyz_P3=np.asarray(model.points_xyz, np.float64).reshape(-1, 3),
        offsets_P1=np.asarray(model.obs_offsets, np.int64),
        frame_T=frame_T,
        xy_T2=xy_T,
    )
    return tracks, matched


def model_tracks(frames: list[Frame], root: Path, model_path: Path | None = None) -> ModelTracks:
    """Read the tracks of ``model_path`` (default: the model found in ``root``)."""
    path = Path(model_path) if model_path is not None else find_model(root)
    matcher = FrameMatcher(frames, Path(root))
    if path.is_file() and path.suffix.lower() == ".nvm":
        model = read_nvm(path)
        tracks, matched = nvm_tracks(model, frames, matcher)
        _require_some(matched, path)
        return ModelTracks(
            tracks,
            path,
            "nvm",
            _unmatched_message(model.image_names, matched),
            {"model_images": len(matched), "model_points3D": tracks.num_points},
        )
    if _is_colmap_dir(path):
        return _colmap_model_tracks(path, frames, matcher)
    raise InputError(
        "not a model: expected a COLMAP model folder (cameras/images/points3D) or an .nvm file",
        path,
    )

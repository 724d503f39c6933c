"""Write and read the HDF5 scene file (schema in ``schema.py``, documented in docs/scene-file.md).

``save_scene`` writes atomically (temporary file beside the target, then a
rename), so an interrupted save leaves the old file or none. Every dataset
carries a fletcher32 checksum and the metadata is checksummed too (schema
version 2), so HDF5 verifies each byte ``load_scene`` reads. ``load_scene``
checks the magic, the schema version, the checksums and the shapes, and turns
anything wrong into one ``SceneFileError`` naming the file.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from reloc_cli import __version__
from reloc_cli.atomic import atomic_path
from reloc_cli.data.frame import Frame
from reloc_cli.errors import SceneFileError
from reloc_cli.geometry import checked_rigid
from reloc_cli.scene import schema as S
from reloc_cli.scene.data import CovisibilityTable, DenseDepth, SceneData

_COMPRESS_FROM = 4096
"""Datasets of at least this many elements are stored compressed (lossless: HDF5's
byte shuffle and gzip; depth maps that the sweep left mostly empty shrink most)."""


def _dataset(group: h5py.Group, name: str, data: np.ndarray) -> None:
    """A dataset with its fletcher32 checksum (HDF5 verifies it on every read)."""
    data = np.asarray(data)
    packed = {"shuffle": True, "compression": "gzip", "compression_opts": 4}
    group.create_dataset(
        name, data=data, fletcher32=True, chunks=True if data.ndim else None,
        **(packed if data.size >= _COMPRESS_FROM else {}),
    )  # fmt: skip


def _relative(path: Path, root: Path) -> str:
    """``path`` relative to ``root`` (posix), or absolute when it lies outside the root."""
    try:
        return Path(path).relative_to(root).as_posix()
    except ValueError:
        return Path(path).as_posix()


def _fixed(text: str) -> np.bytes_:
    """A fixed-length UTF-8 string attribute."""
    return np.bytes_(text.encode("utf-8"))


def _text(value: Any) -> str:
    """A string attribute as str (fixed-length ones read back as bytes)."""
    return value.decode("utf-8") if isinstance(value, bytes) else str(value)


def _write_frames(group: h5py.Group, frames: list[Frame], root: Path) -> None:
    def strings(name: str, values: list[str]) -> None:
        # fixed-length UTF-8, so that the dataset's checksum covers the text
        encoded = [v.encode("utf-8") for v in values]
        width = max([len(b) for b in encoded] + [1])
        _dataset(group, name, np.array(encoded, dtype=f"S{width}"))

    strings(S.FRAME_NAME, [f.name for f in frames])
    strings(S.FRAME_IMAGE, [_relative(f.image_path, root) for f in frames])
    strings(S.FRAME_SPLIT, [f.split for f in frames])
    strings(S.FRAME_SEQUENCE, [f.sequence for f in frames])
    strings(
        S.FRAME_DEPTH,
        ["" if f.depth_path is None else _relative(f.depth_path, root) for f in frames],
    )
    _dataset(group, S.FRAME_INDEX, np.array([f.index for f in frames], np.int64))
    _dataset(group, S.FRAME_K, np.array([f.K for f in frames], np.float64).reshape(-1, 3, 3))
    _dataset(group, S.FRAME_WIDTH, np.array([f.width for f in frames], np.int32))
    _dataset(group, S.FRAME_HEIGHT, np.array([f.height for f in frames], np.int32))
    _dataset(
        group,
        S.FRAME_WORLD_FROM_CAM,
        np.array([f.world_from_cam for f in frames], np.float64).reshape(-1, 4, 4),
    )
    _dataset(group, S.FRAME_DEPTH_SCALE, np.array([f.depth_scale for f in frames], np.float64))
    _dataset(
        group, S.FRAME_DEPTH_REGISTERED, np.array([f.depth_registered for f in frames], np.uint8)
    )


def save_scene(path: str | Path, scene: SceneData) -> Path:
    """Write ``scene`` to ``path`` atomically; returns the path.

    Image and depth paths are stored relative to ``scene.root`` (absolute when
    outside it); the root itself is a root attribute.
    """
    path = Path(path)
    root = Path(scene.root)
    covis = scene.covis
    with atomic_path(path) as tmp, h5py.File(tmp, "w", libver=S.LIBVER) as h5:
        # string attributes fixed-length: they then live in the checksummed object header
        # (variable-length ones would live in HDF5's global heap, which has no checksum)
        h5.attrs[S.ATTR_MAGIC] = _fixed(S.MAGIC)
        h5.attrs[S.ATTR_VERSION] = S.SCHEMA_VERSION
        h5.attrs[S.ATTR_NAME] = _fixed(scene.name)
        h5.attrs[S.ATTR_ROOT] = _fixed(root.as_posix())
        h5.attrs[S.ATTR_WRITER] = _fixed(f"reloc-cli {__version__}")
        h5.attrs[S.ATTR_PROVENANCE] = _fixed(
            json.dumps(scene.provenance, default=str, sort_keys=True)
        )
        _write_frames(h5.create_group(S.FRAMES), scene.frames, root)
        nb = h5.create_group(S.NEIGHBOURS)
        _dataset(nb, S.NEIGHBOUR_OFFSETS, np.asarray(scene.neighbour_offsets_F1, np.int64))
        _dataset(nb, S.NEIGHBOUR_INDEX, np.asarray(scene.neighbour_index, np.int64))
        nb.attrs[S.ATTR_MAX_INDEX_DISTANCE] = int(scene.provenance.get("neighbours", -1))
        cv = h5.create_group(S.COVIS)
        cv.attrs[S.ATTR_COVIS_SOURCE] = _fixed(str(scene.provenance.get("covis", "none")))
        _dataset(cv, S.COVIS_KP_OFFSETS, np.asarray(covis.kp_offsets_F1, np.int64))
        _dataset(cv, S.COVIS_KP_XY, np.asarray(covis.kp_xy_N2, np.float32).reshape(-1, 2))
        _dataset(
            cv, S.COVIS_KP_POINT_XYZ, np.asarray(covis.kp_point_xyz_N3, np.float32).reshape(-1, 3)
        )
        _dataset(cv, S.COVIS_OBS_OFFSETS, np.asarray(covis.obs_offsets_N1, np.int64))
        _dataset(cv, S.COVIS_OBS_FRAME, np.asarray(covis.obs_frame_M, np.int64))
        _dataset(cv, S.COVIS_OBS_XY, np.asarray(covis.obs_xy_M2, np.float32).reshape(-1, 2))
        if scene.dense is not None:
            dn = h5.create_group(S.DENSE)
            dn.attrs[S.ATTR_DENSE_SCALE] = float(scene.dense.scale)
            _dataset(dn, S.DENSE_FRAMES, np.asarray(scene.dense.frames_F, np.int64))
            _dataset(dn, S.DENSE_DEPTH, np.asarray(scene.dense.depth_FHW, np.float16))
            _dataset(dn, S.DENSE_K, np.asarray(scene.dense.K_F33, np.float64).reshape(-1, 3, 3))
    return path


def _check_header(h5: h5py.File, path: Path) -> None:
    magic = h5.attrs.get(S.ATTR_MAGIC)
    if isinstance(magic, bytes):
        magic = magic.decode("utf-8", "replace")
    if magic != S.MAGIC:
        raise SceneFileError(
            "an HDF5 file but not a reloc scene file (no 'magic' attribute "
            f"{S.MAGIC!r}); write one with `reloc prepare`",
            path,
        )
    version = h5.attrs.get(S.ATTR_VERSION)
    if version is None:
        raise SceneFileError("scene file without a schema version; re-run `reloc prepare`", path)
    if int(version) not in S.READABLE_VERSIONS:
        newer = "a newer" if int(version) > S.SCHEMA_VERSION else "an older"
        raise SceneFileError(
            f"scene file schema version {int(version)} is from {newer} reloc; this reloc reads "
            f"version {S.SCHEMA_VERSION}: re-run `reloc prepare` (or use a matching reloc)",
            path,
        )


def _open(parent: h5py.Group, name: str, where: str) -> Any:
    """``parent[name]``; a damaged object header (HDF5 checks the metadata's checksum
    on open, and says so as a KeyError) is a _ChecksumError naming ``where``."""
    try:
        return parent[name]
    except KeyError as exc:
        if "checksum" in str(exc):
            raise _ChecksumError(where, "its metadata checksum") from exc
        raise KeyError(where.lstrip("/")) from exc


def _read_group(h5: h5py.File, group: str, names: tuple[str, ...]) -> dict[str, Any]:
    g = _open(h5, group, f"/{group}")
    out: dict[str, Any] = {}
    for name in names:
        out[name] = _read_dataset(_open(g, name, f"/{group}/{name}"), f"/{group}/{name}")
    return out


class _ChecksumError(Exception):
    def __init__(self, where: str, detail: str) -> None:
        super().__init__(where)
        self.where = where
        self.detail = detail


def _read_dataset(ds: h5py.Dataset, where: str) -> Any:
    """A dataset's values; strings decoded (fixed-length in version 2, variable in 1)."""
    try:
        values = ds[()]
    except OSError as exc:
        # HDF5 verifies the fletcher32 checksum of every chunk it reads
        detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise _ChecksumError(where, f"its checksum ({detail})") from exc
    if ds.dtype.kind in ("O", "S"):
        return [s.decode("utf-8") if isinstance(s, bytes) else str(s) for s in values]
    return values


def _check_offsets(offsets: np.ndarray, rows: int, count: int, what: str, path: Path) -> None:
    ok = (
        offsets.ndim == 1
        and len(offsets) == rows + 1
        and (len(offsets) == 0 or (offsets[0] == 0 and offsets[-1] == count))
        and bool(np.all(np.diff(offsets) >= 0))
    )
    if not ok:
        raise SceneFileError(f"corrupt scene file: inconsistent offsets in {what}", path)


def _camera_problem(K: np.ndarray, world_from_cam: np.ndarray) -> str:
    """Why a frame's K or pose cannot be a camera ("" when both can)."""
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        return f"has intrinsics with a focal length <= 0 (fx {K[0, 0]:g}, fy {K[1, 1]:g})"
    if not np.allclose(K[2], [0.0, 0.0, 1.0]):
        return "has intrinsics whose last row is not (0, 0, 1)"
    try:
        checked_rigid(world_from_cam)
    except ValueError as exc:
        return f"has a world_from_cam that is not a rigid transform ({exc})"
    return ""


def _frames_from(fr: dict[str, Any], root: Path, path: Path) -> list[Frame]:
    n = len(fr[S.FRAME_NAME])
    for name in S.FRAME_DATASETS:
        if len(fr[name]) != n:
            raise SceneFileError(
                f"corrupt scene file: {S.FRAMES}/{name} has {len(fr[name])} rows, expected {n}",
                path,
            )
    if fr[S.FRAME_K].shape[1:] != (3, 3) or fr[S.FRAME_WORLD_FROM_CAM].shape[1:] != (4, 4):
        raise SceneFileError("corrupt scene file: K or world_from_cam has the wrong shape", path)
    for name in (S.FRAME_K, S.FRAME_WORLD_FROM_CAM, S.FRAME_DEPTH_SCALE):
        if not np.all(np.isfinite(fr[name])):
            raise SceneFileError(f"corrupt scene file: {S.FRAMES}/{name} holds NaN or inf", path)
    if n and (min(fr[S.FRAME_WIDTH]) < 1 or min(fr[S.FRAME_HEIGHT]) < 1):
        raise SceneFileError("corrupt scene file: a frame has no width or height", path)
    for i in range(n):
        problem = _camera_problem(fr[S.FRAME_K][i], fr[S.FRAME_WORLD_FROM_CAM][i])
        if problem:
            raise SceneFileError(
                f"corrupt scene file: frame {fr[S.FRAME_NAME][i]} (row {i} of /{S.FRAMES}) "
                f"{problem}; re-run `reloc prepare`",
                path,
            )
    bad_split = sorted(set(fr[S.FRAME_SPLIT]) - {"train", "test"})
    if bad_split:
        raise SceneFileError(f"corrupt scene file: unknown split {bad_split[0]!r}", path)
    frames = []
    for i in range(n):
        depth = fr[S.FRAME_DEPTH][i]
        frames.append(
            Frame(
                name=fr[S.FRAME_NAME][i],
                image_path=root / fr[S.FRAME_IMAGE][i],
                world_from_cam=np.array(fr[S.FRAME_WORLD_FROM_CAM][i], np.float64),
                K=np.array(fr[S.FRAME_K][i], np.float64),
                width=int(fr[S.FRAME_WIDTH][i]),
                height=int(fr[S.FRAME_HEIGHT][i]),
                split=fr[S.FRAME_SPLIT][i],  # type: ignore[arg-type]
                sequence=fr[S.FRAME_SEQUENCE][i],
                index=int(fr[S.FRAME_INDEX][i]),
                depth_path=(root / depth) if depth else None,
                depth_scale=float(fr[S.FRAME_DEPTH_SCALE][i]),
                depth_registered=bool(fr[S.FRAME_DEPTH_REGISTERED][i]),
            )
        )
    return frames


def _scene_from(h5: h5py.File, path: Path, root_override: Path | None) -> SceneData:
    _check_header(h5, path)
    stored_root = _text(h5.attrs[S.ATTR_ROOT])
    root = Path(root_override) if root_override is not None else Path(stored_root)
    fr = _read_group(h5, S.FRAMES, S.FRAME_DATASETS)
    nb = _read_group(h5, S.NEIGHBOURS, (S.NEIGHBOUR_OFFSETS, S.NEIGHBOUR_INDEX))
    cv = _read_group(h5, S.COVIS, S.COVIS_DATASETS)
    frames = _frames_from(fr, root, path)
    n = len(frames)
    _check_offsets(nb[S.NEIGHBOUR_OFFSETS], n, len(nb[S.NEIGHBOUR_INDEX]), "neighbours", path)
    covis = CovisibilityTable(
        kp_offsets_F1=np.asarray(cv[S.COVIS_KP_OFFSETS], np.int64),
        kp_xy_N2=np.asarray(cv[S.COVIS_KP_XY], np.float32),
        kp_point_xyz_N3=np.asarray(cv[S.COVIS_KP_POINT_XYZ], np.float32),
        obs_offsets_N1=np.asarray(cv[S.COVIS_OBS_OFFSETS], np.int64),
        obs_frame_M=np.asarray(cv[S.COVIS_OBS_FRAME], np.int64),
        obs_xy_M2=np.asarray(cv[S.COVIS_OBS_XY], np.float32),
    )
    _check_offsets(covis.kp_offsets_F1, n, len(covis.kp_xy_N2), "covis keypoints", path)
    _check_offsets(
        covis.obs_offsets_N1,
        len(covis.kp_xy_N2),
        len(covis.obs_frame_M),
        "covis observations",
        path,
    )
    if len(covis.obs_xy_M2) != len(covis.obs_frame_M) or len(covis.kp_point_xyz_N3) != len(
        covis.kp_xy_N2
    ):
        raise SceneFileError("corrupt scene file: covis arrays disagree in length", path)
    if len(covis.obs_frame_M) and (covis.obs_frame_M.min() < 0 or covis.obs_frame_M.max() >= n):
        raise SceneFileError("corrupt scene file: covis observation frame index out of range", path)
    provenance = json.loads(_text(h5.attrs.get(S.ATTR_PROVENANCE, "{}")))
    dense = _dense_from(h5, n, path) if S.DENSE in h5 else None
    return SceneData(
        name=_text(h5.attrs.get(S.ATTR_NAME, path.stem)),
        root=root,
        frames=frames,
        neighbour_offsets_F1=np.asarray(nb[S.NEIGHBOUR_OFFSETS], np.int64),
        neighbour_index=np.asarray(nb[S.NEIGHBOUR_INDEX], np.int64),
        covis=covis,
        provenance=provenance,
        dense=dense,
    )


def _dense_from(h5: h5py.File, num_frames: int, path: Path) -> DenseDepth:
    dn = _read_group(h5, S.DENSE, S.DENSE_DATASETS)
    frames = np.asarray(dn[S.DENSE_FRAMES], np.int64)
    depth = np.asarray(dn[S.DENSE_DEPTH], np.float32)
    K = np.asarray(dn[S.DENSE_K], np.float64)
    if depth.ndim != 3 or len(depth) != len(frames) or K.shape != (len(frames), 3, 3):
        raise SceneFileError("corrupt scene file: dense arrays disagree in shape", path)
    if len(frames) and (frames.min() < 0 or frames.max() >= num_frames):
        raise SceneFileError("corrupt scene file: dense frame index out of range", path)
    scale = float(h5[S.DENSE].attrs.get(S.ATTR_DENSE_SCALE, 0.0))
    if not 0 < scale <= 1:
        raise SceneFileError("corrupt scene file: dense scale missing or out of (0, 1]", path)
    return DenseDepth(frames, depth, K, scale)


def load_scene(path: str | Path, root: str | Path | None = None) -> SceneData:
    """Read a scene file written by ``save_scene``.

    Args:
        path: the ``.h5`` file.
        root: optional dataset root replacing the stored one (a dataset that was
            moved); relative image and depth paths are resolved against it.

    Raises:
        SceneFileError: the file is missing, not HDF5, truncated, not ours, of
            another schema version, or internally inconsistent.
    """
    path = Path(path)
    if not path.is_file():
        raise SceneFileError("no such scene file (write one with `reloc prepare`)", path)
    if not h5py.is_hdf5(path):
        raise SceneFileError(
            "not an HDF5 file; expected a scene file written by `reloc prepare`", path
        )
    try:
        with h5py.File(path, "r") as h5:
            return _scene_from(h5, path, Path(root) if root is not None else None)
    except SceneFileError:
        raise
    except _ChecksumError as exc:
        raise SceneFileError(
            f"corrupt scene file (checksum): {exc.where} fails {exc.detail}; "
            "re-run `reloc prepare`",
            path,
        ) from exc
    except KeyError as exc:
        raise SceneFileError(f"corrupt scene file: missing {exc.args[0]!r}", path) from exc
    except (OSError, RuntimeError, ValueError, TypeError) as exc:
        # h5py raises RuntimeError too, e.g. for a metadata checksum that fails
        detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise SceneFileError(
            f"cannot read the scene file (truncated or corrupt?): {detail}", path
        ) from exc

"""What a run records of the scene it was trained on: config.json's ``scene``.

`reloc train` writes it (``record_scene``) so that `reloc localize IMAGES --model RUN`
needs no other flag: the refinement references are the run's scene file, and loose
images get the camera of the dataset the scene was prepared from (a `reloc map`
dataset's cameras, with their undistortion, copied here from its ``map.json``; for
another dataset, the intrinsics its training frames share).

A scene file is recognised by its path, size and modification time, and where
those differ by its SHA-256 (a copy, or a file touched, is the same scene);
``frames_digest`` (names, splits, poses and intrinsics of every frame) tells a
re-prepared scene of the same frames from another scene.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from reloc_cli.data.map_dataset import MAP_FILE, read_map_file
from reloc_cli.errors import InputError
from reloc_cli.scene.data import SceneData

SCENE_KEY = "scene"
"""config.json's key of the record."""
MAX_INTRINSICS = 8
"""More distinct training cameras than this (per-image intrinsics): none recorded."""
_CHUNK = 1 << 22


def file_sha256(path: Path) -> str:
    """SHA-256 of a file's bytes (streamed)."""
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


def frames_digest(scene: SceneData) -> str:
    """SHA-256 over every frame's name, split, pose and intrinsics (in file order)."""
    h = hashlib.sha256()
    for f in scene.frames:
        h.update(f"{f.name}\0{f.split}\0{f.width}x{f.height}\0".encode())
        h.update(np.asarray(f.world_from_cam, np.float64).tobytes())
        h.update(np.asarray(f.K, np.float64).tobytes())
    return h.hexdigest()


def _training_intrinsics(scene: SceneData) -> list[dict[str, Any]]:
    """The distinct (size, K) of the training frames; [] for per-image intrinsics."""
    seen: dict[tuple, dict[str, Any]] = {}
    for f in scene.frames:
        if f.split != "train":
            continue
        K = np.asarray(f.K, np.float64)
        key = (f.width, f.height, *np.round(K[:2].ravel(), 6))
        seen.setdefault(key, {"width": f.width, "height": f.height, "K": K.tolist()})
        if len(seen) > MAX_INTRINSICS:
            return []
    return list(seen.values())


@dataclass(frozen=True)
class SceneRecord:
    """A run's scene: the file (absolute path, size, mtime, SHA-256), its name and frames
    digest, the dataset it was prepared from and that dataset's cameras (``cameras``:
    a `reloc map` dataset's ``map.json`` entries; ``intrinsics``: otherwise the
    training frames' distinct {width, height, K})."""

    path: Path
    size: int
    mtime_ns: int
    sha256: str
    name: str
    frames_digest: str
    dataset: str | None = None
    cameras: list[dict[str, Any]] = field(default_factory=list)
    intrinsics: list[dict[str, Any]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": str(self.path),
            "size": self.size,
            "mtime_ns": self.mtime_ns,
            "sha256": self.sha256,
            "name": self.name,
            "frames_digest": self.frames_digest,
            "dataset": self.dataset,
            "cameras": self.cameras,
            "intrinsics": self.intrinsics,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SceneRecord:
        return cls(
            path=Path(d["path"]),
            size=int(d["size"]),
            mtime_ns=int(d["mtime_ns"]),
            sha256=str(d["sha256"]),
            name=str(d["name"]),
            frames_digest=str(d["frames_digest"]),
            dataset=None if d.get("dataset") is None else str(d["dataset"]),
            cameras=list(d.get("cameras") or []),
            intrinsics=list(d.get("intrinsics") or []),
        )

    def state_of(self, path: Path | None = None) -> str:
        """ "same", "missing" or "changed": the file at ``path`` (default: the recorded
        one) against the record (size and mtime, else the SHA-256)."""
        path = Path(path if path is not None else self.path)
        try:
            stat = path.stat()
        except OSError:
            return "missing"
        if not path.is_file():
            return "missing"
        if path.resolve() == self.path and (stat.st_size, stat.st_mtime_ns) == (
            self.size,
            self.mtime_ns,
        ):
            return "same"
        if stat.st_size == self.size and file_sha256(path) == self.sha256:
            return "same"
        return "changed"


def record_scene(path: Path, scene: SceneData) -> SceneRecord:
    """The record of ``scene``, read from the file at ``path``."""
    path = Path(path).resolve()
    stat = path.stat()
    root = Path(scene.root)
    cameras: list[dict[str, Any]] = []
    if (root / MAP_FILE).is_file():
        try:
            cameras = list(read_map_file(root).get("cameras") or [])
        except InputError:
            cameras = []  # a damaged map.json: the training frames' intrinsics still serve
    return SceneRecord(
        path=path,
        size=int(stat.st_size),
        mtime_ns=int(stat.st_mtime_ns),
        sha256=file_sha256(path),
        name=scene.name,
        frames_digest=frames_digest(scene),
        dataset=str(root.resolve()) if root.is_dir() else str(root),
        cameras=cameras,
        intrinsics=_training_intrinsics(scene),
    )

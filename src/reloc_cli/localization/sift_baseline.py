"""The classical yardstick (``reloc localize --method sift``): SIFT + 2D-3D matching + PnP.

Built from `prepare`'s own COLMAP work folder (``--covis colmap``), so it needs no
other data than the learned localizer: ``database.db`` holds the SIFT descriptors
of every training image, ``model/`` the points triangulated with the training
poses held fixed and their tracks.

1. **The map**: every observation of every triangulated point contributes its
   descriptor (uint8 from COLMAP, L2-normalised here); a point seen in 5 images has
   5 descriptors.
2. **A query**: SIFT with the options `prepare` used (max features, first octave),
   on the image at its native size; COLMAP's pixel convention (top-left centre at
   (0.5, 0.5)) is shifted to ours (0, 0).
3. **Matching**: each query descriptor's nearest map descriptor by L2 distance, kept
   when it beats the nearest descriptor of any *other* point by Lowe's ratio
   (``ratio``, 0.8); one query keypoint gives at most one 2D-3D correspondence.
   The similarities are computed in blocks of queries (at most 256 MB at a time).
4. **Pose**: pycolmap's LO-RANSAC P3P with non-linear refinement on the inliers
   (``solver.pycolmap_solver``), threshold ``threshold_px`` in native pixels.

Only the training frames enter the map; test poses are never read.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap
import torch

from reloc_cli.errors import ConfigError, InputError
from reloc_cli.scene.colmap_steps import (
    COLMAP_PIXEL_OFFSET,
    UPSAMPLE_BELOW_PIXELS,
    colmap_log_level,
    database,
)
from reloc_cli.solver.base import PoseEstimate, SolverOptions, solve_pose

DEFAULT_RATIO = 0.8
_TOP_K = 16
_BLOCK_BYTES = 256 * 2**20


@dataclass(frozen=True)
class SiftMap:
    """descriptors_MD: (M, 128) float32, unit norm; point_M: (M,) index into xyz_P3."""

    descriptors_MD: np.ndarray
    point_M: np.ndarray
    xyz_P3: np.ndarray
    max_num_features: int
    first_octave: int | None
    peak_threshold: float | None = None

    @property
    def num_points(self) -> int:
        return len(self.xyz_P3)


def workdir_of(scene_provenance: dict, workdir: Path | None, scene_file: Path) -> Path:
    """The COLMAP work folder of a scene: the one given, else the one `prepare` recorded
    (relative to the scene file's folder, or absolute; a scene file of an older reloc
    recorded it relative to prepare's working folder, tried last)."""
    if workdir is not None:
        return Path(workdir)
    recorded = scene_provenance.get("workdir")
    if scene_provenance.get("covis") != "colmap" or not recorded:
        raise ConfigError(
            "--method sift needs a scene prepared with --covis colmap (its COLMAP work folder "
            "holds the SIFT map); pass --workdir if it was moved"
        )
    beside = Path(scene_file).parent / recorded  # an absolute ``recorded`` stays as it is
    return beside if beside.is_dir() or not Path(recorded).is_dir() else Path(recorded)


def load_sift_map(workdir: Path, colmap_options: dict | None = None) -> SiftMap:
    """Read descriptors and points from `prepare`'s work folder (see the module docstring)."""
    db_path, model_dir = Path(workdir) / "database.db", Path(workdir) / "model"
    for path in (db_path, model_dir / "points3D.bin"):
        if not path.exists():
            raise InputError(
                "not found: the SIFT map needs prepare's COLMAP work folder (database.db and "
                "model/); re-run `reloc prepare` with --workdir kept, or pass --workdir",
                path,
            )
    reconstruction = pycolmap.Reconstruction(str(model_dir))
    with database(db_path) as db:
        descriptors: dict[int, np.ndarray] = {}
        rows, points, xyz = [], [], []
        for p, point in enumerate(reconstruction.points3D.values()):
            xyz.append(np.asarray(point.xyz, np.float64))
            seen = set()
            for element in point.track.elements:
                key = (int(element.image_id), int(element.point2D_idx))
                if key in seen:
                    continue
                seen.add(key)
                image_id = key[0]
                if image_id not in descriptors:
                    descriptors[image_id] = np.asarray(db.read_descriptors(image_id).data)
                rows.append(descriptors[image_id][key[1]])
                points.append(p)
    if not rows:
        raise InputError("the COLMAP model has no triangulated points", model_dir)
    desc = _normalise(np.stack(rows))
    options = colmap_options or {}
    return SiftMap(
        descriptors_MD=desc,
        point_M=np.asarray(points, np.int64),
        xyz_P3=np.stack(xyz),
        max_num_features=int(options.get("max_num_features", 4096)),
        first_octave=options.get("first_octave"),
        peak_threshold=options.get("peak_threshold"),
    )


def _normalise(desc: np.ndarray) -> np.ndarray:
    d = desc.astype(np.float32)
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)


class SiftExtractor:
    """SIFT keypoints (our pixel convention) and unit descriptors of a grayscale image."""

    def __init__(self, sift_map: SiftMap, threads: int = 2) -> None:
        self.map = sift_map
        self.threads = threads
        self._extractors: dict[int, object] = {}

    def _extractor(self, pixels: int):
        octave = self.map.first_octave
        if octave is None:
            octave = -1 if pixels < UPSAMPLE_BELOW_PIXELS else 0
        if octave not in self._extractors:
            options = pycolmap.FeatureExtractionOptions()
            options.use_gpu = False
            options.num_threads = self.threads
            options.sift.max_num_features = self.map.max_num_features
            options.sift.first_octave = int(octave)
            if self.map.peak_threshold is not None:
                options.sift.peak_threshold = float(self.map.peak_threshold)
            with colmap_log_level():  # "Creating SIFT CPU feature extractor" at INFO
                self._extractors[octave] = pycolmap.FeatureExtractor.create(
                    options, pycolmap.Device.cpu
                )
        return self._extractors[octave]

    def __call__(self, gray_HW: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        keypoints, descriptors = self._extractor(gray_HW.size).extract_from_uint8_array(
            np.ascontiguousarray(gray_HW, np.uint8)
        )
        xy = np.array([[k.x, k.y] for k in keypoints], np.float64).reshape(-1, 2)
        return xy - COLMAP_PIXEL_OFFSET, _normalise(np.asarray(descriptors.data))


def match_to_map(
    query_QD: np.ndarray, sift_map: SiftMap, ratio: float = DEFAULT_RATIO
) -> tuple[np.ndarray, np.ndarray]:
    """(query indices, point indices) of the matches that pass the ratio test."""
    if len(query_QD) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    map_DM = torch.from_numpy(sift_map.descriptors_MD).T
    k = min(_TOP_K, map_DM.shape[1])
    # the similarity matrix in blocks of queries: (block, M) float32 at most
    # _BLOCK_BYTES, where all Q x M at once took gigabytes on a large map
    block = max(1, _BLOCK_BYTES // (4 * map_DM.shape[1]))
    top_sim, top_idx = [], []
    for start in range(0, len(query_QD), block):
        sims = torch.from_numpy(query_QD[start : start + block]) @ map_DM
        s, i = sims.topk(k, dim=1)
        top_sim.append(s)
        top_idx.append(i)
    dist = torch.sqrt(torch.clamp(2.0 - 2.0 * torch.cat(top_sim), min=0.0)).numpy()
    points = sift_map.point_M[torch.cat(top_idx).numpy()]
    q_keep, p_keep = [], []
    for q in range(len(query_QD)):
        best = points[q, 0]
        other = np.flatnonzero(points[q] != best)
        if len(other) and dist[q, 0] >= ratio * dist[q, other[0]]:
            continue
        q_keep.append(q)
        p_keep.append(best)
    return np.asarray(q_keep, np.int64), np.asarray(p_keep, np.int64)


def localize_sift(
    gray_HW: np.ndarray,
    K_33: np.ndarray,
    extractor: SiftExtractor,
    options: SolverOptions,
    rng: np.random.Generator,
    ratio: float = DEFAULT_RATIO,
) -> tuple[PoseEstimate, int]:
    """The pose of one image (native size and K) and the number of 2D-3D matches."""
    xy_Q2, desc_QD = extractor(gray_HW)
    q, p = match_to_map(desc_QD, extractor.map, ratio)
    xy, xyz = xy_Q2[q], extractor.map.xyz_P3[p]
    return solve_pose(xy, xyz, K_33, options, rng, "pycolmap"), len(q)

"""The in-memory form of a prepared scene: what `prepare` writes and `train`,
`localize` and `report` read (through ``reloc_cli.scene.io.load_scene``).

Co-visibility is stored flat with offsets so that one frame's data is a slice:
reading frame f costs O(its size), never a scan of the whole table.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from reloc_cli.data.frame import Frame


@dataclass(frozen=True)
class FrameCovis:
    """Co-visibility of one training frame.

    keypoints_xy_K2: (K, 2) float32, pixels in this frame (native resolution) whose
        3D point is observed by at least one other training frame.
    point_xyz_K3: (K, 3) float32, the triangulated world point of each keypoint:
        the targets of the triangulated warm start and of the diagnostics (Eq. 4
        itself uses the 2D observations).
    obs_offsets_K1: (K + 1,) int64, observations of keypoint k are rows
        obs_offsets[k]:obs_offsets[k + 1] of the two arrays below.
    obs_frame_M: (M,) int64, index into ``SceneData.frames`` of the observing frame
        (never this frame itself).
    obs_xy_M2: (M, 2) float32, pixel position in the observing frame (native resolution).
    """

    keypoints_xy_K2: np.ndarray
    point_xyz_K3: np.ndarray
    obs_offsets_K1: np.ndarray
    obs_frame_M: np.ndarray
    obs_xy_M2: np.ndarray

    @property
    def num_keypoints(self) -> int:
        return len(self.keypoints_xy_K2)


@dataclass(frozen=True)
class CovisibilityTable:
    """All frames' co-visibility, flat. Frames without co-visibility have empty slices.

    kp_offsets_F1: (F + 1,) int64 over ``frames``; keypoints of frame f are
        rows kp_offsets[f]:kp_offsets[f + 1] of kp_xy_N2 / kp_point_xyz_N3.
    kp_xy_N2, kp_point_xyz_N3: (N, 2) / (N, 3) float32.
    obs_offsets_N1: (N + 1,) int64, global offsets into obs_frame_M / obs_xy_M2.
    """

    kp_offsets_F1: np.ndarray
    kp_xy_N2: np.ndarray
    kp_point_xyz_N3: np.ndarray
    obs_offsets_N1: np.ndarray
    obs_frame_M: np.ndarray
    obs_xy_M2: np.ndarray

    def frame(self, f: int) -> FrameCovis:
        a, b = int(self.kp_offsets_F1[f]), int(self.kp_offsets_F1[f + 1])
        oa, ob = int(self.obs_offsets_N1[a]), int(self.obs_offsets_N1[b])
        return FrameCovis(
            keypoints_xy_K2=self.kp_xy_N2[a:b],
            point_xyz_K3=self.kp_point_xyz_N3[a:b],
            obs_offsets_K1=self.obs_offsets_N1[a : b + 1] - oa,
            obs_frame_M=self.obs_frame_M[oa:ob],
            obs_xy_M2=self.obs_xy_M2[oa:ob],
        )

    @classmethod
    def empty(cls, num_frames: int) -> CovisibilityTable:
        return cls(
            kp_offsets_F1=np.zeros(num_frames + 1, np.int64),
            kp_xy_N2=np.zeros((0, 2), np.float32),
            kp_point_xyz_N3=np.zeros((0, 3), np.float32),
            obs_offsets_N1=np.zeros(1, np.int64),
            obs_frame_M=np.zeros(0, np.int64),
            obs_xy_M2=np.zeros((0, 2), np.float32),
        )


@dataclass(frozen=True)
class DenseDepth:
    """Depth maps of some training frames.

    frames_F: (F,) int64, indices into ``SceneData.frames``.
    depth_FHW: (F, H, W) float32, metres (camera z), NaN where not kept.
    K_F33: (F, 3, 3) float64, intrinsics of each map (the frame's K at ``scale``).
    scale: map size / native image size.
    """

    frames_F: np.ndarray
    depth_FHW: np.ndarray
    K_F33: np.ndarray
    scale: float

    def position(self, frame: int) -> int | None:
        hits = np.nonzero(self.frames_F == frame)[0]
        return int(hits[0]) if len(hits) else None

    @property
    def kept_share(self) -> float:
        return float(np.isfinite(self.depth_FHW).mean()) if self.depth_FHW.size else 0.0


@dataclass(frozen=True)
class SceneData:
    """A prepared scene.

    name: the scene's name (the dataset folder's).
    frames: every frame, train and test, image paths absolute.
    neighbour_offsets_F1 / neighbour_index: for frame f, its photometric neighbours
        are neighbour_index[neighbour_offsets[f]:neighbour_offsets[f + 1]] (indices
        into frames: training frames of the same sequence with 0 < |dindex| <= N);
        empty for test frames.
    covis: co-visibility of training frames (empty slices for test frames).
    root: the dataset root the frames were read from.
    provenance: options, versions and counts recorded by prepare.
    dense: the training frames' dense depth (``scene.dense``, for the photometric
        refinement of `localize`), or None when prepare ran without it.
    """

    name: str
    root: Path
    frames: list[Frame]
    neighbour_offsets_F1: np.ndarray
    neighbour_index: np.ndarray
    covis: CovisibilityTable
    provenance: dict = field(default_factory=dict)
    dense: DenseDepth | None = None

    @classmethod
    def bare(cls, name: str, root: Path, frames: list[Frame]) -> SceneData:
        """A scene with frames only: no neighbours and no co-visibility (``--covis none``)."""
        return cls(
            name=name,
            root=root,
            frames=frames,
            neighbour_offsets_F1=np.zeros(len(frames) + 1, np.int64),
            neighbour_index=np.zeros(0, np.int64),
            covis=CovisibilityTable.empty(len(frames)),
        )

    def neighbours(self, f: int) -> np.ndarray:
        return self.neighbour_index[self.neighbour_offsets_F1[f] : self.neighbour_offsets_F1[f + 1]]

    def split_indices(self, split: str) -> np.ndarray:
        return np.array([i for i, fr in enumerate(self.frames) if fr.split == split], np.int64)

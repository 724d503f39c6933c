"""Point tracks (from COLMAP or an existing model) -> the flat CovisibilityTable.

A track is one 3D point and the frames that observe it at a 2D position. Both
co-visibility sources produce ``Tracks`` in our conventions (frame indices into
the scene's frame list, pixels with integer centres at native resolution), and
``covis_from_tracks`` does the rest: keep training frames, one observation per
frame, drop observations that disagree with the known poses, keep points seen by
two or more frames, and lay the table out per frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reloc_cli.data.frame import Frame
from reloc_cli.geometry import invert_rigid, project
from reloc_cli.scene.data import CovisibilityTable
from reloc_cli.scene.options import DEFAULT_MAX_OBSERVATIONS, DEFAULT_MAX_REPROJ_ERROR_PX


@dataclass(frozen=True)
class Tracks:
    """Flat tracks: point p is observed at rows offsets[p]:offsets[p + 1].

    point_xyz_P3: (P, 3) float64 world points (metres).
    offsets_P1: (P + 1,) int64.
    frame_T: (T,) int64 index into the scene's frames, -1 when the model image has no frame.
    xy_T2: (T, 2) float64 pixels in that frame (integer pixel centres, native resolution).
    """

    point_xyz_P3: np.ndarray
    offsets_P1: np.ndarray
    frame_T: np.ndarray
    xy_T2: np.ndarray

    @property
    def num_points(self) -> int:
        return len(self.point_xyz_P3)

    @classmethod
    def empty(cls) -> Tracks:
        return cls(np.zeros((0, 3)), np.zeros(1, np.int64), np.zeros(0, np.int64), np.zeros((0, 2)))


@dataclass(frozen=True)
class TrackStats:
    """What ``covis_from_tracks`` kept and dropped."""

    points_in: int
    points_kept: int
    observations_dropped_reprojection: int
    duplicate_observations: int
    keypoints: int
    observations: int


def reprojection_errors(
    frames: list[Frame], point_xyz_T3: np.ndarray, frame_T: np.ndarray, xy_T2: np.ndarray
) -> np.ndarray:
    """(T,) pixel distance between each observation and its point projected with the
    frame's K and pose; inf for points at or behind the camera."""
    err_T = np.full(len(frame_T), np.inf)
    for f in np.unique(frame_T):
        rows = np.flatnonzero(frame_T == f)
        frame = frames[int(f)]
        uv, z = project(frame.K, invert_rigid(frame.world_from_cam), point_xyz_T3[rows])
        ok = z > 1e-6
        err_T[rows[ok]] = np.linalg.norm(uv[ok] - xy_T2[rows[ok]], axis=1)
    return err_T


def _clean_elements(
    frames: list[Frame], tracks: Tracks, train_mask_F: np.ndarray, max_reproj_error_px: float | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    """Track elements as (point, frame, xy), training frames only, duplicate points merged,
    one per (point, frame), reprojection-checked. Returns point_E, frame_E, xy_E2, #dropped by error, #duplicates."""
    lengths = np.diff(tracks.offsets_P1)
    # Points at the same place (as stored, float32) are one point: COLMAP triangulates
    # the two orientations SIFT keeps at one location as two points with identical tracks.
    xyz_P3 = tracks.point_xyz_P3.reshape(-1, 3).astype(np.float32)
    _, canonical_P = np.unique(xyz_P3, axis=0, return_inverse=True)
    first_of = np.full(tracks.num_points, tracks.num_points, np.int64)
    np.minimum.at(first_of, canonical_P.reshape(-1), np.arange(tracks.num_points))
    point_T = np.repeat(first_of[canonical_P.reshape(-1)], lengths)
    frame_T = np.asarray(tracks.frame_T, np.int64)
    xy_T2 = np.asarray(tracks.xy_T2, np.float64)
    on_train = frame_T >= 0
    on_train[on_train] = train_mask_F[frame_T[on_train]]
    point_T, frame_T, xy_T2 = point_T[on_train], frame_T[on_train], xy_T2[on_train]

    err_T = reprojection_errors(frames, tracks.point_xyz_P3[point_T], frame_T, xy_T2)
    # A track may list one image twice (SIFT keeps two orientations at one location):
    # keep the observation that agrees best with the pose.
    order = np.lexsort((err_T, frame_T, point_T))
    point_T, frame_T, xy_T2, err_T = point_T[order], frame_T[order], xy_T2[order], err_T[order]
    first = np.ones(len(point_T), bool)
    first[1:] = (point_T[1:] != point_T[:-1]) | (frame_T[1:] != frame_T[:-1])
    duplicates = int((~first).sum())
    point_T, frame_T, xy_T2, err_T = point_T[first], frame_T[first], xy_T2[first], err_T[first]

    dropped = 0
    if max_reproj_error_px is not None:
        good = err_T <= max_reproj_error_px
        dropped = int((~good).sum())
        point_T, frame_T, xy_T2 = point_T[good], frame_T[good], xy_T2[good]
    return point_T, frame_T, xy_T2, dropped, duplicates


def _observation_rows(
    kp: np.ndarray, track_start_E: np.ndarray, track_len_E: np.ndarray, cap: int | None
) -> tuple[np.ndarray, np.ndarray]:
    """Element rows observed by each keypoint (its track minus itself), and offsets.

    kp: (K,) element index of each keypoint. A keypoint with n > cap others keeps
    the ones at positions floor(j n / cap), j < cap. Memory is O(output) (never the
    sum of squared track lengths).
    """
    start_K, own_K = track_start_E[kp], kp - track_start_E[kp]
    n_K = track_len_E[kp] - 1
    m_K = n_K if cap is None else np.minimum(n_K, cap)
    obs_offsets = np.zeros(len(kp) + 1, np.int64)
    obs_offsets[1:] = np.cumsum(m_K)
    j_M = np.arange(int(obs_offsets[-1])) - np.repeat(obs_offsets[:-1], m_K)
    n_M, m_M = np.repeat(n_K, m_K), np.repeat(m_K, m_K)
    pick_M = (j_M * n_M) // np.maximum(m_M, 1)  # = j_M when nothing is capped
    pos_M = pick_M + (pick_M >= np.repeat(own_K, m_K))  # skip the keypoint itself
    return np.repeat(start_K, m_K) + pos_M, obs_offsets


def covis_from_tracks(
    frames: list[Frame],
    tracks: Tracks,
    max_reproj_error_px: float | None = DEFAULT_MAX_REPROJ_ERROR_PX,
    max_observations: int | None = DEFAULT_MAX_OBSERVATIONS,
) -> tuple[CovisibilityTable, TrackStats]:
    """Build the per-frame co-visibility table from tracks.

    Only training frames take part. For training frame f, each point it observes
    that at least one OTHER training frame also observes becomes a keypoint of f
    (at f's observation of it), with the other frames' observations listed in
    frame order: all of them, or ``max_observations`` spread evenly along the track.
    """
    train_mask_F = np.array([fr.split == "train" for fr in frames], bool)
    point_E, frame_E, xy_E2, dropped, duplicates = _clean_elements(
        frames, tracks, train_mask_F, max_reproj_error_px
    )
    # Points still seen by >= 2 training frames (elements are sorted by point).
    _, first_E, count_E = np.unique(
        point_E, return_index=True, return_inverse=False, return_counts=True
    )
    views_E = np.repeat(count_E, count_E)
    multi = views_E >= 2
    point_E, frame_E, xy_E2 = point_E[multi], frame_E[multi], xy_E2[multi]
    track_start_E = np.repeat(first_E, count_E)[multi]
    # Re-base track starts after the filter: elements of a kept track stay contiguous.
    new_pos = np.cumsum(multi) - 1
    track_start_E = new_pos[track_start_E]
    track_len_E = views_E[multi]

    # Keypoints ordered by frame, then by point.
    kp = np.lexsort((point_E, frame_E))
    kp_frame = frame_E[kp]
    kp_offsets = np.zeros(len(frames) + 1, np.int64)
    np.add.at(kp_offsets, kp_frame + 1, 1)
    kp_offsets = np.cumsum(kp_offsets)

    rows, obs_offsets = _observation_rows(kp, track_start_E, track_len_E, max_observations)

    table = CovisibilityTable(
        kp_offsets_F1=kp_offsets,
        kp_xy_N2=xy_E2[kp].astype(np.float32),
        kp_point_xyz_N3=tracks.point_xyz_P3[point_E[kp]].astype(np.float32).reshape(-1, 3),
        obs_offsets_N1=obs_offsets,
        obs_frame_M=frame_E[rows].astype(np.int64),
        obs_xy_M2=xy_E2[rows].astype(np.float32).reshape(-1, 2),
    )
    stats = TrackStats(
        points_in=tracks.num_points,
        points_kept=len(np.unique(point_E)),
        observations_dropped_reprojection=dropped,
        duplicate_observations=duplicates,
        keypoints=len(kp),
        observations=len(rows),
    )
    return table, stats

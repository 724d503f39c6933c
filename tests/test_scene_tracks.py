"""Tracks -> CovisibilityTable: training frames only, one observation per frame,
reprojection check, points seen by two or more training frames, per-frame layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from reloc_cli.data.frame import Frame
from reloc_cli.geometry import invert_rigid, project, rigid
from reloc_cli.scene.tracks import Tracks, covis_from_tracks

K = np.array([[300.0, 0.0, 159.5], [0.0, 300.0, 119.5], [0.0, 0.0, 1.0]])


def _frames() -> list[Frame]:
    # Cameras on a line looking down +z; frame 3 is a test frame.
    return [
        Frame(
            f"f{i}",
            Path(f"/x/f{i}.png"),
            rigid(np.eye(3), [0.2 * i, 0.0, 0.0]),
            K,
            320,
            240,
            "test" if i == 3 else "train",
            "s",
            i,
        )
        for i in range(5)
    ]


def _obs(frames, f, xyz):
    uv, _ = project(frames[f].K, invert_rigid(frames[f].world_from_cam), xyz[None])
    return uv[0]


def test_layout_and_filters():
    frames = _frames()
    rng = np.random.default_rng(0)
    points = rng.uniform([-0.5, -0.5, 3.0], [1.0, 0.5, 4.0], (6, 3))
    spec = [
        [0, 1, 2],  # plain 3-view track
        [1, 3, 4],  # frame 3 is test: leaves 1, 4
        [2, 2, 4],  # frame 2 twice (duplicate): leaves 2, 4
        [0, 3],  # one training view only: dropped
        [0, 1, -1],  # an image with no frame: ignored
        [1, 2, 4],  # frame 2's observation is 10 px off: dropped, leaves 1, 4
    ]
    xy, fr, offsets = [], [], [0]
    for p, views in enumerate(spec):
        for k, f in enumerate(views):
            fr.append(f)
            o = _obs(frames, max(f, 0), points[p])
            if p == 2 and k == 1:
                o = o + 1.0  # the duplicate is 1.4 px worse: the better one must be kept
            if p == 5 and f == 2:
                o = o + np.array([10.0, 0.0])
            xy.append(o)
        offsets.append(len(fr))
    tracks = Tracks(points, np.array(offsets), np.array(fr), np.array(xy))
    table, stats = covis_from_tracks(frames, tracks, max_reproj_error_px=4.0)

    assert stats.points_in == 6 and stats.points_kept == 5
    assert stats.duplicate_observations == 1 and stats.observations_dropped_reprojection == 1
    expected = {  # frame -> {point: other frames}
        0: {0: [1, 2], 4: [1]},
        1: {0: [0, 2], 1: [4], 4: [0], 5: [4]},
        2: {0: [0, 1], 2: [4]},
        3: {},
        4: {1: [1], 2: [2], 5: [1]},
    }
    total_obs = 0
    for f, want in expected.items():
        c = table.frame(f)
        assert c.num_keypoints == len(want)
        got = {}
        for k in range(c.num_keypoints):
            p = int(np.argmin(np.linalg.norm(points - c.point_xyz_K3[k], axis=1)))
            rows = slice(c.obs_offsets_K1[k], c.obs_offsets_K1[k + 1])
            got[p] = c.obs_frame_M[rows].tolist()
            np.testing.assert_allclose(c.keypoints_xy_K2[k], _obs(frames, f, points[p]), atol=1e-3)
            for g, xy_obs in zip(c.obs_frame_M[rows], c.obs_xy_M2[rows], strict=True):
                np.testing.assert_allclose(xy_obs, _obs(frames, g, points[p]), atol=1e-3)
            total_obs += len(got[p])
        assert got == want
    assert stats.keypoints == 11 and stats.observations == total_obs == len(table.obs_frame_M)


def test_empty_tracks():
    frames = _frames()
    table, stats = covis_from_tracks(frames, Tracks.empty())
    assert table.kp_offsets_F1.tolist() == [0] * 6 and stats.keypoints == 0
    assert table.frame(2).num_keypoints == 0


def test_point_behind_a_camera_is_dropped():
    frames = _frames()
    point = np.array([0.1, 0.0, 3.0])
    xy = np.array([_obs(frames, 0, point), _obs(frames, 1, point), [5.0, 5.0]])
    behind = np.array([0.1, 0.0, -3.0])  # a second point, in front of no camera
    tracks = Tracks(
        np.array([point, behind]),
        np.array([0, 2, 3 + 2]),
        np.array([0, 1, 0, 1, 2]),
        np.vstack([xy[:2], xy[2:], [[5.0, 5.0], [6.0, 6.0]]]),
    )
    _, stats = covis_from_tracks(frames, tracks)
    assert stats.points_kept == 1 and stats.keypoints == 2


@pytest.mark.parametrize("cap", [None, 1, 3, 8, 9, 50])
def test_observation_cap_spreads_along_the_track(cap):
    frames = [
        Frame(
            f"f{i}",
            Path(f"/x/f{i}.png"),
            rigid(np.eye(3), [0.1 * i, 0.0, 0.0]),
            K,
            320,
            240,
            "train",
            "s",
            i,
        )
        for i in range(10)
    ]
    point = np.array([0.45, 0.0, 4.0])
    xy = np.array([_obs(frames, f, point) for f in range(10)])
    tracks = Tracks(point[None], np.array([0, 10]), np.arange(10), xy)
    table, stats = covis_from_tracks(frames, tracks, max_observations=cap)
    expected_n = 9 if cap is None else min(9, cap)
    assert stats.observations == 10 * expected_n
    for f in range(10):
        c = table.frame(f)
        obs = c.obs_frame_M.tolist()
        others = [g for g in range(10) if g != f]
        assert len(obs) == expected_n and len(set(obs)) == expected_n and f not in obs
        assert obs == sorted(obs) and obs[0] == others[0]  # frame order, starting at the first
        if expected_n > 1:  # spread: the picks reach into the last part of the track
            assert obs[-1] >= others[int(0.75 * (len(others) - 1))]
        np.testing.assert_allclose(c.obs_xy_M2, xy[obs], atol=1e-3)

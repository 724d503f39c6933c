"""prepare on a synthetic scene with exact depth: COLMAP co-visibility checked against
ground truth, neighbours against the rule, the summary against the file, caching."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from reloc_cli.data.images import load_depth_m
from reloc_cli.geometry import invert_rigid, project, transform_points, unproject
from reloc_cli.scene import colmap_steps
from reloc_cli.scene.covis_colmap import DATABASE, FINGERPRINT, TOO_FEW_VIEWS
from reloc_cli.scene.io import load_scene
from reloc_cli.scene.options import ColmapOptions, PrepareConfig
from reloc_cli.scene.prepare import prepare_scene
from reloc_cli.synth.config import SynthConfig
from reloc_cli.synth.writer import render_dataset

NEIGHBOURS = 3


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth") / "room"
    config = SynthConfig(
        width=320, height=240, frames_per_sequence=8, train_sequences=2, test_sequences=1, seed=3
    )
    return render_dataset(root, config)


@pytest.fixture(scope="module")
def prepared(synth_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("prepared") / "scene.h5"
    config = PrepareConfig(dataset=synth_root, out=out, neighbours=NEIGHBOURS)
    return config, prepare_scene(config), load_scene(out)


def _depth_at(frame, xy_K2: np.ndarray) -> np.ndarray:
    depth = load_depth_m(frame)
    uv = np.rint(xy_K2).astype(int)
    return depth[uv[:, 1], uv[:, 0]]


def test_points_lie_on_the_true_surfaces(prepared):
    _, summary, scene = prepared
    errors = []
    for f in scene.split_indices("train"):
        frame, covis = scene.frames[f], scene.covis.frame(int(f))
        z_true = _depth_at(frame, covis.keypoints_xy_K2)
        z_point = transform_points(
            invert_rigid(frame.world_from_cam), covis.point_xyz_K3.astype(float)
        )[:, 2]
        errors.append(np.abs(z_point - z_true)[z_true > 0])
    errors = np.concatenate(errors)
    assert summary.keypoints_per_train_frame > 300
    assert np.median(errors) < 0.01, f"median depth error {np.median(errors) * 1000:.1f} mm"


def test_correspondences_agree_with_true_depth(prepared):
    """Unproject each keypoint with its frame's true depth, project into each observing
    frame: the stored position must be within 2 px (median and 95th percentile)."""
    _, _, scene = prepared
    errors = []
    for f in scene.split_indices("train"):
        frame, covis = scene.frames[f], scene.covis.frame(int(f))
        z = _depth_at(frame, covis.keypoints_xy_K2)
        world = transform_points(
            frame.world_from_cam, unproject(frame.K, covis.keypoints_xy_K2.astype(float), z)
        )
        keypoint_of_obs = np.repeat(np.arange(covis.num_keypoints), np.diff(covis.obs_offsets_K1))
        for g in np.unique(covis.obs_frame_M):
            rows = np.flatnonzero(covis.obs_frame_M == g)
            rows = rows[z[keypoint_of_obs[rows]] > 0]
            other = scene.frames[g]
            uv, _ = project(
                other.K, invert_rigid(other.world_from_cam), world[keypoint_of_obs[rows]]
            )
            errors.append(np.linalg.norm(uv - covis.obs_xy_M2[rows], axis=1))
    errors = np.concatenate(errors)
    assert len(errors) > 1000
    assert np.median(errors) < 2.0 and np.percentile(errors, 95) < 2.0, (
        f"median {np.median(errors):.2f} px, p95 {np.percentile(errors, 95):.2f} px"
    )


def test_neighbours_obey_the_rule(prepared):
    _, _, scene = prepared
    frames = scene.frames
    for f, frame in enumerate(frames):
        expected = {
            g
            for g, other in enumerate(frames)
            if frame.split == "train"
            and other.split == "train"
            and other.sequence == frame.sequence
            and 0 < abs(other.index - frame.index) <= NEIGHBOURS
        }
        got = scene.neighbours(f).tolist()
        assert len(got) == len(set(got)) and set(got) == expected


def test_summary_counts_match_the_file(prepared):
    _, summary, scene = prepared
    train = scene.split_indices("train")
    assert summary.frames_train == len(train) == 16
    assert summary.frames_test == len(scene.split_indices("test")) == 8
    assert summary.sequences == len({fr.sequence for fr in scene.frames}) == 3
    assert summary.keypoints == len(scene.covis.kp_xy_N2)
    assert summary.observations == len(scene.covis.obs_frame_M)
    per_frame = np.diff(scene.covis.kp_offsets_F1)
    assert summary.keypoints_per_train_frame == pytest.approx(per_frame[train].mean())
    assert per_frame[scene.split_indices("test")].sum() == 0  # test frames take no part
    assert summary.points == len(np.unique(scene.covis.kp_point_xyz_N3, axis=0))
    assert scene.provenance["counts"]["keypoints"] == summary.keypoints
    assert set(summary.seconds) >= {"read", "extract", "match", "triangulate", "write"}


def test_rerun_reuses_the_workdir(prepared):
    config, first, scene = prepared
    workdir = config.resolved_workdir
    again = prepare_scene(config)
    assert set(again.reused) == {"extract", "match", "triangulate"}
    assert again.keypoints == first.keypoints
    np.testing.assert_array_equal(load_scene(config.out).covis.obs_xy_M2, scene.covis.obs_xy_M2)
    # Another matcher: extraction is reused, matching and triangulation are not.
    other = PrepareConfig(
        dataset=config.dataset,
        out=config.out,
        neighbours=NEIGHBOURS,
        colmap=ColmapOptions(matcher="sequential", sequential_overlap=3),
    )
    changed = prepare_scene(other)
    assert changed.reused == ("extract",)
    assert 0 < changed.counts["matched_pairs"] < first.counts["matched_pairs"]
    # An interrupted stage (fingerprint written, not marked done) resumes: COLMAP skips
    # the pairs it already has, and the result is the same.
    state = json.loads((workdir / FINGERPRINT).read_text())
    state["match"]["done"] = False
    (workdir / FINGERPRINT).write_text(json.dumps(state))
    resumed = prepare_scene(other)
    assert resumed.reused == ("extract", "triangulate")
    assert _close(resumed.keypoints, changed.keypoints)
    # --overwrite rebuilds everything.
    rebuilt = prepare_scene(PrepareConfig(**{**config.__dict__, "overwrite": True}))
    assert rebuilt.reused == () and _close(rebuilt.keypoints, first.keypoints)
    # extraction and pair selection are deterministic: the same work was redone
    for count in ("sift_keypoints", "matched_pairs"):
        assert rebuilt.counts[count] == first.counts[count], count


def _close(a: int, b: int) -> bool:
    # COLMAP's multi-threaded matching, verification and triangulation are not
    # deterministic: a rebuild usually keeps a handful of keypoints more or fewer
    # (seen: 16812 vs 16815), but once 2 of 120 pairs failed geometric
    # verification and 14588 were kept instead of 16815.
    return abs(a - b) <= 0.2 * b


def test_one_training_frame_gets_a_message_not_a_crash(synth_root, tmp_path):
    config = PrepareConfig(dataset=synth_root, out=tmp_path / "s.h5", max_train_frames=1)
    summary = prepare_scene(config)
    assert any(TOO_FEW_VIEWS in m for m in summary.messages)
    scene = load_scene(summary.out)
    assert summary.frames_train == 1 and len(scene.covis.kp_xy_N2) == 0


def test_frame_without_features_keeps_empty_covis(synth_root, tmp_path):
    dataset = tmp_path / "room"
    shutil.copytree(synth_root, dataset)
    blank = dataset / "seq-01" / "frame-000002.color.png"
    cv2.imwrite(str(blank), np.full((240, 320, 3), 128, np.uint8))
    summary = prepare_scene(PrepareConfig(dataset=dataset, out=tmp_path / "s.h5"))
    assert any("no keypoints" in m and TOO_FEW_VIEWS in m for m in summary.messages)
    scene = load_scene(summary.out)
    f = next(i for i, fr in enumerate(scene.frames) if fr.image_path == blank)
    assert scene.covis.frame(f).num_keypoints == 0
    assert not np.any(scene.covis.obs_frame_M == f)
    assert summary.keypoints > 0  # the other frames still have co-visibility


def test_spatial_pairs_come_from_the_known_camera_centres(prepared):
    """Spatial matching reads the pose priors prepare writes: each image is paired with
    its nearest camera centres."""
    config, _, scene = prepared
    db_path = config.resolved_workdir / DATABASE
    with colmap_steps.database(db_path) as db:
        names = {int(im.image_id): im.name for im in db.read_all_images()}
    by_name = {
        colmap_steps.colmap_name(
            fr, colmap_steps.image_root([fr for fr in scene.frames if fr.split == "train"])
        ): fr
        for fr in scene.frames
        if fr.split == "train"
    }
    colmap_steps.write_pose_priors(db_path, {i: by_name[n] for i, n in names.items()})
    k = 2
    pairs = colmap_steps.image_pairs(db_path, ["spatial"], ColmapOptions(spatial_neighbours=k))
    centre = {i: by_name[n].world_from_cam[:3, 3] for i, n in names.items()}
    for i in names:
        dist = {j: np.linalg.norm(centre[i] - centre[j]) for j in names if j != i}
        nearest = sorted(dist, key=dist.get)[:k]
        partners = {b if a == i else a for a, b in pairs if i in (a, b)}
        assert set(nearest) <= partners


def test_sift_baseline_localizes_the_test_frames(prepared, tmp_path):
    """`localize --method sift` (SIFT of each test image matched to prepare's points, PnP)
    on exact synthetic data: every test frame within 2 cm and 1 degree."""
    from reloc_cli.evaluation.errors import frame_errors
    from reloc_cli.localization.localize import LocalizeConfig, localize
    from reloc_cli.localization.pose_file import read_pose_file

    config, _, scene = prepared
    out = tmp_path / "sift.txt"
    summary = localize(LocalizeConfig(model=None, out=out, scene=config.out, method="sift"))
    assert summary.num_images == len(scene.split_indices("test")) and summary.num_failed == 0
    gt = {f.name: f.cam_from_world for f in scene.frames if f.split == "test"}
    errors = frame_errors(read_pose_file(out), gt, scene.name)
    assert max(e.t_err_m for e in errors) < 0.02
    assert max(e.r_err_deg for e in errors) < 1.0
    side = json.loads((tmp_path / "sift.txt.json").read_text())
    assert side["method"] == "sift" and side["model"] is None
    assert side["sift_map"]["map_points"] > 100


def test_sift_baseline_needs_the_colmap_work_folder(prepared, tmp_path):
    from reloc_cli.errors import InputError
    from reloc_cli.localization.localize import LocalizeConfig, localize

    config, _, _ = prepared
    with pytest.raises(InputError, match="COLMAP work folder"):
        localize(
            LocalizeConfig(
                model=None,
                out=tmp_path / "p.txt",
                scene=config.out,
                method="sift",
                workdir=tmp_path / "nowhere",
            ),
        )


def test_prepare_without_dense_writes_no_depth(synth_root, tmp_path):
    out = tmp_path / "scene.h5"
    prepare_scene(
        PrepareConfig(
            dataset=synth_root, out=out, neighbours=NEIGHBOURS, workdir=tmp_path / "w", dense=False
        )
    )
    assert load_scene(out).dense is None


def test_sift_matching_in_blocks_matches_all_at_once(monkeypatch):
    """The map matching computes its similarity matrix in blocks of queries; the
    matches do not depend on the block size (here 1 query, 7 queries, all at once)."""
    from reloc_cli.localization import sift_baseline

    rng = np.random.default_rng(0)
    points_P = rng.integers(0, 40, size=300)  # 300 descriptors of 40 points
    map_desc = sift_baseline._normalise(rng.random((300, 128), dtype=np.float32))
    # queries: noisy copies of map descriptors (matches) and random ones (mostly none)
    query = np.concatenate(
        [
            map_desc[::5] + 0.02 * rng.random((60, 128), dtype=np.float32),
            rng.random((40, 128), dtype=np.float32),
        ]
    )
    query = sift_baseline._normalise(query)
    sift_map = sift_baseline.SiftMap(map_desc, points_P, rng.random((40, 3)), 4096, None)
    results = []
    for block_bytes in (4 * 300, 7 * 4 * 300, 2**30):
        monkeypatch.setattr(sift_baseline, "_BLOCK_BYTES", block_bytes)
        results.append(sift_baseline.match_to_map(query, sift_map))
    q0, p0 = results[0]
    assert (q0 < 60).sum() >= 50  # most of the 60 copies pass the ratio test
    assert np.array_equal(points_P[::5][q0[q0 < 60]], p0[q0 < 60])  # each copy finds its point
    for q, p in results[1:]:
        assert np.array_equal(q, q0) and np.array_equal(p, p0)

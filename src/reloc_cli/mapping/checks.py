"""A map checks itself before it is written: what a healthy-looking summary can hide.

A model can register every frame with a low reprojection error and still be wrong
between its parts (two halves of a walk at scales 16x apart: docs/results.md,
"`reloc map`"), because each part is consistent with its own points. What no wrong
model can satisfy is the set of image pairs the mapper was given: every verified
pair of registered images has inlier matches that must lie on the epipolar lines of
the model's relative pose. So:

1. **Pairs**: for each verified pair of registered images with at least
   ``PAIR_MIN_INLIERS`` inliers, the median Sampson distance (pixels) of its inlier
   matches under the model's two cameras and relative pose. A pair over
   ``PAIR_MAX_PX`` disagrees with the model; more than ``MAX_BAD_PAIRS`` of them, or
   ``MAX_GROSS_PAIRS`` over ``GROSS_PX`` (healthy maps of hololens-cafe: at most 7 px;
   a broken one: pairs 100-400 px off), fail the check. A misplaced or mirrored
   piece shows here; a scale break along a chain of nearly collinear steps may not
   (a global mapper's directions can all agree with it), hence 3.
2. **Connectivity**: the view graph of verified pairs (``PAIR_MIN_INLIERS``) cut into
   connected groups; photos of two places that share no view come out as two groups
   of frames, and the map can only hold one of them.
3. **Along the trajectory** (a video, or photos taken in name order): the median
   distance between consecutive registered camera centres in each quarter of the
   frames; quarters more than ``STEP_RATIO`` apart mean a scale jump.
4. **Reprojection**: the model's mean reprojection error (COLMAP's).

``check_model`` returns a ``ModelChecks`` (what map.json records under ``checks``),
whose ``problems`` are the failed checks with what to try.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pycolmap

PAIR_MIN_INLIERS = 15
"""Verified pairs with fewer inliers are not judged (nor linked in the view graph)."""
PAIR_MAX_PX = 3.0
"""Median Sampson distance (px) over which a pair disagrees with the model."""
MAX_BAD_PAIRS = 0.05
"""Share of disagreeing pairs over which the map is broken."""
GROSS_PX = 20.0
"""A pair this far off (median px) has images the model places where their matches cannot be."""
MAX_GROSS_PAIRS = 3
GROUP_SHARE = 0.1
"""A second group of connected frames this large (share of the frames) is a problem."""
STEP_RATIO = 5.0
"""Quarters of the trajectory whose median steps differ more than this: a scale jump."""
MAX_REPROJECTION_PX = 2.0


@dataclass
class ModelChecks:
    """The checks' numbers and the problems found (one sentence each, with a fix)."""

    pairs_judged: int = 0
    pairs_disagreeing: int = 0
    worst_pairs: list[tuple[str, str, float]] = field(default_factory=list)
    groups: list[int] = field(default_factory=list)
    quarter_steps: list[float] = field(default_factory=list)
    reprojection_px: float = 0.0
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelChecks:
        return cls(
            pairs_judged=int(d["pairs_judged"]),
            pairs_disagreeing=int(d["pairs_disagreeing"]),
            worst_pairs=[(str(a), str(b), float(px)) for a, b, px in d["worst_pairs"]],
            groups=[int(g) for g in d["view_graph_groups"]],
            quarter_steps=[float(s) for s in d["quarter_steps"]],
            reprojection_px=float(d["mean_reprojection_error_px"]),
            problems=[str(p) for p in d["problems"]],
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "pairs_judged": self.pairs_judged,
            "pairs_disagreeing": self.pairs_disagreeing,
            "worst_pairs": [[a, b, round(px, 2)] for a, b, px in self.worst_pairs],
            "view_graph_groups": self.groups,
            "quarter_steps": [round(s, 6) for s in self.quarter_steps],
            "mean_reprojection_error_px": round(self.reprojection_px, 4),
            "problems": self.problems,
        }


def _skew(t: np.ndarray) -> np.ndarray:
    return np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])


def sampson_px(
    rays1_N2: np.ndarray, rays2_N2: np.ndarray, cam2_from_cam1: np.ndarray, focal: float
) -> np.ndarray:
    """Sampson distances (pixels, at ``focal``) of normalised image points under the
    essential matrix of ``cam2_from_cam1`` (3x4 or 4x4); the translation's scale is
    irrelevant (it is normalised away)."""
    R, t = cam2_from_cam1[:3, :3], cam2_from_cam1[:3, 3]
    norm = np.linalg.norm(t)
    if norm < 1e-12:
        return np.full(len(rays1_N2), np.inf)
    E = _skew(t / norm) @ R
    x1 = np.concatenate([rays1_N2, np.ones((len(rays1_N2), 1))], 1)
    x2 = np.concatenate([rays2_N2, np.ones((len(rays2_N2), 1))], 1)
    Ex1 = x1 @ E.T
    Etx2 = x2 @ E
    num = np.sum(x2 * Ex1, axis=1) ** 2
    den = Ex1[:, 0] ** 2 + Ex1[:, 1] ** 2 + Etx2[:, 0] ** 2 + Etx2[:, 1] ** 2
    return focal * np.sqrt(num / np.maximum(den, 1e-30))


def _verified_pairs(db_path, min_inliers: int) -> list[tuple[int, int, np.ndarray]]:
    db = pycolmap.Database.open(db_path)
    try:
        pair_ids, geometries = db.read_two_view_geometries()
    finally:
        db.close()
    out = []
    for pair_id, g in zip(pair_ids, geometries, strict=True):
        matches = np.asarray(g.inlier_matches).reshape(-1, 2)
        if len(matches) >= min_inliers:
            a, b = pycolmap.pair_id_to_image_pair(pair_id)
            out.append((int(a), int(b), matches))
    return out


def _groups(ids: list[int], edges: list[tuple[int, int]]) -> list[int]:
    """Sizes of the connected groups of ``ids`` under ``edges``, largest first."""
    parent = {i: i for i in ids}

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a, b in edges:
        if a in parent and b in parent:
            parent[root(a)] = root(b)
    sizes: dict[int, int] = {}
    for i in ids:
        sizes[root(i)] = sizes.get(root(i), 0) + 1
    return sorted(sizes.values(), reverse=True)


def _pose(image) -> np.ndarray:
    T = np.eye(4)
    T[:3, :4] = np.asarray(image.cam_from_world().matrix())
    return T


def judge_pairs(reconstruction, db_path, name_of: dict[int, str]) -> tuple[int, list]:
    """(pairs judged, [(name_a, name_b, median px)] of every judged pair), where the
    database's image ids are the model's (``name_of``: database id -> name)."""
    by_name = {im.name: im for im in reconstruction.images.values() if im.has_pose}
    db = pycolmap.Database.open(db_path)
    try:
        keypoints = {i: np.asarray(db.read_keypoints(i))[:, :2] for i in name_of}
    finally:
        db.close()
    judged = []
    for a, b, matches in _verified_pairs(db_path, PAIR_MIN_INLIERS):
        ia, ib = by_name.get(name_of.get(a, "")), by_name.get(name_of.get(b, ""))
        if ia is None or ib is None:
            continue
        cam_a, cam_b = reconstruction.cameras[ia.camera_id], reconstruction.cameras[ib.camera_id]
        rays_a = np.asarray(cam_a.cam_from_img(keypoints[a][matches[:, 0]]), np.float64)
        rays_b = np.asarray(cam_b.cam_from_img(keypoints[b][matches[:, 1]]), np.float64)
        ok = np.isfinite(rays_a).all(1) & np.isfinite(rays_b).all(1)
        b_from_a = _pose(ib) @ np.linalg.inv(_pose(ia))
        focal = 0.5 * (cam_a.mean_focal_length() + cam_b.mean_focal_length())
        err = sampson_px(rays_a[ok], rays_b[ok], b_from_a, focal)
        judged.append((ia.name, ib.name, float(np.median(err)) if len(err) else np.inf))
    return len(judged), judged


def quarter_steps(centres_in_order: list[np.ndarray]) -> list[float]:
    """Median distance between consecutive centres in each quarter of the sequence."""
    if len(centres_in_order) < 9:
        return []
    steps = np.linalg.norm(np.diff(np.asarray(centres_in_order), axis=0), axis=1)
    return [float(np.median(part)) for part in np.array_split(steps, 4)]


def check_model(
    reconstruction,
    db_path,
    name_of: dict[int, str],
    order: list[str] | None,
    kept: int,
) -> ModelChecks:
    """Run the module's checks on ``reconstruction`` (its images named as in ``name_of``,
    database id -> name). ``order``: the frames' names in time order when they are a
    sequence (a video, or photos in name order), else None. ``kept``: frames mapped."""
    checks = ModelChecks()
    checks.reprojection_px = float(reconstruction.compute_mean_reprojection_error())
    checks.pairs_judged, judged = judge_pairs(reconstruction, db_path, name_of)
    bad = sorted((j for j in judged if not j[2] <= PAIR_MAX_PX), key=lambda j: -j[2])
    checks.pairs_disagreeing = len(bad)
    checks.worst_pairs = bad[:5]
    edges = [(a, b) for a, b, _ in _verified_pairs(db_path, PAIR_MIN_INLIERS)]
    checks.groups = _groups(sorted(name_of), edges)
    if order is not None:
        by_name = {im.name: im for im in reconstruction.images.values() if im.has_pose}
        centres = [np.asarray(by_name[n].projection_center()) for n in order if n in by_name]
        checks.quarter_steps = quarter_steps(centres)
    share = len(bad) / checks.pairs_judged if checks.pairs_judged else 0.0
    gross = sum(1 for j in bad if not j[2] <= GROSS_PX)
    if share > MAX_BAD_PAIRS or gross >= MAX_GROSS_PAIRS:
        a, b, px = bad[0]
        checks.problems.append(
            f"the model disagrees with {len(bad)} of {checks.pairs_judged} matched image pairs "
            f"({100 * share:.0f}%, {gross} by over {GROSS_PX:g} px; worst {a} - {b}, "
            f"{px:.1f} px off the epipolar line): parts "
            "of the map are misplaced or at different scales; try the other --mapper, more "
            "overlap between frames, or a known --K"
        )
    if len(checks.groups) > 1 and checks.groups[1] >= GROUP_SHARE * kept:
        sizes = ", ".join(map(str, checks.groups[:4]))
        checks.problems.append(
            f"the frames fall into {len(checks.groups)} groups that share no matched view "
            f"(of {sizes} frames): they show places that do not connect, and one map holds "
            "one of them; add frames that join them, or map each group on its own"
        )
    steps = [s for s in checks.quarter_steps if s > 0]
    if len(steps) == 4 and max(steps) > STEP_RATIO * min(steps):
        checks.problems.append(
            "the camera's step between consecutive frames changes "
            f"{max(steps) / min(steps):.0f}x from one quarter of the sequence to another "
            f"({', '.join(f'{s:.3g}' for s in steps)} map units): a scale jump; try the other "
            "--mapper or more overlap between frames"
        )
    if checks.reprojection_px > MAX_REPROJECTION_PX:
        checks.problems.append(
            f"mean reprojection error {checks.reprojection_px:.2f} px (over "
            f"{MAX_REPROJECTION_PX:g} px): the camera model may be wrong; try --camera-model "
            "OPENCV or a known --K"
        )
    return checks

"""Scale and world frame of a map: SfM gives neither, reloc's metres need both.

One similarity ``new_from_sfm`` (scale s, rotation R, translation t:
x_new = s R x_sfm + t) is applied to the whole model (cameras and points):

- ``--scale S``: S metres per SfM unit.
- ``--known-distance A B D``: the camera centres of images A and B are D metres apart.
- ``--align-to FILE``: known camera positions of some images; the similarity is
  the least-squares fit (Umeyama, ``pycolmap.estimate_sim3d``) of the map's
  centres onto them, and its residuals are reported. The world frame is then
  the file's.
- none: the map stays in arbitrary units, scaled so that the median depth of
  its points in the images that see them is ``ARBITRARY_MEDIAN_DEPTH`` (a
  room-sized number, so reloc's depth limits in metres, such as 0.1 minimum
  depth, behave as they do indoors), and is marked so (``units: arbitrary``).

``--gravity-up`` then turns the world (about the cameras' centroid, which
becomes the origin) so that the cameras' mean up direction (-y of the OpenCV
camera, averaged) is +z; with --align-to the file's frame is kept instead.

Positions file: one image per line, ``NAME X Y Z`` (camera centre, metres,
world frame) or a reloc pose file line ``NAME qw qx qy qz tx ty tz ...``
(cam_from_world, quaternion w first): the centre is -R^T t. ``#`` starts a comment.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap

from reloc_cli.data.files import data_lines, parse_floats, read_text
from reloc_cli.errors import ConfigError, InputError
from reloc_cli.geometry import quat_wxyz_to_matrix, rotation_angle_deg

ARBITRARY_MEDIAN_DEPTH = 2.0
"""Median point depth of an arbitrary-unit map, in its units."""
MIN_ALIGN_IMAGES = 3


@dataclass(frozen=True)
class Similarity:
    """x_new = scale * R @ x + t."""

    scale: float
    R: np.ndarray
    t: np.ndarray

    @staticmethod
    def identity() -> Similarity:
        return Similarity(1.0, np.eye(3), np.zeros(3))

    def then(self, other: Similarity) -> Similarity:
        """``other`` after ``self``."""
        return Similarity(
            other.scale * self.scale, other.R @ self.R, other.scale * other.R @ self.t + other.t
        )

    def apply(self, points_N3: np.ndarray) -> np.ndarray:
        return self.scale * np.asarray(points_N3, np.float64) @ self.R.T + self.t

    def to_pycolmap(self):
        return pycolmap.Sim3d(self.scale, pycolmap.Rotation3d(self.R), self.t)

    def to_dict(self) -> dict:
        return {"scale": self.scale, "R": self.R.tolist(), "t": self.t.tolist()}


def read_positions(path: Path) -> dict[str, np.ndarray]:
    """name -> camera centre (3,) from a positions or pose file (see the module docstring)."""
    path = Path(path)
    out: dict[str, np.ndarray] = {}
    for number, line in data_lines(read_text(path, "positions file")):
        parts = line.split()
        if len(parts) == 4:
            centre = parse_floats(parts[1:4], path, number)
        elif len(parts) >= 8:
            values = parse_floats(parts[1:8], path, number)
            try:
                R = quat_wxyz_to_matrix(values[:4])
            except ValueError as exc:
                raise InputError(str(exc), path, number) from None
            centre = -R.T @ values[4:7]
        else:
            raise InputError(
                f"expected 'NAME X Y Z' or 'NAME qw qx qy qz tx ty tz', got {len(parts)} fields",
                path,
                number,
            )
        if parts[0] in out:
            raise InputError(f"image {parts[0]!r} is listed twice", path, number)
        out[parts[0]] = centre
    if not out:
        raise InputError("positions file lists no images", path)
    return out


def centre_lookup(centres: dict[str, np.ndarray], name: str) -> np.ndarray | None:
    """A map image's centre by its name, or by its name without extension."""
    if name in centres:
        return centres[name]
    stem = {Path(k).with_suffix("").as_posix(): v for k, v in centres.items()}
    return stem.get(Path(name).with_suffix("").as_posix())


def fit_alignment(
    map_centres: dict[str, np.ndarray], known: dict[str, np.ndarray], path: Path
) -> tuple[Similarity, dict[str, float]]:
    """The similarity taking the map's camera centres onto the known ones, and its residuals."""
    pairs = []
    for name, centre in known.items():
        mine = centre_lookup(map_centres, name)
        if mine is not None:
            pairs.append((mine, centre))
    if len(pairs) < MIN_ALIGN_IMAGES:
        raise InputError(
            f"{len(pairs)} of the {len(known)} images in the positions file are registered in "
            f"the map; at least {MIN_ALIGN_IMAGES} are needed to align it (names as in the map, "
            "e.g. the input file names)",
            path,
        )
    src = np.array([p[0] for p in pairs])
    tgt = np.array([p[1] for p in pairs])
    if np.linalg.matrix_rank(src - src.mean(0), tol=1e-9 * (1 + np.abs(src).max())) < 2:
        raise InputError("the known positions' images lie on one point or line in the map", path)
    sim = pycolmap.estimate_sim3d(src, tgt)
    if sim is None:
        raise InputError("cannot fit a similarity to the known positions", path)
    M = np.asarray(sim.matrix())
    scale = float(np.cbrt(np.linalg.det(M[:, :3])))
    similarity = Similarity(scale, M[:, :3] / scale, M[:, 3].copy())
    residual = np.linalg.norm(similarity.apply(src) - tgt, axis=1)
    return similarity, {
        "images": len(pairs),
        "rms_m": float(np.sqrt(np.mean(residual**2))),
        "max_m": float(residual.max()),
    }


def known_distance_scale(
    map_centres: dict[str, np.ndarray], a: str, b: str, metres: float
) -> float:
    if not metres > 0:
        raise ConfigError(f"--known-distance needs a positive distance, got {metres}")
    missing = [n for n in (a, b) if centre_lookup(map_centres, n) is None]
    if missing:
        raise ConfigError(
            f"--known-distance: image {missing[0]!r} is not registered in the map "
            "(see unregistered.txt; names are the dataset's image names)"
        )
    d = float(np.linalg.norm(centre_lookup(map_centres, a) - centre_lookup(map_centres, b)))
    if d <= 1e-12:
        raise ConfigError(f"--known-distance: images {a!r} and {b!r} share one camera centre")
    return metres / d


def gravity_up(world_from_cam_R_N33: np.ndarray, centres_N3: np.ndarray) -> Similarity:
    """The rotation (about the centres' centroid, moved to the origin) taking the mean
    camera up (-y, OpenCV axes) to +z."""
    up = -world_from_cam_R_N33[:, :, 1].mean(axis=0)
    norm = np.linalg.norm(up)
    if norm < 1e-6:
        raise ConfigError("--gravity-up: the cameras' up directions cancel out (no common up)")
    up /= norm
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(up, z)
    c = float(up @ z)
    if np.linalg.norm(v) < 1e-12:
        R = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
        R = np.eye(3) + vx + vx @ vx / (1.0 + c)
    centroid = np.asarray(centres_N3, np.float64).mean(axis=0)
    return Similarity(1.0, R, -R @ centroid)


def median_depth(reconstruction) -> float:
    """Median camera z of every observed point in the images that observe it (SfM units)."""
    depths = []
    for image in reconstruction.images.values():
        if not image.has_pose:
            continue
        T = np.asarray(image.cam_from_world().matrix())
        xyz = [reconstruction.points3D[p.point3D_id].xyz for p in image.points2D if p.has_point3D()]
        if xyz:
            depths.append(np.asarray(xyz) @ T[:, :3].T[:, 2] + T[2, 3])
    if not depths:
        return float("nan")
    return float(np.median(np.concatenate(depths)))


@dataclass(frozen=True)
class PoseComparison:
    """A map's camera poses against known ones after the best similarity (Umeyama on centres).

    centre_error_N: distance of each aligned centre from its known one (known units).
    rotation_error_deg_N: angle between aligned and known camera rotations.
    """

    names: tuple[str, ...]
    similarity: Similarity
    centre_error_N: np.ndarray
    rotation_error_deg_N: np.ndarray


def compare_poses(
    map_world_from_cam: dict[str, np.ndarray], known_world_from_cam: dict[str, np.ndarray]
) -> PoseComparison:
    """Align the map's camera centres to the known ones (names both have) and score both
    centres and rotations; raises ValueError with fewer than MIN_ALIGN_IMAGES in common."""
    names = tuple(sorted(set(map_world_from_cam) & set(known_world_from_cam)))
    if len(names) < MIN_ALIGN_IMAGES:
        raise ValueError(f"{len(names)} images in common; need {MIN_ALIGN_IMAGES}")
    src = np.array([map_world_from_cam[n][:3, 3] for n in names])
    tgt = np.array([known_world_from_cam[n][:3, 3] for n in names])
    sim3 = pycolmap.estimate_sim3d(src, tgt)
    if sim3 is None:
        raise ValueError("no similarity fits the camera centres")
    M = np.asarray(sim3.matrix())
    scale = float(np.cbrt(np.linalg.det(M[:, :3])))
    sim = Similarity(scale, M[:, :3] / scale, M[:, 3].copy())
    centre_err = np.linalg.norm(sim.apply(src) - tgt, axis=1)
    rot_err = np.array(
        [
            rotation_angle_deg(
                (sim.R @ map_world_from_cam[n][:3, :3]) @ known_world_from_cam[n][:3, :3].T
            )
            for n in names
        ]
    )
    return PoseComparison(names, sim, centre_err, rot_err)

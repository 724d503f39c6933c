"""A tiny analytic scene for the training tests: a textured box room seen from inside.

Images are ray-cast (the room is convex, so every wall point in front of a camera
and inside its image is visible), co-visibility is exact, and the true scene
coordinate of any pixel is known, so tests can measure scene coordinate errors.
``tests/test_training_scene.py`` checks the builder itself (its co-visibility
reprojects); the ``box`` and ``box_scenes`` fixtures of ``tests/conftest.py`` build it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from reloc_cli.data.frame import Frame
from reloc_cli.geometry import invert_rigid, project, rigid, scale_intrinsics
from reloc_cli.scene.data import CovisibilityTable, DenseDepth, SceneData

ROOM_HALF = np.array([2.0, 1.2, 2.0])  # metres; the room is [-h, h] on each axis


@dataclass(frozen=True)
class BoxScene:
    path: Path  # the scene file
    scene: SceneData


def _texture(p_N3: np.ndarray) -> np.ndarray:
    """A fixed, aperiodic-looking colour field on world points: (N, 3) in [0, 1]."""
    rng = np.random.default_rng(1234)
    freqs = rng.normal(0, 4.0, (3, 6, 3))
    phases = rng.uniform(0, 2 * np.pi, (3, 6))
    out = np.empty((len(p_N3), 3))
    for c in range(3):
        out[:, c] = np.sin(p_N3 @ freqs[c].T + phases[c]).mean(axis=1)
    return np.clip(0.5 + 0.9 * out, 0.0, 1.0)


def cast(
    K: np.ndarray, world_from_cam: np.ndarray, uv_N2: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World points and z-depths where pixels' rays hit the room's walls."""
    rays_cam = np.concatenate([uv_N2, np.ones((len(uv_N2), 1))], 1) @ np.linalg.inv(K).T
    d = rays_cam @ world_from_cam[:3, :3].T
    o = world_from_cam[:3, 3]
    with np.errstate(divide="ignore"):
        t = (np.sign(d) * ROOM_HALF - o) / d
    t[~np.isfinite(t) | (t <= 0)] = np.inf
    z = t.min(axis=1)  # rays_cam has z = 1, so the ray parameter is the z-depth
    return o + d * z[:, None], z


def render(K: np.ndarray, world_from_cam: np.ndarray, width: int, height: int) -> np.ndarray:
    """uint8 (H, W, 3) RGB, 2x2 supersampled."""
    acc = np.zeros((height * width, 3))
    v, u = np.mgrid[0:height, 0:width]
    for du in (-0.25, 0.25):
        for dv in (-0.25, 0.25):
            uv = np.stack([u.ravel() + du, v.ravel() + dv], 1).astype(np.float64)
            acc += _texture(cast(K, world_from_cam, uv)[0])
    return (acc / 4 * 255).round().astype(np.uint8).reshape(height, width, 3)


def look_at(centre: np.ndarray, yaw: float, pitch: float) -> np.ndarray:
    """world_from_cam for a camera at ``centre`` turned by yaw (about y) and pitch (about x)."""
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    R_yaw = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    R_pitch = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    return rigid(R_yaw @ R_pitch, centre)


def build_box_scene(
    folder: Path,
    width: int = 64,
    height: int = 48,
    train_per_sequence: int = 8,
    train_sequences: int = 2,
    test_frames: int = 3,
    keypoint_step: int = 6,
    seed: int = 0,
    spread: float = 0.4,
    facing: float | None = None,
) -> BoxScene:
    """Render the room into ``folder`` and write ``folder/scene.h5``.

    Cameras lie within ``spread`` metres of the room centre (half that vertically).
    Each sequence turns 0.12 rad per frame from a random heading, or, with
    ``facing`` (a yaw in radians), every camera looks about that way (yaw within
    0.3 rad), so that all views share one wall seen from many places.
    """
    from reloc_cli.scene.io import save_scene

    rng = np.random.default_rng(seed)
    K = np.array(
        [[0.9 * width, 0, width / 2 - 0.3], [0, 0.95 * width, height / 2 + 0.4], [0, 0, 1]]
    )
    folder.mkdir(parents=True, exist_ok=True)
    frames: list[Frame] = []
    plan = [("train", f"seq-{s}", train_per_sequence) for s in range(train_sequences)]
    plan.append(("test", "seq-test", test_frames))
    for split, seq, count in plan:
        base_yaw = rng.uniform(-np.pi, np.pi)
        for i in range(count):
            centre = rng.uniform(-spread, spread, 3) * np.array([1, 0.5, 1])
            yaw = base_yaw + 0.12 * i if facing is None else facing + rng.uniform(-0.3, 0.3)
            world_from_cam = look_at(centre, yaw, rng.uniform(-0.15, 0.15))
            path = folder / f"{seq}-{i:03d}.png"
            cv2.imwrite(
                str(path), cv2.cvtColor(render(K, world_from_cam, width, height), cv2.COLOR_RGB2BGR)
            )
            frames.append(
                Frame(
                    f"{seq}/{i:03d}", path, world_from_cam, K.copy(), width, height, split, seq, i
                )  # type: ignore[arg-type]
            )
    covis = _covisibility(frames, keypoint_step)
    offsets, index = _neighbours(frames, max_distance=2)
    scene = SceneData("box-room", folder, frames, offsets, index, covis, {"covis": "analytic"})
    return BoxScene(save_scene(folder / "scene.h5", scene), scene)


def _covisibility(frames: list[Frame], step: int) -> CovisibilityTable:
    train = [i for i, f in enumerate(frames) if f.split == "train"]
    kp_off, kp_xy, kp_xyz, obs_off, obs_f, obs_xy = [0], [], [], [0], [], []
    for f, frame in enumerate(frames):
        if frame.split == "train":
            v, u = np.mgrid[step // 2 : frame.height : step, step // 2 : frame.width : step]
            uv = np.stack([u.ravel(), v.ravel()], 1).astype(np.float64)
            xyz, _ = cast(frame.K, frame.world_from_cam, uv)
            for k in range(len(uv)):
                seen = []
                for j in train:
                    if j == f:
                        continue
                    other = frames[j]
                    pix, z = project(other.K, invert_rigid(other.world_from_cam), xyz[k : k + 1])
                    x, y = pix[0]
                    if (
                        z[0] > 0.1
                        and -0.5 <= x < other.width - 0.5
                        and -0.5 <= y < other.height - 0.5
                    ):
                        seen.append((j, pix[0]))
                if not seen:
                    continue
                kp_xy.append(uv[k])
                kp_xyz.append(xyz[k])
                for j, pix in seen:
                    obs_f.append(j)
                    obs_xy.append(pix)
                obs_off.append(len(obs_f))
        kp_off.append(len(kp_xy))
    return CovisibilityTable(
        kp_offsets_F1=np.array(kp_off, np.int64),
        kp_xy_N2=np.array(kp_xy, np.float32).reshape(-1, 2),
        kp_point_xyz_N3=np.array(kp_xyz, np.float32).reshape(-1, 3),
        obs_offsets_N1=np.array(obs_off, np.int64),
        obs_frame_M=np.array(obs_f, np.int64),
        obs_xy_M2=np.array(obs_xy, np.float32).reshape(-1, 2),
    )


def _neighbours(frames: list[Frame], max_distance: int) -> tuple[np.ndarray, np.ndarray]:
    offsets, index = [0], []
    for frame in frames:
        if frame.split == "train":
            for j, other in enumerate(frames):
                same = other.split == "train" and other.sequence == frame.sequence
                if same and 0 < abs(other.index - frame.index) <= max_distance:
                    index.append(j)
        offsets.append(len(index))
    return np.array(offsets, np.int64), np.array(index, np.int64)


def cell_world_points(frame: Frame, width: int, height: int) -> np.ndarray:
    """True scene coordinates (3, H/8, W/8) of a frame resized to width x height.

    Cell (r, c) stands for the pixel (8c + 3.5, 8r + 3.5) of the resized image,
    i.e. ((8c + 4) / sx - 0.5, (8r + 4) / sy - 0.5) natively.
    """
    sx, sy = width / frame.width, height / frame.height
    r, c = np.mgrid[0 : height // 8, 0 : width // 8]
    uv = np.stack([(8 * c.ravel() + 4) / sx - 0.5, (8 * r.ravel() + 4) / sy - 0.5], 1)
    xyz, _ = cast(frame.K, frame.world_from_cam, uv)
    return xyz.T.reshape(3, height // 8, width // 8)


def with_true_depth(box: BoxScene) -> BoxScene:
    """The box scene with a 'swept' dense depth at half size equal to the true camera
    depth of its training frames, saved over its scene file."""
    from reloc_cli.scene.io import save_scene

    scene = box.scene
    train = scene.split_indices("train")
    maps, Ks = [], []
    for f in train:
        frame = scene.frames[int(f)]
        h, w = frame.height // 2, frame.width // 2
        v, u = np.mgrid[0:h, 0:w]
        native = (np.stack([u.ravel(), v.ravel()], 1) + 0.5) / 0.5 - 0.5
        world, _ = cast(frame.K, frame.world_from_cam, native)
        cam = world @ frame.cam_from_world[:3, :3].T + frame.cam_from_world[:3, 3]
        maps.append(cam[:, 2].reshape(h, w).astype(np.float32))
        Ks.append(scale_intrinsics(frame.K, 0.5))
    dense = DenseDepth(np.asarray(train, np.int64), np.stack(maps), np.stack(Ks), 0.5)
    scene = dataclasses.replace(scene, dense=dense)
    save_scene(box.path, scene)
    return dataclasses.replace(box, scene=scene)

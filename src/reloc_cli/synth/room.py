"""The room's geometry: an axis-aligned room with boxes turned about the vertical.

World frame: z up, the room spans [0, Lx] x [0, Ly] x [0, Lz], metres. Every
planar face (six room faces, six per box) is a ``Surface`` rectangle with its
own texture coordinates (u, v) in metres, so texturing needs only the hit point
and the face id.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reloc_cli.synth.trajectories import LoopShape

ROOM_FACES = 6
FACES_PER_BOX = 6
WALL_GAP_M = 0.015


@dataclass(frozen=True)
class Box:
    """A box turned by ``yaw`` (radians, about +z) around its centre; metres."""

    centre: tuple[float, float, float]
    half: tuple[float, float, float]
    yaw: float
    kind: str
    resting_on: int | None = None  # index of the box it stands on, None: the floor
    against_wall: int | None = None  # room face index its back touches (panels)

    def rotation(self) -> np.ndarray:
        """world_from_box rotation (3, 3)."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def footprint(self) -> np.ndarray:
        """The four floor-plan corners (4, 2), counter-clockwise."""
        hx, hy = self.half[0], self.half[1]
        local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        return local @ self.rotation()[:2, :2].T + np.array(self.centre[:2])

    def z_range(self) -> tuple[float, float]:
        return (self.centre[2] - self.half[2], self.centre[2] + self.half[2])

    def corners(self) -> np.ndarray:
        """The eight corners (8, 3) in world coordinates."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        return (signs * np.array(self.half)) @ self.rotation().T + np.array(self.centre)


@dataclass(frozen=True)
class Surfaces:
    """All planar faces (S of them): a point p on face s has texture coordinates
    u = (p - origin[s]) . axis_u[s], v = (p - origin[s]) . axis_v[s], in [0, size[s]].

    ``normal`` points out of the solid, into the free space the camera is in.
    ``hidden`` faces (box bottoms, panel backs) touch another surface and are never seen.
    """

    origin_S3: np.ndarray
    axis_u_S3: np.ndarray
    axis_v_S3: np.ndarray
    normal_S3: np.ndarray
    size_S2: np.ndarray
    hidden_S: np.ndarray
    names: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.names)


@dataclass(frozen=True)
class Layout:
    room_size: tuple[float, float, float]
    boxes: tuple[Box, ...]
    surfaces: Surfaces

    def box_face(self, box_index: int, face: int) -> int:
        """Surface id of a box's face (face = 2 * local axis + (1 if the + side else 0))."""
        return ROOM_FACES + FACES_PER_BOX * box_index + face


def _box_faces(
    centre: np.ndarray, half: np.ndarray, R: np.ndarray, inward: bool
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """(origin, u axis, v axis, normal, size) for the six faces 2a + side of a box."""
    faces = []
    for a in range(3):
        b, c = [k for k in range(3) if k != a]
        if a == 2:
            b, c = 0, 1
        for side in (0, 1):
            sign = 1.0 if side else -1.0
            normal = R[:, a] * (-sign if inward else sign)
            origin = centre + sign * half[a] * R[:, a] - half[b] * R[:, b] - half[c] * R[:, c]
            size = np.array([2.0 * half[b], 2.0 * half[c]])
            faces.append((origin, R[:, b].copy(), R[:, c].copy(), normal, size))
    return faces


def build_surfaces(room_size: tuple[float, float, float], boxes: tuple[Box, ...]) -> Surfaces:
    L = np.array(room_size, dtype=np.float64)
    rows = []
    names = []
    hidden = []
    face_names = ("x-", "x+", "y-", "y+", "z-", "z+")
    room_names = ("wall x=0", "wall x=max", "wall y=0", "wall y=max", "floor", "ceiling")
    for k, face in enumerate(_box_faces(L / 2.0, L / 2.0, np.eye(3), inward=True)):
        rows.append(face)
        names.append(room_names[k])
        hidden.append(False)
    for i, box in enumerate(boxes):
        faces = _box_faces(np.array(box.centre), np.array(box.half), box.rotation(), False)
        for k, face in enumerate(faces):
            rows.append(face)
            names.append(f"box {i} ({box.kind}) {face_names[k]}")
            is_bottom = k == 4 and box.kind != "panel"
            is_back = box.kind == "panel" and k == 2
            hidden.append(is_bottom or is_back)
    origin, axis_u, axis_v, normal, size = (np.array(col) for col in zip(*rows, strict=True))
    return Surfaces(
        origin_S3=origin,
        axis_u_S3=axis_u,
        axis_v_S3=axis_v,
        normal_S3=normal,
        size_S2=size,
        hidden_S=np.array(hidden),
        names=tuple(names),
    )


# -- placement -----------------------------------------------------------------


def _overlap_2d(a_42: np.ndarray, b_42: np.ndarray, margin: float) -> bool:
    """Separating-axis test of two convex quadrilaterals, grown by ``margin``."""
    for poly in (a_42, b_42):
        edges = np.roll(poly, -1, axis=0) - poly
        for e in edges:
            axis = np.array([-e[1], e[0]]) / np.linalg.norm(e)
            pa, pb = a_42 @ axis, b_42 @ axis
            if pa.max() + margin <= pb.min() or pb.max() + margin <= pa.min():
                return False
    return True


def _overlaps(box: Box, other: Box, margin: float = 0.02) -> bool:
    za, zb = box.z_range(), other.z_range()
    if za[0] >= zb[1] - 1e-9 or zb[0] >= za[1] - 1e-9:
        return False
    return _overlap_2d(box.footprint(), other.footprint(), margin)


def _outside_zone(box: Box, shape: LoopShape) -> bool:
    """True when no point of the box's footprint lies inside the camera zone."""
    corners = box.footprint()
    t = np.linspace(0.0, 1.0, 12)[:, None]
    pts = np.concatenate(
        [corners[i] * (1 - t) + corners[(i + 1) % 4] * t for i in range(4)], axis=0
    )
    ax, ay = shape.zone_semi_axes()
    rel = pts - np.array(shape.centre_xy)
    return bool(np.all((rel[:, 0] / ax) ** 2 + (rel[:, 1] / ay) ** 2 >= 1.0))


def _inside_room(box: Box, room_size: tuple[float, float, float]) -> bool:
    fp = box.footprint()
    z0, z1 = box.z_range()
    eps = 1e-6
    return bool(
        fp[:, 0].min() >= -eps
        and fp[:, 1].min() >= -eps
        and fp[:, 0].max() <= room_size[0] + eps
        and fp[:, 1].max() <= room_size[1] + eps
        and z0 >= -eps
        and z1 <= room_size[2] - 0.05
    )


def _wall_frame(wall: int, room_size: tuple[float, float, float]) -> tuple[float, float]:
    """(yaw that turns a box's local -y towards the wall, length of the wall)."""
    lx, ly, _ = room_size
    return [(-np.pi / 2, ly), (np.pi / 2, ly), (0.0, lx), (np.pi, lx)][wall]


def _against_wall(
    wall: int, along: float, size: np.ndarray, z0: float, yaw_jitter: float, room: tuple
) -> Box:
    """A box whose back (local -y face) faces ``wall`` at ``along`` metres along it."""
    lx, ly, _ = room
    yaw0, _ = _wall_frame(wall, room)
    yaw = yaw0 + yaw_jitter
    half = size / 2.0
    # Distance of the centre from the wall so that the turned footprint clears it.
    off = half[1] * np.cos(yaw_jitter) + half[0] * abs(np.sin(yaw_jitter)) + WALL_GAP_M
    x, y = [(off, along), (lx - off, along), (along, off), (along, ly - off)][wall]
    return Box((x, y, z0 + half[2]), tuple(half), float(yaw), "", None, None)


def _sample_box(kind: str, boxes: list[Box], room: tuple, rng: np.random.Generator) -> Box | None:
    lx, ly, lz = room
    if kind == "cabinet":
        wall = int(rng.integers(4))
        size = np.array([rng.uniform(0.45, 1.3), rng.uniform(0.28, 0.55), rng.uniform(0.4, 1.9)])
        length = _wall_frame(wall, room)[1]
        along = rng.uniform(size[0] / 2 + 0.05, length - size[0] / 2 - 0.05)
        box = _against_wall(wall, along, size, 0.0, rng.uniform(-0.06, 0.06), room)
        return Box(box.centre, box.half, box.yaw, kind)
    if kind == "crate":
        size = np.array([rng.uniform(0.2, 0.6), rng.uniform(0.2, 0.6), rng.uniform(0.15, 0.7)])
        x, y = rng.uniform(0.2, lx - 0.2), rng.uniform(0.2, ly - 0.2)
        return Box((x, y, size[2] / 2), tuple(size / 2), float(rng.uniform(0, np.pi)), kind)
    if kind == "stack":
        bases = [i for i, b in enumerate(boxes) if b.kind in ("cabinet", "crate")]
        bases = [i for i in bases if boxes[i].z_range()[1] < 1.5]
        if not bases:
            return None
        i = bases[int(rng.integers(len(bases)))]
        base = boxes[i]
        size = np.array(
            [
                rng.uniform(0.12, 0.8 * 2 * base.half[0]),
                rng.uniform(0.12, 0.8 * 2 * base.half[1]),
                rng.uniform(0.08, 0.4),
            ]
        )
        slack = np.array(base.half[:2]) - size[:2] / 2
        local = rng.uniform(-slack, slack)
        xy = base.rotation()[:2, :2] @ local + np.array(base.centre[:2])
        z = base.z_range()[1] + size[2] / 2
        yaw = base.yaw + rng.uniform(-0.4, 0.4)
        box = Box((xy[0], xy[1], z), tuple(size / 2), float(yaw), kind, resting_on=i)
        # The turned box must still stand on its base.
        inside = np.abs((box.footprint() - base.centre[:2]) @ base.rotation()[:2, :2])
        return box if np.all(inside <= np.array(base.half[:2]) + 1e-9) else None
    if kind == "panel":
        wall = int(rng.integers(4))
        size = np.array([rng.uniform(0.35, 1.1), rng.uniform(0.02, 0.05), rng.uniform(0.25, 0.8)])
        length = _wall_frame(wall, room)[1]
        along = rng.uniform(size[0] / 2 + 0.05, length - size[0] / 2 - 0.05)
        z0 = rng.uniform(0.7, lz - 0.25 - size[2])
        box = _against_wall(wall, along, size, z0, 0.0, room)
        # Flush with the wall: no gap behind a panel.
        shift = WALL_GAP_M * np.array([[-1, 0], [1, 0], [0, -1], [0, 1]][wall], dtype=np.float64)
        c = np.array(box.centre)
        c[:2] += shift
        return Box(tuple(c), box.half, box.yaw, kind, against_wall=wall)
    raise ValueError(f"unknown box kind {kind!r}")


def place_boxes(
    count: int, room: tuple[float, float, float], shape: LoopShape, rng: np.random.Generator
) -> tuple[Box, ...]:
    """Up to ``count`` non-overlapping boxes outside the camera zone (deterministic for rng)."""
    kinds = ["cabinet", "crate", "stack", "panel"]
    weights = np.array([0.35, 0.3, 0.15, 0.2])
    boxes: list[Box] = []
    attempts = 0
    while len(boxes) < count and attempts < 400 * max(count, 1):
        attempts += 1
        kind = kinds[int(rng.choice(4, p=weights))] if len(boxes) >= 2 else "cabinet"
        box = _sample_box(kind, boxes, room, rng)
        if box is None or not _inside_room(box, room) or not _outside_zone(box, shape):
            continue
        skip = box.resting_on
        if any(_overlaps(box, b) for j, b in enumerate(boxes) if j != skip):
            continue
        boxes.append(box)
    return tuple(boxes)

"""Exact ray casting of the room and its boxes, vectorised over pixels.

Rays are r(t) = o + t d with d = R K^-1 [u, v, 1]^T: the camera-frame direction
has z = 1, so the ray parameter t of a hit is its camera z-depth.
"""

from __future__ import annotations

import numpy as np

from reloc_cli.synth.room import FACES_PER_BOX, ROOM_FACES, Layout

NEAR_M = 1e-4


def _safe(d: np.ndarray) -> np.ndarray:
    """Direction components with exact zeros nudged, so that 1/d is finite and signed."""
    return np.where(np.abs(d) < 1e-12, np.float32(1e-12), d)


def cast_room(
    origin_3: np.ndarray, d_3HW: np.ndarray, room_size: tuple[float, float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """Exit distance and face id (0..5) of rays starting inside the room: (H, W) each."""
    depth = sid = None
    for axis in range(3):
        d = _safe(d_3HW[axis])
        positive = d > 0
        bound = np.where(
            positive, np.float32(room_size[axis] - origin_3[axis]), np.float32(-origin_3[axis])
        )
        t = bound / d
        face = (2 * axis + positive).astype(np.int32)
        if depth is None:
            depth, sid = t, face
        else:
            closer = t < depth
            depth = np.where(closer, t, depth)
            sid = np.where(closer, face, sid)
    return depth, sid


def box_pixel_rect(
    corners_83: np.ndarray, cam_from_world_44: np.ndarray, K_33: np.ndarray, width: int, height: int
) -> tuple[int, int, int, int] | None:
    """Pixel rectangle (y0, y1, x0, x1) that holds a box's image; None if it is behind.

    The box is convex: when every corner is in front of the camera, its image is
    inside the corners' bounding rectangle; otherwise the whole image is used.
    """
    pc = corners_83 @ cam_from_world_44[:3, :3].T + cam_from_world_44[:3, 3]
    z = pc[:, 2]
    if np.all(z <= 0.0):
        return None
    if np.any(z <= 1e-3):
        return (0, height, 0, width)
    uv = (pc / z[:, None]) @ K_33.T
    x0 = max(0, int(np.floor(uv[:, 0].min())) - 1)
    x1 = min(width, int(np.ceil(uv[:, 0].max())) + 2)
    y0 = max(0, int(np.floor(uv[:, 1].min())) - 1)
    y1 = min(height, int(np.ceil(uv[:, 1].max())) + 2)
    if x0 >= x1 or y0 >= y1:
        return None
    return (y0, y1, x0, x1)


def cast_box_into(
    origin_3: np.ndarray,
    d_3hw: np.ndarray,
    centre: np.ndarray,
    half: np.ndarray,
    yaw: float,
    first_sid: int,
    depth_hw: np.ndarray,
    sid_hw: np.ndarray,
) -> None:
    """Slab test of one box; where it is nearer, overwrite depth and face id in place."""
    c, s = np.float32(np.cos(yaw)), np.float32(np.sin(yaw))
    rel = origin_3 - centre
    o_l = (c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1], rel[2])
    dx, dy, dz = d_3hw
    d_l = (_safe(c * dx + s * dy), _safe(-s * dx + c * dy), _safe(dz))
    t_near = t_far = near_axis = None
    for axis in range(3):
        inv = np.float32(1.0) / d_l[axis]
        ta = np.float32(-half[axis] - o_l[axis]) * inv
        tb = np.float32(half[axis] - o_l[axis]) * inv
        lo, hi = np.minimum(ta, tb), np.maximum(ta, tb)
        if t_near is None:
            t_near, t_far, near_axis = lo, hi, np.zeros(lo.shape, np.int32)
        else:
            later = lo > t_near
            t_near = np.where(later, lo, t_near)
            near_axis = np.where(later, np.int32(axis), near_axis)
            t_far = np.minimum(t_far, hi)
    hit = (t_near <= t_far) & (t_near > NEAR_M) & (t_near < depth_hw)
    if not hit.any():
        return
    axis_hit = near_axis[hit]
    d_axis = np.choose(axis_hit, [d_l[0][hit], d_l[1][hit], d_l[2][hit]])
    # A ray travelling towards -axis enters through the + face.
    depth_hw[hit] = t_near[hit]
    sid_hw[hit] = first_sid + 2 * axis_hit + (d_axis < 0)


def cast(
    layout: Layout,
    world_from_cam_44: np.ndarray,
    K_33: np.ndarray,
    d_cam_2HW: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth (H, W) float32, face id (H, W) int32 and world directions (3, H, W) float32.

    ``d_cam_2HW`` holds the x and y of the camera-frame rays K^-1 [u, v, 1] (z = 1).
    """
    R = world_from_cam_44[:3, :3].astype(np.float32)
    origin = world_from_cam_44[:3, 3].astype(np.float64)
    xc, yc = d_cam_2HW
    d = np.stack([R[i, 0] * xc + R[i, 1] * yc + R[i, 2] for i in range(3)])
    depth, sid = cast_room(origin, d, layout.room_size)
    height, width = depth.shape
    cam_from_world = np.linalg.inv(world_from_cam_44)
    for i, box in enumerate(layout.boxes):
        rect = box_pixel_rect(box.corners(), cam_from_world, K_33, width, height)
        if rect is None:
            continue
        y0, y1, x0, x1 = rect
        cast_box_into(
            origin,
            d[:, y0:y1, x0:x1],
            np.array(box.centre),
            np.array(box.half),
            box.yaw,
            ROOM_FACES + FACES_PER_BOX * i,
            depth[y0:y1, x0:x1],
            sid[y0:y1, x0:x1],
        )
    return depth, sid, d

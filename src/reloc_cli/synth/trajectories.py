"""Smooth camera loops through the room: every sequence is one perturbed loop.

All sequences follow the same elliptic loop around the room's centre, looking
outwards at the walls and the objects along them. Each sequence perturbs the
loop with its own smooth (low-harmonic) offsets of radius, height, yaw, pitch
and roll, and starts at its own phase and direction, so train and test
sequences are different trajectories through the same space whose views lie
close to each other (as in 7-Scenes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LOOP_FRACTION = 0.16
"""Loop semi-axes as a fraction of the room's x and y size."""
CLEARANCE_M = 0.55
"""Free space kept between the camera zone and any object."""


@dataclass(frozen=True)
class LoopShape:
    """The common loop and the zone the cameras stay in (world frame, z up, metres)."""

    centre_xy: tuple[float, float]
    semi_axes: tuple[float, float]
    radial_max: float
    height: float

    def zone_semi_axes(self, clearance: float = CLEARANCE_M) -> tuple[float, float]:
        """Semi-axes of the ellipse no object may enter."""
        grow = self.radial_max + clearance
        return (self.semi_axes[0] + grow, self.semi_axes[1] + grow)


# Standard deviations of the per-sequence deviations at view_spread = 1.
RADIAL_STD_M = 0.08
HEIGHT_STD_M = 0.10
YAW_STD_DEG = 12.0
PITCH_MEAN_DEG = -14.0
PITCH_STD_DEG = 8.0
ROLL_STD_DEG = 2.0
HARMONICS = 3


def loop_shape(room_size: tuple[float, float, float], view_spread: float) -> LoopShape:
    lx, ly, lz = room_size
    return LoopShape(
        centre_xy=(lx / 2.0, ly / 2.0),
        semi_axes=(LOOP_FRACTION * lx, LOOP_FRACTION * ly),
        radial_max=2.0 * RADIAL_STD_M * view_spread,
        height=min(1.45, lz - 0.6),
    )


def _smooth(theta_F: np.ndarray, std: float, rng: np.random.Generator) -> np.ndarray:
    """A random periodic function of the loop angle: low harmonics, total std ~ ``std``."""
    m = np.arange(1, HARMONICS + 1)
    amp = rng.normal(size=HARMONICS) / m
    amp *= std * np.sqrt(2.0) / max(np.linalg.norm(amp), 1e-9)
    phase = rng.uniform(0.0, 2.0 * np.pi, size=HARMONICS)
    return (amp[None, :] * np.sin(theta_F[:, None] * m[None, :] + phase[None, :])).sum(axis=1)


def look_rotation(yaw_F: np.ndarray, pitch_F: np.ndarray, roll_F: np.ndarray) -> np.ndarray:
    """world_from_cam rotations (F, 3, 3) for a z-up world and OpenCV camera axes.

    The camera looks along (cos p cos y, cos p sin y, sin p); x points right and
    y down in the image; roll turns the image about the viewing direction.
    """
    cp, sp = np.cos(pitch_F), np.sin(pitch_F)
    cy, sy = np.cos(yaw_F), np.sin(yaw_F)
    forward = np.stack([cp * cy, cp * sy, sp], axis=1)
    right = np.stack([sy, -cy, np.zeros_like(cy)], axis=1)  # forward x z_up, normalised
    down = np.cross(forward, right)
    cr, sr = np.cos(roll_F)[:, None], np.sin(roll_F)[:, None]
    right_r = cr * right + sr * down
    down_r = -sr * right + cr * down
    return np.stack([right_r, down_r, forward], axis=2)


def sequence_world_from_cam(
    shape: LoopShape, frames: int, view_spread: float, rng: np.random.Generator
) -> np.ndarray:
    """One sequence's camera poses: (frames, 4, 4) world_from_cam, one loop round the room."""
    start = rng.uniform(0.0, 2.0 * np.pi)
    direction = 1.0 if rng.uniform() < 0.5 else -1.0
    theta = start + direction * 2.0 * np.pi * np.arange(frames) / frames
    s = view_spread
    radial = np.clip(_smooth(theta, RADIAL_STD_M * s, rng), -shape.radial_max, shape.radial_max)
    height = shape.height + _smooth(theta, HEIGHT_STD_M * s, rng)
    yaw_offset = np.radians(_smooth(theta, YAW_STD_DEG * s, rng))
    pitch = np.radians(PITCH_MEAN_DEG + _smooth(theta, PITCH_STD_DEG * s, rng))
    roll = np.radians(_smooth(theta, ROLL_STD_DEG * s, rng))

    a, b = shape.semi_axes
    ct, st = np.cos(theta), np.sin(theta)
    # Outward normal of the ellipse at theta, to move the camera off the loop radially.
    normal = np.stack([b * ct, a * st], axis=1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    xy = np.stack([a * ct, b * st], axis=1) + radial[:, None] * normal + shape.centre_xy

    world_from_cam = np.tile(np.eye(4), (frames, 1, 1))
    world_from_cam[:, :3, :3] = look_rotation(theta + yaw_offset, pitch, roll)
    world_from_cam[:, :2, 3] = xy
    world_from_cam[:, 2, 3] = height
    return world_from_cam


def nearest_view_errors(
    query_world_from_cam_N44: np.ndarray,
    reference_world_from_cam_M44: np.ndarray,
    metres_per_degree: float = 0.02,
) -> tuple[np.ndarray, np.ndarray]:
    """For each query pose, the reference pose closest by t + metres_per_degree * angle.

    Returns the translation (metres) and rotation (degrees) to that reference view.
    """
    centres_q = query_world_from_cam_N44[:, :3, 3]
    centres_r = reference_world_from_cam_M44[:, :3, 3]
    dist_NM = np.linalg.norm(centres_q[:, None, :] - centres_r[None, :, :], axis=2)
    R_q = query_world_from_cam_N44[:, :3, :3]
    R_r = reference_world_from_cam_M44[:, :3, :3]
    # trace(R_q^T R_r) = sum of elementwise products.
    trace_NM = np.einsum("nij,mij->nm", R_q, R_r)
    angle_NM = np.degrees(np.arccos(np.clip((trace_NM - 1.0) / 2.0, -1.0, 1.0)))
    best = np.argmin(dist_NM + metres_per_degree * angle_NM, axis=1)
    rows = np.arange(len(best))
    return dist_NM[rows, best], angle_NM[rows, best]

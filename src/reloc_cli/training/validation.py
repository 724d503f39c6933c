"""Validation during training: a held-back split of the training frames, localized with
the real solver every ``val_every`` steps.

**The split rule** (``validation_frames``). The training frames, in trajectory order
(sequence, then frame index), are cut into ``count`` frames of whole blocks of
``block`` consecutive frames (the last block may be shorter), the blocks spread
evenly along the trajectory: block j of nb starts at round((j + 0.5) n / nb -
block / 2). Whole blocks, not every k-th frame: a frame held out between two
training neighbours a few centimetres away says little about views further away,
and the test split is what such tuning must not touch. The validation frames leave
training entirely (images, poses and the co-visibility observations in them), until
they are folded back in (``TrainConfig.val_fold_at``).

One caveat, stated where figures are reported: `prepare` triangulated its points
from all training frames, validation frames included, so the warm start's points
(not the paper's losses) have seen those images.

``Validator`` localizes the frames with the network as it is (evaluation mode, no
gradient, float32) exactly as `reloc localize` does: through ``model.inference``
(the image resized to the training input, every output cell a 2D-3D
correspondence), then ``solver.base.solve_pose``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from reloc_cli.data.frame import Frame
from reloc_cli.data.images import load_frame_rgb
from reloc_cli.errors import ConfigError
from reloc_cli.geometry import pose_errors
from reloc_cli.model.inference import InferenceModel, prepare_image
from reloc_cli.scene.data import SceneData
from reloc_cli.solver.base import SolverOptions, solve_pose

VAL_BLOCK = 5
"""Consecutive training frames per validation block."""


def trajectory_order(scene: SceneData, indices: np.ndarray) -> np.ndarray:
    """Scene frame indices sorted by (sequence, frame index)."""
    return np.array(
        sorted(indices.tolist(), key=lambda f: (scene.frames[f].sequence, scene.frames[f].index)),
        np.int64,
    )


def validation_frames(scene: SceneData, count: int, block: int = VAL_BLOCK) -> np.ndarray:
    """Scene indices (sorted) of ``count`` training frames in whole blocks (module docstring)."""
    train = trajectory_order(scene, scene.split_indices("train"))
    n = len(train)
    if count <= 0:
        return np.zeros(0, np.int64)
    if block < 1:
        raise ConfigError(f"validation block must be at least 1 frame, got {block}")
    if count > n // 2:
        raise ConfigError(
            f"--val-frames {count} would hold back more than half of the {n} training frames"
        )
    nb = math.ceil(count / block)
    chosen: list[int] = []
    last_end = 0
    for j in range(nb):
        size = min(block, count - j * block)
        start = round((j + 0.5) * n / nb - size / 2)
        start = min(max(start, last_end), n - size)
        chosen.extend(range(start, start + size))
        last_end = start + size
    return np.sort(train[np.array(chosen, np.int64)])


@dataclass(frozen=True)
class ValidationResult:
    frames: int
    within_5cm_5deg: float  # share in [0, 1]
    median_t_m: float  # inf when more than half failed
    median_r_deg: float
    failed: int

    def to_metrics(self) -> dict[str, float]:
        return {
            "val_frames": float(self.frames),
            "val_5cm5deg": self.within_5cm_5deg,
            "val_median_t_m": self.median_t_m,
            "val_median_r_deg": self.median_r_deg,
            "val_failed": float(self.failed),
        }

    def better_than(self, other: ValidationResult | None) -> bool:
        """More frames within 5cm/5°; on a tie, the smaller median translation error."""
        if other is None:
            return True
        if self.within_5cm_5deg != other.within_5cm_5deg:
            return self.within_5cm_5deg > other.within_5cm_5deg
        return self.median_t_m < other.median_t_m


class Validator:
    """Localizes fixed frames with a live network (see the module docstring)."""

    def __init__(
        self,
        frames: list[Frame],
        image_height: int,
        device: torch.device,
        solver_options: SolverOptions | None = None,
        seed: int = 0,
    ) -> None:
        self.frames = frames
        self.image_height = image_height
        self.device = device
        self.options = solver_options or SolverOptions()
        self.seed = seed
        prepared = [prepare_image(load_frame_rgb(f), f.K, image_height) for f in frames]
        self.images = [img for img, _ in prepared]  # the network inputs, loaded once
        self.K_net = [K for _, K in prepared]

    def __call__(self, net: torch.nn.Module, chunk: int = 8) -> ValidationResult:
        model = InferenceModel(net, self.image_height, self.device)
        was_training = net.training
        net.eval()
        preds = []
        for start in range(0, len(self.frames), chunk):
            end = start + chunk
            preds += model.predict_prepared(self.images[start:end], self.K_net[start:end])
        net.train(was_training)
        correspondences = [(p.xy_N2, p.xyz_N3) for p in preds]
        return solve_and_score(correspondences, self.K_net, self.frames, self.options, self.seed)


def solve_and_score(
    correspondences: list[tuple[np.ndarray, np.ndarray]],
    K_net: list[np.ndarray],
    frames: list[Frame],
    options: SolverOptions,
    seed: int,
) -> ValidationResult:
    """Solve each frame's pose from its (pixels (N, 2), world points (N, 3)) in the
    network input with intrinsics K_net, RANSAC seeded by (seed, frame position), and
    score it against the frame's ground truth."""
    t_errs, r_errs, failed = [], [], 0
    for i, frame in enumerate(frames):
        xy_N2, xyz_N3 = correspondences[i]
        rng = np.random.default_rng([seed, i])
        est = solve_pose(xy_N2, xyz_N3, K_net[i], options, rng)
        if not est.ok or est.cam_from_world is None:
            failed += 1
            t_errs.append(math.inf)
            r_errs.append(math.inf)
            continue
        t, r = pose_errors(est.cam_from_world, frame.cam_from_world)
        t_errs.append(t)
        r_errs.append(r)
    t_arr, r_arr = np.array(t_errs), np.array(r_errs)
    within = float(np.mean((t_arr <= 0.05) & (r_arr <= 5.0))) if len(t_arr) else 0.0
    return ValidationResult(
        frames=len(frames),
        within_5cm_5deg=within,
        median_t_m=float(np.median(t_arr)) if len(t_arr) else math.inf,
        median_r_deg=float(np.median(r_arr)) if len(r_arr) else math.inf,
        failed=failed,
    )

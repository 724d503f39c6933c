"""Training batches from a prepared scene: preload once, then cheap tensor work per step.

Preloading (once): every training frame's image is decoded, resized to the training
resolution H x W (H = ``image_height``, W from the aspect, rounded to a multiple of 8;
area interpolation; K scaled with ``geometry.scale_intrinsics``) and kept in memory
as uint8 (about 0.9 MB per 640x480 frame). Co-visibility is turned into tensors per
frame (keypoints mapped to H x W; observations in other *training* frames only, so
no test pose ever enters training), and each frame's photometric image at
H/s x W/s (s = ``photo_stride``, 8 by default: the output grid h x w) is precomputed.

Per step (``FrameSampler.sample``):

1. ``batch_size`` frames are drawn in epochs: a seeded permutation of the training
   frames, consumed in order, a new one when it runs out.
2. Random shift (DSAC++): the image content moves by (dx, dy), integers drawn
   uniformly from [-max_shift, max_shift]; the uncovered border is zero (black)
   and content pushed past the edge is cut. A pixel (u, v) of the frame lands at
   (u + dx, v + dy), so K's principal point becomes (cx + dx, cy + dy). Shifting
   by up to 8 px moves the 8x8 prediction grid over every sub-cell phase.
3. Optional crops (``crop_size``): ``crops_per_frame`` windows of w x h at random
   integer offsets (x0, y0) of the shifted image; K's principal point becomes
   (cx - x0, cy - y0). Without crops the sample is the whole shifted image.
   With ``augment_scale`` or ``augment_rotation`` (off by default) each window is
   instead the view of its camera zoomed and rolled (``training.augment``), with its
   own K and pose.
4. ``multi``: the frame's keypoints move with the shift and crop; those outside the
   sample ([-0.5, W - 0.5) x [-0.5, H - 0.5)) are dropped. For each kept keypoint
   one other observing view is drawn uniformly (the paper's efficient form of
   Eq. 4) and its K, pixel and cam_from_world are handed on, K and pixel scaled to
   the training resolution W x H (so every term of Eq. 4 is in training-input
   pixels; the loss then keeps one keypoint per output cell, ``grid.one_per_cell``).
5. ``photo``: a neighbour is drawn uniformly from ``scene.neighbours(f)`` (training
   frames only). The sample is resized by s x s average pooling, s = ``photo_stride``
   (8 by default: its output grid), so K is ``scale_intrinsics(K, 1/s)``; so is the
   neighbour, unshifted, and with
   crops the same window (x0, y0, w, h) of it (neighbours are a few frames apart,
   so the windows mostly overlap; points projecting outside simply do not count
   in the photometric loss). Frames without a neighbour are left out of sampling
   when the loss has a photo term (``frames_left_out`` counts them).

All randomness comes from one seeded torch.Generator; ``state_dict`` holds it and
the epoch order so a resumed run draws the same samples.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from reloc_cli.data.images import load_frame_rgb
from reloc_cli.errors import ConfigError
from reloc_cli.geometry import scale_intrinsics
from reloc_cli.grid import OUTPUT_STRIDE, input_size, pixels_inside
from reloc_cli.losses.batch import MultiViewTargets, PhotometricTargets, TrainBatch
from reloc_cli.scene.data import SceneData
from reloc_cli.training.augment import ZoomedView, zoom_and_roll
from reloc_cli.training.options import SamplerOptions

_ASPECT_TOLERANCE = 0.01


@dataclass
class _FrameCovis:
    """One training frame's co-visibility as tensors (train resolution for keypoints)."""

    kp_xy_K2: torch.Tensor  # float32, pixels at H x W
    point_world_K3: torch.Tensor  # float32, triangulated point (warm start only)
    obs_start_K: torch.Tensor  # int64, first observation row of keypoint k
    obs_count_K: torch.Tensor  # int64, >= 1
    obs_frame_M: torch.Tensor  # int64, scene frame index (training frames only)
    obs_xy_M2: torch.Tensor  # float32, pixels of the observing frame at H x W


class FrameSampler:
    """Builds TrainBatches for one scene (see the module docstring)."""

    def __init__(
        self,
        scene: SceneData,
        options: SamplerOptions,
        device: torch.device,
        generator: torch.Generator,
        on_frame_loaded: Callable[[], None] | None = None,
        held_out: np.ndarray | None = None,
    ) -> None:
        """``held_out``: scene indices of training frames kept out of training (the
        validation split) until ``fold_in``: never drawn, and their observations are
        not used as other views of Eq. 4 nor as photometric neighbours."""
        self.options = options
        self.device = device
        self.generator = generator
        self.train_index = scene.split_indices("train")
        if len(self.train_index) == 0:
            raise ConfigError(f"scene {scene.name!r} has no training frames")
        held = np.zeros(len(self.train_index), bool)
        if held_out is not None and len(held_out):
            held = np.isin(self.train_index, held_out)
        self.held_out = held
        self.validation_count = int(held.sum())  # held out at the start (fold_in keeps it)
        first = scene.frames[int(self.train_index[0])]
        self.width, self.height = input_size(first.width, first.height, options.image_height)
        self._check_crop()
        self._load_images(scene, on_frame_loaded)
        self._load_cameras(scene)
        self._scene = scene
        self._build_targets()
        self._order = torch.empty(0, dtype=torch.int64)
        self._cursor = 0

    def _build_targets(self) -> None:
        """Co-visibility, neighbours and the pool of drawable frames, for the frames in use."""
        scene, options = self._scene, self.options
        self.covis = self._load_covis(scene) if options.multi else None
        self.neighbours = self._load_neighbours(scene) if options.photo else None
        pool = np.flatnonzero(~self.held_out)
        if options.photo:
            neighbours = self.neighbours or []
            pool = np.array([i for i in pool if len(neighbours[i]) > 0], np.int64)
            if len(pool) == 0:
                raise ConfigError(
                    f"the photo loss needs neighbours, but no training frame of scene "
                    f"{scene.name!r} has one (re-run `reloc prepare` with neighbours)"
                )
        self.pool = torch.as_tensor(pool, dtype=torch.int64)
        self.frames_left_out = int((~self.held_out).sum()) - len(pool)

    @property
    def folded(self) -> bool:
        return not self.held_out.any()

    def fold_in(self) -> None:
        """Return the held-out frames to training (from the next epoch of draws on)."""
        if self.folded:
            return
        self.held_out = np.zeros(len(self.train_index), bool)
        self._build_targets()

    # ---- preloading -------------------------------------------------------------

    def _check_crop(self) -> None:
        if self.options.crop_size is None:
            return
        cw, ch = self.options.crop_size
        if cw > self.width or ch > self.height:
            raise ConfigError(
                f"--crop-size {cw}x{ch} is larger than the training images "
                f"({self.width}x{self.height})"
            )

    def _load_images(self, scene: SceneData, on_frame_loaded: Callable[[], None] | None) -> None:
        W, H = self.width, self.height
        images = torch.empty((len(self.train_index), 3, H, W), dtype=torch.uint8)
        first = scene.frames[int(self.train_index[0])]
        aspect = first.width / first.height
        for i, f in enumerate(self.train_index):
            frame = scene.frames[int(f)]
            # every frame is resized to W x H: another aspect would distort it
            if abs(frame.width / frame.height - aspect) > _ASPECT_TOLERANCE * aspect:
                raise ConfigError(
                    f"training frame {frame.name} is {frame.width}x{frame.height}, another "
                    f"aspect than the first frame's; one scene needs one aspect"
                )
            rgb = load_frame_rgb(frame)
            if rgb.shape[:2] != (H, W):
                rgb = cv2.resize(rgb, (W, H), interpolation=cv2.INTER_AREA)
            images[i] = torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1)))
            if on_frame_loaded is not None:
                on_frame_loaded()
        self.images_F3HW = images.to(self.device)
        if self.options.photo:
            stride = self.options.photo_stride
            self.small_images_F3hw = F.avg_pool2d(self.images_F3HW.float().div_(255.0), stride)

    def _load_cameras(self, scene: SceneData) -> None:
        W, H = self.width, self.height
        K_train, K_small = [], []
        for f in self.train_index:
            frame = scene.frames[int(f)]
            K = scale_intrinsics(frame.K, W / frame.width, H / frame.height)
            K_train.append(K)
            K_small.append(scale_intrinsics(K, 1.0 / self.options.photo_stride))
        dev = self.device
        self.K_F33 = torch.as_tensor(np.stack(K_train), dtype=torch.float32, device=dev)
        self.K_small_F33 = torch.as_tensor(np.stack(K_small), dtype=torch.float32, device=dev)
        cams = np.stack([scene.frames[int(f)].cam_from_world for f in self.train_index])
        self.cam_from_world_F44 = torch.as_tensor(cams, dtype=torch.float32, device=dev)
        # Every scene frame's camera at the training resolution W x H: the multi-view
        # targets' other views are measured in training-input pixels, like the own view.
        all_K = np.stack(
            [scale_intrinsics(fr.K, W / fr.width, H / fr.height) for fr in scene.frames]
        )
        all_cams = np.stack([fr.cam_from_world for fr in scene.frames])
        self.train_res_K_A33 = torch.as_tensor(all_K, dtype=torch.float32, device=dev)
        self.cam_from_world_A44 = torch.as_tensor(all_cams, dtype=torch.float32, device=dev)
        self._pixel_scale_A2 = np.array(
            [(W / fr.width, H / fr.height) for fr in scene.frames], np.float64
        ).reshape(-1, 2)

    def _load_covis(self, scene: SceneData) -> list[_FrameCovis | None]:
        is_train = np.zeros(len(scene.frames), bool)
        is_train[self.train_index[~self.held_out]] = True
        out: list[_FrameCovis | None] = []
        for f in self.train_index:
            frame = scene.frames[int(f)]
            cov = scene.covis.frame(int(f))
            if cov.num_keypoints == 0:
                out.append(None)
                continue
            keep_obs = is_train[cov.obs_frame_M]
            counts = np.diff(cov.obs_offsets_K1)
            owner = np.repeat(np.arange(cov.num_keypoints), counts)
            kept_counts = np.bincount(owner[keep_obs], minlength=cov.num_keypoints)
            has_obs = kept_counts > 0
            if not has_obs.any():
                out.append(None)
                continue
            # observations of dropped keypoints are dropped with them
            keep_obs &= has_obs[owner]
            starts = np.concatenate([[0], np.cumsum(kept_counts[has_obs])[:-1]])
            sx, sy = self.width / frame.width, self.height / frame.height
            kp = _rescale_pixels(cov.keypoints_xy_K2[has_obs], np.array([[sx, sy]]))
            obs_frame = cov.obs_frame_M[keep_obs]
            obs_xy = _rescale_pixels(cov.obs_xy_M2[keep_obs], self._pixel_scale_A2[obs_frame])
            dev = self.device
            out.append(
                _FrameCovis(
                    kp_xy_K2=torch.as_tensor(kp, dtype=torch.float32, device=dev),
                    point_world_K3=torch.as_tensor(
                        cov.point_xyz_K3[has_obs], dtype=torch.float32, device=dev
                    ),
                    obs_start_K=torch.as_tensor(starts, dtype=torch.int64, device=dev),
                    obs_count_K=torch.as_tensor(
                        kept_counts[has_obs], dtype=torch.int64, device=dev
                    ),
                    obs_frame_M=torch.as_tensor(obs_frame, device=dev),
                    obs_xy_M2=torch.as_tensor(obs_xy, dtype=torch.float32, device=dev),
                )
            )
        return out

    def _load_neighbours(self, scene: SceneData) -> list[np.ndarray]:
        position = {int(f): i for i, f in enumerate(self.train_index) if not self.held_out[i]}
        return [
            np.array(
                [position[int(n)] for n in scene.neighbours(int(f)) if int(n) in position], np.int64
            )
            for f in self.train_index
        ]

    # ---- per step ---------------------------------------------------------------

    @property
    def samples_per_step(self) -> int:
        return self.options.batch_size * self.options.crops_per_frame

    @property
    def sample_size(self) -> tuple[int, int]:
        """(width, height) of each sample fed to the network."""
        return self.options.crop_size or (self.width, self.height)

    def _next_frames(self) -> list[int]:
        picked: list[int] = []
        while len(picked) < self.options.batch_size:
            if self._cursor >= len(self._order):
                perm = torch.randperm(len(self.pool), generator=self.generator)
                self._order = self.pool[perm]
                self._cursor = 0
            picked.append(int(self._order[self._cursor]))
            self._cursor += 1
        return picked

    def _randint(self, low: int, high: int) -> int:
        """Uniform integer in [low, high]."""
        return int(torch.randint(low, high + 1, (1,), generator=self.generator))

    def _shifted(self, i: int, dx: int, dy: int) -> torch.Tensor:
        img = self.images_F3HW[i]
        if dx == 0 and dy == 0:
            return img
        H, W = self.height, self.width
        out = torch.zeros_like(img)
        if abs(dx) < W and abs(dy) < H:
            out[:, max(0, dy) : H + min(0, dy), max(0, dx) : W + min(0, dx)] = img[
                :, max(0, -dy) : H - max(0, dy), max(0, -dx) : W - max(0, dx)
            ]
        return out

    def sample(self, position: float | None = None) -> TrainBatch:
        """One step's batch: ``samples_per_step`` samples of ``sample_size``.

        ``position`` (the run's place in its schedule) is for ``StagedSampler``; a plain
        sampler ignores it."""
        o = self.options
        cw, ch = self.sample_size
        images, Ks, cams, multis, windows = [], [], [], [], []
        for i in self._next_frames():
            dx = self._randint(-o.max_shift, o.max_shift) if o.max_shift else 0
            dy = self._randint(-o.max_shift, o.max_shift) if o.max_shift else 0
            shifted = self._shifted(i, dx, dy)
            for _ in range(o.crops_per_frame):
                x0 = self._randint(0, self.width - cw) if o.crop_size else 0
                y0 = self._randint(0, self.height - ch) if o.crop_size else 0
                K = self.K_F33[i].clone()
                K[0, 2] += dx - x0
                K[1, 2] += dy - y0
                if self.augments:
                    view = self._augmented(shifted, K, dx, dy, x0, y0)
                    images.append(view.image_3hw)
                    K = view.K_33
                    cams.append(view.cam_from_cam_44.to(self.device) @ self.cam_from_world_F44[i])
                    if o.multi:
                        multis.append(self._multiview(i, view.frame_to_sample_33))
                else:
                    images.append(shifted[:, y0 : y0 + ch, x0 : x0 + cw])
                    cams.append(self.cam_from_world_F44[i])
                    if o.multi:
                        multis.append(self._multiview(i, (dx - x0, dy - y0)))
                Ks.append(K)
                windows.append((i, x0, y0))
        image_B3HW = torch.stack(images).float().div_(255.0)
        K_B33 = torch.stack(Ks)
        batch = TrainBatch(
            image_B3HW=image_B3HW,
            K_B33=K_B33,
            cam_from_world_B44=torch.stack(cams),
            multiview=multis if o.multi else None,
        )
        if o.photo:
            batch.photometric = self._photometric(image_B3HW, windows)
        return batch

    def whole_frames(self, frames: list[int], shifts: list[tuple[int, int]]) -> TrainBatch:
        """Whole frames (no crop), frame ``frames[b]`` shifted by ``shifts[b]`` = (dx, dy)
        as step 2 of the module docstring, with the targets the options ask for (other
        views of Eq. 4 drawn from this sampler's generator). Indices are positions in
        ``train_index``; the batch is (B, 3, H, W) at the training resolution."""
        o = self.options
        images, Ks, multis = [], [], []
        for i, (dx, dy) in zip(frames, shifts, strict=True):
            images.append(self._shifted(i, dx, dy))
            K = self.K_F33[i].clone()
            K[0, 2] += dx
            K[1, 2] += dy
            Ks.append(K)
            if o.multi:
                multis.append(self._multiview(i, (dx, dy), (self.width, self.height)))
        image_B3HW = torch.stack(images).float().div_(255.0)
        index = torch.as_tensor(frames, dtype=torch.int64, device=self.cam_from_world_F44.device)
        batch = TrainBatch(
            image_B3HW=image_B3HW,
            K_B33=torch.stack(Ks),
            cam_from_world_B44=self.cam_from_world_F44[index],
            multiview=multis if o.multi else None,
        )
        if o.photo:
            batch.photometric = self._photometric(
                image_B3HW, [(i, 0, 0) for i in frames], whole=True
            )
        return batch

    @property
    def augments(self) -> bool:
        """Whether samples are zoomed or rotated (``augment_scale``, ``augment_rotation``)."""
        return self.options.augment_scale != 1.0 or self.options.augment_rotation != 0.0

    def _augmented(
        self, shifted_3HW: torch.Tensor, K_crop_33: torch.Tensor, dx: int, dy: int, x0: int, y0: int
    ) -> ZoomedView:
        """The crop at (x0, y0) of the shifted frame, zoomed and rolled by a random draw
        within ``augment_scale`` and ``augment_rotation`` (``training.augment``)."""
        o = self.options
        u = torch.rand(2, generator=self.generator, dtype=torch.float64)
        scale = float(np.exp(np.log(o.augment_scale) * (2.0 * float(u[0]) - 1.0)))
        theta = float(np.radians(o.augment_rotation)) * (2.0 * float(u[1]) - 1.0)
        return zoom_and_roll(
            shifted_3HW, K_crop_33, (dx, dy), (x0, y0), self.sample_size, scale, theta
        )

    def _multiview(
        self,
        i: int,
        to_sample: tuple[int, int] | torch.Tensor,
        size: tuple[int, int] | None = None,
    ) -> MultiViewTargets | None:
        """``to_sample``: how the frame's pixels at the training resolution map to the
        sample's, an offset (ox, oy) (shift and crop) or a (3, 3) affine map
        (``training.augment``)."""
        if self.covis is None:  # only built for +multi losses
            raise RuntimeError("multi-view targets asked for, but the sampler has no co-visibility")
        cov = self.covis[i]
        if cov is None:
            return None
        cw, ch = size or self.sample_size
        if isinstance(to_sample, torch.Tensor):
            m = to_sample.to(device=self.device, dtype=torch.float32)
            xy = cov.kp_xy_K2 @ m[:2, :2].T + m[:2, 2]
        else:
            xy = cov.kp_xy_K2 + torch.tensor(to_sample, dtype=torch.float32, device=self.device)
        inside = pixels_inside(xy, ch // OUTPUT_STRIDE, cw // OUTPUT_STRIDE)
        idx = torch.nonzero(inside).squeeze(1)
        if len(idx) == 0:
            return None
        u = torch.rand(len(idx), generator=self.generator).to(self.device)
        count = cov.obs_count_K[idx]
        pick = torch.minimum((u * count).long(), count - 1)
        rows = cov.obs_start_K[idx] + pick
        other = cov.obs_frame_M[rows]
        return MultiViewTargets(
            kp_xy_K2=xy[idx],
            other_cam_from_world_K44=self.cam_from_world_A44[other],
            other_K_K33=self.train_res_K_A33[other],
            other_xy_K2=cov.obs_xy_M2[rows],
            point_world_K3=cov.point_world_K3[idx],
        )

    def _photometric(
        self, image_B3HW: torch.Tensor, windows: list[tuple[int, int, int]], whole: bool = False
    ) -> PhotometricTargets:
        if self.neighbours is None:  # only built for +photo losses
            raise RuntimeError("photometric targets asked for, but the sampler has no neighbours")
        picks = []
        for i, _, _ in windows:
            nb = self.neighbours[i]
            picks.append(int(nb[self._randint(0, len(nb) - 1)]))
        n = torch.as_tensor(picks, dtype=torch.int64, device=self.device)
        if self.options.crop_size is None or whole:
            neighbour_B3hw = self.small_images_F3hw[n]
            neighbour_K_B33 = self.K_small_F33[n]
        else:
            cw, ch = self.options.crop_size
            crops = [
                self.images_F3HW[p, :, y0 : y0 + ch, x0 : x0 + cw]
                for p, (_, x0, y0) in zip(picks, windows, strict=True)
            ]
            stride = self.options.photo_stride
            neighbour_B3hw = F.avg_pool2d(torch.stack(crops).float().div_(255.0), stride)
            K = self.K_F33[n].clone()
            K[:, 0, 2] -= torch.tensor([w[1] for w in windows], dtype=K.dtype, device=K.device)
            K[:, 1, 2] -= torch.tensor([w[2] for w in windows], dtype=K.dtype, device=K.device)
            neighbour_K_B33 = _pooled_K(K, stride)
        return PhotometricTargets(
            image_B3hw=F.avg_pool2d(image_B3HW, self.options.photo_stride),
            neighbour_image_B3hw=neighbour_B3hw,
            neighbour_K_B33=neighbour_K_B33,
            neighbour_cam_from_world_B44=self.cam_from_world_F44[n],
        )

    # ---- resume -----------------------------------------------------------------

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {
            "generator": self.generator.get_state(),
            "order": self._order.clone(),
            "cursor": torch.tensor(self._cursor, dtype=torch.int64),
            "held_out": torch.as_tensor(self.held_out.copy()),
        }

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.generator.set_state(state["generator"])
        self._order = state["order"].clone()
        self._cursor = int(state["cursor"])
        if "held_out" in state:
            held = state["held_out"].numpy().astype(bool)
            if held.shape != self.held_out.shape:
                raise ValueError("the checkpoint's held-out frames do not fit this scene")
            if not np.array_equal(held, self.held_out):
                self.held_out = held
                self._build_targets()


def _rescale_pixels(xy_N2: np.ndarray, scale_N2: np.ndarray) -> np.ndarray:
    """Pixels of an image resized by (sx, sy): u -> (u + 0.5) sx - 0.5 (pixel centres)."""
    return (xy_N2.astype(np.float64) + 0.5) * scale_N2 - 0.5


def _pooled_K(K_B33: torch.Tensor, stride: int) -> torch.Tensor:
    """K after stride x stride average pooling: u -> (u + 0.5) / stride - 0.5
    (``scale_intrinsics`` with s = 1 / stride)."""
    K = K_B33.clone()
    K[:, :2, :2] /= stride
    K[:, :2, 2] = (K[:, :2, 2] + 0.5) / stride - 0.5
    return K


class StagedSampler:
    """Progressive resizing (not in the paper): whole images at a coarse height for the
    first ``coarse_until`` of the schedule, then the main sampler.

    A coarse image has the same pixels as a few crops of the main size but shows the
    whole frame, so each output cell covers more of the scene and every step sees
    whole training images; the network, being fully convolutional, then continues at
    the main resolution for the fine fit. Both samplers share the held-out frames.
    The interface is FrameSampler's (the main one's sizes and frames)."""

    def __init__(self, main: FrameSampler, coarse: FrameSampler, coarse_until: float) -> None:
        self.main, self.coarse, self.coarse_until = main, coarse, coarse_until

    def __getattr__(self, name: str):
        return getattr(self.main, name)

    def active(self, position: float | None) -> FrameSampler:
        return self.coarse if position is not None and position < self.coarse_until else self.main

    def sample(self, position: float | None = None) -> TrainBatch:
        return self.active(position).sample()

    def fold_in(self) -> None:
        self.main.fold_in()
        self.coarse.fold_in()

    @property
    def folded(self) -> bool:
        return self.main.folded

    def state_dict(self) -> dict[str, torch.Tensor]:
        state = self.main.state_dict()
        state.update({f"coarse.{k}": v for k, v in self.coarse.state_dict().items()})
        return state

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.main.load_state_dict({k: v for k, v in state.items() if "." not in k})
        self.coarse.load_state_dict(
            {k.split(".", 1)[1]: v for k, v in state.items() if k.startswith("coarse.")}
        )

"""The sampler's tensors: preloaded frames, co-visibility tensors, batch assembly.

``training.sampler``'s docstring says what they hold: every training image at the
training resolution H x W (uint8) and, for a photo loss, at H/s x W/s; every
camera's K and pose (every scene frame's at H x W, for the other views of Eq. 4);
each frame's co-visibility as tensors. ``FrameTensors.assemble`` turns a step's
windows (``training.sampler_plan``) into a TrainBatch: steps 2-5, the shifted and
cropped (or zoomed and rolled) images with their K, the multi-view targets (whose
other views it draws) and the photometric ones; ``assemble_whole`` does the same for
whole frames at given shifts.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from reloc_cli.data.images import load_frame_rgb
from reloc_cli.errors import ConfigError
from reloc_cli.geometry import scale_intrinsics
from reloc_cli.grid import OUTPUT_STRIDE, input_size, pixels_inside
from reloc_cli.losses.batch import MultiViewTargets, PhotometricTargets, PointTargets, TrainBatch
from reloc_cli.scene.data import SceneData
from reloc_cli.training.augment import zoom_and_roll
from reloc_cli.training.dense_targets import frame_points, points_in_sample
from reloc_cli.training.options import SamplerOptions
from reloc_cli.training.sampler_plan import SamplePlan, Window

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


class FrameTensors:
    """A scene's training frames preloaded on ``device``, and the batches made of them."""

    def __init__(
        self,
        scene: SceneData,
        options: SamplerOptions,
        device: torch.device,
        train_index: np.ndarray,
        on_frame_loaded: Callable[[], None] | None = None,
    ) -> None:
        """``train_index``: the scene indices of the training frames, in their order."""
        self.options = options
        self.device = device
        self.train_index = train_index
        first = scene.frames[int(train_index[0])]
        self.width, self.height = input_size(first.width, first.height, options.image_height)
        self._check_crop()
        self._load_images(scene, on_frame_loaded)
        self._load_cameras(scene)
        self.covis: list[_FrameCovis | None] | None = None
        self.points: list[PointTargets | None] | None = None

    @property
    def samples_per_step(self) -> int:
        return self.options.batch_size * self.options.crops_per_frame

    @property
    def sample_size(self) -> tuple[int, int]:
        """(width, height) of each sample fed to the network."""
        return self.options.crop_size or (self.width, self.height)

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

    def load_covis(self, scene: SceneData, held_out: np.ndarray) -> None:
        """``covis``: per training frame its keypoints observed in other training frames
        in use (not ``held_out``), or None without any."""
        is_train = np.zeros(len(scene.frames), bool)
        is_train[self.train_index[~held_out]] = True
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
        self.covis = out

    def load_points(self, scene: SceneData) -> None:
        """``points``: per training frame the dense warm start's points
        (``training.dense_targets``), or None for a frame without a depth map."""
        self.points = frame_points(scene, self.train_index, (self.width, self.height), self.device)

    def _points(
        self, i: int, to_sample: tuple[int, int] | torch.Tensor, size: tuple[int, int] | None = None
    ) -> PointTargets | None:
        """Frame ``i``'s dense points in a sample (``to_sample`` as for ``_multiview``)."""
        if self.points is None:
            raise RuntimeError("dense points asked for, but the sampler has none")
        return points_in_sample(self.points[i], to_sample, size or self.sample_size)

    # ---- batch assembly ---------------------------------------------------------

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

    def assemble(
        self, windows: Iterable[Window], plan: SamplePlan, neighbours: list[np.ndarray] | None
    ) -> TrainBatch:
        """The batch of ``windows`` (drawn as they are iterated), other views of Eq. 4 and
        zoom and roll drawn from ``plan``; ``neighbours``: the photometric ones per frame."""
        o = self.options
        cw, ch = self.sample_size
        images, Ks, cams, multis, points, done = [], [], [], [], [], []
        shifted, key = self.images_F3HW[0], None
        for w in windows:
            i = w.frame
            if (i, w.dx, w.dy) != key:  # a frame's crops share its shifted image
                key = (i, w.dx, w.dy)
                shifted = self._shifted(*key)
            K = self.K_F33[i].clone()
            K[0, 2] += w.dx - w.x0
            K[1, 2] += w.dy - w.y0
            if plan.augments:
                scale, theta = plan.draw_zoom_and_roll()
                view = zoom_and_roll(
                    shifted, K, (w.dx, w.dy), (w.x0, w.y0), self.sample_size, scale, theta
                )
                images.append(view.image_3hw)
                K = view.K_33
                cams.append(view.cam_from_cam_44.to(self.device) @ self.cam_from_world_F44[i])
                if o.multi:
                    multis.append(self._multiview(i, view.frame_to_sample_33, plan))
                if o.points:
                    points.append(self._points(i, view.frame_to_sample_33))
            else:
                images.append(shifted[:, w.y0 : w.y0 + ch, w.x0 : w.x0 + cw])
                cams.append(self.cam_from_world_F44[i])
                if o.multi:
                    multis.append(self._multiview(i, (w.dx - w.x0, w.dy - w.y0), plan))
                if o.points:
                    points.append(self._points(i, (w.dx - w.x0, w.dy - w.y0)))
            Ks.append(K)
            done.append(w)
        image_B3HW = torch.stack(images).float().div_(255.0)
        batch = TrainBatch(
            image_B3HW=image_B3HW,
            K_B33=torch.stack(Ks),
            cam_from_world_B44=torch.stack(cams),
            multiview=multis if o.multi else None,
            points=points if o.points else None,
        )
        if o.photo:
            batch.photometric = self._photometric(image_B3HW, done, plan, neighbours)
        return batch

    def assemble_whole(
        self,
        frames: list[int],
        shifts: list[tuple[int, int]],
        plan: SamplePlan,
        neighbours: list[np.ndarray] | None,
    ) -> TrainBatch:
        """Whole frames (no crop), frame ``frames[b]`` shifted by ``shifts[b]`` = (dx, dy),
        with the targets the options ask for (their draws from ``plan``)."""
        o = self.options
        images, Ks, multis, points = [], [], [], []
        for i, (dx, dy) in zip(frames, shifts, strict=True):
            images.append(self._shifted(i, dx, dy))
            K = self.K_F33[i].clone()
            K[0, 2] += dx
            K[1, 2] += dy
            Ks.append(K)
            if o.multi:
                multis.append(self._multiview(i, (dx, dy), plan, (self.width, self.height)))
            if o.points:
                points.append(self._points(i, (dx, dy), (self.width, self.height)))
        image_B3HW = torch.stack(images).float().div_(255.0)
        index = torch.as_tensor(frames, dtype=torch.int64, device=self.cam_from_world_F44.device)
        batch = TrainBatch(
            image_B3HW=image_B3HW,
            K_B33=torch.stack(Ks),
            cam_from_world_B44=self.cam_from_world_F44[index],
            multiview=multis if o.multi else None,
            points=points if o.points else None,
        )
        if o.photo:
            windows = [Window(i, 0, 0, 0, 0) for i in frames]
            batch.photometric = self._photometric(image_B3HW, windows, plan, neighbours, whole=True)
        return batch

    def _multiview(
        self,
        i: int,
        to_sample: tuple[int, int] | torch.Tensor,
        plan: SamplePlan,
        size: tuple[int, int] | None = None,
    ) -> MultiViewTargets | None:
        """``to_sample``: how the frame's pixels at the training resolution map to the
        sample's, an offset (ox, oy) (shift and crop) or a (3, 3) affine map
        (``training.augment``). Each kept keypoint's other view is drawn from ``plan``."""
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
        u = torch.rand(len(idx), generator=plan.generator).to(self.device)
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
        self,
        image_B3HW: torch.Tensor,
        windows: list[Window],
        plan: SamplePlan,
        neighbours: list[np.ndarray] | None,
        whole: bool = False,
    ) -> PhotometricTargets:
        if neighbours is None:  # only built for +photo losses
            raise RuntimeError("photometric targets asked for, but the sampler has no neighbours")
        picks = plan.neighbour_picks(neighbours, [w.frame for w in windows])
        n = torch.as_tensor(picks, dtype=torch.int64, device=self.device)
        if self.options.crop_size is None or whole:
            neighbour_B3hw = self.small_images_F3hw[n]
            neighbour_K_B33 = self.K_small_F33[n]
        else:
            cw, ch = self.options.crop_size
            crops = [
                self.images_F3HW[p, :, w.y0 : w.y0 + ch, w.x0 : w.x0 + cw]
                for p, w in zip(picks, windows, strict=True)
            ]
            stride = self.options.photo_stride
            neighbour_B3hw = F.avg_pool2d(torch.stack(crops).float().div_(255.0), stride)
            K = self.K_F33[n].clone()
            K[:, 0, 2] -= torch.tensor([w.x0 for w in windows], dtype=K.dtype, device=K.device)
            K[:, 1, 2] -= torch.tensor([w.y0 for w in windows], dtype=K.dtype, device=K.device)
            neighbour_K_B33 = _pooled_K(K, stride)
        return PhotometricTargets(
            image_B3hw=F.avg_pool2d(image_B3HW, self.options.photo_stride),
            neighbour_image_B3hw=neighbour_B3hw,
            neighbour_K_B33=neighbour_K_B33,
            neighbour_cam_from_world_B44=self.cam_from_world_F44[n],
        )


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

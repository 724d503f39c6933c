"""A stand-in model for localize tests: a "network" that returns exact scene coordinates.

For each test image we know K (native), cam_from_world and a depth function. The
stand-in network recognises its input by content (a hash of the uint8 pixels) and
returns the world point seen at each output cell's pixel, computed independently
of localize's code: cell (r, c) is pixel (8c + 3.5, 8r + 3.5) of the network input,
which is native pixel (u + 0.5) * W / w - 0.5 (docs/conventions.md). A fraction of
cells get wild outliers and some get NaN.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from reloc_cli.data.frame import Frame
from reloc_cli.geometry import invert_rigid, quat_wxyz_to_matrix, rigid, transform_points, unproject
from reloc_cli.model.inference import InferenceModel

MODEL_HEIGHT = 120  # the stand-in model's training height


@dataclass(frozen=True)
class TruthImage:
    path: Path
    K: np.ndarray
    cam_from_world: np.ndarray
    width: int
    height: int


def image_key(image_HW3_uint8: np.ndarray) -> bytes:
    return hashlib.sha1(np.ascontiguousarray(image_HW3_uint8).tobytes()).digest()


class LookupNet(torch.nn.Module):
    def __init__(self, table: dict[bytes, np.ndarray]):
        super().__init__()
        self.table = table
        self.calls: list[int] = []  # batch sizes seen

    def forward(self, image_B3HW: torch.Tensor) -> torch.Tensor:
        self.calls.append(image_B3HW.shape[0])
        out = []
        for img in image_B3HW:
            u8 = (img.permute(1, 2, 0) * 255.0).round().to(torch.uint8).numpy()
            out.append(torch.from_numpy(self.table[image_key(u8)]).float())
        return torch.stack(out)


def network_input(rgb_HW3: np.ndarray, height: int = MODEL_HEIGHT) -> np.ndarray:
    """The resized image as training / localize make it (area interpolation)."""
    H, W = rgb_HW3.shape[:2]
    w = max(8, round(W * height / H / 8.0) * 8)
    return cv2.resize(rgb_HW3, (w, height), interpolation=cv2.INTER_AREA)


def exact_coordinates(
    img: TruthImage, net_w: int, net_h: int, rng: np.random.Generator, outliers: float
) -> np.ndarray:
    """(3, net_h/8, net_w/8) world coordinates for the cells, some of them corrupted."""
    h, w = net_h // 8, net_w // 8
    r, c = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    u_net, v_net = 8 * c + 3.5, 8 * r + 3.5
    u = (u_net + 0.5) * img.width / net_w - 0.5
    v = (v_net + 0.5) * img.height / net_h - 0.5
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    depth = 2.0 + 0.8 * np.sin(uv[:, 0] / 50.0) + 0.5 * np.cos(uv[:, 1] / 40.0)
    xyz = transform_points(invert_rigid(img.cam_from_world), unproject(img.K, uv, depth))
    n = len(xyz)
    bad = rng.permutation(n)[: int(outliers * n)]
    xyz[bad] = rng.uniform(-20, 20, size=(len(bad), 3))
    xyz[rng.permutation(n)[: n // 20]] = np.nan
    return xyz.T.reshape(3, h, w)


def make_images(
    folder: Path, count: int, K: np.ndarray, size=(320, 240), seed=0
) -> list[TruthImage]:
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    images = []
    for i in range(count):
        rgb = rng.integers(0, 256, size=(size[1], size[0], 3), dtype=np.uint8)
        path = folder / f"img-{i:03d}.png"
        cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        T = rigid(quat_wxyz_to_matrix(rng.normal(size=4) * [3, 1, 1, 1]), rng.normal(size=3))
        images.append(TruthImage(path, K.copy(), T, size[0], size[1]))
    return images


def stand_in_model(
    images: list[TruthImage], outliers: float = 0.3, seed: int = 1, nan_images: tuple[int, ...] = ()
) -> InferenceModel:
    """An InferenceModel whose net returns exact coordinates for ``images``; images at
    indices ``nan_images`` get all-NaN predictions (an unsolvable frame)."""
    rng = np.random.default_rng(seed)
    table = {}
    for i, img in enumerate(images):
        rgb = cv2.cvtColor(cv2.imread(str(img.path)), cv2.COLOR_BGR2RGB)
        net_in = network_input(rgb)
        coords = exact_coordinates(img, net_in.shape[1], net_in.shape[0], rng, outliers)
        if i in nan_images:
            coords[:] = np.nan
        table[image_key(net_in)] = coords
    return InferenceModel(
        net=LookupNet(table),
        arch="stand-in",
        image_height=MODEL_HEIGHT,
        image_width=160,
        scene_name="stand-in-scene",
        loss_spec="ang",
        iteration=123,
        config={},
    )


def truth_frames(images: list[TruthImage], split: str, start: int) -> list[Frame]:
    """Scene frames of the images, in one split, indexed from ``start`` (sequence seq-01)."""
    return [
        Frame(
            name=img.path.name,
            image_path=img.path,
            world_from_cam=invert_rigid(img.cam_from_world),
            K=img.K,
            width=img.width,
            height=img.height,
            split=split,  # type: ignore[arg-type]
            sequence="seq-01",
            index=start + i,
        )
        for i, img in enumerate(images)
    ]

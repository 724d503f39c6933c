"""The trained network as localize, validation and export run it: one inference path.

``InferenceModel`` is a CoordinateNet with its input geometry: each image is
resized as the model was trained (height = ``image_height``, width from the
aspect rounded to a multiple of 8, area interpolation; ``grid.input_size``) and
K is scaled alike (``geometry.scale_intrinsics``). The input is RGB in [0, 1],
float32 (inference never runs under autocast), channels-last, on ``device``.
Output cell (r, c) is the pixel (8c + 3.5, 8r + 3.5) of the resized image
(``grid.cell_centres_pixels_np``; docs/conventions.md), so a solver works in
resized-image pixels with ``Prediction.K_net``.

``load_network`` builds a network from a state dict and the metadata a
checkpoint stores with it (``training.checkpoint.load_inference_model`` reads the
file and calls it).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from reloc_cli.errors import CheckpointError
from reloc_cli.geometry import scale_intrinsics
from reloc_cli.grid import cell_centres_pixels_np, grid_shape, input_size
from reloc_cli.model.archs import ARCHS
from reloc_cli.model.networks import CoordinateNet, build_network


def prepare_image(
    rgb_HW3: np.ndarray, K_33: np.ndarray, image_height: int
) -> tuple[np.ndarray, np.ndarray]:
    """Resize to the network input (area interpolation) and scale K alike."""
    H, W = rgb_HW3.shape[:2]
    w, h = input_size(W, H, image_height)
    if (w, h) != (W, H):
        rgb_HW3 = cv2.resize(rgb_HW3, (w, h), interpolation=cv2.INTER_AREA)
    return rgb_HW3, scale_intrinsics(K_33, w / W, h / H)


@dataclass(frozen=True)
class Prediction:
    """One image through the network.

    image_hw3: the network input (uint8 RGB, resized); K_net: its intrinsics;
    world_3hw: float64 world coordinates per output cell; network_ms: its share of
    the forward time (a batch's time split evenly).
    """

    image_hw3: np.ndarray = field(repr=False)
    K_net: np.ndarray
    world_3hw: np.ndarray = field(repr=False)
    network_ms: float

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the network input."""
        return self.image_hw3.shape[1], self.image_hw3.shape[0]

    @property
    def xyz_N3(self) -> np.ndarray:
        """(h * w, 3) world coordinates, the output cells row-major."""
        return self.world_3hw.reshape(3, -1).T

    @property
    def xy_N2(self) -> np.ndarray:
        """(h * w, 2) the output cells' pixels in the network input, row-major."""
        return cell_centres_pixels_np(*self.world_3hw.shape[1:])


@dataclass(frozen=True)
class InferenceModel:
    """A network ready for prediction, with its input geometry (module docstring).

    net: maps RGB in [0, 1] (B, 3, H, W) to world coordinates (B, 3, H/8, W/8),
        offset included; on ``device`` (a loaded model: eval mode, channels-last).
    image_height, image_width: the input size the net was trained at.
    arch, scene_name, loss_spec, iteration, config: what the checkpoint recorded
        (empty for a live network, e.g. validation's during training).
    """

    net: torch.nn.Module
    image_height: int
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    arch: str = ""
    image_width: int = 0
    scene_name: str = ""
    loss_spec: str = ""
    iteration: int = 0
    config: dict[str, Any] = field(default_factory=dict)

    def prepare(self, rgb_HW3: np.ndarray, K_33: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The network input of an image (uint8 RGB) and its intrinsics (``prepare_image``)."""
        return prepare_image(rgb_HW3, K_33, self.image_height)

    def input_size(self, width: int, height: int) -> tuple[int, int]:
        """(width, height) of the network input for an image of this size."""
        return input_size(width, height, self.image_height)

    def forward(self, images: Sequence[np.ndarray]) -> tuple[np.ndarray, float]:
        """Network inputs of one size (uint8 (h, w, 3) each) -> (B, 3, h/8, w/8) float64
        world coordinates, and the forward time in ms."""
        device = self.device
        batch = torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).to(device)
        batch = batch.float().div_(255.0).contiguous(memory_format=torch.channels_last)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        t0 = time.perf_counter()
        with torch.inference_mode():
            pred = self.net(batch)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        ms = (time.perf_counter() - t0) * 1e3
        H, W = images[0].shape[:2]
        expected = (len(images), 3, *grid_shape(W, H))
        if tuple(pred.shape) != expected:
            raise RuntimeError(f"network returned {tuple(pred.shape)}, expected {expected}")
        return pred.double().cpu().numpy(), ms

    def predict_prepared(
        self, images: Sequence[np.ndarray], K_nets: Sequence[np.ndarray]
    ) -> list[Prediction]:
        """Network inputs of one size and their intrinsics, in one forward."""
        pred, ms = self.forward(images)
        return [
            Prediction(img, K, pred[j], ms / len(images))
            for j, (img, K) in enumerate(zip(images, K_nets, strict=True))
        ]

    def predict_batch(
        self, rgbs: Sequence[np.ndarray], Ks: Sequence[np.ndarray]
    ) -> list[Prediction]:
        """Images (uint8 RGB, any size that gives one input size) with their K, in one forward."""
        prepared = [self.prepare(rgb, K) for rgb, K in zip(rgbs, Ks, strict=True)]
        return self.predict_prepared([img for img, _ in prepared], [K for _, K in prepared])

    def predict(self, rgb_HW3: np.ndarray, K_33: np.ndarray) -> Prediction:
        """One image (uint8 RGB) and its K -> world coordinates and the cells' pixels."""
        return self.predict_batch([rgb_HW3], [K_33])[0]


ModelLoader = Callable[[Path, torch.device], InferenceModel]
"""Reads a run folder or checkpoint into a model on a device; tests pass stand-ins."""


def state_mismatch(net: torch.nn.Module, state: Any, exc: Exception) -> str:
    """Why a state_dict does not fit ``net``, in one line (load_state_dict's own message
    lists every key, several kB for a whole network)."""
    if not isinstance(state, dict):
        return "the checkpoint holds no weights"
    expected = net.state_dict()
    missing = [k for k in expected if k not in state]
    unexpected = [k for k in state if k not in expected]
    shapes = [
        k
        for k in expected
        if k in state
        and hasattr(state[k], "shape")
        and tuple(state[k].shape) != tuple(expected[k].shape)
    ]
    parts = []
    if shapes:
        k = shapes[0]
        parts.append(
            f"{len(shapes)} of {len(expected)} tensors have another shape (e.g. {k}: "
            f"{tuple(state[k].shape)} stored, {tuple(expected[k].shape)} expected)"
        )
    if missing:
        parts.append(f"{len(missing)} missing (e.g. {missing[0]})")
    if unexpected:
        parts.append(f"{len(unexpected)} unexpected (e.g. {unexpected[0]})")
    if not parts:
        first = str(exc).strip().splitlines()
        return first[0] if first else type(exc).__name__
    return "; ".join(parts)


def load_network(
    arch: str,
    output_offset_3: Sequence[float],
    state: Any,
    device: torch.device,
    file: Path | None = None,
) -> CoordinateNet:
    """The network of ``arch`` with the weights ``state``, eval mode, channels-last on
    ``device``. CheckpointError (naming ``file``) for an unknown arch or weights that
    do not fit it."""
    if arch not in ARCHS:
        raise CheckpointError(
            f"unknown architecture {arch!r} (this version knows {', '.join(ARCHS)})", file
        )
    net = build_network(arch, output_offset_3=output_offset_3)
    try:
        net.load_state_dict(state, strict=True)
    except (RuntimeError, KeyError, TypeError) as exc:
        raise CheckpointError(
            f"weights do not fit arch {arch!r}: {state_mismatch(net, state, exc)}", file
        ) from exc
    net.eval().to(device, memory_format=torch.channels_last)  # faster convolutions
    return net

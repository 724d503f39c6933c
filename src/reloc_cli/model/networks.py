"""Fully-convolutional scene coordinate networks (output stride 8).

Every network maps an RGB image in [0, 1], (B, 3, H, W) with H and W multiples
of 8, to world scene coordinates in metres, (B, 3, H/8, W/8): output cell
(r, c) stands for the pixel (8c + 3.5, 8r + 3.5) (docs/conventions.md).

- Input normalisation (inside the net): (rgb - 0.5) / 0.25, so a natural image
  has roughly zero mean and unit spread. DSAC++ subtracted 127 from 0-255 input;
  we scale as well because our layers use He initialisation.
- Output: ``output_offset + output_scale * raw``. ``output_offset`` (3,) is a
  buffer, e.g. the mean training camera centre (what DSAC* uses without depth);
  a raw output of 0 means "at the offset point", which the angle loss handles.
  ``output_scale`` (a buffer, metres per raw unit, default 1) sets how fast
  Adam moves predictions in metres; 1 suits rooms, a larger value larger scenes.
  Both buffers travel in the state dict, so a checkpoint restores them.
- Mixed precision: the last layer (``head``, a ``Float32Conv2d``) always computes
  in float32, also under a bfloat16 autocast (``--precision bf16``): bfloat16's
  8-bit mantissa would round a coordinate of a few metres to about 1 cm.
- Initialisation is deterministic: He-normal weights for the ReLU layers, a
  0.1/sqrt(fan_in) normal for the last layer, zero biases, all drawn from one
  torch.Generator (seed 0 when none is given). The global RNG is not touched.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from reloc_cli.errors import ConfigError
from reloc_cli.grid import grid_shape
from reloc_cli.model.archs import ARCHS, ArchInfo

INPUT_MEAN = 0.5
INPUT_STD = 0.25
HEAD_INIT_GAIN = 0.1
"""The last layer starts at 0.1 / sqrt(fan_in): initial predictions lie within about
0.5 m of the offset instead of several metres (which let the depth drift further
in a small from-scratch ang run on a textured plane)."""


class Float32Conv2d(nn.Conv2d):
    """A Conv2d that runs in float32 even inside an autocast region (the output layer)."""

    def forward(self, x: Tensor) -> Tensor:
        kind = x.device.type
        if kind in ("cpu", "cuda") and torch.is_autocast_enabled(kind):
            with torch.autocast(device_type=kind, enabled=False):
                return super().forward(x.float())
        return super().forward(x)


class LessMoreBody(nn.Module):
    """DSAC++'s FCN ("LessMore", vislearn/LessMore train_obj.lua), layer for layer.

    3x3 convs 3-64, 64-128/2, 128-128/2, 128-256, 256-256/2, 256-512, 512-512,
    512-512, then 1x1 convs 512-4096, 4096-4096, 4096-3; ReLU between all.
    640x480 in, 80x60 out, 25.9M parameters; 90% of its FLOPs are the 1x1 layers.
    """

    def __init__(self) -> None:
        super().__init__()
        spec = [(3, 64, 1), (64, 128, 2), (128, 128, 2), (128, 256, 1), (256, 256, 2)]
        spec += [(256, 512, 1), (512, 512, 1), (512, 512, 1)]
        self.convs = nn.ModuleList(nn.Conv2d(i, o, 3, s, 1, device="meta") for i, o, s in spec)
        self.fc1 = nn.Conv2d(512, 4096, 1, device="meta")
        self.fc2 = nn.Conv2d(4096, 4096, 1, device="meta")
        self.head = Float32Conv2d(4096, 3, 1, device="meta")

    def encode(self, x: Tensor) -> Tensor:
        """The 3x3 layers: (B, 3, H, W) -> features (B, 512, H/8, W/8)."""
        for conv in self.convs:
            x = F.relu(conv(x))
        return x

    def decode(self, x: Tensor) -> Tensor:
        """The 1x1 layers (per output cell): features -> raw (B, 3, h, w)."""
        return self.head(F.relu(self.fc2(F.relu(self.fc1(x)))))

    def head_modules(self) -> list[nn.Module]:
        return [self.fc1, self.fc2, self.head]

    def forward(self, x: Tensor) -> Tensor:
        return self.decode(self.encode(x))


class ResidualBody(nn.Module):
    """DSAC*'s FCN (vislearn/dsacstar network.py) with RGB input and a width factor.

    Widths c = (32, 64, 128, 256, 512) * width: three stride-2 3x3 convs to
    stride 8, three residual blocks (3x3, 1x1, 3x3; the second widens with a 1x1
    skip; the third is all 1x1), then a 1x1 head c5-c5-c5-3. width 1: 6.9M
    parameters; 0.5: 1.7M.
    """

    def __init__(self, width: float, norm: bool = False) -> None:
        super().__init__()
        c1, c2, c3, c4, c5 = (max(1, round(n * width)) for n in (32, 64, 128, 256, 512))

        def conv(i: int, o: int, k: int, s: int = 1) -> nn.Module:
            layer = nn.Conv2d(i, o, k, s, k // 2, device="meta")
            # norm: BatchNorm after each conv (not in DSAC*), for higher usable lrs
            return nn.Sequential(layer, nn.BatchNorm2d(o, device="meta")) if norm else layer

        self.stem = nn.ModuleList([conv(3, c1, 3), conv(c1, c2, 3, 2), conv(c2, c3, 3, 2)])
        self.stem.append(conv(c3, c4, 3, 2))
        self.res1 = nn.ModuleList([conv(c4, c4, 3), conv(c4, c4, 1), conv(c4, c4, 3)])
        self.res2 = nn.ModuleList([conv(c4, c5, 3), conv(c5, c5, 1), conv(c5, c5, 3)])
        self.res2_skip = conv(c4, c5, 1)
        self.res3 = nn.ModuleList([conv(c5, c5, 1), conv(c5, c5, 1), conv(c5, c5, 1)])
        self.fc = nn.ModuleList([conv(c5, c5, 1), conv(c5, c5, 1)])
        self.head = Float32Conv2d(c5, 3, 1, device="meta")

    @staticmethod
    def _chain(layers: nn.ModuleList, x: Tensor) -> Tensor:
        for layer in layers:
            x = F.relu(layer(x))
        return x

    def encode(self, x: Tensor) -> Tensor:
        """Stem and the first two residual blocks: (B, 3, H, W) -> (B, c5, H/8, W/8)."""
        res = self._chain(self.stem, x)
        res = res + self._chain(self.res1, res)
        return self.res2_skip(res) + self._chain(self.res2, res)

    def decode(self, res: Tensor) -> Tensor:
        """The all-1x1 rest (per output cell): features -> raw (B, 3, h, w)."""
        res = res + self._chain(self.res3, res)
        return self.head(self._chain(self.fc, res))

    def head_modules(self) -> list[nn.Module]:
        return [self.res3, self.fc, self.head]

    def forward(self, x: Tensor) -> Tensor:
        return self.decode(self.encode(x))


def make_body(info: ArchInfo) -> nn.Module:
    """The body of an architecture of ``ARCHS`` (parameters on the meta device until built)."""
    if info.body == "lessmore":
        return LessMoreBody()
    return ResidualBody(info.width, norm=info.norm)


class CoordinateNet(nn.Module):
    """A body producing raw (B, 3, H/8, W/8) maps, plus normalisation, scale and offset."""

    output_offset: Tensor
    output_scale: Tensor

    def __init__(self, arch: str, body: nn.Module, output_offset_3: Tensor, output_scale: float):
        super().__init__()
        self.arch = arch
        self.body = body
        self.register_buffer("output_offset", output_offset_3.reshape(3).float().clone())
        self.register_buffer("output_scale", torch.tensor(float(output_scale)))

    def forward(self, image_B3HW: Tensor) -> Tensor:
        """RGB in [0, 1] (B, 3, H, W), H and W multiples of 8 -> world coordinates (B, 3, H/8, W/8), metres."""
        return self.decode(self.encode(image_B3HW))

    def encode(self, image_B3HW: Tensor) -> Tensor:
        """RGB in [0, 1] (B, 3, H, W) -> the body's features (B, C, H/8, W/8): every
        layer with a spatial extent. ``decode`` is per output cell (1x1 layers only),
        so a cell's prediction is ``decode`` of its feature vector alone."""
        if image_B3HW.ndim != 4 or image_B3HW.shape[1] != 3:
            raise ValueError(f"expected an RGB batch (B, 3, H, W), got {tuple(image_B3HW.shape)}")
        H, W = image_B3HW.shape[-2:]
        grid_shape(W, H)  # ValueError unless multiples of the output stride
        return self.body.encode((image_B3HW - INPUT_MEAN) / INPUT_STD)

    def decode(self, features_BChw: Tensor) -> Tensor:
        """Features (B, C, h, w) -> world coordinates (B, 3, h, w), metres."""
        raw = self.body.decode(features_BChw)
        return self.output_offset.view(1, 3, 1, 1) + self.output_scale * raw

    def head_parameters(self) -> list[nn.Parameter]:
        """The parameters of ``decode`` (the 1x1 layers after the features)."""
        return [p for m in self.body.head_modules() for p in m.parameters()]


def _initialise(body: nn.Module, generator: torch.Generator) -> None:
    """He-normal for ReLU layers, HEAD_INIT_GAIN / sqrt(fan_in) normal for the head, zero biases."""
    head = body.head
    for module in body.modules():
        if isinstance(module, nn.BatchNorm2d):
            # to_empty left its buffers uninitialised
            module.reset_running_stats()
            nn.init.ones_(module.weight)
            nn.init.zeros_(module.bias)
            continue
        if not isinstance(module, nn.Conv2d):
            continue
        if module is head:
            fan_in = module.weight[0].numel()
            std = HEAD_INIT_GAIN * fan_in**-0.5
            nn.init.normal_(module.weight, 0.0, std, generator=generator)
        else:
            nn.init.kaiming_normal_(module.weight, nonlinearity="relu", generator=generator)
        nn.init.zeros_(module.bias)


def build_network(
    arch: str,
    output_offset_3: Sequence[float] | Tensor | None = None,
    generator: torch.Generator | int | None = None,
    output_scale: float = 1.0,
) -> CoordinateNet:
    """Build an architecture of ``ARCHS`` on the CPU with a deterministic initialisation.

    output_offset_3: added to every prediction (metres), e.g. the mean training
        camera centre; default (0, 0, 0).
    generator: a torch.Generator (CPU) or an integer seed; None means seed 0.
    output_scale: metres per raw output unit.

    >>> net = build_network("tiny", generator=1)
    >>> net(torch.rand(1, 3, 48, 64)).shape
    torch.Size([1, 3, 6, 8])
    """
    if arch not in ARCHS:
        raise ConfigError(f"unknown architecture {arch!r}; choose one of {', '.join(ARCHS)}")
    if not output_scale > 0:
        raise ConfigError(f"output scale must be positive, got {output_scale}")
    if generator is None or isinstance(generator, int):
        generator = torch.Generator().manual_seed(0 if generator is None else generator)
    offset = torch.zeros(3) if output_offset_3 is None else torch.as_tensor(output_offset_3)
    if offset.numel() != 3 or not torch.isfinite(offset).all():
        raise ConfigError(f"output offset must be 3 finite numbers, got {offset.tolist()}")
    # Built on the meta device so that nn.Conv2d's own init never draws from the global RNG.
    body = make_body(ARCHS[arch]).to_empty(device="cpu")
    _initialise(body, generator)
    return CoordinateNet(arch, body, offset.to(torch.float32), output_scale)


def count_parameters(net: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in net.parameters() if p.requires_grad)

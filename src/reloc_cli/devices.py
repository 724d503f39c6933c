"""Choosing a torch device from a CLI string, without touching torch at import."""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

from reloc_cli.errors import ConfigError

if TYPE_CHECKING:
    import torch

DEVICE_CHOICES = ("auto", "cpu", "cuda")
PRECISION_CHOICES = ("auto", "fp32", "bf16")
MEMORY_FORMAT_CHOICES = ("auto", "contiguous", "channels_last")


def resolve_device(name: str) -> torch.device:
    """'auto' picks cuda when available, else cpu; 'cuda' without a GPU is an error."""
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ConfigError("--device cuda was asked for, but torch sees no CUDA device")
        return torch.device(name)
    if name == "cpu":
        return torch.device("cpu")
    raise ConfigError(f"unknown device {name!r}; choose one of {', '.join(DEVICE_CHOICES)}")


def has_fast_bfloat16(device: torch.device) -> bool:
    """Whether bfloat16 matmuls and convolutions run natively on ``device``.

    CPUs need AVX512-BF16 or AMX (oneDNN emulates bfloat16 elsewhere, slower than
    float32); GPUs need compute capability 8.0 or higher (tensor cores).
    """
    import torch

    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported(including_emulation=False))
    if device.type == "cpu":
        probes = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
        return any(bool(getattr(torch.cpu, name, lambda: False)()) for name in probes)
    return False


def resolve_precision(name: str, device: torch.device) -> str:
    """'auto' is bf16 where ``has_fast_bfloat16(device)``, else fp32; others pass through."""
    if name == "auto":
        return "bf16" if has_fast_bfloat16(device) else "fp32"
    if name in ("fp32", "bf16"):
        return name
    raise ConfigError(f"unknown precision {name!r}; choose one of {', '.join(PRECISION_CHOICES)}")


def resolve_memory_format(name: str, device: torch.device) -> torch.memory_format:
    """The tensor layout of the network and its input.

    'auto' is channels_last everywhere: oneDNN's and cuDNN's convolutions prefer it
    (docs/training.md, "Memory format"); 'contiguous' is PyTorch's
    default NCHW.
    """
    import torch

    if name in ("auto", "channels_last"):
        return torch.channels_last
    if name == "contiguous":
        return torch.contiguous_format
    raise ConfigError(
        f"unknown memory format {name!r}; choose one of {', '.join(MEMORY_FORMAT_CHOICES)}"
    )


def adam(params: Iterable[torch.nn.Parameter], **options: Any) -> torch.optim.Adam:
    """``torch.optim.Adam(params, **options)`` with its fused kernel where the parameters
    live on the CPU or CUDA: one kernel over all of them instead of a loop of small ops
    per parameter (docs/results.md, "Speed"). The update is Adam's either way; the
    fused one rounds differently in the last bits."""
    import torch

    params = list(params)
    fused = bool(params) and params[0].device.type in ("cpu", "cuda")
    return torch.optim.Adam(params, fused=fused, **options)

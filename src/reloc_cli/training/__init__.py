"""Training: ``train(TrainConfig) -> TrainResult`` and the checkpoint loader localize uses.

The heavy names (``train``, ``load_inference_model``, ...) are imported on first
use, so importing the configuration stays light.
"""

from __future__ import annotations

from typing import Any

from reloc_cli.training.config import RECIPES, TrainConfig, build_config, recipe_overrides

_LAZY = {
    "train": "reloc_cli.training.loop",
    "TrainResult": "reloc_cli.training.loop",
    "load_inference_model": "reloc_cli.training.checkpoint",
    "InferenceModel": "reloc_cli.model.inference",
}

__all__ = [
    "RECIPES",
    "InferenceModel",
    "TrainConfig",
    "TrainResult",
    "build_config",
    "load_inference_model",
    "recipe_overrides",
    "train",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'reloc_cli.training' has no attribute {name!r}")

"""Synthetic indoor scenes with exact geometry, written in the 7-Scenes layout.

``render_dataset(out, SynthConfig(...))`` writes a whole dataset;
``build_scene`` + ``render_frame`` render single views (tests, benchmarks).
"""

from __future__ import annotations

from reloc_cli.synth.config import SynthConfig, intrinsics
from reloc_cli.synth.render import Scene, build_scene, render_frame
from reloc_cli.synth.writer import INFO_FILE, plan_sequences, render_dataset

__all__ = [
    "INFO_FILE",
    "Scene",
    "SynthConfig",
    "build_scene",
    "intrinsics",
    "plan_sequences",
    "render_dataset",
    "render_frame",
]

"""The built-in synthetic demo scene (what `make demo` renders), for scripts.

examples/demo.sh passes the same settings to `reloc synth` on the command line.
"""

from __future__ import annotations

from pathlib import Path

from reloc_cli.progress import SILENT, ProgressSink
from reloc_cli.scene.options import PrepareConfig
from reloc_cli.scene.prepare import prepare_scene
from reloc_cli.synth.config import SynthConfig
from reloc_cli.synth.writer import render_dataset

DEMO_SYNTH = {"width": 320, "height": 240, "frames_per_sequence": 60}


def demo_scene(out: Path, progress: ProgressSink = SILENT) -> Path:
    """Render (once) and prepare (once) the demo scene under ``out``; returns scene.h5."""
    dataset = out / "dataset"
    if not (dataset / "synth.json").exists():
        render_dataset(dataset, SynthConfig(**DEMO_SYNTH), progress=progress)
    scene = out / "scene.h5"
    if not scene.exists():
        prepare_scene(PrepareConfig(dataset=dataset, out=scene, workdir=out / "colmap"), progress)
    return scene

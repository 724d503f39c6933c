"""The CUDA path: training and localizing on a GPU agree with the CPU.

Skipped where torch sees no CUDA device (the development machine has none); a
session lent a GPU runs them with `pytest tests/test_cuda.py`
(`benchmarks/gpu_check.sh` does that and times the full-size networks).
RELOC_TEST_DEVICE=cpu runs the same code on the CPU, to check the tests
themselves without a GPU (the CPU-against-GPU comparisons are then trivial).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from helpers.box_scene import BoxScene
from reloc_cli.localization.localize import LocalizeConfig, localize
from reloc_cli.localization.pose_file import read_pose_file
from reloc_cli.training.checkpoint import load_inference_model
from reloc_cli.training.config import TrainConfig
from reloc_cli.training.loop import train
from reloc_cli.training.metrics_log import read_metrics

DEVICE = os.environ.get("RELOC_TEST_DEVICE", "cuda")

pytestmark = pytest.mark.skipif(
    DEVICE == "cuda" and not torch.cuda.is_available(), reason="no CUDA device"
)


def config(box: BoxScene, out: Path, device: str, **kw: Any) -> TrainConfig:
    options: dict[str, Any] = {
        "loss": "ang+multi+photo",
        "arch": "tiny",
        "iterations": 60,
        "image_height": 48,
        "lr": 1e-3,
        "batch_size": 2,
        "log_every": 20,
        "checkpoint_every": 30,
        "device": device,
        "seed": 0,
    }
    options.update(kw)
    return TrainConfig(scene_path=box.path, out_dir=out, **options)


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_training_on_the_device_learns_and_resumes(
    box: BoxScene, tmp_path: Path, precision: str
) -> None:
    result = train(config(box, tmp_path / "run", DEVICE, precision=precision))
    assert result.iteration == 60 and result.precision == precision
    losses = [r["loss"] for r in read_metrics(tmp_path / "run" / "metrics.jsonl")]
    assert all(np.isfinite(losses)) and losses[-1] < 0.9 * losses[0], losses
    # a device checkpoint resumes and loads anywhere (tensors are stored on the CPU)
    longer = config(box, tmp_path / "run", DEVICE, precision=precision, iterations=80, resume=True)
    assert train(longer).iteration == 80
    model = load_inference_model(tmp_path / "run", torch.device("cpu"))
    assert model.iteration == 80


def test_device_and_cpu_predictions_agree(box: BoxScene, tmp_path: Path) -> None:
    train(config(box, tmp_path / "run", DEVICE))
    image = torch.rand(2, 3, 48, 64, generator=torch.Generator().manual_seed(0))
    on_cpu = load_inference_model(tmp_path / "run", torch.device("cpu"))
    on_device = load_inference_model(tmp_path / "run", torch.device(DEVICE))
    with torch.no_grad():
        a = on_cpu.net(image)
        b = on_device.net(image.to(DEVICE)).cpu()
    # TF32 or other reduced-precision kernels may be used on the GPU: millimetres
    assert torch.allclose(a, b, atol=5e-3), (a - b).abs().max()


def test_localize_on_the_device_matches_the_cpu(box: BoxScene, tmp_path: Path) -> None:
    train(config(box, tmp_path / "run", DEVICE, iterations=200))
    poses = {}
    for device in ("cpu", DEVICE):
        out = tmp_path / f"poses-{device}.txt"
        localize(
            LocalizeConfig(
                model=tmp_path / "run", out=out, scene=box.path, device=device, overwrite=True
            ),
        )
        poses[device] = read_pose_file(out)
    cpu, dev = poses["cpu"], poses[DEVICE]
    assert [r.name for r in cpu] == [r.name for r in dev]
    assert [r.ok for r in cpu] == [r.ok for r in dev]
    both = [(a, b) for a, b in zip(cpu, dev, strict=True) if a.ok and b.ok]
    assert both
    # the same seeded RANSAC on nearly equal coordinates: nearly the same poses (a
    # near-tie between hypotheses may still flip a frame, hence the median)
    gaps = [np.abs(a.cam_from_world[:3] - b.cam_from_world[:3]).max() for a, b in both]
    assert np.median(gaps) < 1e-2, gaps

"""What ``train`` checks once the scene is loaded and before any work (docs/reliability.md).

- The run folder: not a file, writable now (a probe file), with the temporaries
  of an earlier, killed checkpoint write removed (``.checkpoint.pt.*.tmp`` can
  be hundreds of MB). A new run never replaces a ``config.json`` or
  ``metrics.jsonl`` that ``train`` did not write.
- The loss against the scene: a ``+multi`` loss needs co-visibility; a scene
  prepared with ``--covis none`` (or where COLMAP found nothing) has none, and
  the multi-view term would silently be 0.
- Memory: the preloaded training images plus one step's activations must fit
  the device's memory (all of it, not what is free now: a setting that cannot
  fit even an idle machine is refused in one line instead of dying in torch).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import torch

from reloc_cli.atomic import remove_stale_temporaries, write_text_atomic
from reloc_cli.errors import ConfigError, OutputError
from reloc_cli.filekind import describe
from reloc_cli.grid import input_size
from reloc_cli.losses.terms import LossSpec
from reloc_cli.model.archs import ARCHS
from reloc_cli.model.networks import make_body
from reloc_cli.outputs import check_output_folder
from reloc_cli.scene.data import SceneData
from reloc_cli.training.config import TrainConfig
from reloc_cli.training.run_folder import RunFolder

_GIB = float(2**30)


def before_training(
    config: TrainConfig, spec: LossSpec, scene: SceneData, device: torch.device
) -> None:
    """Every check of the module docstring; raises a RelocError, removes stale temporaries."""
    check_run_folder(Path(config.out_dir))
    if not config.run.resume:
        check_new_run_files(Path(config.out_dir))
    check_covisibility(config, spec, scene)
    check_dense_depth(config, spec, scene)
    check_memory(config, spec, scene, device)


def check_run_folder(run_dir: Path) -> list[Path]:
    """Writable (or creatable) now; returns the stale temporaries it removed."""
    check_output_folder(run_dir, "--out")
    run = RunFolder(run_dir)
    metrics = run.metrics_file
    if metrics.exists() and not os.access(metrics, os.W_OK):
        raise OutputError(f"cannot write {metrics}: permission denied")
    removed: list[Path] = []
    for path in (run.checkpoint, run.config_file, metrics, run.best):
        removed += remove_stale_temporaries(path)
    snapshots = run.snapshot_dir
    if snapshots.is_dir():
        for tmp in sorted(snapshots.glob(".iter-*.tmp")):
            tmp.unlink(missing_ok=True)
            removed.append(tmp)
    return removed


def _is_run_config(path: Path) -> bool:
    if not path.is_file():
        return False
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return False
    return isinstance(data, dict) and isinstance(data.get("config"), dict) and "meta" in data


def _is_metrics_log(path: Path) -> bool:
    if not path.is_file():  # a device or a folder is nobody's log
        return False
    try:
        lines = [line for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]
    except (OSError, UnicodeDecodeError):
        return False
    for number, line in enumerate(lines, start=1):
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            if number == len(lines) and line.startswith("{"):
                continue  # a line cut short by a kill
            return False
        if not (isinstance(record, dict) and "iteration" in record):
            return False
    return True


def check_new_run_files(run_dir: Path) -> None:
    """A new run in a folder without a checkpoint: its config.json and metrics.jsonl, if
    there, must be a run's (one killed before its first checkpoint), never someone's
    own files of those names; such a run's log is emptied, as its steps are redone."""
    run = RunFolder(run_dir)
    config_json, metrics = run.config_file, run.metrics_file
    for path, ours in ((config_json, _is_run_config), (metrics, _is_metrics_log)):
        if path.exists() and not ours(path):
            raise OutputError(
                f"--out {run_dir} holds a {path.name} that `reloc train` did not write "
                f"({describe(path)}); train would replace it: choose another --out"
            )
    if metrics.is_file() and metrics.stat().st_size:
        write_text_atomic(metrics, "")


def check_covisibility(config: TrainConfig, spec: LossSpec, scene: SceneData) -> None:
    """A +multi loss needs keypoints with co-visibility in the training frames."""
    if not spec.reads("multiview", config.losses):
        return
    train = scene.split_indices("train")
    per_frame = np.diff(np.asarray(scene.covis.kp_offsets_F1))
    keypoints = int(per_frame[train].sum()) if len(per_frame) else 0
    if keypoints == 0:
        source = scene.provenance.get("covis", "unknown")
        raise ConfigError(
            f"--loss {config.loss} needs co-visibility, but the scene {config.scene_path} has "
            f"none (prepared with --covis {source}): re-run `reloc prepare` with --covis colmap "
            f"or --covis model, or train a loss without +multi"
        )


def check_dense_depth(config: TrainConfig, spec: LossSpec, scene: SceneData) -> None:
    """The dense warm start needs the plane-sweep depth of `prepare --dense`."""
    if not spec.reads("points", config.losses):
        return
    if scene.dense is None or len(scene.dense.frames_F) == 0:
        raise ConfigError(
            f"--lambda-depth {config.losses.lambda_depth:g} needs the training frames' dense "
            f"depth, but the scene {config.scene_path} has none: re-run `reloc prepare` with "
            "--dense, or pass --lambda-depth 0"
        )


def activation_bytes(arch: str, batch_B3HW: tuple[int, int, int, int]) -> int:
    """Bytes of every layer output of one forward (float32), from a meta-device pass.

    Training keeps about these for the backward pass and as much again for their
    gradients; no memory is allocated and no arithmetic done here.
    """
    with torch.device("meta"):
        body = make_body(ARCHS[arch])
    total = 0

    def count(module: torch.nn.Module, inputs: object, output: object) -> None:
        nonlocal total
        if isinstance(output, torch.Tensor):
            total += output.numel() * 4

    handles = [m.register_forward_hook(count) for m in body.modules() if not list(m.children())]
    try:
        with torch.no_grad():
            body(torch.empty(batch_B3HW, device="meta"))
    finally:
        for handle in handles:
            handle.remove()
    return total


def device_memory_bytes(device: torch.device) -> int | None:
    """All the memory of the device (physical RAM for the CPU); None when unknown."""
    if device.type == "cuda":
        return int(torch.cuda.get_device_properties(device).total_memory)
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


def training_memory_bytes(config: TrainConfig, spec: LossSpec, scene: SceneData) -> tuple[int, int]:
    """(preloaded images, 2 x one step's activations) in bytes for this config and scene."""
    train = scene.split_indices("train")
    first = scene.frames[int(train[0])]
    sampler, arch = config.sampler, config.model.arch
    width, height = input_size(first.width, first.height, sampler.image_height)
    images = len(train) * 3 * height * width  # uint8
    if spec.reads("photometric", config.losses):
        images += len(train) * 3 * (height // 8) * (width // 8) * 4
    sample_w, sample_h = sampler.crop_size if sampler.crop_size is not None else (width, height)
    batch = sampler.batch_size * sampler.crops_per_frame
    return images, 2 * activation_bytes(arch, (batch, 3, sample_h, sample_w))


def check_memory(
    config: TrainConfig,
    spec: LossSpec,
    scene: SceneData,
    device: torch.device,
    available: int | None = None,
) -> None:
    """Refuse a setting whose images and activations exceed the device's whole memory.

    available: the memory to compare with (default: ``device_memory_bytes``).
    """
    train = scene.split_indices("train")
    if len(train) == 0:
        return  # the sampler says so in its own words
    available = device_memory_bytes(device) if available is None else available
    if available is None:
        return
    images, activations = training_memory_bytes(config, spec, scene)
    if images + activations <= available:
        return
    native = max(scene.frames[int(f)].height for f in train)
    raise ConfigError(
        f"--image-height {config.sampler.image_height} needs about {(images + activations) / _GIB:.1f} GiB "
        f"({images / _GIB:.1f} GiB for the {len(train)} preloaded training images, "
        f"{activations / _GIB:.1f} GiB for one step), more than the "
        f"{available / _GIB:.1f} GiB of {'this GPU' if device.type == 'cuda' else 'this machine'}: "
        f"lower --image-height (the images are {native} px high), --batch-size or --crop-size"
    )

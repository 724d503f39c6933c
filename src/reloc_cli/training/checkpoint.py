"""Checkpoints of a run folder, and the loader `localize` uses (``load_inference_model``:
the file read here, the network built by ``model.inference.load_network``).

The run folder's layout (``checkpoint.pt``, ``best.pt``, ``config.json``,
``metrics.jsonl``, snapshots) is ``training.run_folder.RunFolder``'s.

``checkpoint.pt`` is a plain dict of tensors, numbers and strings so that it loads
with ``torch.load(..., weights_only=True)``, which cannot run code:

- ``format`` / ``version``: ``"reloc-checkpoint"`` / 1.
- ``iteration``: optimiser steps completed.
- ``model``: the network's state_dict; ``optimizer``: Adam's state_dict.
- ``sampler``: the sampler's generator state and epoch order (tensors), so a
  resumed run draws exactly the samples an uninterrupted one would.
- ``config_json``: the full TrainConfig as a JSON string.
- ``progress``: what a resumed run continues from: ``train_seconds`` (training wall
  time so far, for ``--minutes``), the best validation so far (``best_val_*``).
- ``world_size``: the number of processes of a data-parallel run (1 without;
  absent in older checkpoints, read as 1); ``config.batch_size`` is per process.
- ``meta``: what localize needs: arch, image_height, image_width (the input size
  the net was trained at, before crops), output_offset (metres, world frame: the
  mean training camera centre added to the network output), scene_name,
  loss_spec, num_train_frames.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch

from reloc_cli.atomic import atomic_path
from reloc_cli.errors import CheckpointError, OutputError
from reloc_cli.model.archs import ARCHS
from reloc_cli.model.inference import InferenceModel, load_network, state_mismatch
from reloc_cli.training.config import TrainConfig
from reloc_cli.training.run_folder import RunMetadata, checkpoint_path

FORMAT = "reloc-checkpoint"
VERSION = 1
_REQUIRED = ("format", "version", "iteration", "model", "config_json", "meta")
_META_KEYS = tuple(f.name for f in dataclasses.fields(RunMetadata))


def save_checkpoint(
    path: Path,
    *,
    model_state: dict[str, torch.Tensor],
    optimizer_state: dict[str, Any],
    sampler_state: dict[str, torch.Tensor],
    iteration: int,
    config: TrainConfig,
    meta: RunMetadata,
    metrics: dict[str, float] | None = None,
    progress: dict[str, float] | None = None,
    world_size: int = 1,
) -> None:
    """Write the checkpoint atomically (a reader sees the old one or the complete new one).

    ``progress``: numbers a resumed run continues from (``train_seconds``, the best
    validation so far, ...). ``world_size``: processes of a data-parallel run.
    """
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "iteration": int(iteration),
        "model": model_state,
        "optimizer": optimizer_state,
        "sampler": sampler_state,
        "config_json": config.to_json(),
        "meta": meta.to_dict(),
        "metrics": {k: float(v) for k, v in (metrics or {}).items()},
        "progress": {k: float(v) for k, v in (progress or {}).items()},
        "world_size": int(world_size),
    }
    path = Path(path)
    had_one = path.is_file()
    # serialised in memory, then written by Python: torch's own writer, to a file or a
    # file object, turns a disk that fills midway (a short write, then ENOSPC) into a
    # RuntimeError ("unexpected pos ...") that never says the disk is full
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    try:
        with atomic_path(path) as tmp, tmp.open("wb") as fh:
            fh.write(buffer.getbuffer())
    except OutputError as exc:
        kept = "the last checkpoint is kept" if had_one else "no checkpoint was written yet"
        raise OutputError(f"{exc.message}; {kept}") from exc


def read_checkpoint(path: Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Load and validate a checkpoint with weights_only=True; CheckpointError if unusable."""
    file = checkpoint_path(path)
    if not file.is_file():
        raise CheckpointError("no checkpoint found (expected a run folder or a .pt file)", file)
    try:
        with warnings.catch_warnings():  # torch warns (two lines) on a foreign pickle
            warnings.simplefilter("ignore")
            payload = torch.load(file, map_location=map_location, weights_only=True)
    except Exception as exc:  # unpickling errors come in many types; all mean "not usable"
        # torch's own message suggests weights_only=False, which we never do: keep it out.
        raise CheckpointError(
            f"not a readable checkpoint: truncated, corrupt, or not written by `reloc train` "
            f"({type(exc).__name__})",
            file,
        ) from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError("not a reloc checkpoint", file)
    if payload.get("version") != VERSION:
        raise CheckpointError(
            f"checkpoint version {payload.get('version')} is not supported (expected {VERSION})",
            file,
        )
    if not isinstance(payload.get("meta", {}), dict):
        raise CheckpointError("checkpoint's meta is not a dictionary", file)
    missing = [k for k in _REQUIRED if k not in payload]
    missing += [f"meta.{k}" for k in _META_KEYS if k not in payload.get("meta", {})]
    if missing:
        raise CheckpointError(f"checkpoint lacks {', '.join(missing)}", file)
    try:
        payload["config"] = json.loads(payload["config_json"])
    except (TypeError, json.JSONDecodeError) as exc:
        raise CheckpointError("checkpoint's config is not valid JSON", file) from exc
    if not isinstance(payload["config"], dict):
        raise CheckpointError("checkpoint's config is not a JSON object", file)
    _check_numbers(payload, file)
    _check_finite(payload, file)
    return payload


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_numbers(payload: dict[str, Any], file: Path) -> None:
    """The counts and sizes a checkpoint holds, as `reloc train` writes them: a damaged
    or crafted value is one CheckpointError naming the file and the field, never a
    ZeroDivisionError in resume or a cv2 traceback in localize."""
    meta = payload["meta"]
    offset = meta.get("output_offset")
    rules: list[tuple[str, Any, bool, str]] = [
        ("iteration", payload["iteration"], _is_int(payload["iteration"])
         and payload["iteration"] >= 0, "a step count >= 0"),
        ("world_size", payload.get("world_size", 1), _is_int(payload.get("world_size", 1))
         and payload.get("world_size", 1) >= 1, "a process count >= 1"),
        ("meta.arch", meta["arch"], meta["arch"] in ARCHS, f"one of {', '.join(ARCHS)}"),
        ("meta.image_height", meta["image_height"], _is_int(meta["image_height"])
         and meta["image_height"] >= 8 and meta["image_height"] % 8 == 0,
         "a positive multiple of 8 (pixels)"),
        ("meta.image_width", meta["image_width"], _is_int(meta["image_width"])
         and meta["image_width"] >= 1, "a positive number of pixels"),
        ("meta.output_offset", offset, isinstance(offset, list | tuple) and len(offset) == 3
         and all(isinstance(v, int | float) and math.isfinite(v) for v in offset),
         "3 finite numbers (metres)"),
        ("meta.num_train_frames", meta["num_train_frames"], _is_int(meta["num_train_frames"])
         and meta["num_train_frames"] >= 0, "a frame count >= 0"),
        ("meta.scene_name", meta["scene_name"], isinstance(meta["scene_name"], str), "text"),
        ("meta.loss_spec", meta["loss_spec"], isinstance(meta["loss_spec"], str), "text"),
    ]  # fmt: skip
    for name, value, ok, expected in rules:
        if not ok:
            raise CheckpointError(
                f"checkpoint's {name} is {value!r}, expected {expected}: the file is damaged "
                "or was not written by `reloc train`",
                file,
            )
    progress = payload.get("progress") or {}
    for key, value in progress.items() if isinstance(progress, dict) else [("", progress)]:
        number = isinstance(value, int | float) and not math.isnan(value) and value >= 0
        if not number or (key == "train_seconds" and math.isinf(value)):
            raise CheckpointError(
                f"checkpoint's progress.{key} is {value!r}, expected a number >= 0: the "
                "file is damaged or was not written by `reloc train`",
                file,
            )


def _tensors(obj: Any, prefix: str) -> Iterator[tuple[str, torch.Tensor]]:
    if isinstance(obj, torch.Tensor):
        yield prefix, obj
    elif isinstance(obj, dict):
        for key, value in obj.items():
            yield from _tensors(value, f"{prefix}.{key}" if prefix else str(key))
    elif isinstance(obj, list | tuple):
        for i, value in enumerate(obj):
            yield from _tensors(value, f"{prefix}.{i}")


def _check_finite(payload: dict[str, Any], file: Path) -> None:
    """Weights and optimiser state must be finite: NaN weights localize nothing and
    resume into NaN losses. One CheckpointError naming the file and the first tensor."""
    for part in ("model", "optimizer"):
        for name, tensor in _tensors(payload.get(part), ""):
            if tensor.is_floating_point() and not bool(tensor.isfinite().all()):
                where = "weights hold" if part == "model" else "optimiser state holds"
                raise CheckpointError(
                    f"the checkpoint's {where} NaN or inf ({part} {name}): the run diverged "
                    "before this was saved; it cannot be used (train again, with a lower --lr)",
                    file,
                )


def mismatch_summary(net: torch.nn.Module, payload: dict[str, Any], exc: Exception) -> str:
    """Why a checkpoint's state_dict does not fit ``net``, in one line
    (``model.inference.state_mismatch``)."""
    return state_mismatch(net, payload.get("model"), exc)


def stored_config(path: Path) -> TrainConfig:
    """The TrainConfig a checkpoint was written with."""
    payload = read_checkpoint(path)
    return TrainConfig.from_dict(payload["config"])


def load_inference_model(path: Path, device: torch.device) -> InferenceModel:
    """Load a run folder or checkpoint file for localization.

    Raises CheckpointError when the file is missing, corrupt, of another version, or
    its weights do not fit the stored architecture.
    """
    file = checkpoint_path(path)
    payload = read_checkpoint(file, map_location="cpu")
    meta = RunMetadata.from_dict(payload["meta"])
    device = torch.device(device)
    net = load_network(meta.arch, meta.output_offset, payload["model"], device, file)
    return InferenceModel(
        net=net,
        image_height=meta.image_height,
        device=device,
        arch=meta.arch,
        image_width=meta.image_width,
        scene_name=meta.scene_name,
        loss_spec=meta.loss_spec,
        iteration=int(payload["iteration"]),
        config=payload["config"],
    )

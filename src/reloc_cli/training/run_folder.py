"""The run folder of ``reloc train``: one type that knows its layout (docs/run-folder.md).

::

    run/
      checkpoint.pt              the latest checkpoint (resume, localize)
      best.pt                    with --val-frames: the checkpoint of the best validation
      config.json                {"layout": 1, "config": ..., "meta": ..., "scene": ..., "result": ...}
      metrics.jsonl              one JSON object a line (training.metrics_log)
      curves.png                 the training curves (the CLI redraws it at each checkpoint)
      snapshots/iter-NNNNNNN.pt  with --keep-checkpoints: a copy of every checkpoint

``RunFolder(path)`` names these paths, finds the latest and best checkpoint and the
snapshots with their step numbers, and reads the metrics log and config.json; train,
localize, report, export, benchmarks/ and examples/ go through it instead of
spelling file names. Reading does not import torch.

``config.json``'s ``layout`` is the layout version (``LAYOUT_VERSION``); a file
without one was written before the version was recorded, in the same layout
(version 1). A folder of a newer layout is refused with a CheckpointError.
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from reloc_cli.atomic import write_text_atomic
from reloc_cli.errors import CheckpointError
from reloc_cli.training.config import TrainConfig
from reloc_cli.training.metrics_log import read_metrics

LAYOUT_VERSION = 1
CHECKPOINT_NAME = "checkpoint.pt"
BEST_NAME = "best.pt"
CONFIG_NAME = "config.json"
METRICS_NAME = "metrics.jsonl"
CURVES_NAME = "curves.png"
SNAPSHOT_DIR = "snapshots"
_SNAPSHOT = re.compile(r"iter-(\d+)\.pt")


@dataclass(frozen=True)
class RunMetadata:
    """Scene and model facts stored with every checkpoint (see the module docstring)."""

    arch: str
    image_height: int
    image_width: int
    output_offset: tuple[float, float, float]
    scene_name: str
    loss_spec: str
    num_train_frames: int

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["output_offset"] = [float(v) for v in self.output_offset]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RunMetadata:
        return cls(
            arch=str(d["arch"]),
            image_height=int(d["image_height"]),
            image_width=int(d["image_width"]),
            output_offset=tuple(float(v) for v in d["output_offset"]),  # type: ignore[arg-type]
            scene_name=str(d["scene_name"]),
            loss_spec=str(d["loss_spec"]),
            num_train_frames=int(d["num_train_frames"]),
        )


@dataclass(frozen=True)
class Snapshot:
    """A kept checkpoint: ``snapshots/iter-NNNNNNN.pt`` after ``iteration`` steps."""

    iteration: int
    path: Path


@dataclass(frozen=True)
class StoredRun:
    """What ``config.json`` holds: the TrainConfig and RunMetadata as dicts and, once
    training has returned, ``result`` (steps reached, seconds, loss terms, best
    validation). ``layout``: the folder's layout version. ``scene``: the record of the
    scene file trained on (``training.scene_record``; {} in runs older than it)."""

    layout: int
    config: dict[str, Any]
    meta: dict[str, Any]
    result: dict[str, Any]
    scene: dict[str, Any] = field(default_factory=dict)


def checkpoint_path(run_or_file: Path) -> Path:
    """``run/`` -> ``run/checkpoint.pt``; a file path (``best.pt``, a snapshot, any
    ``.pt``) is returned as is."""
    run_or_file = Path(run_or_file)
    return run_or_file / CHECKPOINT_NAME if run_or_file.is_dir() else run_or_file


def _member(name: str, doc: str) -> property:
    return property(lambda self: self.path / name, doc=f"``{name}``: {doc}.")


@dataclass(frozen=True)
class RunFolder:
    """A run folder (it need not exist yet): its paths and what it holds."""

    path: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "path", Path(self.path))

    @classmethod
    def of(cls, run_or_checkpoint: Path) -> RunFolder:
        """The run folder of a folder, of its ``checkpoint.pt`` / ``best.pt``, or of one
        of its snapshots (``run/snapshots/iter-N.pt`` -> ``run``)."""
        p = Path(run_or_checkpoint)
        if p.is_dir() or p.suffix != ".pt":
            return cls(p)
        if p.parent.name == SNAPSHOT_DIR and _SNAPSHOT.fullmatch(p.name):
            return cls(p.parent.parent)
        return cls(p.parent)

    # --- paths ---------------------------------------------------------------------------

    checkpoint = _member(CHECKPOINT_NAME, "the latest checkpoint")
    best = _member(BEST_NAME, "the checkpoint of the best validation")
    config_file = _member(CONFIG_NAME, "the config, metadata and result, as JSON")
    metrics_file = _member(METRICS_NAME, "the metrics log")
    curves_file = _member(CURVES_NAME, "the training curves (an image)")
    snapshot_dir = _member(SNAPSHOT_DIR, "the kept checkpoints")

    def snapshot_path(self, iteration: int) -> Path:
        return self.snapshot_dir / f"iter-{int(iteration):07d}.pt"

    # --- what it holds -------------------------------------------------------------------

    def has_checkpoint(self) -> bool:
        return self.checkpoint.is_file()

    def latest_checkpoint(self) -> Path | None:
        """``checkpoint.pt`` when there is one (it is rewritten at every checkpoint)."""
        return self.checkpoint if self.checkpoint.is_file() else None

    def best_checkpoint(self) -> Path | None:
        """``best.pt`` when validation has kept one, else None."""
        return self.best if self.best.is_file() else None

    def snapshots(self) -> list[Snapshot]:
        """The kept checkpoints, by step number (files of other names are passed over)."""
        if not self.snapshot_dir.is_dir():
            return []
        found = []
        for p in self.snapshot_dir.iterdir():
            m = _SNAPSHOT.fullmatch(p.name)
            if m and p.is_file():
                found.append(Snapshot(int(m.group(1)), p))
        return sorted(found, key=lambda s: s.iteration)

    def metrics(self) -> list[dict[str, Any]]:
        """Every complete line of ``metrics.jsonl`` (none when there is no log yet)."""
        return read_metrics(self.metrics_file)

    def last_training_metrics(self) -> dict[str, Any] | None:
        """The last logged line of training means (not a validation or event line)."""
        lines = [r for r in self.metrics() if "loss" in r and "wall_s" in r]
        return lines[-1] if lines else None

    def has_config(self) -> bool:
        return self.config_file.is_file()

    def stored(self) -> StoredRun:
        """``config.json`` read back; CheckpointError when it is missing, unreadable, not a
        run's, or of a newer layout."""
        file = self.config_file
        try:
            data = json.loads(file.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise CheckpointError(f"no {CONFIG_NAME} in the run folder", file) from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise CheckpointError(f"{CONFIG_NAME} is unreadable ({exc})", file) from exc
        if not isinstance(data, dict) or not isinstance(data.get("config"), dict):
            raise CheckpointError(f"not a run's {CONFIG_NAME} (no config)", file)
        layout = data.get("layout", 1)
        if not isinstance(layout, int) or layout > LAYOUT_VERSION:
            raise CheckpointError(
                f"run folder layout {layout!r} is not supported (this version reads "
                f"{LAYOUT_VERSION} and older)",
                file,
            )
        meta, result, scene = data.get("meta"), data.get("result"), data.get("scene")
        return StoredRun(
            layout,
            data["config"],
            meta if isinstance(meta, dict) else {},
            result if isinstance(result, dict) else {},
            scene if isinstance(scene, dict) else {},
        )

    def config(self) -> TrainConfig:
        """The TrainConfig of ``config.json``."""
        return TrainConfig.from_dict(self.stored().config)

    # --- writing (train) -----------------------------------------------------------------

    def write_config(
        self,
        config: TrainConfig,
        meta: RunMetadata,
        result: dict[str, Any] | None = None,
        distributed: dict[str, Any] | None = None,
        scene: dict[str, Any] | None = None,
    ) -> Path:
        """``config.json``, atomically: the layout version, the config and metadata, and
        (after training) what the run reached: ``result`` holds the iterations done,
        training seconds and the loss terms that were active with their weights and
        steps (``losses.terms.LossPlan``). ``distributed`` (data-parallel runs only):
        world_size, backend, batch_size_per_rank, global_batch_size. ``scene``: the
        record of the scene file (``training.scene_record.SceneRecord.to_dict``)."""
        content: dict[str, Any] = {
            "layout": LAYOUT_VERSION,
            "config": config.to_dict(),
            "meta": meta.to_dict(),
        }
        if scene is not None:
            content["scene"] = scene
        if distributed is not None:
            content["distributed"] = distributed
        if result is not None:
            content["result"] = result
        write_text_atomic(self.config_file, json.dumps(content, indent=2) + "\n")
        return self.config_file

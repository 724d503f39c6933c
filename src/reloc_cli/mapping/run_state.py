"""Shared state of one `reloc map` run (``mapping.pipeline``): the run, its kept frames."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from reloc_cli.data import map_dataset as D
from reloc_cli.errors import RelocError
from reloc_cli.progress import ProgressSink
from reloc_cli.stage_cache import StageCache

if TYPE_CHECKING:
    from reloc_cli.mapping.config import MapConfig

STAGES = ("frames", "features", "matching", "mapping", "register", "undistort", "write")
STAGE_LABELS = {"scan": "scan video", "register": "register test"}
"""Progress labels of the tasks whose name alone would not say what they do."""
STAGES_FILE = "stages.json"


class MapError(RelocError):
    """The reconstruction is unusable (too few frames registered)."""


@dataclass
class KeptFrame:
    """A kept frame: its name in the dataset and where it came from."""

    name: str
    source: str  # source frame number (video) or input file name (folder)
    timestamp_s: float | None
    sharpness: float | None


class MapRun:
    """Shared state of one map run: paths, the stage cache, timings."""

    def __init__(self, config: MapConfig, progress: ProgressSink):
        self.config = config
        self.out = Path(config.out)
        self.work = self.out / D.WORK_DIR
        self.frames_dir = self.work / "frames"
        self.db = self.work / "database.db"
        self.progress = progress
        self.seconds: dict[str, float] = {}
        self.cpu_seconds: dict[str, float] = {}
        self.reused: list[str] = []
        self.messages: list[str] = []
        self.cache: StageCache | None = None

    @contextmanager
    def timed(self, stage: str) -> Iterator[None]:
        """Wall and CPU seconds of a stage (CPU: all threads of this process)."""
        t0, c0 = time.perf_counter(), time.process_time()
        yield
        self.seconds[stage] = time.perf_counter() - t0
        self.cpu_seconds[stage] = time.process_time() - c0

    def report(self, stage: str, done: int, total: int) -> None:
        """``done`` of ``total`` units of ``stage`` (total 0: not known yet)."""
        label = {"label": STAGE_LABELS[stage]} if stage in STAGE_LABELS else {}
        self.progress.update(stage, done=done, total=total or None, **label)

    @property
    def camera_model(self) -> str:
        """The COLMAP camera model: PINHOLE for a known calibration, else --camera-model."""
        return "PINHOLE" if self.config.known_calibration else self.config.camera_model

    def stage_cache(self) -> StageCache:
        """The run's stage cache (``map_scene`` opens it before the first stage)."""
        if self.cache is None:
            raise RuntimeError("the map's stage cache is opened before any stage runs")
        return self.cache

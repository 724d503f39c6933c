"""What `reloc localize` takes from the scene the run was trained on when no flag says
otherwise (the run's config.json ``scene``: ``training.scene_record``).

- Loose images without ``--focal`` / ``--K`` / ``--camera``: the camera of the
  run's dataset (a `reloc map` dataset's cameras: the images are undistorted as
  the map's were; another dataset's: the intrinsics its training frames share,
  for images of their size).
- Refinement references for loose images without ``--references``: the run's
  scene file. Moved or changed since training: one line saying so and which flag
  points to a scene file.
- ``--scene`` of another scene than the run's (other frames, not only another
  file): refused, naming both, unless ``--other-scene``.

A checkpoint without its run folder's config.json (or one older than the record)
has no scene: every value then comes from the flags, as before.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from reloc_cli.errors import CheckpointError, ConfigError, InputError
from reloc_cli.mapping.camera import MapCamera
from reloc_cli.scene.io import load_scene
from reloc_cli.training.run_folder import RunFolder, checkpoint_path
from reloc_cli.training.scene_record import SceneRecord, frames_digest


@dataclass(frozen=True)
class RunScene:
    """The run's scene record (None: the run recorded none) and the config.json it is in."""

    record: SceneRecord | None
    config_file: Path | None = None

    @property
    def cameras(self) -> list[MapCamera]:
        """A `reloc map` dataset's cameras, as the run recorded them ([] otherwise)."""
        if self.record is None:
            return []
        try:
            return [MapCamera.from_dict(d) for d in self.record.cameras]
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(
                f"the run's scene record has no valid cameras ({exc})", self.config_file
            ) from None

    def describe(self) -> str:
        if self.record is None:
            return "none"
        return f"{self.record.path} (scene {self.record.name!r})"


NO_SCENE = RunScene(None)


def read_run_scene(model: Path | None) -> RunScene:
    """The record in the config.json beside ``model`` (a run folder or a checkpoint)."""
    if model is None:
        return NO_SCENE
    folder = RunFolder.of(checkpoint_path(Path(model)))
    if not folder.has_config():
        return NO_SCENE
    try:
        stored = folder.stored()
    except CheckpointError:
        return NO_SCENE  # the checkpoint loader says what is wrong with the run itself
    if not stored.scene:
        return RunScene(None, folder.config_file)
    try:
        return RunScene(SceneRecord.from_dict(stored.scene), folder.config_file)
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(
            f"config.json's scene record is unreadable ({exc})", folder.config_file
        ) from None


def check_scene_flag(run: RunScene, scene_path: Path | None, other_scene: bool) -> None:
    """``--scene`` must be the run's scene: the same file, a copy of it, or a scene of
    the same frames (re-prepared); otherwise a ConfigError naming both."""
    record = run.record
    if record is None or scene_path is None or other_scene:
        return
    if record.state_of(Path(scene_path)) == "same":
        return
    scene = load_scene(scene_path)
    if frames_digest(scene) == record.frames_digest:
        return
    raise ConfigError(
        f"--scene {scene_path} (scene {scene.name!r}) is not the scene this model was "
        f"trained on: {run.describe()}, recorded in {run.config_file}; pass that scene, or "
        "--other-scene to localize this one anyway"
    )


def run_references(run: RunScene) -> Path | None:
    """The run's scene file, to refine loose images' poses with; an InputError naming
    the flag when it was moved or changed since training. None without a record."""
    record = run.record
    if record is None:
        return None
    state = record.state_of()
    if state == "same":
        return record.path
    what = (
        "is not there (moved or deleted)"
        if state == "missing"
        else "has changed since training (size, time and checksum differ)"
    )
    raise InputError(
        f"the scene file this model was trained on {what} (recorded in {run.config_file}): "
        "pass --references SCENE to refine with a scene file, or --no-photometric",
        record.path,
    )

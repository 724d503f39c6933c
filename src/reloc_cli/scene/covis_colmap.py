"""``--covis colmap``: tracks from COLMAP with the known intrinsics and poses.

Training frames only, in four stages:

1. ``features``: SIFT (CPU) with the known intrinsics, into ``database.db``;
2. ``matches``: pairs (sequential / spatial / exhaustive) matched and verified;
3. ``triangulation``: COLMAP's point triangulator with the poses held fixed,
   two-view tracks kept, into ``model/``;
4. ``export``: the model's tracks, indexed by the scene's frames.

Stages 1-3 are resumable, each on its own: ``fingerprint.json`` keeps a digest of
each stage's inputs and options (a stage's digest includes the one before it),
and whether it finished. A finished stage with the same digest is skipped; an
interrupted one is run again over what it left (COLMAP skips images and pairs it
already has); a stage whose inputs changed starts from clean (new features clear
the whole work folder, new matching options clear the matches).
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TypeVar

import numpy as np
import pycolmap

from reloc_cli.data.frame import Frame
from reloc_cli.errors import InputError, OutputError
from reloc_cli.outputs import check_free_space, free_bytes, megabytes
from reloc_cli.scene import colmap_steps as steps
from reloc_cli.scene.colmap_steps import ProgressFn
from reloc_cli.scene.covis_model import tracks_from_reconstruction
from reloc_cli.scene.options import ColmapOptions
from reloc_cli.scene.tracks import Tracks
from reloc_cli.stage_cache import StageCache as _Fingerprints
from reloc_cli.stage_cache import digest as _digest
from reloc_cli.stage_cache import file_stamp as _file_stamp

DATABASE = "database.db"
MODEL = "model"
PAIRS = "pairs.txt"
FINGERPRINT = "fingerprint.json"

NO_SPACE_HINT = "free some space, or pass --workdir on another disk"
FULL_BYTES = 16 * 2**20
"""Less free than this after COLMAP failed: the disk filled up."""

TOO_FEW_VIEWS = "co-visibility needs two or more training views"

T = TypeVar("T")


@dataclass
class ColmapResult:
    """Tracks plus what the run did (for the summary and the provenance)."""

    tracks: Tracks
    messages: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    reused: list[str] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)


class _WorkFolder:
    """The work folder of one run: its files, the fingerprints, and each stage's time and reuse."""

    def __init__(self, workdir: Path, overwrite: bool, progress: ProgressFn | None):
        self.workdir = workdir
        self.database = workdir / DATABASE
        self.model = workdir / MODEL
        self.pairs = workdir / PAIRS
        workdir.mkdir(parents=True, exist_ok=True)
        if overwrite:
            self.clear()
        self.fingerprints = _Fingerprints(workdir / FINGERPRINT)
        self.progress = progress
        self.seconds: dict[str, float] = {}
        self.reused: list[str] = []

    def clear(self) -> None:
        """Remove the database, the model and the fingerprints."""
        self.database.unlink(missing_ok=True)
        (self.workdir / FINGERPRINT).unlink(missing_ok=True)
        shutil.rmtree(self.model, ignore_errors=True)
        self.fingerprints = _Fingerprints(self.workdir / FINGERPRINT)

    def run_stage(
        self,
        name: str,
        digest: str,
        output_present: bool,
        run: Callable[[], T],
        inputs_changed: Callable[[], None] = lambda: None,
    ) -> T | None:
        """Run stage ``name`` unless it finished with this ``digest`` and left its output.

        ``inputs_changed`` runs first where the stage last ran with other inputs.
        The fingerprint is marked unfinished before ``run`` and finished after, so a
        stage that is interrupted runs again. Returns what ``run`` returned, or None
        where the stage was reused (then listed in ``reused``).
        """
        if self.fingerprints.is_done(name, digest) and output_present:
            self.reused.append(name)
            return None
        if not self.fingerprints.same_inputs(name, digest):
            inputs_changed()
        self.fingerprints.mark(name, digest, done=False)
        out = run()
        self.fingerprints.mark(name, digest, done=True)
        return out


@dataclass(frozen=True)
class _TrainingImages:
    """The training frames as COLMAP sees them: names relative to ``root``."""

    frames: list[Frame]
    """The scene's full frame list; track frame indices refer to it."""
    root: Path
    frame_of_name: dict[str, int]
    """COLMAP image name -> index into ``frames``."""

    @classmethod
    def of(cls, frames: list[Frame], train: list[int]) -> _TrainingImages:
        root = steps.image_root([frames[i] for i in train])
        frame_of_name = {steps.colmap_name(frames[i], root): i for i in train}
        if len(frame_of_name) != len(train):
            raise InputError("two training frames share one image file", root)
        return cls(frames, root, frame_of_name)

    @property
    def train_frames(self) -> list[Frame]:
        return [self.frames[i] for i in self.frame_of_name.values()]


@dataclass(frozen=True)
class _Features:
    digest: str
    ids: dict[str, tuple[int, int]]
    """COLMAP image name -> (image id, number of keypoints)."""
    frame_of_image: dict[int, Frame]
    messages: list[str]
    counts: dict[str, int]


@dataclass(frozen=True)
class _Matches:
    digest: str
    counts: dict[str, int]


@dataclass(frozen=True)
class _Triangulation:
    reconstruction: pycolmap.Reconstruction
    counts: dict[str, int]


def colmap_tracks(
    frames: list[Frame],
    workdir: Path,
    options: ColmapOptions = ColmapOptions(),
    overwrite: bool = False,
    progress: ProgressFn | None = None,
) -> ColmapResult:
    """Run (or reuse) the COLMAP stages on the training frames and return their tracks.

    ``frames`` is the scene's full frame list; track frame indices refer to it.
    With fewer than two training frames nothing runs and the result says why.
    """
    train = [i for i, f in enumerate(frames) if f.split == "train"]
    if len(train) < 2:
        return ColmapResult(
            Tracks.empty(), [f"{TOO_FEW_VIEWS}; found {len(train)}: co-visibility left empty"]
        )
    if options.matcher not in steps.MATCHERS:
        raise ValueError(f"unknown matcher {options.matcher!r}")
    with steps.colmap_log_level():  # COLMAP logs every image at INFO
        work = _WorkFolder(Path(workdir), overwrite, progress)
        images = _TrainingImages.of(frames, train)
        try:
            features = _features(work, images, options)
            matches = _matches(work, images, features, options)
            triangulation = _triangulation(work, images, features, matches, options)
        except RuntimeError as exc:  # pycolmap's words for a failed write
            free = free_bytes(work.workdir)
            if free is None or free > FULL_BYTES:
                raise
            raise OutputError(
                f"no space left on {work.workdir} (COLMAP's work folder, "
                f"{megabytes(free)} free): {NO_SPACE_HINT}"
            ) from exc
        return _export(work, images, features, matches, triangulation)


def _features(work: _WorkFolder, images: _TrainingImages, options: ColmapOptions) -> _Features:
    """Stage 1: SIFT into the database; new inputs clear the whole work folder."""
    t0 = time.perf_counter()
    train_frames, root = images.train_frames, images.root
    natives = [steps.native_camera(f) for f in train_frames]
    digest = _digest(
        {
            "version": pycolmap.__version__,
            "root": str(root),
            "images": [
                [
                    steps.colmap_name(f, root),
                    f.width,
                    f.height,
                    f.K.tolist(),
                    _file_stamp(f.image_path),
                ]
                for f in train_frames
            ],
            "max_num_features": options.max_num_features,
            "first_octave": options.first_octave,
            **({"peak_threshold": options.peak_threshold} if options.peak_threshold else {}),
        }
    )

    def run() -> None:  # a full disk aborts COLMAP (SIGABRT): the space is checked first
        have = work.database.stat().st_size if work.database.is_file() else 0
        need = steps.database_bytes(len(train_frames), options) - have
        check_free_space(work.workdir, need, "COLMAP's database", NO_SPACE_HINT)
        steps.extract(work.database, root, train_frames, natives, options, work.progress)

    work.run_stage("extract", digest, work.database.is_file(), run, inputs_changed=work.clear)
    work.seconds["extract"] = time.perf_counter() - t0

    ids = steps.image_ids(work.database)
    names = images.frame_of_name
    missing = [name for name in names if name not in ids]
    if missing:
        raise InputError(
            f"COLMAP could not read {len(missing)} training image(s) (unreadable, or its size "
            "differs from the frame's width/height)",
            root / missing[0],
        )
    messages = []
    no_features = [name for name in names if ids[name][1] == 0]
    if no_features:
        messages.append(
            f"SIFT found no keypoints in {len(no_features)} training frame(s) (e.g. {no_features[0]}): "
            f"they keep empty co-visibility ({TOO_FEW_VIEWS})"
        )
    return _Features(
        digest,
        ids,
        frame_of_image={ids[name][0]: images.frames[i] for name, i in names.items()},
        messages=messages,
        counts={"sift_keypoints": sum(ids[name][1] for name in names)},
    )


def _matches(
    work: _WorkFolder, images: _TrainingImages, features: _Features, options: ColmapOptions
) -> _Matches:
    """Stage 2: pairs matched and verified; new inputs clear the earlier matches."""
    t0 = time.perf_counter()
    kinds = steps.resolve_matchers(options, len(images.frame_of_name))
    positions = {
        name: np.round(images.frames[i].world_from_cam[:3, 3], 6).tolist()
        for name, i in images.frame_of_name.items()
    }
    digest = _digest(
        {
            "extract": features.digest,
            "kinds": kinds,
            "options": {k: v for k, v in asdict(options).items() if k != "num_threads"},
            "positions": positions if "spatial" in kinds else None,
        }
    )

    def clear_matches() -> None:
        with steps.database(work.database) as db:
            db.clear_matches()
            db.clear_two_view_geometries()

    def run() -> None:
        steps.write_pose_priors(work.database, features.frame_of_image)
        pairs = steps.image_pairs(work.database, kinds, options)
        need = steps.matches_bytes(len(pairs))
        check_free_space(work.workdir, need, "COLMAP's matches", NO_SPACE_HINT)
        names = {image_id: name for name, (image_id, _) in features.ids.items()}
        steps.match(work.database, pairs, names, work.pairs, options, work.progress)

    work.run_stage("match", digest, True, run, inputs_changed=clear_matches)
    work.seconds["match"] = time.perf_counter() - t0
    with steps.database(work.database) as db:
        matched = int(db.num_matched_image_pairs())
        # num_verified_image_pairs() also counts pairs verified with zero inliers.
        _, geometries = db.read_two_view_geometries()
        verified = sum(len(g.inlier_matches) > 0 for g in geometries)
    return _Matches(digest, {"matched_pairs": matched, "verified_pairs": verified})


def _triangulation(
    work: _WorkFolder,
    images: _TrainingImages,
    features: _Features,
    matches: _Matches,
    options: ColmapOptions,
) -> _Triangulation:
    """Stage 3: points triangulated with the poses fixed, into ``model/`` (rebuilt whole)."""
    t0 = time.perf_counter()
    digest = _digest(
        {
            "match": matches.digest,
            "world_from_cam": {
                n: images.frames[i].world_from_cam.tolist() for n, i in images.frame_of_name.items()
            },
            "min_angle": options.min_tri_angle_deg,
        }
    )

    def run() -> pycolmap.Reconstruction:
        shutil.rmtree(work.model, ignore_errors=True)
        if work.progress:
            work.progress("triangulate", 0, 1)
        return steps.triangulate(
            work.database, images.root, work.model, features.frame_of_image, options
        )

    present = (work.model / "points3D.bin").is_file()
    reconstruction = work.run_stage("triangulate", digest, present, run)
    if reconstruction is None:  # reused
        reconstruction = pycolmap.Reconstruction(work.model)
    if work.progress:
        work.progress("triangulate", 1, 1)
    work.seconds["triangulate"] = time.perf_counter() - t0
    return _Triangulation(reconstruction, {"points3D": int(reconstruction.num_points3D())})


def _export(
    work: _WorkFolder,
    images: _TrainingImages,
    features: _Features,
    matches: _Matches,
    triangulation: _Triangulation,
) -> ColmapResult:
    """Stage 4: the model's tracks, indexed by the scene's frames, and what the run did."""
    frame_index = {
        image_id: int(images.frame_of_name[name])
        for name, (image_id, _) in features.ids.items()
        if name in images.frame_of_name
    }
    tracks = tracks_from_reconstruction(triangulation.reconstruction, frame_index)
    messages = list(features.messages)
    if triangulation.counts["points3D"] == 0:
        messages.append(
            "COLMAP triangulated no points: co-visibility is empty (too little texture or overlap?)"
        )
    return ColmapResult(
        tracks,
        messages,
        seconds=dict(work.seconds),
        reused=list(work.reused),
        counts={**features.counts, **matches.counts, **triangulation.counts},
    )

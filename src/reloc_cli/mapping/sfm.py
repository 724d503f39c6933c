"""The pycolmap stages of `reloc map`: cameras, SIFT, matching, mapping, undistortion.

reloc writes no structure-from-motion of its own: every step here is one or a
few pycolmap calls over a COLMAP database in the map's work folder. Each step
can be re-run on a database an interrupted run left behind: COLMAP skips
images that already have keypoints and pairs that are already matched.

Cameras: images are imported into the database first (one shared camera per
group, or one per image), then each camera's prior is set (``--focal``, or
the EXIF focal, or COLMAP's default of 1.2 x the longer side), then SIFT runs
on the imported images and keeps their cameras.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import pycolmap

from reloc_cli.errors import InputError
from reloc_cli.mapping import retrieval
from reloc_cli.mapping.camera import undistort_options
from reloc_cli.mapping.config import MAPPERS, SMALL_IMAGE_PIXELS, SfmOptions
from reloc_cli.scene import colmap_steps

ProgressFn = Callable[[str, int, int], None]

EXTRACT_CHUNK = colmap_steps.EXTRACT_CHUNK
DEFAULT_FOCAL_FACTOR = 1.2
"""COLMAP's focal prior without EXIF: 1.2 x the longer image side."""


@dataclass(frozen=True)
class CameraPrior:
    """One camera to create: its images (names in the database), size and focal prior;
    ``params``: a known PINHOLE calibration (fx, fy, cx, cy in COLMAP's pixels), or None."""

    names: tuple[str, ...]
    width: int
    height: int
    focal: float
    focal_known: bool
    params: tuple[float, float, float, float] | None = None

    def camera(self, camera_id: int, camera_model: str):
        """The pycolmap camera this prior gives."""
        if self.params is not None:
            camera = pycolmap.Camera.create_from_model_name(
                camera_id, "PINHOLE", self.focal, self.width, self.height
            )
            camera.params = list(self.params)
        else:
            camera = pycolmap.Camera.create_from_model_name(
                camera_id, camera_model, self.focal, self.width, self.height
            )
        camera.has_prior_focal_length = self.focal_known
        return camera


def image_records(db_path: Path) -> dict[str, tuple[int, int, int]]:
    """name -> (image_id, camera_id, keypoints) from the database."""
    db = pycolmap.Database.open(db_path)
    try:
        return {
            im.name: (
                int(im.image_id),
                int(im.camera_id),
                int(db.num_keypoints_for_image(im.image_id)),
            )
            for im in db.read_all_images()
        }
    finally:
        db.close()


def import_images(
    db_path: Path, image_dir: Path, priors: Sequence[CameraPrior], camera_model: str
) -> None:
    """Add the images to the database, one shared camera per prior, with the prior's focal.

    Images already in the database are skipped; their cameras get the prior again.
    A prior whose images are partly in the database (an import that was killed)
    adds the rest to the camera those hold, so a resumed run still has one camera
    per prior (a second camera would get its own focal in bundle adjustment).
    """
    pycolmap.Database.open(db_path).close()  # creates the file
    known = image_records(db_path)
    for prior in priors:
        new = [n for n in prior.names if n not in known]
        if not new:
            continue
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = camera_model
        held = sorted({known[n][1] for n in prior.names if n in known})
        if len(held) > 1:
            raise InputError(
                f"{db_path}: the images of one camera are spread over cameras {held}; "
                "delete the map's work folder and run again"
            )
        if held:
            reader.existing_camera_id = held[0]
        pycolmap.import_images(db_path, image_dir, pycolmap.CameraMode.SINGLE, list(new), reader)
    records = image_records(db_path)
    db = pycolmap.Database.open(db_path)
    try:
        cameras = {int(c.camera_id): c for c in db.read_all_cameras()}
        for prior in priors:
            for camera_id in sorted({records[n][1] for n in prior.names}):
                camera = cameras[camera_id]
                fresh = prior.camera(camera_id, camera_model)
                if list(camera.params) != list(fresh.params) or camera.has_prior_focal_length != (
                    prior.focal_known
                ):
                    db.update_camera(fresh)
    finally:
        db.close()


def first_octave(options: SfmOptions, width: int, height: int) -> int:
    """--first-octave, or by default -1 for frames under SMALL_IMAGE_PIXELS (as prepare)."""
    if options.first_octave is not None:
        return int(options.first_octave)
    return -1 if width * height < SMALL_IMAGE_PIXELS else 0


def extract(
    db_path: Path,
    image_dir: Path,
    names: Sequence[str],
    options: SfmOptions,
    octave: int,
    progress: ProgressFn | None = None,
) -> None:
    """SIFT on the CPU for the imported images, in chunks (a live bar; resumable)."""
    extraction = colmap_steps.sift_options(options.num_threads, options.max_num_features)
    extraction.sift.first_octave = octave
    records = image_records(db_path)
    todo = [n for n in names if records[n][2] == 0]
    done = len(names) - len(todo)
    if progress:
        progress("features", done, len(names))
    for start in range(0, len(todo), EXTRACT_CHUNK):
        chunk = todo[start : start + EXTRACT_CHUNK]
        pycolmap.extract_features(
            db_path,
            image_dir,
            image_names=chunk,
            camera_mode=pycolmap.CameraMode.PER_IMAGE,  # unused: the images exist
            extraction_options=extraction,
            device=pycolmap.Device.cpu,
        )
        done += len(chunk)
        if progress:
            progress("features", done, len(names))


def resolve_matcher(options: SfmOptions, is_video: bool, num_images: int) -> str:
    if options.matcher != "auto":
        return options.matcher
    if num_images <= options.exhaustive_max_images:
        return "exhaustive"
    return "sequential"


def image_pairs(db_path: Path, matcher: str, options: SfmOptions) -> list[tuple[int, int]]:
    """The pairs to match, sorted, (id1 < id2): COLMAP's pair generators over the database
    (its images in time or name order), and with sequential matching each image's
    ``options.retrieval`` most similar ones (``mapping.retrieval``)."""
    db = pycolmap.Database.open(db_path)
    try:
        if matcher == "exhaustive":
            generator = pycolmap.ExhaustivePairGenerator(pycolmap.ExhaustivePairingOptions(), db)
        else:
            pairing = pycolmap.SequentialPairingOptions(
                overlap=options.overlap, quadratic_overlap=True
            )
            pairing.num_threads = options.num_threads
            if options.vocab_tree is not None:
                pairing.loop_detection = True
                pairing.vocab_tree_path = str(options.vocab_tree)
            generator = pycolmap.SequentialPairGenerator(pairing, db)
        pairs = {
            (min(int(a), int(b)), max(int(a), int(b))) for a, b in generator.all_pairs() if a != b
        }
        ids = sorted(int(im.image_id) for im in db.read_all_images())
    finally:
        db.close()
    if matcher == "sequential" and options.retrieval > 0:
        similar = retrieval.most_similar(
            retrieval.database_descriptors(db_path, ids), options.retrieval, seed=options.seed
        )
        for i, row in enumerate(similar):
            pairs.update((min(ids[i], ids[j]), max(ids[i], ids[j])) for j in row)
    return sorted(pairs)


def match(
    db_path: Path,
    pairs: list[tuple[int, int]],
    pairs_file: Path,
    options: SfmOptions,
    progress: ProgressFn | None = None,
) -> None:
    """Match and verify the pairs (prepare's chunked matcher; COLMAP skips pairs it has)."""
    names = {image_id: name for name, (image_id, _, _) in image_records(db_path).items()}
    colmap_options = colmap_steps.ColmapOptions(num_threads=options.num_threads)

    def report(_stage: str, done: int, total: int) -> None:
        if progress:
            progress("matching", done, total)

    report("matching", 0, len(pairs))
    colmap_steps.match(db_path, pairs, names, pairs_file, colmap_options, report)


def verified_pairs(db_path: Path) -> int:
    db = pycolmap.Database.open(db_path)
    try:
        _, geometries = db.read_two_view_geometries()
        return sum(len(g.inlier_matches) > 0 for g in geometries)
    finally:
        db.close()


def _incremental_options(options: SfmOptions) -> pycolmap.IncrementalPipelineOptions:
    pipeline = pycolmap.IncrementalPipelineOptions()
    pipeline.num_threads = options.num_threads
    pipeline.random_seed = options.seed
    pipeline.mapper.num_threads = options.num_threads
    pipeline.mapper.random_seed = options.seed
    pipeline.ba_refine_focal_length = options.refine_focal
    pipeline.mapper.abs_pose_refine_focal_length = options.refine_focal
    # Bridges over the gaps the test blocks leave in a sequence (and weak stretches of a
    # walk): COLMAP's defaults are 100 initial inliers, 30 per new image, an initial
    # triangulation angle of 16 degrees and models of at least 10 images.
    pipeline.mapper.init_min_num_inliers = 50
    pipeline.mapper.abs_pose_min_num_inliers = 15
    pipeline.mapper.init_min_tri_angle = 4.0
    pipeline.min_model_size = 5
    return pipeline


def _global_options(options: SfmOptions) -> pycolmap.GlobalPipelineOptions:
    pipeline = pycolmap.GlobalPipelineOptions()
    pipeline.num_threads = options.num_threads
    pipeline.random_seed = options.seed
    pipeline.mapper.num_threads = options.num_threads
    pipeline.mapper.random_seed = options.seed
    pipeline.mapper.bundle_adjustment.refine_focal_length = options.refine_focal
    return pipeline


def reconstruct(
    db_path: Path,
    image_dir: Path,
    out_dir: Path,
    options: SfmOptions,
    num_images: int,
    progress: ProgressFn | None = None,
    mapper: str | None = None,
) -> list[pycolmap.Reconstruction]:
    """Every model ``mapper`` (default ``options.mapper``; not "auto") found, largest
    (most registered images) first.

    incremental: COLMAP's, with registration thresholds relaxed to bridge gaps
    (``_incremental_options``).
    global: GLOMAP; without a known focal the focal lengths are first estimated
    from the fundamental matrices (``calibrate_view_graph``), which its rotation
    averaging needs (without it, a focal prior 46% off gave a mirrored map on a
    synthetic loop; with it, 0.7 cm / 0.4° there).
    """
    mapper = mapper or options.mapper
    level = pycolmap.logging.minloglevel  # a mapper may reset it
    out_dir.mkdir(parents=True, exist_ok=True)
    if progress:
        progress("mapping", 0, num_images)
    if mapper == "incremental":
        registered = [0]

        def next_image() -> None:
            registered[0] += 1
            if progress:
                progress("mapping", min(registered[0], num_images), num_images)

        models = pycolmap.incremental_mapping(
            db_path,
            image_dir,
            out_dir,
            options=_incremental_options(options),
            next_image_callback=next_image,
        )
    elif mapper == "global":
        # On a copy: view-graph calibration rewrites cameras and two-view geometries,
        # which must not leak into a later incremental run on the same database.
        work_db = out_dir / "database-global.db"
        shutil.copyfile(db_path, work_db)
        if options.refine_focal:
            calibration = pycolmap.ViewGraphCalibrationOptions()
            calibration.random_seed = options.seed
            pycolmap.calibrate_view_graph(work_db, calibration)
        models = pycolmap.global_mapping(
            work_db, image_dir, out_dir, options=_global_options(options)
        )
    else:
        raise ValueError(f"unknown mapper {mapper!r}; valid: {', '.join(MAPPERS)}")
    pycolmap.logging.minloglevel = level
    if progress:
        progress("mapping", num_images, num_images)
    return sorted(models.values(), key=lambda r: -r.num_reg_images())


def undistort(model_dir: Path, image_dir: Path, out_dir: Path, options: SfmOptions) -> None:
    """pycolmap's image undistorter: out_dir/images (PINHOLE images) and out_dir/sparse."""
    out_dir.mkdir(parents=True, exist_ok=True)
    pycolmap.undistort_images(
        out_dir,
        model_dir,
        image_dir,
        output_type="COLMAP",
        undistort_options=undistort_options(),
        num_threads=options.num_threads,
    )

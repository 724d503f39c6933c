"""The COLMAP steps behind ``--covis colmap``, each a small function over a database.

Pixel convention: COLMAP puts the centre of the top-left pixel at (0.5, 0.5);
we put it at (0, 0) (docs/conventions.md). So cameras are written with
cx + 0.5, cy + 0.5 and keypoints are read back with 0.5 subtracted, which keeps
the geometry exact in both conventions.

pycolmap 4.x pitfalls handled here: image ids come from the
database (it numbers images out of name order); spatial matching needs pose
priors in the database; the output folder of triangulation must exist.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap

from reloc_cli.data.files import image_size
from reloc_cli.data.frame import Frame
from reloc_cli.geometry import camera_center, invert_rigid, scale_intrinsics
from reloc_cli.scene.options import MATCHERS, ColmapOptions

ProgressFn = Callable[[str, int, int], None]
"""progress(stage, done, total): called as a stage advances."""

COLMAP_PIXEL_OFFSET = 0.5
"""COLMAP pixel coordinate minus ours."""

UPSAMPLE_BELOW_PIXELS = 640 * 480
"""With first_octave=None, SIFT upsamples images with fewer pixels than this: below
it octave 0 leaves too few keypoints, above it octave -1 costs more time than its
extra keypoints are worth (docs/results.md, "Speed", "Prepare")."""

EXTRACT_CHUNK = 16
"""Images per extract_features call: enough to amortise its start-up, small enough for a live bar."""


COLMAP_ERRORS_ONLY = 2
COLMAP_SILENT = 3
"""glog levels for ``colmap_log_level``: 2 keeps COLMAP's ERROR lines, 3 only FATAL
(where reloc words every failure itself, e.g. a map that does not register)."""


@contextmanager
def colmap_log_level(level: int = COLMAP_ERRORS_ONLY) -> Iterator[None]:
    """COLMAP's log (glog, straight to stderr) below ``level`` silenced inside the block:
    COLMAP logs every image at INFO, and a failure it reports as ERROR lines before
    reloc's own one line."""
    previous = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = max(level, previous)
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = previous


@contextmanager
def database(path: Path) -> Iterator[pycolmap.Database]:
    """The COLMAP database at ``path`` (created if missing), closed however the block ends."""
    db = pycolmap.Database.open(str(path))
    try:
        yield db
    finally:
        db.close()


def resolve_matchers(options: ColmapOptions, num_frames: int) -> list[str]:
    """The concrete pair generators for ``options.matcher``."""
    if options.matcher == "auto":
        return (
            ["exhaustive"]
            if num_frames <= options.exhaustive_max_frames
            else ["sequential", "spatial"]
        )
    return [options.matcher]


def image_root(frames: Sequence[Frame]) -> Path:
    """The deepest folder holding every image: COLMAP names images relative to it."""
    parents = {str(Path(f.image_path).absolute().parent) for f in frames}
    return Path(os.path.commonpath(sorted(parents)))


def colmap_name(frame: Frame, root: Path) -> str:
    return Path(frame.image_path).absolute().relative_to(root).as_posix()


@dataclass(frozen=True)
class NativeCamera:
    """A frame's camera at the size of its image file (readers may describe a resized image)."""

    width: int
    height: int
    K: np.ndarray

    @property
    def key(self) -> tuple:
        K = self.K
        return (
            self.width,
            self.height,
            *(round(float(v), 6) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2])),
        )

    def colmap_params(self) -> list[float]:
        K, off = self.K, COLMAP_PIXEL_OFFSET
        return [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]) + off, float(K[1, 2]) + off]

    def scale_to_frame(self, frame: Frame) -> tuple[float, float]:
        """(sx, sy) mapping this camera's pixels to the frame's (COLMAP coordinates scale)."""
        return frame.width / self.width, frame.height / self.height


def native_camera(frame: Frame) -> NativeCamera:
    """The camera of the image file as stored (K rescaled when the frame is resized)."""
    width, height = image_size(Path(frame.image_path))
    if (width, height) == (frame.width, frame.height):
        return NativeCamera(width, height, np.asarray(frame.K, np.float64))
    K = scale_intrinsics(frame.K, width / frame.width, height / frame.height)
    return NativeCamera(width, height, K)


def ensure_cameras(db_path: Path, cameras: Sequence[NativeCamera]) -> dict[tuple, int]:
    """One PINHOLE camera per distinct (size, K); reuses those already in the database."""
    with database(db_path) as db:
        ids: dict[tuple, int] = {}
        for cam in db.read_all_cameras():
            params = np.asarray(cam.params) - [0, 0, COLMAP_PIXEL_OFFSET, COLMAP_PIXEL_OFFSET]
            K = np.array([[params[0], 0, params[2]], [0, params[1], params[3]], [0, 0, 1]])
            ids[NativeCamera(cam.width, cam.height, K).key] = int(cam.camera_id)
        for native in cameras:
            if native.key not in ids:
                camera = pycolmap.Camera(
                    model="PINHOLE",
                    width=native.width,
                    height=native.height,
                    params=native.colmap_params(),
                )
                ids[native.key] = int(db.write_camera(camera))
        return ids


def first_octave(options: ColmapOptions, pixels: int) -> int:
    if options.first_octave is not None:
        return options.first_octave
    return -1 if pixels < UPSAMPLE_BELOW_PIXELS else 0


def sift_options(
    num_threads: int, max_num_features: int, peak_threshold: float | None = None
) -> pycolmap.FeatureExtractionOptions:
    """COLMAP's SIFT extraction on the CPU: threads, feature budget and (when given) the
    peak threshold; ``prepare`` and ``map`` set the first octave themselves."""
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = num_threads
    extraction.use_gpu = False
    extraction.sift.max_num_features = max_num_features
    if peak_threshold is not None:
        extraction.sift.peak_threshold = peak_threshold
    return extraction


def extract(
    db_path: Path,
    root: Path,
    frames: Sequence[Frame],
    natives: Sequence[NativeCamera],
    options: ColmapOptions,
    progress: ProgressFn | None = None,
) -> None:
    """SIFT on the CPU with the known intrinsics; images already in the database are skipped by COLMAP."""
    cameras = ensure_cameras(db_path, natives)
    extraction = sift_options(options.num_threads, options.max_num_features, options.peak_threshold)
    groups: dict[int, list[str]] = {}
    for frame, native in zip(frames, natives, strict=True):
        groups.setdefault(cameras[native.key], []).append(colmap_name(frame, root))
    done, total = 0, len(frames)
    size_of = {cameras[n.key]: n.width * n.height for n in natives}
    for camera_id, names in groups.items():
        extraction.sift.first_octave = first_octave(options, size_of[camera_id])
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "PINHOLE"
        reader.existing_camera_id = camera_id
        for start in range(0, len(names), EXTRACT_CHUNK):
            chunk = names[start : start + EXTRACT_CHUNK]
            pycolmap.extract_features(
                db_path,
                root,
                image_names=chunk,
                camera_mode=pycolmap.CameraMode.SINGLE,
                reader_options=reader,
                extraction_options=extraction,
                device=pycolmap.Device.cpu,
            )
            done += len(chunk)
            if progress:
                progress("extract", done, total)


FEATURE_BYTES = 4 * 6 + 128
"""A SIFT feature in COLMAP's database: an affine keypoint (6 float32) and its 128-byte
descriptor."""


SQLITE_HEADROOM = 8 * 2**20
"""Room for SQLite's write-ahead log (checkpointed at about 4 MB) and the model."""
PAIR_BYTES = 4096
"""A verified image pair in the database, about: a few hundred matches of 8 bytes, twice
(raw and inliers). Measured on the synthetic room: 1.5 kB a pair."""


def database_bytes(num_images: int, options: ColmapOptions) -> int:
    """What extracting ``num_images`` may add to the database: every image at the
    feature cap (most stay below it), and the headroom."""
    return int(num_images) * int(options.max_num_features) * FEATURE_BYTES + SQLITE_HEADROOM


def matches_bytes(num_pairs: int) -> int:
    """What matching ``num_pairs`` adds to the database, about."""
    return int(num_pairs) * PAIR_BYTES + SQLITE_HEADROOM


def image_ids(db_path: Path) -> dict[str, tuple[int, int]]:
    """name -> (image_id, number of keypoints), from the database."""
    with database(db_path) as db:
        return {
            im.name: (int(im.image_id), int(db.num_keypoints_for_image(im.image_id)))
            for im in db.read_all_images()
        }


def write_pose_priors(db_path: Path, frame_of_image: dict[int, Frame]) -> None:
    """Camera centres as pose priors (spatial matching reads them); replaces earlier ones."""
    with database(db_path) as db:
        db.clear_pose_priors()
        cameras = {int(im.image_id): int(im.camera_id) for im in db.read_all_images()}
        for image_id, frame in frame_of_image.items():
            sensor = pycolmap.sensor_t(pycolmap.SensorType.CAMERA, cameras[image_id])
            prior = pycolmap.PosePrior(
                corr_data_id=pycolmap.data_t(sensor, image_id),
                position=camera_center(frame.world_from_cam),
                coordinate_system=pycolmap.PosePriorCoordinateSystem.CARTESIAN,
            )
            db.write_pose_prior(prior)


def _generator(kind: str, options: ColmapOptions, db: pycolmap.Database) -> pycolmap.PairGenerator:
    if kind == "sequential":
        opts = pycolmap.SequentialPairingOptions(
            overlap=options.sequential_overlap, quadratic_overlap=True
        )
        opts.num_threads = options.num_threads
        return pycolmap.SequentialPairGenerator(opts, db)
    if kind == "spatial":
        opts = pycolmap.SpatialPairingOptions(
            ignore_z=False,
            max_num_neighbors=options.spatial_neighbours,
            max_distance=options.spatial_max_distance_m,
        )
        opts.num_threads = options.num_threads
        return pycolmap.SpatialPairGenerator(opts, db)
    if kind == "exhaustive":
        return pycolmap.ExhaustivePairGenerator(pycolmap.ExhaustivePairingOptions(), db)
    raise ValueError(f"unknown matcher {kind!r}; valid: {', '.join(MATCHERS)}")


def image_pairs(
    db_path: Path, kinds: Sequence[str], options: ColmapOptions
) -> list[tuple[int, int]]:
    """The union of the pairs the chosen COLMAP pair generators propose, as sorted (id1 < id2)."""
    with database(db_path) as db:
        pairs: set[tuple[int, int]] = set()
        for kind in kinds:
            for a, b in _generator(kind, options, db).all_pairs():
                if a != b:
                    pairs.add((min(int(a), int(b)), max(int(a), int(b))))
        return sorted(pairs)


def match(
    db_path: Path,
    pairs: list[tuple[int, int]],
    names: dict[int, str],
    pairs_file: Path,
    options: ColmapOptions,
    progress: ProgressFn | None = None,
) -> None:
    """Match and geometrically verify ``pairs`` in chunks (COLMAP skips pairs already matched)."""
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = options.num_threads
    matching.use_gpu = False
    verification = pycolmap.TwoViewGeometryOptions()
    verification.ransac.num_threads = 1
    chunk = max(32, len(pairs) // 20)
    for start in range(0, len(pairs), chunk):
        part = pairs[start : start + chunk]
        pairs_file.write_text("".join(f"{names[a]} {names[b]}\n" for a, b in part))
        pycolmap.match_image_pairs(
            db_path,
            matching_options=matching,
            pairing_options=pycolmap.ImportedPairingOptions(match_list_path=str(pairs_file)),
            verification_options=verification,
            device=pycolmap.Device.cpu,
        )
        if progress:
            progress("match", start + len(part), len(pairs))


def triangulate(
    db_path: Path,
    root: Path,
    model_dir: Path,
    frame_of_image: dict[int, Frame],
    options: ColmapOptions,
) -> pycolmap.Reconstruction:
    """COLMAP's point triangulator with the known poses held fixed, keeping two-view tracks."""
    reconstruction = pycolmap.Reconstruction()
    with database(db_path) as db:
        for camera in db.read_all_cameras():
            reconstruction.add_camera_with_trivial_rig(camera)
        for image in db.read_all_images():
            frame = frame_of_image.get(int(image.image_id))
            if frame is None:
                continue
            cam_from_world = invert_rigid(frame.world_from_cam)
            new = pycolmap.Image(
                name=image.name, camera_id=image.camera_id, image_id=image.image_id
            )
            rigid = pycolmap.Rigid3d(
                pycolmap.Rotation3d(cam_from_world[:3, :3]), cam_from_world[:3, 3]
            )
            reconstruction.add_image_with_trivial_frame(new, rigid)
    pipeline = pycolmap.IncrementalPipelineOptions()
    pipeline.num_threads = options.num_threads
    pipeline.triangulation.ignore_two_view_tracks = False
    pipeline.triangulation.min_angle = options.min_tri_angle_deg
    model_dir.mkdir(parents=True, exist_ok=True)
    return pycolmap.triangulate_points(reconstruction, db_path, root, model_dir, options=pipeline)

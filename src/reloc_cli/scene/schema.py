"""The scene file's schema: its magic, version and dataset names (docs/scene-file.md).

Bump ``SCHEMA_VERSION`` on any change a reader of the previous version would
misread (renamed or re-typed datasets, changed meaning); additive datasets a
reader may ignore keep the version.
"""

from __future__ import annotations

from reloc_cli.filekind import SCENE_MAGIC, SCENE_MAGIC_ATTR

MAGIC = SCENE_MAGIC
"""Value of the root attribute ``magic``: tells our files from any other HDF5 file
(defined in ``filekind``, which tells a scene file from other files)."""

SCHEMA_VERSION = 2
"""Value of the root attribute ``schema_version`` written by this code.

Version 2 (this one): every dataset carries HDF5's fletcher32 checksum, strings
are fixed-length UTF-8 (so that the checksum covers them; variable-length strings
live in an unchecked heap), and the file uses HDF5 1.10 object headers, which
checksum the metadata (attributes included). Version 1: the same datasets
without checksums, strings variable-length.
"""

READABLE_VERSIONS = (1, 2)
"""Schema versions ``load_scene`` reads (version 1 files have no checksums)."""

LIBVER = ("v110", "latest")
"""h5py ``libver`` of written files: the lowest HDF5 whose metadata has checksums."""

# Root attributes.
ATTR_MAGIC = SCENE_MAGIC_ATTR
ATTR_VERSION = "schema_version"
ATTR_NAME = "name"
ATTR_ROOT = "root"
ATTR_PROVENANCE = "provenance_json"
ATTR_WRITER = "written_by"

# /frames: parallel datasets, one row per frame (F rows).
FRAMES = "frames"
FRAME_NAME = "name"  # (F,) str
FRAME_IMAGE = "image_path"  # (F,) str, relative to the root (absolute when outside it)
FRAME_SPLIT = "split"  # (F,) str, "train" or "test"
FRAME_SEQUENCE = "sequence"  # (F,) str
FRAME_INDEX = "index"  # (F,) int64
FRAME_K = "K"  # (F, 3, 3) float64
FRAME_WIDTH = "width"  # (F,) int32
FRAME_HEIGHT = "height"  # (F,) int32
FRAME_WORLD_FROM_CAM = "world_from_cam"  # (F, 4, 4) float64
FRAME_DEPTH = "depth_path"  # (F,) str, "" when the frame has no depth
FRAME_DEPTH_SCALE = "depth_scale"  # (F,) float64, depth value per metre
FRAME_DEPTH_REGISTERED = "depth_registered"  # (F,) uint8 (bool)

FRAME_DATASETS = (
    FRAME_NAME,
    FRAME_IMAGE,
    FRAME_SPLIT,
    FRAME_SEQUENCE,
    FRAME_INDEX,
    FRAME_K,
    FRAME_WIDTH,
    FRAME_HEIGHT,
    FRAME_WORLD_FROM_CAM,
    FRAME_DEPTH,
    FRAME_DEPTH_SCALE,
    FRAME_DEPTH_REGISTERED,
)

# /neighbours: frame f's neighbours are index[offsets[f]:offsets[f + 1]].
NEIGHBOURS = "neighbours"
NEIGHBOUR_OFFSETS = "offsets"  # (F + 1,) int64
NEIGHBOUR_INDEX = "index"  # (E,) int64
ATTR_MAX_INDEX_DISTANCE = "max_index_distance"

# /covis: the CovisibilityTable, flat with offsets.
COVIS = "covis"
COVIS_KP_OFFSETS = "kp_offsets"  # (F + 1,) int64
COVIS_KP_XY = "kp_xy"  # (N, 2) float32, pixels, integer pixel centres
COVIS_KP_POINT_XYZ = "kp_point_xyz"  # (N, 3) float32, world metres
COVIS_OBS_OFFSETS = "obs_offsets"  # (N + 1,) int64
COVIS_OBS_FRAME = "obs_frame"  # (M,) int64
COVIS_OBS_XY = "obs_xy"  # (M, 2) float32
ATTR_COVIS_SOURCE = "source"  # "colmap", "model" or "none"

# /dense (optional): plane-sweep depth of training frames (scene.dense), NaN = not kept.
DENSE = "dense"
DENSE_FRAMES = "frames"  # (F,) int64 into /frames
DENSE_DEPTH = "depth"  # (F, H, W) float16, metres (camera z)
DENSE_K = "K"  # (F, 3, 3) float64, intrinsics of each map
ATTR_DENSE_SCALE = "scale"  # map size / native image size
DENSE_DATASETS = (DENSE_FRAMES, DENSE_DEPTH, DENSE_K)

COVIS_DATASETS = (
    COVIS_KP_OFFSETS,
    COVIS_KP_XY,
    COVIS_KP_POINT_XYZ,
    COVIS_OBS_OFFSETS,
    COVIS_OBS_FRAME,
    COVIS_OBS_XY,
)

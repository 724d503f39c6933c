"""The dataset `reloc map` writes, as `prepare` and `localize` find it.

    DATASET/images/NAME             undistorted (PINHOLE) images; a photo folder's
                                    keep their input file names, a video's are
                                    frame-NNNNNN.png (NNNNNN: the source frame number)
    DATASET/sparse/0/               the COLMAP model (cameras, images, points3D .bin),
                                    undistorted, in the map's scale and frame
    DATASET/test_images.txt         the test split: image names, one per line
    DATASET/frames.txt              every kept frame: name, source frame, timestamp (s)
    DATASET/unregistered.txt        kept frames the model does not contain
    DATASET/map.json                the summary: counts, cameras, units, scale, timings
    DATASET/map-work/               frames, COLMAP database and models of the stages
                                    (what a rerun resumes from; may be deleted after)

``map.json`` is written last: a dataset without it is unfinished. ``mapping/``
writes it; ``prepare`` (``dataset_units``) and ``localize --camera``
(``mapping.camera.map_cameras``) read it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from reloc_cli.errors import InputError

MAP_FILE = "map.json"
MAP_FORMAT = "reloc-map"
MAP_VERSION = 1
WORK_DIR = "map-work"
FRAMES_FILE = "frames.txt"
UNREGISTERED_FILE = "unregistered.txt"
IMAGES_DIR = "images"
MODEL_DIR = "sparse/0"
UNITS_METRES = "metres"
UNITS_ARBITRARY = "arbitrary"


def read_map_file(dataset: Path) -> dict[str, Any]:
    """The ``map.json`` of a dataset written by `reloc map`."""
    dataset = Path(dataset)
    path = dataset / MAP_FILE if dataset.is_dir() else dataset
    if not path.is_file():
        raise InputError(
            f"no {MAP_FILE}: not a dataset written by `reloc map` (or its run did not finish)",
            dataset,
        )
    try:
        meta = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"cannot read {MAP_FILE}: {exc}", path) from None
    if not isinstance(meta, dict) or meta.get("format") != MAP_FORMAT:
        raise InputError(f"not a `reloc map` summary (format is not {MAP_FORMAT!r})", path)
    return meta


def dataset_units(root: Path) -> str:
    """'arbitrary' for a `reloc map` dataset without a scale, else 'metres' (every other layout)."""
    path = Path(root) / MAP_FILE
    if not path.is_file():
        return UNITS_METRES
    return str(read_map_file(Path(root)).get("units", UNITS_METRES))

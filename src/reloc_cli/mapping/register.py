"""Stage 5 of `reloc map` (``mapping.pipeline``): the test frames, registered into the
finished training map without changing it.

The test split is chosen before any mapping (``mapping.split``, time blocks of the
kept frames), and features, matching, mapping and the final bundle adjustment see
the training frames only (``database.db`` holds nothing else). So no test frame
shapes the training map: its points, tracks, cameras and poses are what the
training frames alone give (dropping the test images from the input leaves them
identical: tests/test_map_leak_free.py). Then each test frame is matched, in a copy
of the database (``register.db``), with its ``retrieval`` most similar training
frames and its ``overlap`` neighbours in time on each side, and its pose is solved
from the 2D-3D matches to the training map's points with pycolmap's PnP-RANSAC
and refinement, the camera held fixed (the map's own). A test frame enters the
model with its pose and no observation: no point, track or co-visibility that
`prepare --covis model` reads comes from it. One with fewer than ``MIN_INLIERS``
inliers stays unregistered (and is listed in unregistered.txt).
"""

from __future__ import annotations

import json
import shutil
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pycolmap

from reloc_cli.atomic import write_text_atomic
from reloc_cli.mapping import retrieval, sfm
from reloc_cli.mapping.run_state import MapRun
from reloc_cli.stage_cache import digest

MIN_INLIERS = 30
REGISTER_DB = "register.db"
MODEL_DIR = "model-registered"


def _point_ids(image) -> np.ndarray:
    """point3D_id of each keypoint of a model image (-1 where none)."""
    return np.array(
        [int(p.point3D_id) if p.has_point3D() else -1 for p in image.points2D], np.int64
    )


def _pairs(
    db: Path, train: list[str], test: list[str], order: list[str], run: MapRun
) -> list[tuple[int, int]]:
    """(test id, train id) pairs: the most similar training frames, and the neighbours
    in time (``order``: every kept frame in time or name order)."""
    o = run.config.sfm
    records = sfm.image_records(db)
    train_ids = [records[n][0] for n in train]
    test_ids = [records[n][0] for n in test]
    pairs: set[tuple[int, int]] = set()
    if o.retrieval > 0 and train_ids:
        similar = retrieval.most_similar(
            retrieval.database_descriptors(db, train_ids),
            o.retrieval,
            retrieval.database_descriptors(db, test_ids),
            seed=o.seed,
        )
        for t, row in zip(test_ids, similar, strict=True):
            pairs.update((t, train_ids[j]) for j in row)
    position = {n: i for i, n in enumerate(order)}
    train_by_position = sorted(train, key=position.__getitem__)
    where = np.array([position[n] for n in train_by_position])
    for name in test:
        at = int(np.searchsorted(where, position[name]))
        near = train_by_position[max(0, at - o.overlap) : at + o.overlap]
        pairs.update((records[name][0], records[n][0]) for n in near)
    return sorted(pairs)


def _solve(db, test_id: int, partners: list[int], model, point_ids, camera) -> dict | None:
    """PnP of one test image against the model's points seen by its matched partners."""
    keypoints = np.asarray(db.read_keypoints(test_id))[:, :2].astype(np.float64)
    votes: dict[int, Counter] = {}
    for train_id in partners:
        if train_id not in point_ids:
            continue
        matches = np.asarray(db.read_two_view_geometry(test_id, train_id).inlier_matches)
        for kp, other in matches.reshape(-1, 2):
            pid = point_ids[train_id][other]
            if pid >= 0:
                votes.setdefault(int(kp), Counter())[int(pid)] += 1
    if len(votes) < MIN_INLIERS:
        return None
    kps = sorted(votes)
    xy = keypoints[kps]
    xyz = np.array([model.points3D[votes[k].most_common(1)[0][0]].xyz for k in kps])
    estimation = pycolmap.AbsolutePoseEstimationOptions()
    estimation.ransac.random_seed = 0
    refinement = pycolmap.AbsolutePoseRefinementOptions()
    result = pycolmap.estimate_and_refine_absolute_pose(xy, xyz, camera, estimation, refinement)
    if result is None or int(result["num_inliers"]) < MIN_INLIERS:
        return None
    return {"cam_from_world": result["cam_from_world"], "inliers": int(result["num_inliers"])}


def register_stage(
    run: MapRun,
    h_mapping: str,
    model,
    train: list[str],
    test: list[str],
    order: list[str],
    priors: list[sfm.CameraPrior],
    octave: int,
) -> tuple[Any, dict[str, Any], str]:
    """The model with the test frames that registered (poses only), what happened to
    each (``{"registered": {name: inliers}, "failed": [names]}``) and the stage's digest."""
    o = run.config.sfm
    h = digest({"mapping": h_mapping, "test": test, "retrieval": o.retrieval, "near": o.overlap})
    cache = run.stage_cache()
    out_dir, info_file = run.work / MODEL_DIR, run.work / "register.json"
    if cache.is_done("register", h) and (out_dir / "images.bin").is_file():
        run.reused.append("register")
        run.report("register", len(test), len(test))
        return pycolmap.Reconstruction(out_dir), json.loads(info_file.read_text()), h
    cache.mark("register", h, done=False)
    cache.forget("undistort")
    registered = pycolmap.Reconstruction(model)
    info: dict[str, Any] = {"registered": {}, "failed": []}
    run.report("register", 0, len(test))
    if test:
        db = run.work / REGISTER_DB
        shutil.copyfile(run.db, db)
        sfm.import_images(db, run.frames_dir, priors, run.camera_model)
        sfm.extract(db, run.frames_dir, test, o, octave)
        pairs = _pairs(db, train, test, order, run)
        sfm.match(db, pairs, run.work / "register-pairs.txt", o)
        records = sfm.image_records(db)
        point_ids = {int(i): _point_ids(im) for i, im in model.images.items() if im.has_pose}
        partners: dict[int, list[int]] = {}
        for a, b in pairs:
            partners.setdefault(a, []).append(b)
        database = pycolmap.Database.open(db)
        try:
            for done, name in enumerate(test, start=1):
                image_id, camera_id, _ = records[name]
                camera = model.cameras[camera_id] if model.exists_camera(camera_id) else None
                solved = (
                    _solve(database, image_id, partners.get(image_id, []), model, point_ids, camera)
                    if camera is not None
                    else None
                )
                if solved is None:
                    info["failed"].append(name)
                else:
                    image = pycolmap.Image(name=name, camera_id=camera_id, image_id=image_id)
                    registered.add_image_with_trivial_frame(image, solved["cam_from_world"])
                    info["registered"][name] = solved["inliers"]
                run.report("register", done, len(test))
        finally:
            database.close()
    _write(registered, out_dir)
    write_text_atomic(info_file, json.dumps(info, indent=1) + "\n")
    cache.mark("register", h, done=True)
    return registered, info, h


def _write(model, out_dir: Path) -> None:
    tmp = out_dir.with_name(out_dir.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    model.write_binary(str(tmp))
    shutil.rmtree(out_dir, ignore_errors=True)
    tmp.replace(out_dir)

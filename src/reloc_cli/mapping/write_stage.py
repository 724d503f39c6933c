"""Stage 6 of `reloc map` (``mapping.pipeline``): scale and frame, the dataset files, map.json last."""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pycolmap

from reloc_cli import __version__
from reloc_cli.atomic import write_text_atomic
from reloc_cli.data import map_dataset as D
from reloc_cli.data.colmap_model import SPLIT_FILE
from reloc_cli.mapping import frame as F
from reloc_cli.mapping.camera import MapCamera, pinhole_of, undistort_options
from reloc_cli.mapping.run_state import KeptFrame, MapRun
from reloc_cli.mapping.sfm_stages import pycolmap_version

if TYPE_CHECKING:
    from reloc_cli.mapping.config import MapConfig


def _centres(reconstruction) -> dict[str, np.ndarray]:
    return {
        im.name: np.asarray(im.projection_center(), np.float64)
        for im in reconstruction.images.values()
        if im.has_pose
    }


def _similarity(
    run: MapRun, reconstruction, train: set[str]
) -> tuple[F.Similarity, dict[str, Any]]:
    """The map's scale and frame. The default normalisation (median point depth) and
    --gravity-up read the training frames only (test frames have no points anyway)."""
    config = run.config
    centres = _centres(reconstruction)
    info: dict[str, Any]
    if config.scale is not None:
        sim = F.Similarity(config.scale, np.eye(3), np.zeros(3))
        info = {"source": "scale", "units": D.UNITS_METRES, "metres_per_sfm_unit": config.scale}
    elif config.known_distance is not None:
        a, b, metres = config.known_distance
        s = F.known_distance_scale(centres, a, b, metres)
        sim = F.Similarity(s, np.eye(3), np.zeros(3))
        info = {
            "source": "known-distance",
            "units": D.UNITS_METRES,
            "images": [a, b],
            "metres": metres,
            "metres_per_sfm_unit": s,
        }
    elif config.align_to is not None:
        known = F.read_positions(config.align_to)
        sim, residuals = F.fit_alignment(centres, known, config.align_to)
        info = {
            "source": "align-to",
            "units": D.UNITS_METRES,
            "file": str(config.align_to),
            "metres_per_sfm_unit": sim.scale,
            "residuals": residuals,
        }
    else:
        depth = F.median_depth(reconstruction)
        s = F.ARBITRARY_MEDIAN_DEPTH / depth if np.isfinite(depth) and depth > 0 else 1.0
        sim = F.Similarity(s, np.eye(3), np.zeros(3))
        info = {
            "source": "none",
            "units": D.UNITS_ARBITRARY,
            "normalised": f"median point depth {F.ARBITRARY_MEDIAN_DEPTH:g} units",
        }
    if config.gravity_up:
        poses = [im for im in reconstruction.images.values() if im.has_pose and im.name in train]
        R_wc = np.array([np.asarray(im.cam_from_world().matrix())[:, :3].T for im in poses])
        up = F.gravity_up(R_wc, sim.apply(np.array([centres[im.name] for im in poses])))
        sim = sim.then(up)
        info["gravity_up"] = True
    info["new_from_sfm"] = sim.to_dict()
    return sim, info


def _swap_in(tmp: Path, dst: Path) -> None:
    """Replace the folder dst by the finished folder tmp (the old one is moved aside first)."""
    old = dst.with_name(f".{dst.name}.old")
    shutil.rmtree(old, ignore_errors=True)
    if dst.exists():
        dst.replace(old)
    tmp.replace(dst)
    shutil.rmtree(old, ignore_errors=True)


def _fresh(dst: Path) -> Path:
    """An empty folder beside dst to build its replacement in."""
    tmp = dst.with_name(f".{dst.name}.partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    return tmp


def _link_tree(src: Path, dst: Path) -> None:
    """dst/<files of src>, as hard links where possible; replaces dst atomically."""
    tmp = _fresh(dst)
    for path in sorted(src.iterdir()):
        try:
            os.link(path, tmp / path.name)
        except OSError:
            shutil.copyfile(path, tmp / path.name)
    _swap_in(tmp, dst)


def _write_model(reconstruction, out: Path) -> None:
    """The model in binary form under out/sparse/0 (``D.MODEL_DIR``), replaced atomically."""
    model = out / D.MODEL_DIR
    tmp = _fresh(model)
    reconstruction.write_binary(str(tmp))
    _swap_in(tmp, model)


def _cameras(raw, undistorted) -> list[MapCamera]:
    counts: dict[int, int] = {}
    for im in raw.images.values():
        if im.has_pose:
            counts[int(im.camera_id)] = counts.get(int(im.camera_id), 0) + 1
    out = []
    for camera_id, camera in sorted(raw.cameras.items()):
        if camera_id not in counts:
            continue
        pin = pinhole_of(pycolmap.undistort_camera(undistort_options(), camera))
        saved = undistorted.cameras[camera_id]
        if (saved.width, saved.height) != (pin.width, pin.height) or not np.allclose(
            pinhole_of(saved).params, pin.params
        ):
            raise RuntimeError("pycolmap's undistorted camera differs from undistort_camera's")
        out.append(
            MapCamera(
                int(camera_id),
                camera.model.name,
                int(camera.width),
                int(camera.height),
                tuple(float(v) for v in camera.params),
                pin,
                counts[camera_id],
            )
        )
    return out


def _model_stats(reconstruction) -> dict[str, float]:
    return {
        "points3D": int(reconstruction.num_points3D()),
        "mean_reprojection_error_px": float(reconstruction.compute_mean_reprojection_error()),
        "mean_track_length": float(reconstruction.compute_mean_track_length()),
        "mean_observations_per_image": float(
            reconstruction.compute_mean_observations_per_reg_image()
        ),
    }


def write_dataset(
    run: MapRun,
    frames: list[KeptFrame],
    counts: dict[str, int],
    source: dict[str, Any],
    match_counts: dict[str, int],
    matcher: str,
    raw,
    undistorted,
    models: dict[str, Any],
    t_start: float,
) -> dict[str, Any]:
    """Write the dataset under ``run.out`` and return map.json's content (written last).

    raw: the mapped reconstruction with the test frames registered into it (poses
    only); undistorted: its PINHOLE copy, which is scaled and framed here
    (``mapping.frame``) and written; models: the mapping stage's record (model sizes,
    final adjustment), the checks and the registration of the test frames (its
    ``registered`` are the test split); t_start: perf_counter at the run's start.
    """
    config, out = run.config, run.out
    t0, c0 = time.perf_counter(), time.process_time()
    cameras = _cameras(raw, undistorted)
    registration = models.get("registration", {"registered": {}, "failed": []})
    test_set = set(registration["registered"])
    registered = {im.name for im in undistorted.images.values() if im.has_pose}
    train_set = registered - test_set
    stats = _model_stats(raw)
    sim, scale_info = _similarity(run, undistorted, train_set)
    undistorted.transform(sim.to_pycolmap())
    tests = [f.name for f in frames if f.name in test_set]  # time (video) or name order
    unregistered = [f.name for f in frames if f.name not in registered]
    (out / D.MAP_FILE).unlink(missing_ok=True)  # unfinished until written again
    _write_model(undistorted, out)
    _link_tree(run.work / "undistorted" / "images", out / D.IMAGES_DIR)
    write_text_atomic(
        out / SPLIT_FILE,
        "# test images of this map (time blocks), one per line\n"
        + "".join(f"{n}\n" for n in tests),
    )
    write_text_atomic(
        out / D.UNREGISTERED_FILE,
        "# kept frames that the map did not register, one per line\n"
        + "".join(f"{n}\n" for n in unregistered),
    )
    write_text_atomic(
        out / D.FRAMES_FILE,
        "# name source timestamp_s sharpness registered split\n"
        + "".join(
            f"{f.name} {f.source} {'-' if f.timestamp_s is None else f'{f.timestamp_s:.6f}'} "
            f"{'-' if f.sharpness is None else f'{f.sharpness:.1f}'} "
            f"{int(f.name in registered)} "
            f"{'test' if f.name in test_set else ('train' if f.name in registered else '-')}\n"
            for f in frames
        ),
    )
    run.seconds["write"] = time.perf_counter() - t0
    run.cpu_seconds["write"] = time.process_time() - c0
    run.seconds["total"] = time.perf_counter() - t_start
    run.cpu_seconds["total"] = sum(run.cpu_seconds.values())
    if unregistered:
        run.messages.append(
            f"{len(unregistered)} of {len(frames)} frames did not register (listed in "
            f"{out / D.UNREGISTERED_FILE}), e.g. {unregistered[0]}"
        )
    if registration["failed"]:
        run.messages.append(
            f"{len(registration['failed'])} test frames did not register into the map and "
            f"are not in the test split (e.g. {registration['failed'][0]})"
        )
    if scale_info["units"] == D.UNITS_ARBITRARY:
        run.messages.append(
            "no --scale, --known-distance or --align-to: the map is in arbitrary units; "
            "`reloc report` gives errors in map units instead of 5cm/5°"
        )
    meta = {
        "format": D.MAP_FORMAT,
        "version": D.MAP_VERSION,
        "reloc_version": __version__,
        "pycolmap_version": pycolmap_version(),
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "input": str(Path(config.input).resolve()),
        "source": source,
        "units": scale_info["units"],
        "scale": scale_info,
        "counts": {
            **{k: int(v) for k, v in counts.items()},
            "registered": len(registered),
            "unregistered": len(unregistered),
            "test": len(tests),
            "train": len(train_set),
            "test_unregistered": len(registration["failed"]),
            **match_counts,
        },
        "registered_share": len(registered) / len(frames),
        "train_registered_share": len(train_set)
        / max(1, len(frames) - len(tests) - len(registration["failed"])),
        "model": {
            **stats,
            "models_found": models["model_sizes"],
            "final_adjustment": models.get("final_adjustment", {}),
            "checks": models.get("checks", {}),
            "mapper": models.get("mapper_used", config.sfm.mapper),
            "mappers_tried": models.get("models_tried", {}),
            "matcher": matcher,
            "loop_detection": bool(config.sfm.vocab_tree) and matcher == "sequential",
        },
        "cameras": [c.to_dict() for c in cameras],
        "split": {
            "file": SPLIT_FILE,
            "fraction": config.test_fraction,
            "blocks": config.test_blocks,
            "protocol": "test frames chosen in time blocks of the kept frames before "
            "mapping, registered into the finished training map (poses only)",
            "test_inliers": registration["registered"],
        },
        "options": _options(config),
        "seconds": {k: round(v, 3) for k, v in run.seconds.items()},
        "cpu_seconds": {k: round(v, 3) for k, v in run.cpu_seconds.items()},
        "reused": run.reused,
        "messages": run.messages,
    }
    write_text_atomic(out / D.MAP_FILE, json.dumps(meta, indent=1, default=str) + "\n")
    return meta


def _options(config: MapConfig) -> dict[str, Any]:
    d = asdict(config)
    d.pop("overwrite", None)
    return json.loads(json.dumps(d, default=str))

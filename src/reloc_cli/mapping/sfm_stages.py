"""Stages 2-5 of `reloc map` (``mapping.pipeline``), each cached in ``stages.json``.

2. features   import the images with their camera priors, SIFT.
3. matching   pairs, matched and verified (COLMAP skips matched pairs).
4. mapping    incremental or global mapping; the largest model is kept.
5. undistort  pycolmap's undistorter: PINHOLE images and model.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pycolmap

from reloc_cli.atomic import write_text_atomic
from reloc_cli.data.files import image_size
from reloc_cli.errors import ConfigError
from reloc_cli.mapping import sfm
from reloc_cli.mapping.run_state import KeptFrame, MapError, MapRun
from reloc_cli.stage_cache import digest

# --------------------------------------------------------------------- 2. features


def _camera_priors(run: MapRun, frames: list[KeptFrame], is_video: bool) -> list[sfm.CameraPrior]:
    config = run.config
    sizes = {f.name: _size(run.frames_dir / f.name) for f in frames}
    if is_video:
        w, h = sizes[frames[0].name]
        focal = config.focal or sfm.DEFAULT_FOCAL_FACTOR * max(w, h)
        return [sfm.CameraPrior(tuple(sizes), w, h, focal, config.focal is not None)]
    groups: dict[tuple, list[str]] = {}
    for f in frames:
        w, h = sizes[f.name]
        if config.focal is not None:
            focal, known = config.focal, True
        else:
            original = Path(config.input) / f.source
            camera = pycolmap.infer_camera_from_image(original)
            scale = w / camera.width
            focal = float(camera.mean_focal_length()) * scale
            known = bool(camera.has_prior_focal_length)
        if config.camera_mode == "per-image":
            key: tuple = (f.name,)
        elif config.camera_mode == "single":
            key = ("single",)
        else:
            key = (w, h, round(focal, 3), known)
        groups.setdefault(key, []).append(f.name)
    priors = []
    for names in groups.values():
        w, h = sizes[names[0]]
        if any(sizes[n] != (w, h) for n in names):
            raise ConfigError(
                "--camera-mode single needs images of one size (they differ after --resize)"
            )
        first = Path(config.input) / next(f.source for f in frames if f.name == names[0])
        if config.focal is not None:
            focal, known = config.focal, True
        else:
            camera = pycolmap.infer_camera_from_image(first)
            focal = float(camera.mean_focal_length()) * w / camera.width
            known = bool(camera.has_prior_focal_length)
        priors.append(sfm.CameraPrior(tuple(names), w, h, focal, known))
    return priors


def _size(path: Path) -> tuple[int, int]:
    return image_size(path)


def features_stage(run: MapRun, frames: list[KeptFrame], is_video: bool, h_frames: str) -> str:
    config = run.config
    o = config.sfm
    h = digest(
        {
            "frames": h_frames,
            "camera_model": config.camera_model,
            "camera_mode": config.camera_mode if not is_video else "single",
            "focal": config.focal,
            "sift": [o.max_num_features, o.first_octave],
            "version": pycolmap_version(),
        }
    )
    cache = run.stage_cache()
    names = [f.name for f in frames]
    if cache.is_done("features", h) and run.db.is_file():
        run.reused.append("features")
        run.report("features", len(names), len(names))
        return h
    if not cache.same_inputs("features", h):
        run.db.unlink(missing_ok=True)
        cache.forget("matching", "mapping", "undistort")
    cache.mark("features", h, done=False)
    priors = _camera_priors(run, frames, is_video)
    sfm.import_images(run.db, run.frames_dir, priors, config.camera_model)
    sfm.extract(run.db, run.frames_dir, names, o, run.report)
    cache.mark("features", h, done=True)
    return h


def pycolmap_version() -> str:
    return str(pycolmap.__version__)


# --------------------------------------------------------------------- 3. matching


def matching_stage(
    run: MapRun, h_features: str, matcher: str, count: int
) -> tuple[str, dict[str, int]]:
    o = run.config.sfm
    h = digest(
        {
            "features": h_features,
            "matcher": matcher,
            "overlap": o.overlap if matcher == "sequential" else None,
            "vocab_tree": str(o.vocab_tree) if o.vocab_tree else None,
        }
    )
    cache = run.stage_cache()
    if cache.is_done("matching", h):
        run.reused.append("matching")
        run.report("matching", 1, 1)
    else:
        if not cache.same_inputs("matching", h):
            db = pycolmap.Database.open(run.db)
            try:
                db.clear_matches()
                db.clear_two_view_geometries()
            finally:
                db.close()
            cache.forget("mapping", "undistort")
        cache.mark("matching", h, done=False)
        pairs = sfm.image_pairs(run.db, matcher, o)
        sfm.match(run.db, pairs, run.work / "pairs.txt", o, run.report)
        cache.mark("matching", h, done=True)
    db = pycolmap.Database.open(run.db)
    try:
        counts = {"matched_pairs": int(db.num_matched_image_pairs())}
    finally:
        db.close()
    counts["verified_pairs"] = sfm.verified_pairs(run.db)
    return h, counts


# --------------------------------------------------------------------- 4. mapping


def mapping_stage(run: MapRun, h_matching: str, count: int):
    o = run.config.sfm
    h = digest(
        {"matching": h_matching, "mapper": o.mapper, "refine_focal": o.refine_focal, "seed": o.seed}
    )
    cache = run.stage_cache()
    model_dir = run.work / "model"
    info_path = run.work / "models.json"
    if cache.is_done("mapping", h) and (model_dir / "images.bin").is_file() and info_path.is_file():
        run.reused.append("mapping")
        run.report("mapping", count, count)
        return pycolmap.Reconstruction(model_dir), json.loads(info_path.read_text()), h
    cache.mark("mapping", h, done=False)
    cache.forget("undistort")
    shutil.rmtree(run.work / "models", ignore_errors=True)
    shutil.rmtree(model_dir, ignore_errors=True)
    models = sfm.reconstruct(run.db, run.frames_dir, run.work / "models", o, count, run.report)
    sizes = [int(m.num_reg_images()) for m in models]
    if not models:
        best = pycolmap.Reconstruction()
    else:
        best = models[0]
        tmp = run.work / "model.partial"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        best.write_binary(str(tmp))
        tmp.replace(model_dir)
    write_text_atomic(info_path, json.dumps({"model_sizes": sizes}) + "\n")
    cache.mark("mapping", h, done=bool(models))
    return best, {"model_sizes": sizes}, h


def check_registered(run: MapRun, registered: int, kept: int, model_sizes: list[int]) -> None:
    config = run.config
    share = registered / kept if kept else 0.0
    if share >= config.min_registered:
        return
    other = (
        f" ({len(model_sizes)} separate models of {', '.join(map(str, model_sizes[:5]))} frames: "
        "the sequence breaks apart)"
        if len(model_sizes) > 1
        else ""
    )
    other_mapper = "global" if config.sfm.mapper == "incremental" else "incremental"
    raise MapError(
        f"only {registered} of {kept} frames ({100 * share:.0f}%) registered in the largest "
        f"model{other}; under {100 * config.min_registered:.0f}% the map is not usable. Try: "
        f"--mapper {other_mapper}; more overlap (--fps higher, --overlap higher); a known "
        "--focal; --first-octave -1 for small or low-texture frames; for the next recording, "
        "move slowly with overlap and look at texture. Stages done so far are kept in "
        f"{run.work} and reused",
        config.input,
    )


# --------------------------------------------------------------------- 5. undistort


def undistort_stage(run: MapRun, h_mapping: str):
    h = digest({"mapping": h_mapping, "options": "pycolmap defaults"})
    cache = run.stage_cache()
    out = run.work / "undistorted"
    if cache.is_done("undistort", h) and (out / "sparse" / "images.bin").is_file():
        run.reused.append("undistort")
        run.report("undistort", 1, 1)
        return pycolmap.Reconstruction(out / "sparse"), h
    cache.mark("undistort", h, done=False)
    shutil.rmtree(out, ignore_errors=True)
    run.report("undistort", 0, 1)
    sfm.undistort(run.work / "model", run.frames_dir, out, run.config.sfm)
    run.report("undistort", 1, 1)
    cache.mark("undistort", h, done=True)
    return pycolmap.Reconstruction(out / "sparse"), h

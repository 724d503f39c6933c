"""Stages 2-4 and 6 of `reloc map` (``mapping.pipeline``), each cached in ``stages.json``.

2. features   import the training frames with their camera priors, SIFT.
3. matching   pairs, matched and verified (COLMAP skips matched pairs).
4. mapping    incremental or global mapping; the largest model is kept, then its
              final bundle adjustment (``mapping.refine``).
6. undistort  pycolmap's undistorter: PINHOLE images and model.

(5, the test frames registered into the map, is ``mapping.register``.)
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
from reloc_cli.mapping.camera import COLMAP_PIXEL_OFFSET, read_calibration
from reloc_cli.mapping.checks import ModelChecks, check_model
from reloc_cli.mapping.refine import final_adjustment
from reloc_cli.mapping.run_state import KeptFrame, MapError, MapRun
from reloc_cli.stage_cache import digest

# --------------------------------------------------------------------- 2. features


def camera_priors(run: MapRun, frames: list[KeptFrame], is_video: bool) -> list[sfm.CameraPrior]:
    """The cameras of these frames: one for a video or a known calibration, else by
    --camera-mode (photos: one per size and EXIF focal by default)."""
    config = run.config
    sizes = {f.name: _size(run.frames_dir / f.name) for f in frames}
    known = known_intrinsics(config)
    if known is not None:
        if len(set(sizes.values())) > 1:
            raise ConfigError("--K / --calibration needs images of one size")
        w, h = sizes[frames[0].name]
        fx, fy, cx, cy = known
        off = COLMAP_PIXEL_OFFSET
        return [sfm.CameraPrior(tuple(sizes), w, h, fx, True, (fx, fy, cx + off, cy + off))]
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


def known_intrinsics(config) -> tuple[float, float, float, float] | None:
    """--K, or --calibration's (ours: top-left pixel centre at (0, 0)), or None."""
    if config.intrinsics is not None:
        return tuple(config.intrinsics)
    if config.calibration is not None:
        return read_calibration(Path(config.calibration))
    return None


def _size(path: Path) -> tuple[int, int]:
    return image_size(path)


def octave_of(run: MapRun, frames: list[KeptFrame]) -> int:
    w, h = _size(run.frames_dir / frames[0].name)
    return sfm.first_octave(run.config.sfm, w, h)


def features_stage(run: MapRun, frames: list[KeptFrame], is_video: bool, h_frames: str) -> str:
    """SIFT of ``frames`` (the training frames) in the map's database."""
    config = run.config
    o = config.sfm
    octave = octave_of(run, frames)
    h = digest(
        {
            "frames": h_frames,
            "train": [f.name for f in frames],
            "camera_model": run.camera_model,
            "camera_mode": config.camera_mode if not is_video else "single",
            "focal": config.focal,
            "known": known_intrinsics(config),
            "sift": [o.max_num_features, octave],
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
        cache.forget("matching", "mapping", "register", "undistort")
    cache.mark("features", h, done=False)
    priors = camera_priors(run, frames, is_video)
    sfm.import_images(run.db, run.frames_dir, priors, run.camera_model)
    sfm.extract(run.db, run.frames_dir, names, o, octave, run.report)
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
            "retrieval": o.retrieval if matcher == "sequential" else None,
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
            cache.forget("mapping", "register", "undistort")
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


AUTO_SHARE = 0.9
"""--mapper auto keeps the incremental model when it registers this share and passes."""


def _mapped(run: MapRun, mapper: str, count: int, order: list[str]):
    """One mapper's largest model after its final adjustment, its checks, the sizes."""
    o = run.config.sfm
    out = run.work / "models" / mapper
    shutil.rmtree(out, ignore_errors=True)
    models = sfm.reconstruct(run.db, run.frames_dir, out, o, count, run.report, mapper)
    sizes = [int(m.num_reg_images()) for m in models]
    if not models:
        return pycolmap.Reconstruction(), ModelChecks(), sizes, {}
    best, refined = final_adjustment(models[0], o)
    names = {i: name for name, (i, _, _) in sfm.image_records(run.db).items()}
    return best, check_model(best, run.db, names, order, count), sizes, refined


def _better(a, b) -> bool:
    """Model a (reconstruction, checks) over b: passing its checks where b fails, else
    more registered (by over 2% of b), else fewer pairs that disagree with it."""
    if a[1].ok != b[1].ok:
        return a[1].ok
    na, nb = a[0].num_reg_images(), b[0].num_reg_images()
    if abs(na - nb) > 0.02 * max(nb, 1):
        return na > nb
    return (a[1].ok, -a[1].pairs_disagreeing) > (b[1].ok, -b[1].pairs_disagreeing)


def mapping_stage(run: MapRun, h_matching: str, count: int, order: list[str]):
    """The largest model after its final bundle adjustment (``mapping.refine``), the
    mapping record (model sizes, mapper used, final adjustment) and its checks
    (``mapping.checks``; ``order``: the training frames in time or name order)."""
    o = run.config.sfm
    h = digest(
        {
            "matching": h_matching,
            "mapper": o.mapper,
            "refine_focal": o.refine_focal,
            "refine_intrinsics": o.refine_intrinsics,
            "seed": o.seed,
        }
    )
    cache = run.stage_cache()
    model_dir = run.work / "model"
    info_path = run.work / "models.json"
    if cache.is_done("mapping", h) and (model_dir / "images.bin").is_file() and info_path.is_file():
        run.reused.append("mapping")
        run.report("mapping", count, count)
        info = json.loads(info_path.read_text())
        checks = ModelChecks.from_dict(info["checks"])
        return pycolmap.Reconstruction(model_dir), info, checks, h
    cache.mark("mapping", h, done=False)
    cache.forget("register", "undistort")
    shutil.rmtree(run.work / "models", ignore_errors=True)
    shutil.rmtree(model_dir, ignore_errors=True)
    first = "incremental" if o.mapper == "auto" else o.mapper
    result, used = _mapped(run, first, count, order), first
    tried = {first: result[2]}
    if o.mapper == "auto" and (result[0].num_reg_images() < AUTO_SHARE * count or not result[1].ok):
        other = _mapped(run, "global", count, order)
        tried["global"] = other[2]
        if _better(other, result):
            result, used = other, "global"
    best, checks, sizes, refined = result
    if best.num_reg_images():
        tmp = run.work / "model.partial"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        best.write_binary(str(tmp))
        tmp.replace(model_dir)
    info = {
        "model_sizes": sizes,
        "mapper_used": used,
        "models_tried": tried,
        "final_adjustment": refined,
        "checks": checks.to_dict(),
    }
    write_text_atomic(info_path, json.dumps(info) + "\n")
    cache.mark("mapping", h, done=bool(best.num_reg_images()))
    return best, info, checks, h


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
    other_mapper = {"incremental": "global", "global": "incremental"}.get(config.sfm.mapper)
    try_mapper = f"--mapper {other_mapper}; " if other_mapper else ""
    raise MapError(
        f"only {registered} of {kept} training frames ({100 * share:.0f}%) registered in the "
        f"largest model{other}; under {100 * config.min_registered:.0f}% the map is not "
        f"usable. Try: {try_mapper}more overlap (--keep-overlap higher, "
        "--overlap higher); a known --K or --focal; --first-octave -1 for small or "
        "low-texture frames; for the next recording, move slowly with overlap and look at "
        f"texture. Stages done so far are kept in {run.work} and reused",
        config.input,
    )


# --------------------------------------------------------------------- 5. undistort


def undistort_stage(run: MapRun, h_register: str, model_dir: Path):
    """The PINHOLE images and model of the model in ``model_dir`` (test frames included)."""
    h = digest({"register": h_register, "options": "pycolmap defaults"})
    cache = run.stage_cache()
    out = run.work / "undistorted"
    if cache.is_done("undistort", h) and (out / "sparse" / "images.bin").is_file():
        run.reused.append("undistort")
        run.report("undistort", 1, 1)
        return pycolmap.Reconstruction(out / "sparse"), h
    cache.mark("undistort", h, done=False)
    shutil.rmtree(out, ignore_errors=True)
    run.report("undistort", 0, 1)
    sfm.undistort(model_dir, run.frames_dir, out, run.config.sfm)
    run.report("undistort", 1, 1)
    cache.mark("undistort", h, done=True)
    return pycolmap.Reconstruction(out / "sparse"), h

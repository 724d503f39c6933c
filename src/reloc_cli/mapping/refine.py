"""The final bundle adjustment of a map: the camera's intrinsics where the views constrain them.

The mappers keep the principal point at the image centre (COLMAP's default): on
hololens-cafe, whose principal point is 11 px above the centre, that alone tilts
every camera by about 1.3° (docs/results.md, "`reloc map`"). Once the model is
complete, one more bundle adjustment (pycolmap, Cauchy loss, every pose and point)
refines the focal length, the principal point and the distortion of each camera
together. Where the views do not constrain them the refinement is undone and the
adjustment redone with the principal point at the centre: a camera with fewer than
``MIN_IMAGES`` registered images, a principal point that moved more than
``MAX_PP_SHIFT`` of the image size from the centre, a focal that changed more than
``MAX_FOCAL_CHANGE``, or bogus parameters (COLMAP's test). A known calibration
(``--K``, ``--calibration``) is kept as it is, and a known ``--focal`` too.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pycolmap

from reloc_cli.mapping.config import SfmOptions

MIN_IMAGES = 10
MAX_PP_SHIFT = 0.1
MAX_FOCAL_CHANGE = 0.2


def _options(options: SfmOptions, principal_point: bool) -> pycolmap.BundleAdjustmentOptions:
    ba = pycolmap.BundleAdjustmentOptions()
    ba.refine_focal_length = options.refine_focal
    ba.refine_principal_point = principal_point
    ba.refine_extra_params = options.refine_focal
    ba.print_summary = False
    ba.ceres.loss_function_type = pycolmap.LossFunctionType.CAUCHY
    ba.ceres.solver_options.num_threads = options.num_threads
    return ba


def _adjust(reconstruction, options: pycolmap.BundleAdjustmentOptions) -> None:
    level = pycolmap.logging.minloglevel  # pycolmap's bundle adjustment resets it to INFO
    try:
        pycolmap.bundle_adjustment(reconstruction, options)
    finally:
        pycolmap.logging.minloglevel = level


def _unconstrained(before: dict[int, float], after) -> str | None:
    """Why the refined cameras are not to be trusted, or None."""
    for camera_id, camera in after.cameras.items():
        if camera_id not in before:
            continue
        w, h = camera.width, camera.height
        shift = np.hypot(camera.principal_point_x - w / 2, camera.principal_point_y - h / 2)
        if shift > MAX_PP_SHIFT * np.hypot(w, h):
            return f"camera {camera_id}'s principal point moved {shift:.0f} px from the centre"
        f0 = before[camera_id]
        if abs(camera.mean_focal_length() - f0) > MAX_FOCAL_CHANGE * f0:
            return f"camera {camera_id}'s focal length moved more than {MAX_FOCAL_CHANGE:.0%}"
        if camera.has_bogus_params(0.1, 10.0, 1.0):
            return f"camera {camera_id}'s parameters are implausible"
    return None


def final_adjustment(reconstruction, options: SfmOptions) -> tuple[Any, dict[str, Any]]:
    """The adjusted model (see the module docstring; ``reconstruction`` may be changed)
    and what was refined, for map.json: ``principal_point`` (refined or not) and
    ``reason`` (why not)."""
    if not options.refine_focal:
        return reconstruction, {"principal_point": False, "reason": "known calibration or focal"}
    images: dict[int, int] = {}
    for image in reconstruction.images.values():
        if image.has_pose:
            images[int(image.camera_id)] = images.get(int(image.camera_id), 0) + 1
    before = {c: float(reconstruction.cameras[c].mean_focal_length()) for c in images}
    reason = None
    if not options.refine_intrinsics:
        reason = "--fixed-principal-point"
    elif min(images.values(), default=0) < MIN_IMAGES:
        reason = f"a camera has fewer than {MIN_IMAGES} registered images"
    if reason is None:
        trial = pycolmap.Reconstruction(reconstruction)
        _adjust(trial, _options(options, principal_point=True))
        reason = _unconstrained(before, trial)
        if reason is None:
            return trial, {"principal_point": True, "reason": None}
    _adjust(reconstruction, _options(options, principal_point=False))
    return reconstruction, {"principal_point": False, "reason": reason}

"""The README's "Your own scene" flow on real photos, scored: map, prepare, train, localize.

hololens-cafe plays a user's scene: its 175 training photos (540x360, no poses, no
calibration) are what the user maps, its 25 test photos (every 8th frame) are the
NEW photos localized afterwards, as `reloc localize IMAGES --model RUN --out ...`
with no other flag (the run's camera and scene). The HoloLens poses come in only to
score: the least-squares similarity (Sim3, Umeyama on the camera centres) of the
map's registered images onto their HoloLens poses carries the localized poses into
the HoloLens frame, where the new photos are scored (5cm/5°, medians), network alone
(`--no-photometric`) and final (refined). `--input video` does the same from an mp4
of the training photos at 10 frames/s (OpenCV's VideoWriter, mp4v), so the video
path's frame selection is included; the map's frame-NNNNNN.png is the NNNNNN-th
training photo.

Each command runs as a user would type it (the CLI, in a subprocess, nice'd), with
the README's options only, plus `--iterations` (a fixed number of training steps,
which drops the fast recipe's time cap) and `--threads` when given. It prints the
wall seconds of each stage (figures only on an otherwise idle machine) and the
accuracy. A rerun reuses what --work holds (map and train resume).

    python benchmarks/own_photos.py --work /tmp/own --iterations 16000 --threads 1
    python benchmarks/own_photos.py --work /tmp/own-video --input video --iterations 16000
    python benchmarks/own_photos.py --work /tmp/own-timed     # timed: the README as is
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from reloc_cli.data.read import read_dataset
from reloc_cli.geometry import invert_rigid, rotation_angle_deg
from reloc_cli.localization.pose_file import read_pose_file
from reloc_cli.mapping.frame import compare_poses

VIDEO_FPS = 10.0


def _sample() -> Path:
    root = Path(
        os.environ.get("RELOC_SAMPLE_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")
    )
    return root / "hololens-cafe"


def reloc(*args: object) -> float:
    """Run one reloc command; its wall seconds."""
    cmd = ["nice", "-n", "19", sys.executable, "-m", "reloc_cli", *map(str, args)]
    print("$ reloc", " ".join(map(str, args)), flush=True)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True)
    return time.perf_counter() - t0


def user_inputs(data: Path, work: Path, video: bool) -> tuple[Path, Path, dict, dict]:
    """The user's inputs in ``work``: the training photos (a folder, or an mp4 of them)
    and the new photos; and the HoloLens poses (world_from_cam) of both, by the name
    the map will give them and by file name."""
    frames = read_dataset(data, "dsac")
    train = sorted((f for f in frames if f.split == "train"), key=lambda f: f.name)
    test = sorted((f for f in frames if f.split == "test"), key=lambda f: f.name)
    photos, new = work / "photos", work / "new-photos"
    for folder, chosen in ((photos, train), (new, test)):
        folder.mkdir(parents=True, exist_ok=True)
        for f in chosen:
            target = folder / Path(f.image_path).name
            if not target.exists():
                shutil.copyfile(f.image_path, target)
    known_new = {Path(f.image_path).name: f.world_from_cam for f in test}
    if not video:
        return photos, new, {Path(f.image_path).name: f.world_from_cam for f in train}, known_new
    mp4 = work / "walk.mp4"
    if not mp4.is_file():
        first = cv2.imread(str(train[0].image_path))
        h, w = first.shape[:2]
        writer = cv2.VideoWriter(str(mp4), cv2.VideoWriter_fourcc(*"mp4v"), VIDEO_FPS, (w, h))
        for f in train:
            writer.write(cv2.imread(str(f.image_path)))
        writer.release()
    known = {f"frame-{i:06d}.png": f.world_from_cam for i, f in enumerate(train)}
    return mp4, new, known, known_new


def score(poses: Path, sim, known_new: dict) -> dict:
    """The localized poses, carried by ``sim`` into the HoloLens frame, against the truth."""
    t_err, r_err = [], []
    for rec in read_pose_file(poses):
        truth = known_new[Path(rec.name).name]
        if rec.cam_from_world is None:
            t_err.append(np.inf)
            r_err.append(np.inf)
            continue
        world_from_cam = invert_rigid(rec.cam_from_world)
        centre = sim.apply(world_from_cam[:3, 3][None])[0]
        t_err.append(float(np.linalg.norm(centre - truth[:3, 3])))
        r_err.append(rotation_angle_deg(sim.R @ world_from_cam[:3, :3] @ truth[:3, :3].T))
    t, r = np.array(t_err), np.array(r_err)
    return {
        "images": len(t),
        "within_5cm_5deg_pct": 100.0 * float(np.mean((t < 0.05) & (r < 5.0))),
        "within_10cm_10deg_pct": 100.0 * float(np.mean((t < 0.10) & (r < 10.0))),
        "median_cm": 100.0 * float(np.median(t)),
        "median_deg": float(np.median(r)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--data", type=Path, default=_sample())
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--input", choices=("photos", "video"), default="photos")
    parser.add_argument("--iterations", type=int, default=None, help="training steps (fixed)")
    parser.add_argument("--threads", type=int, default=None, help="training threads")
    args = parser.parse_args()
    work = args.work
    work.mkdir(parents=True, exist_ok=True)
    source, new, known, known_new = user_inputs(args.data, work, args.input == "video")
    scene_dir, scene, run = work / "my-scene", work / "my-scene.h5", work / "my-run"
    seconds: dict[str, float] = {}

    if not (scene_dir / "map.json").is_file():
        seconds["map"] = reloc("map", source, "--out", scene_dir)
    if not scene.is_file():
        seconds["prepare"] = reloc("prepare", scene_dir, "--out", scene, "--covis", "model")
    train = ["train", scene, "--loss", "ang+multi", "--recipe", "fast", "--out", run]
    if args.iterations is not None:
        train += ["--iterations", args.iterations]
    if args.threads is not None:
        train += ["--threads", args.threads]
    if (run / "checkpoint.pt").is_file():
        train.append("--resume")
    seconds["train"] = reloc(*train)
    final, network = work / "poses.txt", work / "poses-network.txt"
    seconds["localize"] = reloc("localize", new, "--model", run, "--out", final, "--overwrite")
    reloc("localize", new, "--model", run, "--out", network, "--no-photometric", "--overwrite")

    mapped = {f.name: f.world_from_cam for f in read_dataset(scene_dir, "colmap")}
    fit = compare_poses(mapped, known)  # the map's images only
    meta = json.loads((scene_dir / "map.json").read_text())
    c, r = fit.centre_error_N, fit.rotation_error_deg_N
    kept = meta["counts"]["kept"]
    print(
        f"\nmap: {len(mapped)} of {kept} kept frames registered ({100 * len(mapped) / kept:.0f}%; "
        f"{len(known)} photos given), mapper {meta['model']['mapper']}, checks "
        f"{'passed' if not meta['model']['checks']['problems'] else 'FAILED'}; after the "
        f"similarity onto the HoloLens poses: {100 * np.median(c):.2f} cm / "
        f"{np.median(r):.2f}° median (p90 {100 * np.percentile(c, 90):.1f} cm / "
        f"{np.percentile(r, 90):.2f}°); camera {meta['cameras'][0]['model']} "
        f"{[round(v, 2) for v in meta['cameras'][0]['params']]}"
    )
    print("\n| stage | wall s |\n|---|---:|")
    for stage, s in seconds.items():
        print(f"| {stage} | {s:.1f} |")
    print(
        f"| map + prepare + train | {sum(seconds.get(k, 0.0) for k in ('map', 'prepare', 'train')):.1f} |"
    )
    print("\n| new photos | within 5cm/5° | within 10cm/10° | median |\n|---|---:|---:|---:|")
    for label, path in (("network alone (--no-photometric)", network), ("final", final)):
        s = score(path, fit.similarity, known_new)
        print(
            f"| {label} | {s['within_5cm_5deg_pct']:.1f}% | {s['within_10cm_10deg_pct']:.1f}% | "
            f"{s['median_cm']:.1f} cm, {s['median_deg']:.2f}° |"
        )


if __name__ == "__main__":
    main()

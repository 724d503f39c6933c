"""Seconds per stage of `reloc map` on 200 real frames at 540x360, incremental vs global.

The frames are hololens-cafe's 200 RGB images (train and test, in frame
order), given to `reloc map` as a photo folder of links, so its poses stay
hidden; they are read only afterwards, to score the map. Frames, features and
matching run once (timed) and are shared by both mappers; mapping, undistortion
and writing run per mapper. For each mapper it prints the registered share and,
after the least-squares similarity of the map's camera centres onto the
HoloLens poses, the median and 90th-percentile centre and rotation errors.
Target: the whole map in under 5 minutes on the 2-core development machine.

Wall seconds depend on what else runs; CPU seconds (all threads of this
process) do not, and with --threads 1 they are what an idle core would take.

    python benchmarks/bench_map.py                      # both mappers, 1 thread
    python benchmarks/bench_map.py --threads 2 --mappers global
    python benchmarks/bench_map.py --first-octave -1    # SIFT on the 2x image too
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from reloc_cli.data.read import read_dataset
from reloc_cli.mapping.frame import compare_poses
from reloc_cli.mapping.pipeline import STAGES, MapConfig, map_scene
from reloc_cli.mapping.sfm import SfmOptions


def _sample() -> Path:
    root = Path(
        os.environ.get("RELOC_SAMPLE_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")
    )
    return root / "hololens-cafe"


def link_images(dataset: Path, folder: Path) -> dict[str, np.ndarray]:
    """Link the dataset's images into ``folder`` (no poses there); return the known
    world_from_cam per image name, to score the map later."""
    folder.mkdir(parents=True, exist_ok=True)
    known = {}
    for frame in read_dataset(dataset, "dsac"):
        name = Path(frame.image_path).name
        target = folder / name
        if not target.exists():
            target.symlink_to(frame.image_path)
        known[name] = frame.world_from_cam
    return known


def score(out: Path, known: dict[str, np.ndarray]) -> dict[str, float]:
    frames = read_dataset(out, "colmap")
    result = compare_poses({f.name: f.world_from_cam for f in frames}, known)
    c, r = result.centre_error_N, result.rotation_error_deg_N
    return {
        "registered": len(frames),
        "centre_median_cm": 100 * float(np.median(c)),
        "centre_p90_cm": 100 * float(np.percentile(c, 90)),
        "rotation_median_deg": float(np.median(r)),
        "rotation_p90_deg": float(np.percentile(r, 90)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--data", type=Path, default=_sample(), help="a DSAC*-layout scene")
    parser.add_argument("--mappers", default="incremental,global")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--features", type=int, default=SfmOptions.max_num_features)
    parser.add_argument("--first-octave", type=int, default=SfmOptions.first_octave)
    parser.add_argument("--overlap", type=int, default=SfmOptions.overlap)
    parser.add_argument("--work", type=Path, default=None, help="keep the maps here")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="bench-map-") as tmp:
        work = args.work or Path(tmp)
        known = link_images(args.data, work / "images")
        rows = []
        shared: dict[str, tuple[float, float]] = {}
        first: Path | None = None
        for mapper in args.mappers.split(","):
            out = work / f"map-{mapper}"
            if first is not None and not out.exists():
                out.mkdir(parents=True)
                shutil.copytree(first / "map-work", out / "map-work")  # frames, features, matches
            sfm = SfmOptions(
                num_threads=args.threads,
                max_num_features=args.features,
                first_octave=args.first_octave,
                overlap=args.overlap,
                matcher="sequential",  # the images are a video's frames, in order
                mapper=mapper,
            )
            summary = map_scene(
                MapConfig(input=work / "images", out=out, sfm=sfm, min_registered=0.01)
            )
            meta = summary.meta
            for stage in STAGES:
                if stage not in meta["reused"] and stage in ("frames", "features", "matching"):
                    shared[stage] = (meta["seconds"][stage], meta["cpu_seconds"][stage])
            own = {s: (meta["seconds"][s], meta["cpu_seconds"][s]) for s in STAGES[3:]}
            rows.append((mapper, own, score(out, known), meta))
            first = first or out

    n = rows[0][3]["counts"]["kept"]
    print(
        f"{n} frames {rows[0][3]['cameras'][0]['width']}x{rows[0][3]['cameras'][0]['height']}, "
        f"SIFT {args.features} features, first octave {args.first_octave}, sequential overlap "
        f"{args.overlap}, {args.threads} thread(s)"
    )
    print("| stage | wall s | CPU s |")
    print("|---|---:|---:|")
    for stage, (wall, cpu) in shared.items():
        print(f"| {stage} (shared) | {wall:.1f} | {cpu:.1f} |")
    for mapper, own, _, _ in rows:
        for stage, (wall, cpu) in own.items():
            print(f"| {stage} ({mapper}) | {wall:.1f} | {cpu:.1f} |")
    for mapper, own, _, _ in rows:
        wall = sum(w for w, _ in shared.values()) + sum(w for w, _ in own.values())
        cpu = sum(c for _, c in shared.values()) + sum(c for _, c in own.values())
        print(f"| **total, {mapper}** | {wall:.1f} | {cpu:.1f} |")
    print()
    print(
        "| mapper | registered | models | centre error median / p90 | rotation error median / p90 | focal |"
    )
    print("|---|---:|---|---:|---:|---:|")
    for mapper, _, s, meta in rows:
        print(
            f"| {mapper} | {s['registered']}/{n} ({100 * s['registered'] / n:.0f}%) | "
            f"{meta['model']['models_found']} | {s['centre_median_cm']:.1f} / {s['centre_p90_cm']:.1f} cm | "
            f"{s['rotation_median_deg']:.2f} / {s['rotation_p90_deg']:.2f}° | "
            f"{meta['cameras'][0]['params'][0]:.1f} px |"
        )


if __name__ == "__main__":
    main()

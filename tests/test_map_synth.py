"""`reloc map` on a rendered video: poses recovered up to a similarity, resumable, and
the dataset read by `prepare` (split, units, the map's own co-visibility).

The video: one loop of 48 frames through the synthetic room (``reloc synth``'s
renderer, 320x240, f = 262.5 px, pinhole), written as mp4 by OpenCV (lossy).

Tolerance, after the least-squares similarity of the map's camera centres onto
the renderer's: median centre error < 3 cm, worst < 10 cm; median rotation error
< 1°, worst < 3°; focal within 2% of 262.5 px. Measured when this test was
written: 0.7 cm / 0.4° median (incremental and global mapping alike). The loop is
about 3.8 m long and 1.3 m across, without loop closure, so drift along it is
what limits the worst frame; at 320x240 a 0.3 px reprojection error is 0.07°.
The margins (4x on the medians) allow for COLMAP's randomness and codec changes,
while a wrong convention (mirrored map, wrong pose direction, K off by the
half-pixel) fails by degrees or decimetres.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from reloc_cli.data.read import read_dataset
from reloc_cli.mapping.camera import map_cameras, undistort_rgb
from reloc_cli.mapping.frame import compare_poses
from reloc_cli.mapping.pipeline import MapConfig, map_scene
from reloc_cli.mapping.select import SelectionOptions
from reloc_cli.mapping.sfm import SfmOptions
from reloc_cli.progress import Recorder
from reloc_cli.synth.config import SynthConfig, intrinsics
from reloc_cli.synth.render import build_scene, render_frame
from reloc_cli.synth.writer import plan_sequences

pytestmark = pytest.mark.slow

FRAMES = 48
WIDTH, HEIGHT = 320, 240
SRC = Path(__file__).resolve().parents[1] / "src"


def _write_video(path: Path) -> np.ndarray:
    config = SynthConfig(
        width=WIDTH, height=HEIGHT, frames_per_sequence=FRAMES, train_sequences=1, test_sequences=1
    )
    scene = build_scene(config)
    K = intrinsics(config)
    poses = plan_sequences(config)[0].world_from_cam_F44
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (WIDTH, HEIGHT))
    assert writer.isOpened()
    for world_from_cam in poses:
        rgb, _ = render_frame(scene, world_from_cam, K, WIDTH, HEIGHT)
        writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    writer.release()
    return poses


class Interrupt(Exception):
    pass


def _config(video: Path, out: Path, **kw) -> MapConfig:
    return MapConfig(
        input=video,
        out=out,
        selection=SelectionOptions(every=1),
        sfm=SfmOptions(first_octave=0, **kw),
    )


@pytest.fixture(scope="module")
def mapped(tmp_path_factory):
    """Map the video the hard way: killed (SIGKILL) during features, interrupted
    during matching, then run to the end."""
    root = tmp_path_factory.mktemp("map")
    video = root / "loop.mp4"
    poses = _write_video(video)
    out = root / "scene"
    # 1. A real process, killed once it is extracting features.
    env = {**os.environ, "PYTHONPATH": str(SRC), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "reloc_cli", "map", str(video), "--out", str(out)]
    proc = subprocess.Popen([*cmd, "--every", "1", "--quiet"], env=env)
    stages = out / "map-work" / "stages.json"
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline and proc.poll() is None:
        if stages.is_file() and "features" in stages.read_text():
            break
        time.sleep(0.05)
    assert proc.poll() is None, "map finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (out / "map.json").exists()

    # 2. Interrupted (as by Ctrl-C) after the first chunk of matching.
    class StopInMatching(Recorder):
        def update(self, task, advance=0, done=None, total=None, **info):
            super().update(task, advance, done, total, **info)
            if task == "matching" and self.done(task) > 0:
                raise Interrupt

    stop = StopInMatching()
    with pytest.raises(Interrupt):
        map_scene(_config(video, out), progress=stop)
    assert {"frames", "features", "matching"} <= set(stop.tasks())
    state = json.loads(stages.read_text())
    assert state["features"]["done"] and not state["matching"]["done"]

    # 3. To the end.
    summary = map_scene(_config(video, out))
    return summary, poses, out, video


def test_the_map_recovers_the_rendered_poses(mapped):
    summary, poses, out, _ = mapped
    frames = read_dataset(out)  # layout detected: the map is a COLMAP dataset
    assert len(frames) == summary.registered == FRAMES
    known = {f"frame-{i:06d}.png": T for i, T in enumerate(poses)}
    result = compare_poses({f.name: f.world_from_cam for f in frames}, known)
    centre, rotation = result.centre_error_N, result.rotation_error_deg_N
    assert np.median(centre) < 0.03 and centre.max() < 0.10, centre
    assert np.median(rotation) < 1.0 and rotation.max() < 3.0, rotation
    focal = summary.meta["cameras"][0]["params"][0]
    assert focal == pytest.approx(262.5, rel=0.02)


def test_resumed_run_reused_the_finished_stages(mapped):
    summary, *_ = mapped
    assert summary.meta["reused"] == ["frames", "features"]
    import pycolmap

    db = pycolmap.Database.open(mapped[2] / "map-work" / "database.db")
    try:
        # the killed run left no duplicates; the 6 test frames are not in the map's database
        assert db.num_images() == FRAMES - 6
    finally:
        db.close()
    # A rerun with nothing changed does nothing but write.
    again = map_scene(_config(mapped[3], mapped[2]))
    assert again.meta["reused"] == [
        "frames", "features", "matching", "mapping", "register", "undistort"
    ]  # fmt: skip
    assert again.meta["counts"] == summary.meta["counts"]


def test_dataset_files(mapped):
    _, _, out, _ = mapped
    meta = json.loads((out / "map.json").read_text())
    assert meta["units"] == "arbitrary" and meta["counts"]["kept"] == FRAMES
    frames = read_dataset(out)
    tests = [f.name for f in frames if f.split == "test"]
    listed = (out / "test_images.txt").read_text().split("\n")
    assert tests == sorted(n for n in listed if n and not n.startswith("#"))
    assert len(tests) == 6  # 12.5% of 48, in four blocks
    lines = [ln.split() for ln in (out / "frames.txt").read_text().splitlines()[1:]]
    assert [ln[1] for ln in lines] == [str(i) for i in range(FRAMES)]
    assert float(lines[10][2]) == pytest.approx(1.0, abs=0.01)  # frame 10 at 10 fps
    assert (out / "unregistered.txt").read_text().splitlines()[1:] == []
    # Undistorted PINHOLE images that the reader takes as they are.
    assert all(np.allclose(f.K, frames[0].K) for f in frames)
    camera = map_cameras(out)[0]
    assert (frames[0].width, frames[0].height) == (
        camera.undistorted.width,
        camera.undistorted.height,
    )


def test_query_undistortion_matches_the_maps_images(mapped):
    _, _, out, _ = mapped
    camera = map_cameras(out)[0]
    raw = cv2.cvtColor(
        cv2.imread(str(out / "map-work" / "frames" / "frame-000007.png")), cv2.COLOR_BGR2RGB
    )
    mine = undistort_rgb(camera, raw)
    theirs = cv2.cvtColor(cv2.imread(str(out / "images" / "frame-000007.png")), cv2.COLOR_BGR2RGB)
    assert mine.shape == theirs.shape
    assert np.abs(mine.astype(int) - theirs.astype(int)).mean() < 1.0


def test_prepare_reuses_the_model_and_knows_the_units(mapped, tmp_path):
    from reloc_cli.scene.io import load_scene
    from reloc_cli.scene.options import PrepareConfig
    from reloc_cli.scene.prepare import prepare_scene

    _, _, out, _ = mapped
    summary = prepare_scene(PrepareConfig(dataset=out, out=tmp_path / "scene.h5", covis="model"))
    scene = load_scene(tmp_path / "scene.h5")
    assert scene.provenance["units"] == "arbitrary"
    assert any("arbitrary units" in m for m in summary.messages)
    assert summary.frames_test == 6 and summary.frames_train == FRAMES - 6
    assert (
        summary.points > 1000
        and summary.counts["observations_dropped_reprojection"] < 0.05 * summary.observations
    )

"""The hand-worked case of tests/test_report.py (its docstring works out the figures):
two scenes' ground truth, a run whose poses are off by known amounts, and the files
`reloc report` reads for them. test_report_cli.py and test_report_html.py use it too."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from reloc_cli import geometry as g
from reloc_cli.data.frame import Frame
from reloc_cli.evaluation import ReportConfig, parse_thresholds
from reloc_cli.evaluation.summary import with_default
from reloc_cli.localization.pose_file import PoseRecord, write_pose_file
from reloc_cli.scene.data import CovisibilityTable, SceneData

# name -> (translation offset in cm, rotation offset in degrees); None = failed
ALPHA = {"a1": (1, 1), "a2": (2, 7), "a3": (6, 3), "a4": None}
BETA = {"b1": (3, 4), "b2": (1, 1)}  # b3 is in the ground truth only
BETA_GT = ["b1", "b2", "b3"]
THRESHOLDS = with_default(parse_thresholds(["2cm,2deg", "10cm,10deg"]))


def random_cam_from_world(rng: np.random.Generator) -> np.ndarray:
    return g.rigid(g.quat_wxyz_to_matrix(rng.normal(size=4)), rng.normal(size=3))


def unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def axis_angle(axis: np.ndarray, deg: float) -> np.ndarray:
    """Rodrigues: rotation by ``deg`` about a unit axis."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = np.radians(deg)
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k


def perturbed(gt_cam_from_world: np.ndarray, t_cm: float, r_deg: float, rng) -> np.ndarray:
    """An estimate whose centre is t_cm away and whose rotation is r_deg off."""
    world_from_cam = g.invert_rigid(gt_cam_from_world)
    R = world_from_cam[:3, :3] @ axis_angle(unit(rng), r_deg)
    centre = world_from_cam[:3, 3] + t_cm / 100.0 * unit(rng)
    return g.invert_rigid(g.rigid(R, centre))


def make_case(seed: int = 0):
    """Ground truth (scene -> name -> cam_from_world) and the run's records per scene."""
    rng = np.random.default_rng(seed)
    gt = {
        "alpha": {n: random_cam_from_world(rng) for n in ALPHA},
        "beta": {n: random_cam_from_world(rng) for n in BETA_GT},
    }
    records = {}
    for scene, offsets in (("alpha", ALPHA), ("beta", BETA)):
        recs = []
        for name, off in offsets.items():
            if off is None:
                recs.append(PoseRecord(name, None, 3, 1.0, "failed:too-few-inliers"))
            else:
                recs.append(PoseRecord(name, perturbed(gt[scene][name], *off, rng), 100, 1.0))
        records[scene] = recs
    return gt, records


def scene_data(name: str, gt: dict[str, np.ndarray], train: tuple[str, ...] = ()) -> SceneData:
    frames = [
        Frame(
            name=n,
            image_path=Path(f"/nowhere/{n}.png"),
            world_from_cam=g.invert_rigid(cam_from_world),
            K=np.eye(3),
            width=4,
            height=4,
            split="test",
            sequence="seq",
            index=i,
        )
        for i, (n, cam_from_world) in enumerate(gt.items())
    ]
    frames += [
        Frame(n, Path(f"/nowhere/{n}.png"), np.eye(4), np.eye(3), 4, 4, "train", "seq", 100 + i)
        for i, n in enumerate(train)
    ]
    return SceneData(
        name=name,
        root=Path("/nowhere"),
        frames=frames,
        neighbour_offsets_F1=np.zeros(len(frames) + 1, np.int64),
        neighbour_index=np.zeros(0, np.int64),
        covis=CovisibilityTable.empty(len(frames)),
    )


def write_case(root: Path, seed: int = 0):
    """Scene files (tiny HDF5 stand-ins), gt pose files and a run folder with side files."""
    gt, records = make_case(seed)
    scenes = {}
    for name in ("alpha", "beta"):
        path = root / f"{name}.h5"
        with h5py.File(path, "w") as fh:
            fh.attrs["stand_in"] = True
        scenes[path.resolve()] = scene_data(name, gt[name], train=(f"{name}-train0",))
        write_pose_file(
            root / "gt" / f"{name}.txt",
            [PoseRecord(n, T, 0, 0.0) for n, T in gt[name].items()],
        )
    run = root / "runA"
    for name in ("alpha", "beta"):
        write_pose_file(run / f"{name}.txt", records[name])
        meta = {"scene": str(root / f"{name}.h5"), "scene_name": name, "split": "test"}
        (run / f"{name}.txt.json").write_text(json.dumps(meta))
    (run / "log.txt").write_text("not a pose file\n")

    def loader(path: Path) -> SceneData:
        return scenes[Path(path).resolve()]

    return run, loader


def config(root: Path, run: Path, **kw) -> ReportConfig:
    """`reloc report`'s config for the case's run over both scene files, and its thresholds."""
    kw.setdefault("scenes", (root / "alpha.h5", root / "beta.h5"))
    kw.setdefault("extra_thresholds", THRESHOLDS[1:])
    return ReportConfig(runs=(run,), **kw)

"""A prepared scene gone bad (issues 13, 35): a truncated image after prepare (train and
localize), a flipped byte anywhere in the scene file (in an array or in the metadata),
a frame that cannot be a camera, and files of the first schema.
The checks every case makes are in helpers/bad_input.py."""

from __future__ import annotations

import random
import shutil
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from helpers.bad_input import BAD_INPUT_BOX, gt_poses, invoke, one_line, truncate
from helpers.box_scene import BoxScene, build_box_scene
from helpers.cli import TINY
from reloc_cli.errors import SceneFileError
from reloc_cli.scene import schema as S
from reloc_cli.scene.io import load_scene

BOX_OPTIONS = BAD_INPUT_BOX  # the box fixture's room: the one `trained` was trained on


@pytest.mark.parametrize("command", ["train", "localize"])
def test_a_truncated_image_after_prepare(command: str, tmp_path: Path, trained: Path) -> None:
    box = build_box_scene(tmp_path / "box", train_per_sequence=2, train_sequences=1)
    split = "train" if command == "train" else "test"
    image = next(Path(f.image_path) for f in box.scene.frames if f.split == split)
    truncate(image)
    if command == "train":
        args = ["train", box.path, "--out", tmp_path / "run", "--iterations", "2", *TINY]
    else:
        args = [
            "localize",
            "--scene",
            box.path,
            "--model",
            trained,
            "--out",
            tmp_path / "p.txt",
            "--other-scene",
        ]
    one_line(invoke(*args, "-q"), image.name, "truncated PNG")


def _chunk(path: Path, dataset: str) -> tuple[int, int] | None:
    with h5py.File(path, "r") as h5:
        ds = h5[dataset]
        if ds.size == 0:
            return None
        info = ds.id.get_chunk_info(0)
        return int(info.byte_offset), int(info.size)


SCENE_DATASETS = [
    *(f"{S.FRAMES}/{n}" for n in S.FRAME_DATASETS),
    *(f"{S.NEIGHBOURS}/{n}" for n in (S.NEIGHBOUR_OFFSETS, S.NEIGHBOUR_INDEX)),
    *(f"{S.COVIS}/{n}" for n in S.COVIS_DATASETS),
]


@pytest.mark.parametrize("dataset_name", SCENE_DATASETS)
def test_a_byte_flip_in_any_scene_array_is_caught(
    dataset_name: str, box: BoxScene, tmp_path: Path
) -> None:
    bad = Path(shutil.copyfile(box.path, tmp_path / "scene.h5"))
    offset, size = _chunk(bad, dataset_name)
    data = bytearray(bad.read_bytes())
    data[offset + size // 2] ^= 0x04
    bad.write_bytes(bytes(data))
    with pytest.raises(SceneFileError, match=f"/{dataset_name} fails its checksum"):
        load_scene(bad)
    one_line(invoke("train", bad, "--out", tmp_path / "run", *TINY), bad, "re-run `reloc prepare`")


def test_no_byte_flip_anywhere_goes_unnoticed(box: BoxScene, tmp_path: Path) -> None:
    """Flip random bytes over the whole file: each load fails or reads the same scene."""
    reference = load_scene(box.path)
    data = box.path.read_bytes()
    bad = tmp_path / "scene.h5"
    rng = random.Random(13)
    outcomes = {"refused": 0, "same": 0}
    for pos in rng.sample(range(len(data)), 150):
        flipped = bytearray(data)
        flipped[pos] ^= 1 << rng.randrange(8)
        bad.write_bytes(bytes(flipped))
        try:
            scene = load_scene(bad)
        except SceneFileError:
            outcomes["refused"] += 1
            continue
        assert _same_scene(scene, reference), f"byte {pos} flipped and read silently"
        outcomes["same"] += 1
    assert outcomes["refused"] > 50


def _same_scene(a: Any, b: Any) -> bool:
    def frame_key(f: Any) -> tuple:
        return (f.name, str(f.image_path), f.K.tobytes(), f.world_from_cam.tobytes(), f.split,
                f.sequence, f.index, f.width, f.height, str(f.depth_path), f.depth_scale)  # fmt: skip

    covis = [np.array_equal(getattr(a.covis, k), getattr(b.covis, k)) for k in vars(a.covis)]
    return (
        [frame_key(f) for f in a.frames] == [frame_key(f) for f in b.frames]
        and all(covis)
        and np.array_equal(a.neighbour_index, b.neighbour_index)
        and np.array_equal(a.neighbour_offsets_F1, b.neighbour_offsets_F1)
        and (a.name, str(a.root), a.provenance) == (b.name, str(b.root), b.provenance)
    )


def test_schema_1_files_stay_readable(box: BoxScene, tmp_path: Path) -> None:
    """A file as reloc wrote it before checksums (version 1: no filters, variable strings)."""
    old = tmp_path / "v1.h5"
    with h5py.File(box.path, "r") as src, h5py.File(old, "w") as dst:
        for key, value in src.attrs.items():
            dst.attrs[key] = value.decode() if isinstance(value, bytes) else value
        dst.attrs[S.ATTR_VERSION] = 1

        def copy(name: str, obj: Any) -> None:
            if isinstance(obj, h5py.Group):
                group = dst.require_group(name)
                for key, value in obj.attrs.items():
                    group.attrs[key] = value.decode() if isinstance(value, bytes) else value
            elif obj.dtype.kind == "S":
                strings = [s.decode() for s in obj[()]]
                dst.create_dataset(name, data=strings, dtype=h5py.string_dtype("utf-8"))
            else:
                dst[name] = obj[()]

        src.visititems(copy)
    assert _same_scene(load_scene(old), load_scene(box.path))


def _flip_object_header(path: Path, name: str) -> None:
    """Flip a byte inside the object header of group or dataset ``name`` (HDF5 keeps a
    checksum of each header, checked when the object is opened)."""
    with h5py.File(path, "r") as h5:
        address = h5py.h5o.get_info(h5[name].id).addr
    data = bytearray(path.read_bytes())
    data[address + 20] ^= 0x10
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("name", [S.FRAMES, S.NEIGHBOURS, S.COVIS, f"{S.FRAMES}/{S.FRAME_K}"])
def test_damaged_metadata_names_the_group(name: str, box: BoxScene, tmp_path: Path) -> None:
    """A flipped byte in an object header: "corrupt scene file (checksum)" naming the
    group, not h5py's "missing 'Unable to synchronously open object (...)'" (item 12)."""
    bad = Path(shutil.copyfile(box.path, tmp_path / "scene.h5"))
    _flip_object_header(bad, name)
    with pytest.raises(SceneFileError, match=f"corrupt scene file \\(checksum\\): /{name} fails"):
        load_scene(bad)
    line = one_line(invoke("train", bad, "--out", tmp_path / "run", *TINY), bad, f"/{name} ")
    assert "re-run `reloc prepare`" in line and "Unable to" not in line


def _edit_frames(path: Path, dataset: str, row: int, edit: Any) -> None:
    with h5py.File(path, "r+") as h5:
        values = h5[f"{S.FRAMES}/{dataset}"][()]
        edit(values[row])
        h5[f"{S.FRAMES}/{dataset}"][...] = values


def _negative_focal(K: np.ndarray) -> None:
    K[0, 0] = -K[0, 0]


def _zero_fy(K: np.ndarray) -> None:
    K[1, 1] = 0.0


def _skewed_last_row(K: np.ndarray) -> None:
    K[2, 0] = 0.5


def _scaled_rotation(T: np.ndarray) -> None:
    T[:3, :3] *= 2.0


CAMERA_CASES = {
    "a negative focal length": (S.FRAME_K, _negative_focal, "focal length <= 0"),
    "a zero focal length": (S.FRAME_K, _zero_fy, "focal length <= 0"),
    "a K whose last row is not 0 0 1": (S.FRAME_K, _skewed_last_row, "last row"),
    "a pose that is not rigid": (S.FRAME_WORLD_FROM_CAM, _scaled_rotation, "not a rigid"),
}


@pytest.mark.parametrize("command", ["train", "localize", "report"])
@pytest.mark.parametrize("case", list(CAMERA_CASES))
def test_an_impossible_camera_names_file_and_frame(
    case: str, command: str, box: BoxScene, trained: Path, tmp_path: Path
) -> None:
    """A scene file (checksums intact) whose frame cannot be a camera (item 13): one
    line naming the file and the frame, whatever command reads it."""
    dataset, edit, needle = CAMERA_CASES[case]
    bad = Path(shutil.copyfile(box.path, tmp_path / "scene.h5"))
    row = next(i for i, f in enumerate(box.scene.frames) if f.split == "test")
    _edit_frames(bad, dataset, row, edit)
    args = {
        "train": ["train", bad, "--out", tmp_path / "run", *TINY],
        "localize": ["localize", "--scene", bad, "--model", trained, "--out", tmp_path / "p.txt"],
        "report": ["report", gt_poses(box, tmp_path / "gt.txt"), "--scene", bad],
    }[command]
    frame = box.scene.frames[row].name
    one_line(invoke(*args), bad, f"frame {frame} ", needle)

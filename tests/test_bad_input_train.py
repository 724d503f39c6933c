"""Bad input to `reloc train` (issues 13, 35): settings that cannot fit in memory, a run
folder holding files it did not write, a scene without co-visibility for the multi-view
loss, stop signals, leftover temporaries, the loss's spelling, a negative seed, and bad
input to a data-parallel launch (--nproc). Each case is one row; the
checks every case makes are in helpers/bad_input.py."""

from __future__ import annotations

import json
import os
import shutil
import signal
from dataclasses import replace
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
import torch

from helpers.bad_input import BAD_INPUT_BOX, digest, invoke, one_line
from helpers.box_scene import BoxScene
from helpers.cli import TINY
from reloc_cli.scene.data import CovisibilityTable
from reloc_cli.scene.io import save_scene
from reloc_cli.training import loop
from reloc_cli.training.checkpoint import read_checkpoint

BOX_OPTIONS = BAD_INPUT_BOX  # the box fixture's room: the one `trained` was trained on


@pytest.mark.parametrize(
    ("height", "memory"), [(100_000, None), (480, 2**20)], ids=["huge", "small-machine"]
)
def test_train_refuses_a_setting_that_cannot_fit(
    height: int, memory: int | None, box: BoxScene, tmp_path: Path, monkeypatch
) -> None:
    from reloc_cli.training import guards

    if memory is not None:
        monkeypatch.setattr(guards, "device_memory_bytes", lambda device: memory)
    args = [a if a != "48" else str(height) for a in TINY]
    line = one_line(invoke("train", box.path, "--out", tmp_path / "run", *args), "--image-height")
    assert "needs about" in line and "images are 48 px high" in line
    assert not (tmp_path / "run" / "checkpoint.pt").exists()


RUN_FOLDER_CASES = {
    "someone's config.json": ("config.json", '{"project": "mine"}\n'),
    "someone's metrics.jsonl": ("metrics.jsonl", "step,loss\n1,0.5\n"),
    "binary metrics.jsonl": ("metrics.jsonl", "\0\1\2"),
}


@pytest.mark.parametrize("case", list(RUN_FOLDER_CASES))
def test_a_new_run_never_replaces_files_it_did_not_write(
    case: str, box: BoxScene, tmp_path: Path
) -> None:
    name, text = RUN_FOLDER_CASES[case]
    run = tmp_path / "project"
    run.mkdir()
    (run / name).write_text(text)
    before = digest(run)
    one_line(invoke("train", box.path, "--out", run, "--iterations", "2", *TINY), name, "--out")
    assert digest(run) == before


def test_a_run_killed_before_its_first_checkpoint_starts_afresh(
    box: BoxScene, tmp_path: Path, trained: Path
) -> None:
    run = tmp_path / "run"
    run.mkdir()
    for name in ("config.json", "metrics.jsonl"):  # what such a run leaves
        shutil.copyfile(trained / name, run / name)
    result = invoke("train", box.path, "--out", run, "--iterations", "2", *TINY)
    assert result.exit_code == 0, result.output
    lines = (run / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(line)["iteration"] for line in lines] == [2]  # not the old run's


def test_multi_loss_on_a_scene_without_covisibility(box: BoxScene, tmp_path: Path) -> None:
    empty = CovisibilityTable(
        kp_offsets_F1=np.zeros(len(box.scene.frames) + 1, np.int64),
        kp_xy_N2=np.zeros((0, 2), np.float32),
        kp_point_xyz_N3=np.zeros((0, 3), np.float32),
        obs_offsets_N1=np.zeros(1, np.int64),
        obs_frame_M=np.zeros(0, np.int64),
        obs_xy_M2=np.zeros((0, 2), np.float32),
    )
    scene = save_scene(
        tmp_path / "none.h5", replace(box.scene, covis=empty, provenance={"covis": "none"})
    )
    for loss in ("ang+multi", "ang+multi+photo"):
        line = one_line(
            invoke("train", scene, "--out", tmp_path / loss, "--loss", loss, *TINY),
            "--covis none",
            loss,
        )
        assert "needs co-visibility" in line
        assert not (tmp_path / loss / "checkpoint.pt").exists()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_stop_signal_saves_a_checkpoint(
    sig: signal.Signals, box: BoxScene, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    original, calls = loop.compute_loss, {"n": 0}

    def signal_third(*a: Any, **k: Any) -> Any:
        calls["n"] += 1
        if calls["n"] == 3:
            os.kill(os.getpid(), sig)
        return original(*a, **k)

    monkeypatch.setattr(loop, "compute_loss", signal_third)
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    result = invoke("train", box.path, "--out", tmp_path / "run", "--iterations", "10", *TINY)
    assert result.exit_code == 130, result.output
    assert "--resume" in result.stderr and "Traceback" not in result.output
    assert read_checkpoint(tmp_path / "run")["iteration"] == 3  # the step finished, then saved
    assert {s: signal.getsignal(s) for s in handlers} == handlers  # put back after training


def test_stale_temporaries_are_removed_on_start(run_copy: Path, box: BoxScene) -> None:
    stale = [run_copy / ".checkpoint.pt.k1ll3d.tmp", run_copy / ".config.json.x.tmp"]
    (run_copy / "snapshots").mkdir()
    stale.append(run_copy / "snapshots" / ".iter-0000002.pt.abc.tmp")
    for path in stale:
        path.write_bytes(b"\0" * 1000)
    keep = run_copy / "notes.tmp"  # not ours: stays
    keep.write_text("mine")
    result = invoke("train", box.path, "--out", run_copy, "--resume", "--iterations", "4", "-q")
    assert result.exit_code == 0, result.output
    assert not any(p.exists() for p in stale) and keep.exists()


def test_loss_spelling_is_stored_canonically(box: BoxScene, tmp_path: Path) -> None:
    run = tmp_path / "run"
    result = invoke("train", box.path, "--out", run, "--loss", "ANG+Photo", "--iterations", "2",
                    *TINY)  # fmt: skip
    assert result.exit_code == 0, result.output
    assert read_checkpoint(run)["config"]["loss"] == "ang+photo"
    assert json.loads((run / "config.json").read_text())["meta"]["loss_spec"] == "ang+photo"
    result = invoke("train", box.path, "--out", run, "--resume", "--loss", "ang+photo",
                    "--iterations", "3", "-q")  # fmt: skip
    assert result.exit_code == 0, result.output


def test_train_seed_must_not_be_negative(box: BoxScene, tmp_path: Path) -> None:
    """A numpy ValueError before options were checked fields (issue 35, item 8)."""
    args = ["train", box.path, "--out", tmp_path / "run", "--seed", "-1", *TINY]
    one_line(invoke(*args), "--seed must be >= 0, got -1")
    assert not (tmp_path / "run").exists()


def _flipped_scene(box: BoxScene, tmp: Path) -> Path:
    bad = Path(shutil.copyfile(box.path, tmp / "flipped.h5"))
    with h5py.File(bad, "r") as h5:
        address = h5py.h5o.get_info(h5["frames"].id).addr
    data = bytearray(bad.read_bytes())
    data[address + 20] ^= 0x10
    bad.write_bytes(bytes(data))
    return bad


def _crafted_resume(run: Path) -> None:
    payload = torch.load(run / "checkpoint.pt", weights_only=True)
    payload["iteration"] = -5
    torch.save(payload, run / "checkpoint.pt")


NPROC_CASES = {
    # name: (extra arguments, what the line says)
    "a damaged scene file": ([], "corrupt scene file (checksum)"),
    "a text file as scene": ([], "not an HDF5 file"),
    "someone's config.json in --out": ([], "config.json"),
    "a run folder that already holds a checkpoint": ([], "pass --resume"),
    "a crafted checkpoint to resume": (["--resume"], "iteration is -5"),
    "a setting that cannot fit": (["--image-height", "100000"], "needs about"),
}


def _nproc_inputs(case: str, box: BoxScene, tmp: Path, run: Path) -> tuple[Path, Path]:
    """The scene file and run folder of an NPROC_CASES row."""
    if case == "a damaged scene file":
        return _flipped_scene(box, tmp), tmp / "new"
    if case == "a text file as scene":
        (tmp / "notes.txt").write_text("hi\n")
        return tmp / "notes.txt", tmp / "new"
    if case == "someone's config.json in --out":
        (tmp / "mine").mkdir()
        (tmp / "mine" / "config.json").write_text('{"project": "mine"}\n')
        return box.path, tmp / "mine"
    if case == "a crafted checkpoint to resume":
        _crafted_resume(run)
    if case in ("a crafted checkpoint to resume", "a run folder that already holds a checkpoint"):
        return box.path, run
    return box.path, tmp / "new"


@pytest.mark.parametrize("case", list(NPROC_CASES))
def test_nproc_checks_its_inputs_before_starting_processes(
    case: str, box: BoxScene, run_copy: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`train --nproc 2` with bad input: one line from the launcher, before torchrun
    starts (not one from each process and a third suggesting --resume)."""
    from reloc_cli.cli import torchrun

    extra, needle = NPROC_CASES[case]
    scene, out = _nproc_inputs(case, box, tmp_path, run_copy)
    monkeypatch.setattr(torchrun, "run_torchrun", lambda *a, **k: pytest.fail("torchrun ran"))
    args = ["train", scene, "--out", out, "--nproc", "2", "--iterations", "2", *TINY, *extra]
    line = one_line(invoke(*args), needle)
    assert "data-parallel training failed" not in line

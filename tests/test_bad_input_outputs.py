"""Bad input and faults (issue 13), every command's outputs: a folder that cannot be
written, a full disk, SIGTERM while a file is written, and the mode of a replaced file.
Each case is one row; the checks every case makes are in helpers/bad_input.py.

How each fault is produced, also as root (CI runs as root, and permission bits do not
stop root), is in docs/reliability.md:

- an unwritable folder: ``deny_writes`` (chmod for a normal user; as root,
  creating files there fails with EACCES through a patched ``tempfile.mkstemp``,
  which is what every output probe and atomic write uses), and, without any
  patching, a folder path under a regular file (ENOTDIR);
- a full disk: the temporary file of an atomic write is a link to /dev/full,
  so the kernel itself answers ENOSPC;
- a disk that fills midway (issue 35): the file size limit (RLIMIT_FSIZE) of this
  process, which, as a filling disk does, lets a write through in part and fails
  the next (EFBIG, where the disk says ENOSPC); and, where this process may mount
  one (root), a real tmpfs of a few hundred kB; for COLMAP, whose database aborts
  the process on a full disk, the free space the OS reports (``shutil.disk_usage``);
- SIGTERM: sent to this process by ``os.kill`` while a file is being written.
"""

from __future__ import annotations

import errno
import os
import resource
import shutil
import signal
import subprocess
import tempfile
from collections import namedtuple
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from helpers.bad_input import BAD_INPUT_BOX, digest, gt_poses, invoke, one_line, temporaries
from helpers.box_scene import BoxScene
from helpers.cli import TINY
from reloc_cli.cli.common import Loaders
from reloc_cli.training.checkpoint import read_checkpoint

BOX_OPTIONS = BAD_INPUT_BOX  # the box fixture's room: the one `trained` was trained on


@pytest.fixture
def deny_writes(monkeypatch: pytest.MonkeyPatch) -> Callable[[Path], Path]:
    """``deny(folder)``: creating files in ``folder`` (or below) fails with EACCES."""
    restore: list[Path] = []

    def deny(folder: Path) -> Path:
        folder.mkdir(parents=True, exist_ok=True)
        if os.geteuid() != 0:
            folder.chmod(0o555)
            restore.append(folder)
            return folder
        real = tempfile.mkstemp

        def mkstemp(suffix=None, prefix=None, dir=None, text=False):
            if dir is not None and Path(dir).resolve().is_relative_to(folder.resolve()):
                raise PermissionError(errno.EACCES, "Permission denied", str(dir))
            return real(suffix, prefix, dir, text)

        real_dtemp = tempfile.mkdtemp

        def mkdtemp(suffix=None, prefix=None, dir=None):
            if dir is not None and Path(dir).resolve().is_relative_to(folder.resolve()):
                raise PermissionError(errno.EACCES, "Permission denied", str(dir))
            return real_dtemp(suffix, prefix, dir)

        monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
        monkeypatch.setattr(tempfile, "mkdtemp", mkdtemp)
        return folder

    yield deny
    for folder in restore:
        folder.chmod(0o755)


@pytest.fixture
def disk_full(monkeypatch: pytest.MonkeyPatch) -> Callable[[str], None]:
    """``fill(name)``: the atomic write of any file called ``name`` meets ENOSPC."""
    if not Path("/dev/full").exists():
        pytest.skip("/dev/full is not available")
    real = tempfile.mkstemp

    def fill(name: str) -> None:
        def mkstemp(suffix=None, prefix=None, dir=None, text=False):
            if prefix == f".{name}.":
                link = Path(dir) / f"{prefix}full{suffix}"
                link.symlink_to("/dev/full")
                return os.open(link, os.O_WRONLY), str(link)
            return real(suffix, prefix, dir, text)

        monkeypatch.setattr(tempfile, "mkstemp", mkstemp)

    return fill


WRITE_CASES = {
    # name: (arguments, with {ro} the unwritable folder, {run} a finished run, ...)
    "prepare --out in a read-only folder (default workdir)": (
        ["prepare", "{data}", "--out", "{ro}/scene.h5", "-q"],
        "{ro}/scene.h5",
    ),
    "prepare --workdir in a read-only folder": (
        ["prepare", "{data}", "--out", "{tmp}/scene.h5", "--workdir", "{ro}/work", "-q"],
        "{ro}/work",
    ),
    "train --out in a read-only folder": (
        ["train", "{box}", "--out", "{ro}/run", "--iterations", "2", *TINY],
        "{ro}/run",
    ),
    "train --resume in a read-only run folder": (
        ["train", "{box}", "--out", "{ro_run}", "--resume", "--iterations", "5", "-q"],
        "{ro_run}",
    ),
    "localize --out in a read-only folder": (
        ["localize", "--scene", "{box}", "--model", "{run}", "--out", "{ro}/poses.txt", "-q"],
        "{ro}/poses.txt",
    ),
    "report --plot into a read-only folder": (
        ["report", "{poses}", "--scene", "{box}", "--plot", "{ro}/plot.png"],
        "{ro}/plot.png",
    ),
    "synth into a read-only folder": (
        ["synth", "{ro}/scene", "--frames", "2", "--width", "64", "--height", "48", "-q"],
        "{ro}/scene",
    ),
}


@pytest.mark.parametrize("case", list(WRITE_CASES))
@pytest.mark.parametrize("fault", ["read-only folder", "folder under a file"])
def test_unwritable_output_is_one_line_before_any_work(
    case: str,
    fault: str,
    box: BoxScene,
    trained: Path,
    dataset: Path,
    tmp_path: Path,
    deny_writes: Callable[[Path], Path],
) -> None:
    args, named = WRITE_CASES[case]
    ro_run = Path(shutil.copytree(trained, tmp_path / "ro-run" / "run"))
    if fault == "read-only folder":
        ro = deny_writes(tmp_path / "ro")
        deny_writes(ro_run)
    else:  # a regular file where a folder should be: ENOTDIR, no patching at all
        ro = tmp_path / "a-file"
        ro.write_text("not a folder\n")
        if "ro_run" in " ".join(args):
            pytest.skip("a run folder under a file cannot hold a run to resume")
    before = digest(ro_run) | digest(box.path) | digest(dataset)
    poses = gt_poses(box, tmp_path / "poses.txt")
    loaded = []
    fill = {
        "ro": ro, "ro_run": ro_run, "run": trained, "box": box.path, "data": dataset,
        "tmp": tmp_path, "poses": poses,
    }  # fmt: skip
    result = invoke(
        *[a.format(**fill) for a in args], loaders=Loaders(model=lambda *a: loaded.append(a))
    )
    one_line(result, named.format(**fill).split("/")[-1])
    assert not loaded, "localize loaded the model before checking its output"
    assert digest(ro_run) | digest(box.path) | digest(dataset) == before
    assert not temporaries(tmp_path)


DISK_FULL_CASES = {
    "train: the first checkpoint": ("checkpoint.pt", "new", "no checkpoint was written yet"),
    "train --resume: a later checkpoint": (
        "checkpoint.pt",
        "resume",
        "the last checkpoint is kept",
    ),
    "prepare: the scene file": ("scene.h5", "prepare", ""),
    "localize: the pose file": ("poses.txt", "localize", ""),
}


@pytest.mark.parametrize("case", list(DISK_FULL_CASES))
def test_disk_full_is_one_line_and_keeps_the_last_file(
    case: str,
    box: BoxScene,
    trained: Path,
    dataset: Path,
    tmp_path: Path,
    disk_full: Callable[[str], None],
) -> None:
    name, kind, kept = DISK_FULL_CASES[case]
    run = tmp_path / "run"
    if kind == "new":
        args = ["train", box.path, "--out", run, "--iterations", "2", *TINY]
        target = run / name
    elif kind == "resume":
        shutil.copytree(trained, run)
        args = ["train", box.path, "--out", run, "--resume", "--iterations", "5", "-q"]
        target = run / name
    elif kind == "prepare":
        target = tmp_path / name
        assert invoke("prepare", dataset, "--out", target, "--covis", "none", "-q").exit_code == 0
        args = ["prepare", dataset, "--out", target, "--covis", "none", "-q"]
    else:
        target = tmp_path / name
        args = ["localize", "--scene", box.path, "--model", trained, "--out", target, "-q"]
    before = digest(target) if target.is_file() else {}
    disk_full(name)
    line = one_line(invoke(*args), "no space left writing", target)
    assert line.endswith(kept)
    assert (digest(target) if target.is_file() else {}) == before
    assert not temporaries(tmp_path)


def test_disk_full_appending_the_metrics_log(tmp_path: Path) -> None:
    """metrics.jsonl is appended in place, not atomically: here it is /dev/full itself."""
    from reloc_cli.errors import OutputError
    from reloc_cli.training.metrics_log import append_metrics

    if not Path("/dev/full").exists():
        pytest.skip("/dev/full is not available")
    log = tmp_path / "metrics.jsonl"
    log.symlink_to("/dev/full")
    with pytest.raises(OutputError, match=f"no space left writing {log}"):
        append_metrics(log, {"iteration": 1, "loss": 0.5})


SIGTERM_CASES = {
    # name: (what is being written when SIGTERM comes, exit code)
    "prepare writing the scene file": ("scene.h5", 130),
    "localize writing the pose file": ("poses.txt", 130),
    "train writing a checkpoint": ("checkpoint.pt", 130),
    "synth writing a frame": ("frame", 130),
}


@pytest.mark.parametrize("case", list(SIGTERM_CASES))
def test_sigterm_while_writing_leaves_no_half_file(
    case: str,
    box: BoxScene,
    trained: Path,
    dataset: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import reloc_cli.atomic as atomic
    import reloc_cli.synth.writer as writer

    name, code = SIGTERM_CASES[case]
    target = tmp_path / name
    if name == "frame":
        real_frame = writer._write_frame
        calls = []

        def killing_frame(*a: Any) -> None:
            calls.append(1)
            if len(calls) == 2:
                os.kill(os.getpid(), signal.SIGTERM)
            real_frame(*a)

        monkeypatch.setattr(writer, "_write_frame", killing_frame)
        args = ["synth", tmp_path / "room", "--frames", "2", "--width", "64", "--height", "48"]
    else:
        real_fsync = atomic._fsync

        def killing_fsync(path: Path) -> None:
            if path.name.startswith(f".{name}."):
                os.kill(os.getpid(), signal.SIGTERM)
            real_fsync(path)

        monkeypatch.setattr(atomic, "_fsync", killing_fsync)
        args = {
            "scene.h5": ["prepare", dataset, "--out", target, "--covis", "none"],
            "poses.txt": ["localize", "--scene", box.path, "--model", trained, "--out", target],
            "checkpoint.pt": [
                "train",
                box.path,
                "--out",
                tmp_path / "run",
                "--iterations",
                "3",
                "--checkpoint-every",
                "2",
                *TINY[:-1],
            ],
        }[name]
    result = invoke(*args, "-q")
    assert result.exit_code == code, result.output
    assert "Traceback" not in result.output
    assert not temporaries(tmp_path) and not list(tmp_path.glob(".room.*"))
    if name == "checkpoint.pt":  # deferred: the write completes, then training stops
        assert read_checkpoint(tmp_path / "run")["iteration"] == 2
    else:
        assert not target.exists() and not (tmp_path / "room").exists()


def test_atomic_outputs_keep_the_mode(tmp_path: Path) -> None:
    from reloc_cli.atomic import write_text_atomic

    umask = os.umask(0o022)
    os.umask(umask)
    path = tmp_path / "out.txt"
    write_text_atomic(path, "first\n")
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's 0600
    path.chmod(0o640)
    write_text_atomic(path, "second\n")
    assert path.stat().st_mode & 0o777 == 0o640 and path.read_text() == "second\n"


@pytest.fixture
def file_size_limit() -> Any:
    """``limit(n)``: writes past ``n`` bytes of a file fail (a short write, then EFBIG),
    until the test ends; SIGXFSZ is ignored meanwhile so that the write only fails."""
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    handler = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)

    def limit(n: int) -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (n, hard))

    yield limit
    resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    signal.signal(signal.SIGXFSZ, handler)


def test_a_checkpoint_write_cut_short_is_one_line(
    box: BoxScene, tmp_path: Path, file_size_limit: Any
) -> None:
    """torch.save to a file that stops growing midway raised a RuntimeError of many
    lines ("unexpected pos ..."); now one line, and no checkpoint half-written."""
    run = tmp_path / "run"
    file_size_limit(200_000)  # config.json and metrics.jsonl fit, the checkpoint does not
    result = invoke("train", box.path, "--out", run, "--iterations", "2", *TINY)
    file_size_limit(resource.RLIM_INFINITY)
    line = one_line(result, run / "checkpoint.pt", "file too large")
    assert line.endswith("no checkpoint was written yet")
    assert not (run / "checkpoint.pt").exists() and not temporaries(tmp_path)


@pytest.fixture
def small_disk(tmp_path: Path) -> Any:
    """``disk(kib)``: a folder on a tmpfs of that size (root only; skipped elsewhere)."""
    mounts: list[Path] = []

    def disk(kib: int) -> Path:
        folder = tmp_path / f"disk{len(mounts)}"
        folder.mkdir()
        if os.geteuid() != 0 or shutil.which("mount") is None:
            pytest.skip("mounting a small tmpfs needs root")
        done = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={kib}k", "tmpfs", str(folder)],
            capture_output=True,
        )
        if done.returncode != 0:
            pytest.skip("this machine does not let the tests mount a tmpfs")
        mounts.append(folder)
        return folder

    yield disk
    for folder in mounts:
        subprocess.run(["umount", str(folder)], check=False)


def test_a_full_disk_at_the_first_checkpoint(box: BoxScene, small_disk: Any) -> None:
    """The real fault: a run folder on a disk that fills while the checkpoint is written."""
    run = small_disk(300) / "run"
    line = one_line(invoke("train", box.path, "--out", run, "--iterations", "2", *TINY))
    assert f"no space left writing {run / 'checkpoint.pt'}" in line
    assert line.endswith("no checkpoint was written yet")
    assert not (run / "checkpoint.pt").exists() and not temporaries(run)


def test_a_full_disk_in_the_colmap_work_folder(dataset: Path, small_disk: Any) -> None:
    """COLMAP's database aborts the whole process (SIGABRT and a C++ stack) on a full
    disk: the free space is checked before COLMAP writes."""
    workdir = small_disk(300) / "work"
    args = ["prepare", dataset, "--out", workdir.parent / "s.h5", "--workdir", workdir, "-q"]
    one_line(invoke(*args), f"no space left on {workdir}", "--workdir on another disk")


_Usage = namedtuple("_Usage", "total used free")


def test_colmap_needs_room_before_it_writes(
    dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """As the OS reports it: 100 kB free where COLMAP's database would go."""
    monkeypatch.setattr(shutil, "disk_usage", lambda path: _Usage(10**9, 10**9 - 10**5, 10**5))
    out, workdir = tmp_path / "s.h5", tmp_path / "work"
    args = ["prepare", dataset, "--out", out, "--workdir", workdir, "-q"]
    line = one_line(invoke(*args), f"no space left on {workdir}", "0.1 MB free")
    assert "COLMAP's database" in line
    assert not out.exists() and not (workdir / "database.db").exists()


def test_colmap_failing_on_a_full_disk_is_one_line(
    dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Where pycolmap raises (it cannot open its database on a disk that filled up
    meanwhile), the error says the disk is full, not pycolmap's words."""
    from reloc_cli.scene import colmap_steps, covis_colmap

    def full(*args: Any, **kwargs: Any) -> None:
        raise RuntimeError("No registered database factory succeeded.")

    monkeypatch.setattr(colmap_steps, "match", full)
    monkeypatch.setattr(covis_colmap, "free_bytes", lambda folder: 4096)
    workdir = tmp_path / "work"
    args = ["prepare", dataset, "--out", tmp_path / "s.h5", "--workdir", workdir, "-q"]
    one_line(invoke(*args), f"no space left on {workdir}", "COLMAP's work folder")

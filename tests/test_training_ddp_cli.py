"""`reloc train --nproc 2` end to end: torchrun, Ctrl-C, resume, a killed rank; and
`reloc train-all` (a failed scene reported, the next one trained, a rerun skips it).

Real processes throughout (the CLI, torchrun's agent, two gloo ranks), one thread
per rank; slow because every launch starts four Python processes.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import reloc_cli
from helpers.box_scene import BoxScene, build_box_scene
from reloc_cli.training.checkpoint import read_checkpoint
from reloc_cli.training.metrics_log import read_metrics

SRC = Path(reloc_cli.__file__).resolve().parents[1]
TINY = [
    "--arch", "tiny", "--image-height", "48", "--lr", "1e-3", "--device", "cpu",
    "--threads", "1", "--checkpoint-every", "5", "--log-every", "5", "--no-plots", "--quiet",
]  # fmt: skip
WAIT_S = 600  # a loaded machine may take minutes to start four Python processes


def env() -> dict[str, str]:
    return {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]),
        "OMP_NUM_THREADS": "1",
    }


def reloc(*args: str) -> list[str]:
    return [sys.executable, "-m", "reloc_cli", *args]


def wait_for_iteration(run: Path, at_least: int, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        records = read_metrics(run / "metrics.jsonl")
        if records and records[-1]["iteration"] >= at_least:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.2)
    raise AssertionError(f"no iteration {at_least} within {WAIT_S} s")


def rank_pid(rank: int, ancestor: int) -> int:
    """The pid of the training process with RANK=rank below ``ancestor``."""
    parents = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
                parents[int(entry.name)] = int(fields[1])
            except (OSError, IndexError, ValueError):
                continue
    for pid in parents:
        p = pid
        while p in parents and p != ancestor:
            p = parents[p]
        if p != ancestor or pid == ancestor:
            continue
        try:
            environ = (Path("/proc") / str(pid) / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if f"RANK={rank}".encode() in environ and b"LOCAL_RANK=" + str(rank).encode() in environ:
            return pid
    raise AssertionError(f"no rank {rank} below pid {ancestor}")


@pytest.mark.slow
def test_nproc_ctrl_c_resume_and_a_killed_rank(box: BoxScene, tmp_path: Path) -> None:
    run = tmp_path / "run"
    train = reloc(
        "train", str(box.path), "--out", str(run), "--nproc", "2", "--iterations", "100000", *TINY
    )

    # Ctrl-C: all ranks stop after the same step, rank 0 leaves a checkpoint, exit 130
    proc = subprocess.Popen(train, env=env(), stderr=subprocess.PIPE, text=True)
    wait_for_iteration(run, 10, proc)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=WAIT_S)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "error:" not in stderr, stderr
    payload = read_checkpoint(run)
    stopped = int(payload["iteration"])
    assert stopped >= 10 and payload["world_size"] == 2
    stored = json.loads((run / "config.json").read_text())
    assert stored["result"]["interrupted"] and stored["result"]["iterations_done"] == stopped
    assert stored["distributed"]["world_size"] == 2
    assert f"checkpoint at iteration {stopped}" in stderr and "--resume --nproc 2" in stderr

    # resume on 2 ranks; once it has checkpointed past the Ctrl-C, rank 1 is killed: the
    # run stops with one line and the last checkpoint stays usable
    proc = subprocess.Popen([*train, "--resume"], env=env(), stderr=subprocess.PIPE, text=True)
    # logs and checkpoints every 5 steps, the log line first: once a line past stopped + 5
    # is there, a checkpoint past stopped has been written
    wait_for_iteration(run, stopped + 6, proc)
    os.kill(rank_pid(1, proc.pid), signal.SIGKILL)
    killed = time.monotonic()
    _, stderr = proc.communicate(timeout=WAIT_S)
    took = time.monotonic() - killed
    assert proc.returncode == 1, stderr
    # rank 0 says what it saw, then the launcher which rank failed and what to do; no
    # traceback or log lines of torchrun's
    assert "Traceback" not in stderr and "ChildFailedError" not in stderr, stderr
    errors = [line for line in stderr.splitlines() if line.startswith("error:")]
    assert 1 <= len(errors) <= 2, stderr
    assert all(line.startswith("error: rank 0 of 2 lost contact") for line in errors[:-1])
    payload = read_checkpoint(run)
    kept = int(payload["iteration"])
    assert kept > stopped and payload["world_size"] == 2
    assert errors[-1].startswith(
        "error: data-parallel training failed: rank 1 was stopped by signal 9 (SIGKILL); "
        f"the last checkpoint (iteration {kept})"
    ), errors[-1]
    assert errors[-1].endswith("--resume --nproc 2")
    # the resumed steps follow the interrupted ones in one log, written by rank 0 only
    iterations = [r["iteration"] for r in read_metrics(run / "metrics.jsonl")]
    assert iterations == sorted(set(iterations)) and iterations[-1] > stopped
    # torchrun stops the other rank within its monitor interval, SIGKILL after 30 s; the
    # rest is process exit on a busy machine
    assert took < 90, took


@pytest.mark.slow
def test_train_all_reports_a_failed_scene_and_skips_finished_ones(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from typer.testing import CliRunner

    from reloc_cli.cli.app import app

    for name, value in env().items():  # what the scenes' processes inherit
        monkeypatch.setenv(name, value)
    scene = build_box_scene(tmp_path / "a", width=64, height=48).path
    room = scene.rename(scene.with_name("room-a.h5"))
    broken = tmp_path / "broken.h5"
    broken.write_bytes(b"not a scene file")
    out = tmp_path / "runs"
    # train-all in this process, each scene in its own; one slot: the room starts after
    # the broken file has failed
    args = [
        "train-all", str(broken), str(room), "--out", str(out), "--jobs", "1",
        "--devices", "cpu", "--quiet",
        "--train-args", " ".join([*(a for a in TINY if a not in ("--device", "cpu", "--quiet")),
                                  "--iterations", "6"]),
    ]  # fmt: skip

    def rows(output: str) -> dict[str, str]:
        return {line.split("│")[1].strip(): line for line in output.splitlines() if "│" in line}

    first = CliRunner().invoke(app, args)
    assert first.exit_code == 1, first.output
    assert "1 of 2 scenes failed" in first.stderr
    table = rows(first.stdout)
    assert "done" in table["room-a"] and "failed" in table["broken"]
    error_lines = [line for line in (out / "logs" / "broken.log").read_text().splitlines()
                   if line.startswith("error:")]  # fmt: skip
    assert len(error_lines) == 1 and "broken.h5" in error_lines[0]
    assert read_checkpoint(out / "room-a")["iteration"] == 6
    assert not (out / "broken" / "checkpoint.pt").exists()
    # a rerun skips the finished scene and tries the failed one again
    second = CliRunner().invoke(app, args)
    assert second.exit_code == 1, second.output
    table = rows(second.stdout)
    assert "finished" in table["room-a"] and "failed" in table["broken"]
    assert (out / "logs" / "room-a.log").read_text().count("$ ") == 1  # not started again
    assert (out / "logs" / "broken.log").read_text().count("$ ") == 2

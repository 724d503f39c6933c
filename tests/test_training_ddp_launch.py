"""The launchers without launching: what `reloc train --nproc` hands torchrun, the
checks `train-all` makes before it starts anything, and its bookkeeping."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from helpers.box_scene import BoxScene
from helpers.cli import one_error_line
from reloc_cli.cli import torchrun as launcher
from reloc_cli.cli.app import app
from reloc_cli.errors import ConfigError
from reloc_cli.training.config import TrainConfig
from reloc_cli.training.many import SceneJob, plan, run_state, summarize, train_many

BOX_OPTIONS = {"train_per_sequence": 4, "test_frames": 1}  # the box fixture's room


def test_nproc_hands_torchrun_the_given_options(
    box: BoxScene, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen: dict[str, Any] = {}

    def fake_run(command: list[str], env: dict[str, str] | None = None) -> launcher.Launch:
        seen["command"], seen["env"] = command, env
        return launcher.Launch(0)

    monkeypatch.setattr(launcher, "run_torchrun", fake_run)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    out = tmp_path / "run"
    args = ["train", str(box.path), "--out", str(out), "--nproc", "2", "--loss", "ang+multi",
            "--lr", "1e-05", "--threads", "3", "-q", "--device", "cpu", "--no-plots"]  # fmt: skip
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    command = seen["command"]
    assert command[:7] == [
        sys.executable, "-m", "reloc_cli.cli.torchrun", "--standalone", "--nproc-per-node=2",
        "-m", "reloc_cli",
    ]  # fmt: skip
    # only what was given (not the defaults), --nproc left out, the scene first
    assert command[7:9] == ["train", str(box.path)]
    assert sorted(command[9:]) == sorted([
        f"--out={out}", "--loss=ang+multi", "--lr=1e-05", "--device=cpu", "--threads=3",
        "--no-plots", "--quiet",
    ])  # fmt: skip
    assert seen["env"]["OMP_NUM_THREADS"] == "3"
    assert not out.exists()  # nothing trained in this process


def test_nproc_refusals(box: BoxScene, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    base = ["train", str(box.path), "--out", str(tmp_path / "run"), "-q"]
    assert "--nproc must be at least 1" in one_error_line(
        CliRunner().invoke(app, [*base, "--nproc", "0"])
    )
    for name, value in {"RANK": "0", "WORLD_SIZE": "2", "LOCAL_RANK": "0"}.items():
        monkeypatch.setenv(name, value)
    assert "under torchrun leave it out" in one_error_line(
        CliRunner().invoke(app, [*base, "--nproc", "2"])
    )


def test_failed_launch_names_the_checkpoint(
    box: BoxScene, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def ends(launch: launcher.Launch) -> None:
        monkeypatch.setattr(launcher, "run_torchrun", lambda command, env=None: launch)

    out = tmp_path / "run"
    args = ["train", str(box.path), "--out", str(out), "--nproc", "2", "-q", "--device", "cpu"]
    ends(launcher.Launch(1, failure="rank 1 was stopped by signal 9 (SIGKILL)"))
    line = one_error_line(CliRunner().invoke(app, args))
    assert line.startswith(
        "error: data-parallel training failed: rank 1 was stopped by signal 9 (SIGKILL); "
        "no checkpoint was written; continue with: reloc train "
    )
    assert line.endswith(f"--out {out} --resume --nproc 2")
    ends(launcher.Launch(1))  # no report from torchrun: its exit code
    assert "training failed: torchrun exit code 1;" in one_error_line(CliRunner().invoke(app, args))
    ends(launcher.Launch(130, interrupted=True))
    assert CliRunner().invoke(app, args).exit_code == 130  # Ctrl-C: rank 0 has reported


def test_torchrun_agent_reports_the_first_failure_in_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import logging
    import signal

    import torch.distributed.run
    from torch.distributed.elastic.multiprocessing import SignalException
    from torch.distributed.elastic.multiprocessing.errors import ChildFailedError, ProcessFailure

    quiet = logging.getLogger("torch.distributed.elastic")
    monkeypatch.setattr(quiet, "handlers", [])  # agent_main changes these: put them back
    monkeypatch.setattr(quiet, "propagate", True)
    report = tmp_path / "failure.txt"

    def agent(raised: BaseException | None) -> int:
        def main(argv: list[str]) -> None:
            assert argv == ["--standalone", "-m", "reloc_cli"]
            assert launcher.REPORT_ENV not in os.environ  # not handed on to the ranks
            if raised is not None:
                raise raised

        monkeypatch.setattr(torch.distributed.run, "main", main)
        monkeypatch.setenv(launcher.REPORT_ENV, str(report))
        report.unlink(missing_ok=True)
        return launcher.agent_main(["--standalone", "-m", "reloc_cli"])

    killed = ProcessFailure(local_rank=1, pid=11, exitcode=-9, error_file="<N/A>")
    failed = ProcessFailure(local_rank=0, pid=10, exitcode=1, error_file="<N/A>")
    object.__setattr__(killed, "timestamp", 1)  # the first to fail
    object.__setattr__(failed, "timestamp", 2)
    assert agent(ChildFailedError("reloc_cli", {0: failed, 1: killed})) == 1
    assert report.read_text() == "rank 1 was stopped by signal 9 (SIGKILL)\n"
    assert agent(ChildFailedError("reloc_cli", {0: failed})) == 1
    assert report.read_text() == "rank 0 exited with code 1\n"
    assert agent(SignalException("got SIGINT", signal.SIGINT)) == 130 and not report.exists()
    assert agent(RuntimeError("The server socket has failed to listen\nmore")) == 1
    assert report.read_text() == (
        "torchrun could not run the processes: The server socket has failed to listen\n"
    )
    assert agent(None) == 0 and not report.exists()
    assert quiet.propagate is False  # torchrun's log lines do not reach the terminal
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize(
    ("train_args", "expected"),
    [
        ("--out elsewhere", "may not hold --out"),
        ("--device=cuda", "may not hold --device"),
        ("--resume", "may not hold --resume"),
        ("--nproc 2", "may not hold --nproc"),
        ("--no-such-option 3", "No such option"),
        ("--iterations many", "--iterations"),
        ("--loss 'ang", "No closing quotation"),
    ],
)
def test_train_all_checks_its_train_args_first(
    box: BoxScene, tmp_path: Path, train_args: str, expected: str
) -> None:
    out = tmp_path / "runs"
    result = CliRunner().invoke(
        app, ["train-all", str(box.path), "--out", str(out), "--train-args", train_args, "-q"]
    )
    line = one_error_line(result)
    assert expected in line and "--train-args" in line
    assert not out.exists()


def test_train_all_plan_and_states(tmp_path: Path) -> None:
    a, b = tmp_path / "x" / "chess.h5", tmp_path / "y" / "chess.h5"
    with pytest.raises(ConfigError, match="would both train in"):
        plan([a, b], tmp_path / "runs")
    (job,) = plan([a], tmp_path / "runs")
    assert job == SceneJob(a, tmp_path / "runs" / "chess", tmp_path / "runs" / "logs" / "chess.log")
    run = job.run_dir
    assert run_state(run) == "new"
    run.mkdir(parents=True)
    (run / "checkpoint.pt").write_bytes(b"")
    assert run_state(run) == "partial"  # no result yet: an interrupted or crashed run

    def config_json(result: dict | None, **optim: Any) -> None:
        """config.json as train writes it: the options grouped (optim: iterations, minutes)."""
        config = TrainConfig(scene_path=a, out_dir=run, iterations=100, **optim).to_dict()
        assert config["optim"]["iterations"] == 100  # the layout read here
        content: dict[str, Any] = {"layout": 1, "config": config, "meta": {}}
        if result is not None:
            content["result"] = result
        (run / "config.json").write_text(json.dumps(content))

    config_json({"iterations_done": 40, "interrupted": True})
    assert run_state(run) == "partial"
    config_json({"iterations_done": 100, "interrupted": False})
    assert run_state(run) == "finished"
    assert run_state(run, iterations=200) == "partial"  # asked for more: resume
    config_json({"iterations_done": 37, "interrupted": False}, minutes=5.0)
    assert run_state(run) == "finished"  # a spent time budget
    # an older run's flat config.json
    older = {"config": {"iterations": 100, "minutes": None},
             "result": {"iterations_done": 99, "interrupted": False}}  # fmt: skip
    (run / "config.json").write_text(json.dumps(older))
    assert run_state(run) == "partial" and run_state(run, iterations=99) == "finished"
    (run / "config.json").write_text("{torn")
    assert run_state(run) == "partial"
    config_json({"iterations_done": 37, "interrupted": False})
    (run / "metrics.jsonl").write_text(
        '{"iteration": 5, "loss": 2.5, "wall_s": 1.0}\n'
        '{"iteration": 10, "loss": 1.5, "wall_s": 2.0}\n'
        '{"iteration": 10, "val_5cm5deg": 0.25, "wall_s": 2.1}\n'
    )
    assert summarize(job)["final_loss"] == 1.5 and summarize(job)["iterations"] == 37


def test_train_many_refuses_no_slots(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="--jobs must be at least 1"):
        train_many([], ["cpu"], 0, [])
    with pytest.raises(ConfigError, match="names no device"):
        train_many([], [], 1, [])

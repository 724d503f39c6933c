"""Data-parallel training (torch.distributed, gloo on the CPU, one thread per rank).

The test process plays rank 0 and a second process (``helpers/ddp_rank.py``) rank 1, so a
2-rank run costs one extra process start; ``test_training_ddp_cli.py`` runs the
real launcher (`reloc train --nproc 2`, torchrun) end to end.

- A 2-rank run with --batch-size b ends with the weights of a 1-rank run with
  batch 2b (the same global batch), up to float reduction order.
- Rank 1 killed at step 13: rank 0 stops with one line within seconds; the
  checkpoint of step 10 is intact, and resuming it on 2 ranks ends bit for bit
  where the uninterrupted 2-rank run did; on 1 rank with the same global batch,
  within float tolerance; on 1 rank with another global batch, a one-line error
  naming both sizes.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import torch

import reloc_cli
from helpers.box_scene import BoxScene
from helpers.tiny_run import tiny, weights
from reloc_cli.errors import ConfigError, DistributedError
from reloc_cli.training.checkpoint import read_checkpoint
from reloc_cli.training.config import TrainConfig
from reloc_cli.training.distributed import Ranks, joined
from reloc_cli.training.loop import train
from reloc_cli.training.metrics_log import read_metrics
from reloc_cli.training.result import TrainResult

SRC = Path(reloc_cli.__file__).resolve().parents[1]
WORKER = Path(__file__).parent / "helpers" / "ddp_rank.py"
JOIN_TIMEOUT_S = 600.0  # a loaded machine may take minutes to import torch in rank 1

# every source of randomness: shifts, crops, multi-view draws, photometric neighbours
KW: dict[str, Any] = {
    "loss": "ang+multi+photo",
    "crop_size": (32, 24),
    "crops_per_frame": 2,
    "iterations": 20,
    "checkpoint_every": 5,
    "log_every": 5,
}
PER_RANK_BATCH = 2
KILL_AT = 13


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_rank1(jobs: list[dict[str, Any]], folder: Path) -> subprocess.Popen:
    jobs_file = folder / f"jobs-{time.monotonic_ns()}.json"
    jobs_file.write_text(json.dumps(jobs))
    env = {
        **os.environ,
        "RANK": "1",
        "WORLD_SIZE": "2",
        "LOCAL_RANK": "0",
        "MASTER_ADDR": "127.0.0.1",
        "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]),
        "OMP_NUM_THREADS": "1",
    }
    return subprocess.Popen([sys.executable, str(WORKER), str(jobs_file)], env=env)


def job(config: TrainConfig, port: int, report: Path, kill_at: int | None = None) -> dict:
    return {
        "config": config.to_dict(),
        "port": port,
        "kill_at": kill_at,
        "report": str(report),
        "timeout_s": JOIN_TIMEOUT_S,
    }


def as_rank0(config: TrainConfig, port: int) -> TrainResult:
    with pytest.MonkeyPatch.context() as mp:
        for name, value in {
            "RANK": "0",
            "WORLD_SIZE": "2",
            "LOCAL_RANK": "0",
            "MASTER_ADDR": "127.0.0.1",
            "MASTER_PORT": str(port),
        }.items():
            mp.setenv(name, value)
        with joined("cpu", JOIN_TIMEOUT_S) as ranks:
            assert ranks.world_size == 2 and ranks.rank == 0 and ranks.backend == "gloo"
            return train(config, ranks=ranks)


@dataclass
class Runs:
    folder: Path
    box: BoxScene
    straight: TrainResult  # 2 ranks x batch 2, 20 steps
    single: TrainResult  # 1 rank x batch 4, 20 steps
    rank1_report: dict
    killed_error: DistributedError
    seconds_to_stop: float
    rank1_exit: int
    resumed: TrainResult  # the killed run resumed on 2 ranks


@pytest.fixture(scope="module")
def runs(box: BoxScene, tmp_path_factory: pytest.TempPathFactory) -> Runs:
    folder = tmp_path_factory.mktemp("ddp")
    two = {**KW, "batch_size": PER_RANK_BATCH}
    straight_cfg = tiny(box, folder / "straight", **two)
    killed_cfg = tiny(box, folder / "killed", **two)
    ports = [free_port(), free_port()]
    rank1 = start_rank1(
        [
            job(straight_cfg, ports[0], folder / "straight-rank1.json"),
            job(killed_cfg, ports[1], folder / "killed-rank1.json", kill_at=KILL_AT),
        ],
        folder,
    )
    try:
        # the 1-rank reference while rank 1 starts
        single = train(tiny(box, folder / "single", **{**KW, "batch_size": 2 * PER_RANK_BATCH}))
        train(tiny(box, folder / "per-rank", **two))
        straight = as_rank0(straight_cfg, ports[0])
        with pytest.raises(DistributedError) as caught:
            as_rank0(killed_cfg, ports[1])
        stopped = time.time()
        rank1_exit = rank1.wait(timeout=120)
    finally:
        if rank1.poll() is None:
            rank1.kill()
            rank1.wait()
    killed_at = float((folder / "killed-rank1.json.killed").read_text())
    for copy in ("killed-reshard", "killed-other-batch"):
        shutil.copytree(folder / "killed", folder / copy)
    port = free_port()
    resume_cfg = tiny(box, folder / "killed", resume=True, **two)
    rank1 = start_rank1([job(resume_cfg, port, folder / "resumed-rank1.json")], folder)
    try:
        resumed = as_rank0(resume_cfg, port)
        assert rank1.wait(timeout=120) == 0
    finally:
        if rank1.poll() is None:
            rank1.kill()
            rank1.wait()
    return Runs(
        folder=folder,
        box=box,
        straight=straight,
        single=single,
        rank1_report=json.loads((folder / "straight-rank1.json").read_text()),
        killed_error=caught.value,
        seconds_to_stop=stopped - killed_at,
        rank1_exit=rank1_exit,
        resumed=resumed,
    )


def assert_close_weights(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> float:
    assert a.keys() == b.keys()
    worst = 0.0
    for name in a:
        if not a[name].is_floating_point():
            assert torch.equal(a[name], b[name]), name
            continue
        torch.testing.assert_close(a[name], b[name], rtol=1e-4, atol=1e-5, msg=name)
        worst = max(worst, float((a[name] - b[name]).abs().max()))
    return worst


@pytest.mark.slow
def test_two_ranks_equal_one_rank_with_the_global_batch(runs: Runs) -> None:
    straight, single = runs.folder / "straight", runs.folder / "single"
    assert runs.straight.iteration == 20 and runs.straight.world_size == 2
    assert runs.rank1_report["iteration"] == 20 and runs.rank1_report["world_size"] == 2
    reference = weights(single)
    worst = assert_close_weights(weights(straight), reference)
    # not a trivial agreement: one process with the per-rank batch ends far away
    other = weights(runs.folder / "per-rank")
    apart = max(
        float((other[k] - reference[k]).abs().max()) for k in other if other[k].is_floating_point()
    )
    assert worst < 0.01 * apart, (worst, apart)
    # the same losses, logged once per line: only rank 0 wrote
    two, one = read_metrics(straight / "metrics.jsonl"), read_metrics(single / "metrics.jsonl")
    assert [r["iteration"] for r in two] == [5, 10, 15, 20] == [r["iteration"] for r in one]
    for a, b in zip(two, one, strict=True):
        assert a["loss"] == pytest.approx(b["loss"], rel=1e-4)
    payload = read_checkpoint(straight)
    assert payload["world_size"] == 2 and payload["iteration"] == 20
    stored = json.loads((straight / "config.json").read_text())
    assert stored["distributed"] == {
        "world_size": 2,
        "backend": "gloo",
        "batch_size_per_rank": PER_RANK_BATCH,
        "global_batch_size": 2 * PER_RANK_BATCH,
    }
    assert stored["result"]["iterations_done"] == 20
    assert read_checkpoint(single)["world_size"] == 1
    assert "distributed" not in json.loads((single / "config.json").read_text())


@pytest.mark.slow
def test_a_killed_rank_stops_the_other_and_keeps_the_checkpoint(runs: Runs) -> None:
    message = str(runs.killed_error)
    assert "\n" not in message
    assert f"rank 0 of 2 lost contact with another training process at iteration {KILL_AT}" in (
        message
    )
    assert "the last good checkpoint (iteration 10) is kept" in message
    assert runs.seconds_to_stop < 60  # gloo sees the closed connection at once
    assert runs.rank1_exit == -9
    # the resume below read it; here: it is the state after step 10, written by rank 0
    assert read_checkpoint(runs.folder / "killed-reshard")["iteration"] == 10


@pytest.mark.slow
def test_resume_after_two_rank_training(runs: Runs) -> None:
    assert runs.resumed.iteration == 20 and runs.resumed.steps_this_run == 10
    # the same world size: bit for bit the uninterrupted 2-rank run
    a, b = weights(runs.folder / "straight"), weights(runs.folder / "killed")
    for name in a:
        assert torch.equal(a[name], b[name]), name
    metrics = read_metrics(runs.folder / "killed" / "metrics.jsonl")
    assert [r["iteration"] for r in metrics] == [5, 10, 15, 20]
    # 1 process with the same global batch: within float tolerance
    box = runs.box
    result = train(
        tiny(
            box,
            runs.folder / "killed-reshard",
            resume=True,
            **{**KW, "batch_size": 2 * PER_RANK_BATCH},
        )
    )
    assert result.iteration == 20 and result.world_size == 1
    assert_close_weights(weights(runs.folder / "killed-reshard"), a)
    assert read_checkpoint(runs.folder / "killed-reshard")["world_size"] == 1
    # 1 process with the per-rank batch: another global batch, one line naming both
    with pytest.raises(ConfigError) as caught:
        train(
            tiny(
                box,
                runs.folder / "killed-other-batch",
                resume=True,
                **{**KW, "batch_size": PER_RANK_BATCH},
            )
        )
    message = str(caught.value)
    assert "2 processes x --batch-size 2 (global batch 4)" in message
    assert "1 process x --batch-size 2 (global batch 2)" in message
    assert "--nproc 2" in message and "--batch-size 4 on 1 process" in message
    assert read_checkpoint(runs.folder / "killed-other-batch")["iteration"] == 10


def test_shard_slices_every_batch_field() -> None:
    from reloc_cli.losses.batch import MultiViewTargets, PhotometricTargets, TrainBatch

    B = 6
    views = [
        None if b % 2 else MultiViewTargets(*(torch.full((b + 1, 2), b) for _ in range(4)))
        for b in range(B)
    ]
    batch = TrainBatch(
        image_B3HW=torch.arange(B).float().view(B, 1, 1, 1).expand(B, 3, 8, 8),
        K_B33=torch.arange(B).float().view(B, 1, 1).expand(B, 3, 3),
        cam_from_world_B44=torch.arange(B).float().view(B, 1, 1).expand(B, 4, 4),
        multiview=views,
        photometric=PhotometricTargets(
            *(torch.arange(B).float().view(B, 1, 1, 1).expand(B, 3, 1, 1) for _ in range(3)),
            neighbour_cam_from_world_B44=torch.arange(B).float().view(B, 1, 1).expand(B, 4, 4),
        ),
    )
    for rank, expected in ((0, [0, 1]), (1, [2, 3]), (2, [4, 5])):
        part = Ranks(rank=rank, world_size=3, backend="gloo").shard(batch)
        assert part.image_B3HW[:, 0, 0, 0].tolist() == expected
        assert part.K_B33[:, 0, 0].tolist() == expected
        assert part.cam_from_world_B44[:, 0, 0].tolist() == expected
        assert part.multiview == views[expected[0] : expected[-1] + 1]
        assert part.photometric is not None
        assert part.photometric.neighbour_K_B33[:, 0, 0, 0].tolist() == expected
        assert part.photometric.neighbour_cam_from_world_B44[:, 0, 0].tolist() == expected
    assert Ranks().shard(batch) is batch
    with pytest.raises(ValueError, match="does not split"):
        Ranks(rank=0, world_size=4, backend="gloo").shard(batch)


def test_a_one_process_group_trains_as_one_process(
    box_scenes: Callable[..., BoxScene], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The whole data-parallel path (gloo group, DDP, metric and stop agreement) in this
    process with a world of 1: bit for bit a plain run, and recorded as data-parallel."""
    import dataclasses

    import torch.distributed as dist
    from rich.console import Console

    from reloc_cli.cli.train_summary import summary_table

    box = box_scenes(width=64, height=48, train_per_sequence=4)
    short = {"loss": "ang+multi", "crop_size": (32, 24), "iterations": 6, "log_every": 3,
             "checkpoint_every": 3, "batch_size": 2}  # fmt: skip
    plain = train(tiny(box, tmp_path / "plain", **short))
    for name, value in {"RANK": "0", "WORLD_SIZE": "1", "LOCAL_RANK": "0",
                        "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(free_port())}.items():  # fmt: skip
        monkeypatch.setenv(name, value)
    with joined("cpu", 120.0) as ranks:
        assert (ranks.active, ranks.backend, ranks.world_size) == (True, "gloo", 1)
        assert dist.is_initialized()
        grouped = train(tiny(box, tmp_path / "group", **short), ranks=ranks)
    assert not dist.is_initialized()  # the group is left when the block ends
    assert grouped.iteration == plain.iteration == 6 and grouped.world_size == 1
    a, b = weights(tmp_path / "plain"), weights(tmp_path / "group")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)

    def losses(run: Path) -> list[tuple[int, float]]:
        return [(r["iteration"], r["loss"]) for r in read_metrics(run / "metrics.jsonl")]

    assert losses(tmp_path / "group") == losses(tmp_path / "plain")
    assert [it for it, _ in losses(tmp_path / "plain")] == [3, 6]
    assert json.loads((tmp_path / "group" / "config.json").read_text())["distributed"] == {
        "world_size": 1, "backend": "gloo", "batch_size_per_rank": 2, "global_batch_size": 2,
    }  # fmt: skip
    assert "distributed" not in json.loads((tmp_path / "plain" / "config.json").read_text())

    # the summary of a 2-process run names the global batch
    def text(result: TrainResult) -> str:
        console = Console(width=200, record=True)
        console.print(summary_table(result))
        return console.export_text()

    assert "2 x batch 2 = global batch 4" in text(dataclasses.replace(grouped, world_size=2))
    assert "global batch" not in text(plain)


def test_resume_checks_the_global_batch() -> None:
    from reloc_cli.training.distributed import check_resume

    two = Ranks(rank=0, world_size=2, backend="gloo")
    assert check_resume(2, 4, two, 4, "ckpt") is False  # the same run
    assert check_resume(1, 8, two, 4, "ckpt") is True  # resharded: the batch change is fine
    assert check_resume(2, 4, two, 3, "ckpt") is False  # same world, other batch: not ours
    with pytest.raises(ConfigError) as caught:
        check_resume(2, 2, Ranks(), 2, Path("run/checkpoint.pt"))
    message = str(caught.value)
    assert "\n" not in message and "run/checkpoint.pt" in message
    assert "2 processes x --batch-size 2 (global batch 4)" in message
    assert "1 process x --batch-size 2 (global batch 2)" in message
    assert "resume with --nproc 2, or keep the global batch: --batch-size 4 on 1 process" in message
    with pytest.raises(ConfigError) as caught:
        check_resume(2, 3, Ranks(rank=0, world_size=4, backend="gloo"), 2, "ckpt")
    assert "global batch 6" in str(caught.value) and "keep the global batch" not in str(
        caught.value
    )  # 6 frames do not split over 4 processes


def test_a_lost_peer_is_one_line() -> None:
    from reloc_cli.training.distributed import is_peer_failure

    failure = RuntimeError(
        "[../third_party/gloo/gloo/transport/tcp/pair.cc:534] Connection closed by peer "
        "[127.0.0.1]:1234. More text\nsecond line"
    )
    assert is_peer_failure(failure)
    assert not is_peer_failure(RuntimeError("shape mismatch"))
    assert not is_peer_failure(ValueError("gloo"))
    error = Ranks(rank=1, world_size=2, backend="gloo").lost(failure, 12, "the last one is kept")
    assert str(error) == (
        "rank 1 of 2 lost contact with another training process at iteration 13 (Connection "
        "closed by peer [127.0.0.1]:1234); training stopped, the last one is kept. Continue "
        "with --resume and the same number of processes"
    )
    # one process: every collective is the identity
    assert Ranks().mean({"loss": 2.5}) == {"loss": 2.5} and Ranks().agree(3.0, True) == (3.0, True)

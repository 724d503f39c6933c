"""The training loop on a tiny analytic scene: every loss learns, resume is exact,
NaN stops cleanly, Ctrl-C saves, randomness is seeded and local."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from helpers.box_scene import BoxScene
from helpers.tiny_run import tiny, weights
from reloc_cli.errors import CheckpointError, ConfigError, TrainingDiverged
from reloc_cli.losses.terms import LOSS_SPECS
from reloc_cli.training import loop
from reloc_cli.training.checkpoint import load_inference_model, read_checkpoint
from reloc_cli.training.config import TrainConfig
from reloc_cli.training.loop import train
from reloc_cli.training.metrics_log import read_metrics
from reloc_cli.training.setup import mean_camera_centre


def assert_same_weights(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    for name in a:
        assert torch.equal(a[name], b[name]), name


class LossHook:
    """Wraps compute_loss; ``on_call(n, loss)`` may replace the loss or raise."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, on_call: Any) -> None:
        self.calls = 0
        self.original = loop.compute_loss
        self.on_call = on_call
        monkeypatch.setattr(loop, "compute_loss", self)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        self.calls += 1
        loss, metrics = self.original(*args, **kwargs)
        return self.on_call(self.calls, loss), metrics


@pytest.mark.parametrize("spec", [s for s in LOSS_SPECS if s != "rep"])
def test_every_loss_lowers_its_loss(box: BoxScene, tmp_path: Path, spec: str) -> None:
    config = tiny(
        box, tmp_path / "run", loss=spec, iterations=120, log_every=20, init_iterations=60
    )
    result = train(config)
    assert result.iteration == 120 and not result.interrupted
    records = read_metrics(tmp_path / "run" / "metrics.jsonl")
    assert [r["iteration"] for r in records] == list(range(20, 121, 20))
    for stage in {r["stage"] for r in records}:
        losses = [r["loss"] for r in records if r["stage"] == stage]
        assert losses[-1] < 0.9 * losses[0], (stage, losses)
    if spec == "rep+init":
        assert [r["stage"] for r in records] == ["init"] * 3 + ["main"] * 3


def test_rep_from_scratch_runs_but_need_not_converge(box: BoxScene, tmp_path: Path) -> None:
    # The paper's point: Eq. 1 from scratch is unstable (its loss here rises or falls
    # with the seed), so only a clean run is required; test_training_claim.py checks
    # that it fails to fit where ang succeeds.
    result = train(tiny(box, tmp_path / "run", loss="rep", iterations=60, log_every=20))
    records = read_metrics(tmp_path / "run" / "metrics.jsonl")
    assert result.iteration == 60 and len(records) == 3
    assert all(r["loss"] is not None and r["loss"] > 0 for r in records)


def test_run_folder_contents(box: BoxScene, tmp_path: Path) -> None:
    config = tiny(box, tmp_path / "run", loss="ang+multi")
    result = train(config)
    stored = json.loads((tmp_path / "run" / "config.json").read_text())
    assert TrainConfig.from_dict(stored["config"]) == config
    assert stored["meta"]["image_width"] == 64 and stored["meta"]["image_height"] == 48
    payload = torch.load(result.checkpoint, weights_only=True)
    assert payload["iteration"] == 12
    assert json.loads(payload["config_json"]) == config.to_dict()
    assert payload["meta"]["output_offset"] == pytest.approx(list(mean_camera_centre(box.scene)))
    assert (
        payload["meta"]["scene_name"] == "box-room" and payload["meta"]["loss_spec"] == "ang+multi"
    )


def test_resume_after_interrupt_gives_the_same_weights(
    box: BoxScene, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # every source of randomness on: shifts, crops, multi-view draws, neighbours
    kw = {"loss": "ang+multi+photo", "batch_size": 2, "crop_size": (32, 24), "crops_per_frame": 2}
    train(tiny(box, tmp_path / "straight", **kw))

    def interrupt(n: int, loss: torch.Tensor) -> torch.Tensor:
        if n == 8:
            raise KeyboardInterrupt
        return loss

    hook = LossHook(monkeypatch, interrupt)
    first = train(tiny(box, tmp_path / "resumed", **kw))
    assert first.interrupted and first.iteration == 7 and first.checkpoint_iteration == 7
    assert read_checkpoint(tmp_path / "resumed")["iteration"] == 7
    hook.on_call = lambda n, loss: loss
    second = train(tiny(box, tmp_path / "resumed", resume=True, **kw))
    assert second.iteration == 12 and second.steps_this_run == 5
    assert_same_weights(weights(tmp_path / "straight"), weights(tmp_path / "resumed"))
    # metrics logged after the checkpoint were dropped and logged again: no duplicates
    straight = read_metrics(tmp_path / "straight" / "metrics.jsonl")
    resumed = read_metrics(tmp_path / "resumed" / "metrics.jsonl")
    assert [r["iteration"] for r in resumed] == [r["iteration"] for r in straight]


def test_sigint_finishes_the_step_saves_and_resumes(
    box: BoxScene, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    train(tiny(box, tmp_path / "straight", loss="ang+multi"))

    def ctrl_c(n: int, loss: torch.Tensor) -> torch.Tensor:
        if n == 6:
            os.kill(os.getpid(), signal.SIGINT)
        return loss

    hook = LossHook(monkeypatch, ctrl_c)
    handler_before = signal.getsignal(signal.SIGINT)
    first = train(tiny(box, tmp_path / "resumed", loss="ang+multi"))
    assert signal.getsignal(signal.SIGINT) is handler_before  # restored
    assert first.interrupted and first.iteration == 6 and first.checkpoint_iteration == 6
    hook.on_call = lambda n, loss: loss
    train(tiny(box, tmp_path / "resumed", loss="ang+multi", resume=True))
    assert_same_weights(weights(tmp_path / "straight"), weights(tmp_path / "resumed"))


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(
    box: BoxScene, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    LossHook(monkeypatch, lambda n, loss: loss * float("nan") if n == 8 else loss)
    with pytest.raises(TrainingDiverged) as info:
        train(tiny(box, tmp_path / "run"))
    message = str(info.value)
    assert "nan" in message and "iteration 8" in message
    assert "last good checkpoint (iteration 5)" in message
    payload = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)
    assert payload["iteration"] == 5
    assert all(torch.isfinite(t).all() for t in payload["model"].values())
    model = load_inference_model(tmp_path / "run", torch.device("cpu"))
    assert model.iteration == 5


def test_inf_before_any_checkpoint_says_so(
    box: BoxScene, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    LossHook(monkeypatch, lambda n, loss: loss * float("inf") if n == 2 else loss)
    with pytest.raises(TrainingDiverged, match="no checkpoint had been written yet"):
        train(tiny(box, tmp_path / "run"))
    assert not (tmp_path / "run" / "checkpoint.pt").exists()


def test_seeded_reproducible_and_no_global_side_effects(box: BoxScene, tmp_path: Path) -> None:
    threads = torch.get_num_threads()
    rng_state = torch.get_rng_state()
    train(tiny(box, tmp_path / "a", iterations=6, threads=2))
    assert torch.get_num_threads() == threads
    assert torch.equal(torch.get_rng_state(), rng_state)
    train(tiny(box, tmp_path / "b", iterations=6, threads=2))
    assert_same_weights(weights(tmp_path / "a"), weights(tmp_path / "b"))
    train(tiny(box, tmp_path / "c", iterations=6, threads=2, seed=1))
    a, c = weights(tmp_path / "a"), weights(tmp_path / "c")
    assert any(not torch.equal(a[k], c[k]) for k in a)


def test_run_folder_rules(box: BoxScene, tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="nothing to resume"):
        train(tiny(box, tmp_path / "run", resume=True))
    train(tiny(box, tmp_path / "run", iterations=4))
    with pytest.raises(ConfigError, match="--resume"):
        train(tiny(box, tmp_path / "run", iterations=4))
    with pytest.raises(ConfigError, match="lr"):
        train(tiny(box, tmp_path / "run", iterations=8, lr=5e-4, resume=True))
    # a longer run continues the same one (iterations may change on resume)
    result = train(tiny(box, tmp_path / "run", iterations=8, resume=True))
    assert result.iteration == 8 and result.steps_this_run == 4


def test_inference_model_matches_the_checkpoint(box: BoxScene, tmp_path: Path) -> None:
    result = train(tiny(box, tmp_path / "run", iterations=4))
    model = load_inference_model(tmp_path / "run", torch.device("cpu"))
    assert (model.arch, model.image_width, model.image_height) == ("tiny", 64, 48)
    assert model.scene_name == "box-room" and model.iteration == 4 and not model.net.training
    assert_same_weights(model.net.state_dict(), weights(tmp_path / "run"))
    assert model.config == result.config.to_dict()
    with torch.no_grad():
        out = model.net(torch.rand(1, 3, 48, 64))
    assert out.shape == (1, 3, 6, 8)
    # the same file loaded by path, and broken variants
    assert load_inference_model(result.checkpoint, torch.device("cpu")).iteration == 4
    payload = torch.load(result.checkpoint, weights_only=True)
    payload["meta"] = {**payload["meta"], "arch": "half"}
    torch.save(payload, tmp_path / "wrong-arch.pt")
    with pytest.raises(CheckpointError, match="do not fit"):
        load_inference_model(tmp_path / "wrong-arch.pt", torch.device("cpu"))
    (tmp_path / "cut.pt").write_bytes(result.checkpoint.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match=r"cut\.pt"):
        load_inference_model(tmp_path / "cut.pt", torch.device("cpu"))
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_inference_model(tmp_path / "nothing", torch.device("cpu"))


def test_config_round_trips_through_json(tmp_path: Path) -> None:
    config = TrainConfig(
        scene_path=tmp_path / "s.h5",
        out_dir=tmp_path / "r",
        crop_size=(160, 120),
        crops_per_frame=2,
    )
    assert TrainConfig.from_dict(json.loads(config.to_json())) == config
    with pytest.raises(ConfigError, match="unknown training options"):
        TrainConfig.from_dict({**config.to_dict(), "bogus": 1})
    with pytest.raises(ConfigError, match="multiples of 8"):
        dataclasses.replace(config, crop_size=(100, 120))
    with pytest.raises(ConfigError, match="valid specs"):
        dataclasses.replace(config, loss="ang+nope")
    with pytest.raises(ConfigError, match="--arch must be one of"):
        dataclasses.replace(config, arch="resnet")


def test_trains_on_a_rendered_synthetic_dataset(tmp_path: Path) -> None:
    """The real pipeline's inputs: reloc_cli.synth's 7-Scenes layout read by the reader."""
    from reloc_cli.data.read import read_dataset
    from reloc_cli.scene.data import CovisibilityTable, SceneData
    from reloc_cli.scene.io import save_scene
    from reloc_cli.scene.neighbours import build_neighbours
    from reloc_cli.synth.config import SynthConfig
    from reloc_cli.synth.writer import render_dataset

    synth = SynthConfig(
        width=64, height=48, frames_per_sequence=16, train_sequences=1, test_sequences=1, objects=2
    )
    root = render_dataset(tmp_path / "synth", synth)
    frames = read_dataset(root)
    offsets, index = build_neighbours(frames, 2)
    scene = SceneData("synth", root, frames, offsets, index, CovisibilityTable.empty(len(frames)))
    scene_path = save_scene(tmp_path / "scene.h5", scene)
    config = TrainConfig(
        scene_path=scene_path, out_dir=tmp_path / "run", loss="ang+photo", arch="tiny",
        iterations=200, image_height=48, lr=1e-3, device="cpu", threads=1, log_every=40,
    )  # fmt: skip
    result = train(config)
    assert result.num_train_frames == 16 and result.frames_left_out == 0
    # A loop of views facing every wall is far harder than the box room for a 108K
    # net in 200 steps (the loss falls by a few percent): check it trained at all.
    losses = [r["loss"] for r in read_metrics(tmp_path / "run" / "metrics.jsonl")]
    assert all(np.isfinite(losses)) and min(losses[1:]) < losses[0], losses
    model = load_inference_model(tmp_path / "run", torch.device("cpu"))
    assert (model.image_width, model.image_height, model.scene_name) == (64, 48, "synth")


def test_warm_start_stage_snapshots_and_time_limit(box: BoxScene, tmp_path: Path) -> None:
    # the warm stage covers the first steps of a +multi loss, then the paper's loss alone
    config = tiny(box, tmp_path / "run", loss="ang+multi", warm_iterations=8, keep_checkpoints=True)
    train(config)
    records = read_metrics(tmp_path / "run" / "metrics.jsonl")
    assert [r["stage"] for r in records] == ["warm", "warm", "main"]
    assert "tri" in records[0] and "tri" not in records[-1]
    snapshots = sorted(p.name for p in (tmp_path / "run" / "snapshots").glob("*.pt"))
    assert snapshots == ["iter-0000005.pt", "iter-0000010.pt", "iter-0000012.pt"]
    # without co-visibility terms the warm start does not apply
    plain = train(tiny(box, tmp_path / "plain", warm_iterations=8))
    stages = {r["stage"] for r in read_metrics(tmp_path / "plain" / "metrics.jsonl")}
    assert plain.iteration == 12 and stages == {"main"}
    # a time limit stops early with a checkpoint at the step reached
    limited = train(tiny(box, tmp_path / "limited", iterations=100_000, max_minutes=1e-4))
    assert 1 <= limited.iteration < 100_000
    assert limited.checkpoint_iteration == limited.iteration


def test_bfloat16_run_learns_and_resumes_exactly(
    box: BoxScene, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    kw = {"loss": "ang+multi", "precision": "bf16", "iterations": 60, "log_every": 20}
    result = train(tiny(box, tmp_path / "bf16", **kw))
    assert result.precision == "bf16"
    losses = [r["loss"] for r in read_metrics(tmp_path / "bf16" / "metrics.jsonl")]
    assert losses[-1] < 0.9 * losses[0], losses
    fp32 = train(tiny(box, tmp_path / "fp32", **{**kw, "precision": "fp32"}))
    assert fp32.precision == "fp32"
    assert not torch.equal(
        weights(tmp_path / "bf16")["body.head.weight"],
        weights(tmp_path / "fp32")["body.head.weight"],
    )

    # resume is exact in bfloat16 as well
    def interrupt(n: int, loss: torch.Tensor) -> torch.Tensor:
        if n == 31:
            raise KeyboardInterrupt
        return loss

    hook = LossHook(monkeypatch, interrupt)
    assert train(tiny(box, tmp_path / "split", **kw)).interrupted
    hook.on_call = lambda n, loss: loss
    train(tiny(box, tmp_path / "split", resume=True, **kw))
    assert_same_weights(weights(tmp_path / "bf16"), weights(tmp_path / "split"))


def test_precision_auto_follows_the_hardware(monkeypatch: pytest.MonkeyPatch) -> None:
    from reloc_cli import devices

    cpu = torch.device("cpu")
    monkeypatch.setattr(devices, "has_fast_bfloat16", lambda device: True)
    assert devices.resolve_precision("auto", cpu) == "bf16"
    monkeypatch.setattr(devices, "has_fast_bfloat16", lambda device: False)
    assert devices.resolve_precision("auto", cpu) == "fp32"
    assert devices.resolve_precision("bf16", cpu) == "bf16"  # asked for: honoured
    with pytest.raises(ConfigError, match="precision"):
        devices.resolve_precision("fp16", cpu)
    with pytest.raises(ConfigError, match="--precision must be one of auto, fp32, bf16"):
        TrainConfig(scene_path=Path("s.h5"), out_dir=Path("r"), precision="fp16")


def test_the_fused_adam_takes_adams_steps() -> None:
    """``devices.adam`` (fused on the CPU) moves the weights as the per-parameter loop
    does, to float32 rounding, over steps that differ in gradient."""
    from reloc_cli import devices

    gen = torch.Generator().manual_seed(3)
    start = [torch.randn(8, 4, 3, 3, generator=gen), torch.randn(8, generator=gen)]
    grads = [[torch.randn(p.shape, generator=gen) for p in start] for _ in range(5)]
    fused = [torch.nn.Parameter(p.clone()) for p in start]
    plain = [torch.nn.Parameter(p.clone()) for p in start]
    opt_fused = devices.adam(fused, lr=1e-2, betas=(0.9, 0.99), eps=1e-6)
    opt_plain = torch.optim.Adam(plain, lr=1e-2, betas=(0.9, 0.99), eps=1e-6, foreach=False)
    assert opt_fused.defaults["fused"]
    for step in grads:
        for params, opt in ((fused, opt_fused), (plain, opt_plain)):
            for p, g in zip(params, step, strict=True):
                p.grad = g.clone()
            opt.step()
    for a, b, s in zip(fused, plain, start, strict=True):
        assert not torch.equal(a, s)
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)

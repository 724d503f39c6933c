"""Validation split, time budget, lr milestones, recipes and diagnostics of training."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers.box_scene import BoxScene
from reloc_cli.errors import ConfigError
from reloc_cli.grid import cell_centres_pixels
from reloc_cli.losses.batch import MultiViewTargets
from reloc_cli.losses.multiview import multiview_terms
from reloc_cli.losses.reprojection import pixel_rays, with_proxy_depth
from reloc_cli.training.checkpoint import stored_config
from reloc_cli.training.config import TrainConfig, build_config
from reloc_cli.training.diagnostics import prediction_diagnostics, scene_scale
from reloc_cli.training.options import OptimOptions
from reloc_cli.training.schedule import learning_rate
from reloc_cli.training.validation import trajectory_order, validation_frames

BOX_OPTIONS = {"train_per_sequence": 12}  # the box fixture's room


def test_validation_frames_are_whole_blocks_spread_along_the_trajectory(box: BoxScene) -> None:
    scene = box.scene
    order = trajectory_order(scene, scene.split_indices("train")).tolist()
    val = validation_frames(scene, 10, block=5)
    assert len(val) == 10 and len(set(val.tolist())) == 10
    positions = sorted(order.index(int(f)) for f in val)
    # two blocks of 5 consecutive frames, neither at the very start
    assert positions[4] - positions[0] == 4 and positions[9] - positions[5] == 4
    assert positions[5] > positions[4] + 1
    assert all(scene.frames[int(f)].split == "train" for f in val)
    assert len(validation_frames(scene, 0)) == 0
    with pytest.raises(ConfigError, match="more than half"):
        validation_frames(scene, 20)


def test_sampler_never_draws_held_out_frames_until_folded_in(box: BoxScene) -> None:
    from reloc_cli.training.sampler import FrameSampler, SamplerOptions

    val = validation_frames(box.scene, 6)
    opts = SamplerOptions(image_height=48, batch_size=4, multi=True)
    s = FrameSampler(
        box.scene, opts, torch.device("cpu"), torch.Generator().manual_seed(0), None, val
    )
    held = set(np.flatnonzero(np.isin(s.train_index, val)).tolist())
    assert len(held) == 6
    drawn = {i for _ in range(20) for i in s._next_frames()}
    assert drawn.isdisjoint(held)
    # no other view of Eq. 4 is a held-out frame
    for cov in s.covis or []:
        if cov is not None:
            assert not np.isin(cov.obs_frame_M.numpy(), val).any()
    s.fold_in()
    drawn = {i for _ in range(40) for i in s._next_frames()}
    assert held <= drawn


def test_time_budget_runs_the_schedule_over_progress() -> None:
    c = TrainConfig(Path("s.h5"), Path("o"), lr=1e-3, lr_schedule="cosine", minutes=10.0)
    assert learning_rate(c.optim, 10, progress=0.0) == pytest.approx(1e-3)
    assert learning_rate(c.optim, 10, progress=0.5) == pytest.approx(0.5e-3)
    assert learning_rate(c.optim, 10, progress=1.0) == pytest.approx(0.0, abs=1e-12)
    step = TrainConfig(Path("s.h5"), Path("o"), lr=1e-3, minutes=5.0, lr_milestones=(0.5,))
    assert learning_rate(step.optim, 99, progress=0.49) == pytest.approx(1e-3)
    assert learning_rate(step.optim, 99, progress=0.51) == pytest.approx(0.5e-3)


def test_lr_milestones_as_fractions_or_iterations() -> None:
    assert OptimOptions(iterations=1000, lr_milestones="0.6,0.3").lr_milestones == (0.3, 0.6)
    many = OptimOptions(iterations=600000, lr_milestones="180000,360000")
    assert many.lr_milestones == (0.3, 0.6)
    for bad in ("", "a,b", "0.5,300", "600000"):
        with pytest.raises(ConfigError):
            OptimOptions(iterations=600000, lr_milestones=bad)


def test_paper_cambridge_recipe_is_the_papers_schedule() -> None:
    c = build_config(Path("s.h5"), Path("o"), recipe="paper-cambridge").optim
    assert c.iterations == 450_000 and c.grad_clip_norm is None and c.lr == 1e-4
    halvings = [round(m * c.iterations) for m in c.lr_milestones]
    assert halvings == [250_000, 300_000, 350_000, 400_000]
    assert learning_rate(c, 249_999) == pytest.approx(1e-4)
    assert learning_rate(c, 300_000) == pytest.approx(0.25e-4)
    assert learning_rate(c, 449_999) == pytest.approx(1e-4 / 16)


def test_loss_terms_name_the_warm_start() -> None:
    fast = build_config(Path("s.h5"), Path("o"), recipe="fast", loss="ang+multi")
    terms = {t["term"]: t for t in fast.loss_terms()}
    assert set(terms) == {"single", "multi", "tri", "depth"}
    assert "not in the paper" in terms["tri"]["what"]
    assert "not in the paper" in terms["depth"]["what"] and terms["depth"]["weight"] == 100.0
    # fast: the single-view term 100x heavier against multi and tri than the paper's
    assert (terms["multi"]["weight"], terms["tri"]["weight"]) == (0.6, 100.0)
    paper = build_config(Path("s.h5"), Path("o"), loss="ang+multi")
    paper_terms = {t["term"]: t for t in paper.loss_terms()}
    assert set(paper_terms) == {"single", "multi"}
    assert paper_terms["multi"]["weight"] == 60.0


def test_proxy_depth_pulls_only_invalid_points_to_the_ray() -> None:
    K = torch.tensor([[100.0, 0.0, 50.0], [0.0, 100.0, 40.0], [0.0, 0.0, 1.0]])
    xy = torch.tensor([[10.0, 20.0], [60.0, 30.0], [50.0, 40.0]])
    ray = pixel_rays(xy, K)
    pts = torch.stack([ray[0] * 2.0, -ray[1] * 1.0, ray[2] * 500.0])  # valid, behind, far
    base = torch.tensor([1.0, 2.0, 3.0])
    out = with_proxy_depth(base, pts, xy, K, proxy_depth=2.5)
    assert out[0] == 1.0  # valid: unchanged
    expected_behind = float((pts[1] - ray[1] * 2.5).abs().sum()) * 100.0 / 2.5
    assert float(out[1]) == pytest.approx(expected_behind)
    assert float(out[2]) == pytest.approx(float((pts[2] - ray[2] * 2.5).abs().sum()) * 40.0)


def test_a_tight_proxy_bound_pulls_drift_that_the_default_leaves() -> None:
    """--proxy-bound 3 makes 3.5x or 0.25x the proxy depth invalid; the default 50 does not."""
    K = torch.tensor([[100.0, 0.0, 50.0], [0.0, 100.0, 40.0], [0.0, 0.0, 1.0]])
    xy = torch.tensor([[10.0, 20.0], [60.0, 30.0], [50.0, 40.0]])
    ray = pixel_rays(xy, K)
    pts = torch.stack([ray[0] * 2.5 * 2.9, ray[1] * 2.5 * 3.5, ray[2] * 2.5 * 0.25])
    base = torch.tensor([1.0, 2.0, 3.0])
    loose = with_proxy_depth(base, pts, xy, K, proxy_depth=2.5)
    torch.testing.assert_close(loose, base)
    tight = with_proxy_depth(base, pts, xy, K, proxy_depth=2.5, bound=3.0)
    assert float(tight[0]) == 1.0  # 2.9x: inside the band
    for i in (1, 2):
        expected = float((pts[i] - ray[i] * 2.5).abs().sum()) * 100.0 / 2.5
        assert float(tight[i]) == pytest.approx(expected)


def test_a_proxy_bound_of_one_or_less_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"--proxy-bound must be above 1, got 1\.0"):
        TrainConfig(scene_path=Path("s.h5"), out_dir=Path("r"), proxy_bound=1.0)
    c = TrainConfig(scene_path=Path("s.h5"), out_dir=Path("r"), proxy_bound=3.0)
    assert c.losses.proxy_bound == 3.0


def test_the_proxy_bound_reaches_the_keypoint_cells_of_the_multiview_term() -> None:
    """Eq. 4's own-view term of a cell with a keypoint is bounded too, not only P^-."""
    K = torch.tensor([[40.0, 0.0, 16.0], [0.0, 40.0, 8.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    h, w = 2, 4
    xy = cell_centres_pixels(h, w, dtype=torch.float64)
    rays = pixel_rays(xy, K)
    far = (rays * 10.0).T.reshape(3, h, w)  # 4x the proxy depth of 2.5, on the rays
    targets = MultiViewTargets(
        kp_xy_K2=xy[:1],
        other_cam_from_world_K44=torch.eye(4, dtype=torch.float64)[None],
        other_K_K33=K[None],
        other_xy_K2=xy[:1],
    )
    I4 = torch.eye(4, dtype=torch.float64)
    _, multi_loose = multiview_terms(far, K, I4, targets, proxy_depth=2.5)
    single, multi = multiview_terms(far, K, I4, targets, proxy_depth=2.5, proxy_bound=3.0)
    assert float(multi_loose) < 1e-9  # on its ray in both views: no angle error
    pull = float((rays[0] * 10.0 - rays[0] * 2.5).abs().sum()) * 40.0 / 2.5
    assert float(multi) == pytest.approx(pull / (h * w))
    assert float(single) > 0


def test_diagnostics_see_depth_and_extent(box: BoxScene) -> None:
    scene = box.scene
    scale = scene_scale(scene, scene.split_indices("train"))
    assert 0.3 < scale.typical_depth_m < 5.0 and scale.extent_m >= 1.0
    T = torch.eye(4)[None]
    pred = torch.zeros(1, 3, 2, 2)
    pred[0, 2] = torch.tensor([[1.0, -1.0], [1000.0, 2.0]])  # z in the camera = world
    d = prediction_diagnostics(pred, T, scale)
    assert d["diag_behind_share"] == pytest.approx(0.25)
    assert d["diag_outside_share"] >= 0.25
    assert d["diag_depth_median_m"] == pytest.approx(1.0)


@pytest.mark.slow
def test_training_with_validation_keeps_the_best_and_records_the_result(
    box: BoxScene, tmp_path: Path
) -> None:
    from reloc_cli.training.loop import train
    from reloc_cli.training.run_folder import BEST_NAME

    config = build_config(
        box.path,
        tmp_path / "run",
        loss="ang+multi",
        arch="tiny",
        image_height=48,
        iterations=30,
        val_frames=4,
        val_every=10,
        log_every=10,
        val_fold_at=0.7,
        warm_iterations=30,
        device="cpu",
        threads=1,
    )
    result = train(config)
    assert result.iteration == 30
    assert (tmp_path / "run" / BEST_NAME).is_file()
    lines = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    vals = [x for x in lines if "val_5cm5deg" in x]
    assert [v["iteration"] for v in vals] == [10, 20]  # validation stops once folded in
    assert any(x.get("event", "").startswith("validation frames folded") for x in lines)
    assert any("diag_depth_ratio" in x and "grad_single" in x for x in lines)
    stored = json.loads((tmp_path / "run" / "config.json").read_text())
    assert stored["result"]["iterations_done"] == 30
    assert {t["term"] for t in stored["result"]["loss_terms"]} == {"single", "multi", "tri"}
    # the summary says how many of the training frames were validation frames
    from rich.console import Console

    from reloc_cli.cli.train_summary import summary_table

    assert result.validation_frames == 4  # still counted after they were folded in
    console = Console(width=200, record=True)
    console.print(summary_table(result))
    row = next(x for x in console.export_text().splitlines() if "training frames" in x)
    assert f"{result.num_train_frames} (4 held out for validation)" in row


def test_time_budget_ends_training_on_time(box: BoxScene, tmp_path: Path) -> None:
    from reloc_cli.training.loop import train

    config = build_config(
        box.path,
        tmp_path / "run",
        loss="ang",
        arch="tiny",
        image_height=48,
        iterations=10**6,
        minutes=0.05,
        lr_schedule="cosine",
        log_every=5,
        device="cpu",
        threads=1,
    )
    result = train(config)
    assert 0 < result.iteration < 10**6
    assert 2.0 <= result.wall_s < 10.0
    stored = json.loads((tmp_path / "run" / "config.json").read_text())
    assert stored["result"]["iterations_done"] == result.iteration
    # the stages follow the time budget: shares of it, not the nominal 10**6 steps
    assert stored["result"]["loss_terms"] == [
        {"term": "single", "what": stored["result"]["loss_terms"][0]["what"], "weight": 1.0,
         "share_of_run": [0.0, 1.0]}
    ]  # fmt: skip


def test_progressive_resizing_samples_whole_coarse_images_first(box: BoxScene) -> None:
    from reloc_cli.training.sampler import FrameSampler, SamplerOptions, StagedSampler

    def make(height: int, crop: tuple[int, int] | None, seed: int) -> FrameSampler:
        opts = SamplerOptions(image_height=height, batch_size=2, crop_size=crop, multi=True)
        return FrameSampler(
            box.scene, opts, torch.device("cpu"), torch.Generator().manual_seed(seed)
        )

    staged = StagedSampler(make(48, (32, 24), 0), make(24, None, 1), coarse_until=0.5)
    assert tuple(staged.sample(0.1).image_B3HW.shape) == (2, 3, 24, 32)  # whole 32x24 images
    assert tuple(staged.sample(0.9).image_B3HW.shape) == (2, 3, 24, 32)  # 32x24 crops of 64x48
    assert staged.sample(0.1).K_B33[0, 0, 0] < staged.sample(0.9).K_B33[0, 0, 0]  # half focal
    assert (staged.width, staged.height) == (64, 48)
    state = staged.state_dict()
    a, b = staged.sample(0.2), staged.sample(0.7)
    staged.load_state_dict(state)
    assert torch.equal(staged.sample(0.2).image_B3HW, a.image_B3HW)
    assert torch.equal(staged.sample(0.7).image_B3HW, b.image_B3HW)


def test_metrics_window_averages_each_key_over_the_steps_that_report_it() -> None:
    """The diagnostics come from one step per log line; the window must not divide
    them by every step (a depth of 2 m logged as 0.04 m over 50 steps)."""
    from reloc_cli.training.metrics_log import MetricsWindow

    window = MetricsWindow()
    for step in range(50):
        metrics = {"loss": float(step)}
        if step == 49:
            metrics["diag_depth_median_m"] = 2.0
        window.add(metrics)
    means = window.means()
    assert window.count == 50
    assert means["loss"] == pytest.approx(24.5)
    assert means["diag_depth_median_m"] == pytest.approx(2.0)
    window.reset()
    assert window.means() == {} and window.count == 0


def test_fast_recipe_caps_its_steps_by_time_unless_a_length_is_asked_for() -> None:
    scene, out = Path("s.h5"), Path("o")
    assert build_config(scene, out, recipe="fast").optim.cap_minutes == 14.0
    assert build_config(scene, out, recipe="fast", iterations=26000).optim.cap_minutes is None
    assert build_config(scene, out, recipe="fast", minutes=60.0).optim.cap_minutes is None
    both = build_config(scene, out, recipe="fast", iterations=500, cap_minutes=2.0)
    assert (both.optim.iterations, both.optim.cap_minutes) == (500, 2.0)
    assert build_config(scene, out).optim.cap_minutes is None  # the paper's recipe: steps
    with pytest.raises(ConfigError, match="--cap-minutes must be positive"):
        build_config(scene, out, cap_minutes=0.0)


def test_time_cap_follows_the_steps_until_the_clock_runs_ahead(
    box: BoxScene, tmp_path: Path
) -> None:
    from reloc_cli.training.loop import _finished
    from reloc_cli.training.setup import setup_run

    config = build_config(
        box.path, tmp_path / "run", loss="ang", arch="tiny", image_height=48,
        iterations=1000, cap_minutes=10.0, lr_schedule="cosine", lr=1e-3,
        warmup_iterations=0, device="cpu", threads=1,
    )  # fmt: skip
    run = setup_run(config)
    # 500 of 1000 steps after 1 of 10 minutes: the steps lead, the lr is the step schedule's
    at = run.position(500, 60.0)
    assert at == pytest.approx(0.5) and not run.time_led(500, at)
    assert not _finished(run, at)
    # 500 steps after 8 minutes: the clock leads, and its share sets the lr
    at = run.position(500, 480.0)
    assert at == pytest.approx(0.8) and run.time_led(500, at)
    slow = learning_rate(config.optim, 500, at)
    assert slow == pytest.approx(1e-3 * 0.5 * (1 + np.cos(np.pi * 0.8)))
    assert slow < learning_rate(config.optim, 500)
    assert _finished(run, run.position(500, 600.0))  # the cap is spent
    assert _finished(run, run.position(1000, 60.0))  # the steps are done


def test_time_cap_ends_a_long_step_schedule_on_time(box: BoxScene, tmp_path: Path) -> None:
    from reloc_cli.training.loop import train

    config = build_config(
        box.path, tmp_path / "run", loss="ang", arch="tiny", image_height=48,
        iterations=10**6, cap_minutes=0.05, lr_schedule="cosine", log_every=5,
        device="cpu", threads=1, max_minutes=0.25,  # without the cap: stopped at 15 s
    )  # fmt: skip
    result = train(config)
    assert 0 < result.iteration < 10**6
    assert 2.0 <= result.wall_s < 10.0
    rows = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    lrs = [r["lr"] for r in rows if "lr" in r]
    assert lrs[-1] < 0.2 * max(lrs)  # decayed over the cap, not over the 10**6 steps
    # the run folder says the cap cut it short, and where
    cut = json.loads((tmp_path / "run" / "config.json").read_text())["result"]["cut_short_by_cap"]
    assert cut == {"cap_minutes": 0.05, "steps_reached": result.iteration, "steps_planned": 10**6}


def test_resume_with_a_new_length_drops_the_cap(box: BoxScene, tmp_path: Path) -> None:
    from reloc_cli.training.loop import train

    out = tmp_path / "run"
    first = build_config(
        box.path, out, loss="ang", arch="tiny", image_height=48, iterations=4,
        cap_minutes=5.0, device="cpu", threads=1,
    )  # fmt: skip
    train(first)
    stored = stored_config(out)
    assert build_config(box.path, out, stored=stored, resume=True).optim.cap_minutes == 5.0
    longer = build_config(box.path, out, stored=stored, resume=True, iterations=8)
    assert (longer.optim.iterations, longer.optim.cap_minutes) == (8, None)
    kept = build_config(box.path, out, stored=stored, resume=True, iterations=8, cap_minutes=2.0)
    assert kept.optim.cap_minutes == 2.0

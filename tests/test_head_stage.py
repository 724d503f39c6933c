"""The head stage (training/head.py): the network splits into encoder and per-cell
head, whole-frame batches carry the sampler's geometry, and head training moves
only the head and lowers the loss on the buffer."""

from __future__ import annotations

import pytest
import torch

from reloc_cli.errors import ConfigError
from reloc_cli.losses.combined import compute_loss
from reloc_cli.losses.options import LossOptions
from reloc_cli.losses.terms import parse_loss_spec
from reloc_cli.model.networks import build_network
from reloc_cli.training.head import HeadOptions, build_buffer, train_head
from reloc_cli.training.sampler import FrameSampler, SamplerOptions
from test_training_scene import BoxScene, build_box_scene


@pytest.fixture(scope="module")
def box(tmp_path_factory: pytest.TempPathFactory) -> BoxScene:
    return build_box_scene(
        tmp_path_factory.mktemp("box"), width=80, height=60, train_per_sequence=4
    )


def _sampler(box: BoxScene, held_out=None, **options) -> FrameSampler:
    opts = SamplerOptions(**{"image_height": 48, "multi": True, **options})  # type: ignore[arg-type]
    return FrameSampler(
        box.scene, opts, torch.device("cpu"), torch.Generator().manual_seed(0), None, held_out
    )


@pytest.mark.parametrize("arch", ["tiny", "half-bn", "dsacpp"])
def test_decode_of_encode_is_the_network_and_decode_is_per_cell(arch: str) -> None:
    net = build_network(arch, output_offset_3=(1.0, 2.0, 3.0), generator=3).eval()
    image = torch.rand(2, 3, 48, 64, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        features = net.encode(image)
        assert features.shape[-2:] == (6, 8)
        torch.testing.assert_close(net.decode(features), net(image))
        changed = features.clone()
        changed[1, :, 2, 5] += 1.0
        diff = (net.decode(changed) - net.decode(features)).abs().sum(1)
    assert diff[1, 2, 5] > 0
    diff[1, 2, 5] = 0
    assert float(diff.max()) == 0.0  # no other cell moved
    head = {id(p) for p in net.head_parameters()}
    assert id(net.body.head.weight) in head
    assert 0 < len(head) < len(list(net.parameters()))


def test_whole_frames_carry_the_shift_into_image_and_K(box: BoxScene) -> None:
    s = _sampler(box, max_shift=8, crop_size=(32, 24))
    batch = s.whole_frames([1, 2], [(0, 0), (3, -2)])
    assert batch.image_B3HW.shape == (2, 3, s.height, s.width)  # whole frames, not crops
    torch.testing.assert_close(batch.image_B3HW[0], s.images_F3HW[1].float() / 255)
    moved = batch.image_B3HW[1]
    torch.testing.assert_close(moved[:, 0 : s.height - 2, 3:], s.images_F3HW[2, :, 2:, :-3] / 255)
    assert float(moved[:, :, :3].abs().max()) == 0.0
    torch.testing.assert_close(batch.K_B33[1, :2, 2], s.K_F33[2, :2, 2] + torch.tensor([3.0, -2]))
    torch.testing.assert_close(batch.cam_from_world_B44[1], s.cam_from_world_F44[2])
    # keypoints move with the shift: the same keypoints as the unshifted frame, plus (3, -2)
    plain = s.whole_frames([2], [(0, 0)]).multiview[0]
    shifted = batch.multiview[1]
    assert plain is not None and shifted is not None
    moved_back = {(round(x - 3.0, 2), round(y + 2.0, 2)) for x, y in shifted.kp_xy_K2.tolist()}
    assert len(moved_back) > 10
    assert moved_back <= {(round(x, 2), round(y, 2)) for x, y in plain.kp_xy_K2.tolist()}


def test_the_buffer_holds_every_drawable_frame_and_no_held_out_one(box: BoxScene) -> None:
    held = box.scene.split_indices("train")[:2]
    s = _sampler(box, held_out=held)
    net = build_network("tiny", generator=0)
    buffer = build_buffer(net, s, copies=2, generator=torch.Generator().manual_seed(0))
    drawable = sorted(s.pool.tolist())
    assert len(buffer) == 2 * len(drawable)
    assert sorted(buffer.frame_N[: len(drawable)].tolist()) == drawable
    assert not set(buffer.frame_N.tolist()) & {0, 1}  # positions of the held-out frames
    assert buffer.shift_N2[: len(drawable)].abs().max() == 0  # copy 0 unshifted
    assert buffer.shift_N2.abs().max() <= s.options.max_shift
    assert buffer.features_NChw.dtype == torch.float16
    with torch.no_grad():
        i, (dx, dy) = int(buffer.frame_N[-1]), buffer.shift_N2[-1].tolist()
        expected = net.encode(s.whole_frames([i], [(dx, dy)]).image_B3HW)[0]
    torch.testing.assert_close(buffer.features_NChw[-1].float(), expected, atol=2e-3, rtol=2e-3)


def test_head_training_moves_only_the_head_and_lowers_the_loss(box: BoxScene) -> None:
    s = _sampler(box)
    spec = parse_loss_spec("ang+multi")
    net = build_network("tiny", output_offset_3=(0.0, 0.0, 0.0), generator=0)
    buffer = build_buffer(net, s, copies=1, generator=torch.Generator().manual_seed(0))
    batch = s.whole_frames(buffer.frame_N.tolist(), [(0, 0)] * len(buffer))
    options = LossOptions(lambda_tri=100.0)

    def loss() -> float:
        with torch.no_grad():
            return float(compute_loss(spec, net(batch.image_B3HW), batch, options, "warm")[0])

    before = loss()
    encoder = {k: v.clone() for k, v in net.state_dict().items() if "stem" in k or "res1" in k}
    flags = [p.requires_grad for p in net.parameters()]
    head = HeadOptions(steps=60, frames_per_step=4, lr=3e-3, warmup_steps=5)
    seen: list[float] = []
    last = train_head(
        net, s, buffer, spec, options, "warm", head, torch.Generator().manual_seed(1),
        lambda step, m: seen.append(m["lr"]),
    )  # fmt: skip
    assert len(seen) == 60 and "tri" in last
    assert loss() < 0.7 * before
    for k, v in encoder.items():
        torch.testing.assert_close(net.state_dict()[k], v, rtol=0, atol=0)
    assert [p.requires_grad for p in net.parameters()] == flags


def test_head_options_schedule_and_checks() -> None:
    o = HeadOptions(steps=100, lr=1e-3, warmup_steps=10)
    assert o.lr_at(0) == pytest.approx(1e-4) and o.lr_at(9) == pytest.approx(1e-3)
    assert o.lr_at(10) == pytest.approx(1e-3) and o.lr_at(99) < 1e-6
    assert all(o.lr_at(k + 1) <= o.lr_at(k) for k in range(10, 99))
    for bad in ({"steps": -1}, {"frames_per_step": 0}, {"lr": 0.0}, {"copies": 0}):
        with pytest.raises(ConfigError):
            HeadOptions(**bad)  # type: ignore[arg-type]

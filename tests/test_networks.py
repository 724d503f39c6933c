"""Coordinate networks: shapes, parameter counts, deterministic init, offset and scale."""

from __future__ import annotations

import pytest
import torch

from reloc_cli.errors import ConfigError
from reloc_cli.model.archs import ARCHS
from reloc_cli.model.networks import build_network, count_parameters


def image(h: int = 32, w: int = 48, seed: int = 0) -> torch.Tensor:
    return torch.rand(2, 3, h, w, generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("arch", list(ARCHS))
def test_output_is_stride_8_with_three_channels(arch):
    net = build_network(arch, generator=0)
    with torch.no_grad():
        out = net(image())
    assert out.shape == (2, 3, 4, 6)
    assert out.dtype == torch.float32 and torch.isfinite(out).all()
    assert net.arch == arch


@pytest.mark.parametrize("arch", list(ARCHS))
def test_stated_parameter_counts_are_true(arch):
    assert count_parameters(build_network(arch)) == ARCHS[arch].parameters


def test_sizes_match_the_published_networks():
    millions = {name: info.parameters / 1e6 for name, info in ARCHS.items()}
    assert 25.5 < millions["dsacpp"] < 26.5  # DSAC++: about 26M
    assert 6.5 < millions["dsacstar"] < 7.2  # DSAC*: about 6.9M (RGB input here)
    assert 1.6 < millions["half"] < 1.8
    assert 0.4 < millions["quarter"] < 0.45
    assert millions["tiny"] < 0.2
    for info in ARCHS.values():
        assert f"{info.parameters / 1e6:.1f}M" in info.description or "K param" in info.description


def test_dsacpp_maps_640x480_to_80x60():
    """Checked on the meta device: the full-size forward is too slow for a unit test."""
    net = build_network("dsacpp").to("meta")
    out = net(torch.empty(1, 3, 480, 640, device="meta"))
    assert out.shape == (1, 3, 60, 80)


def test_init_is_deterministic_per_generator_and_leaves_the_global_rng_alone():
    state = torch.random.get_rng_state()
    a = build_network("tiny", generator=torch.Generator().manual_seed(3))
    b = build_network("tiny", generator=3)
    c = build_network("tiny", generator=4)
    assert torch.equal(state, torch.random.get_rng_state())
    for key, value in a.state_dict().items():
        assert torch.equal(value, b.state_dict()[key])
    assert not torch.equal(a.body.head.weight, c.body.head.weight)
    with torch.no_grad():
        torch.testing.assert_close(a(image()), b(image()), rtol=0, atol=0)


def test_offset_is_added_and_scale_multiplies_the_raw_output():
    offset = (1.5, -2.0, 0.25)
    plain = build_network("tiny", generator=1)
    shifted = build_network("tiny", output_offset_3=offset, generator=1)
    scaled = build_network("tiny", generator=1, output_scale=4.0)
    with torch.no_grad():
        x = image()
        base = plain(x)
        torch.testing.assert_close(
            shifted(x) - base, torch.tensor(offset).view(1, 3, 1, 1).expand_as(base)
        )
        torch.testing.assert_close(scaled(x), 4.0 * base)
    state = shifted.state_dict()
    assert state["output_offset"].tolist() == list(offset)
    restored = build_network("tiny", generator=9)
    restored.load_state_dict(state)
    with torch.no_grad():
        torch.testing.assert_close(restored(x), shifted(x))


def test_input_is_normalised_inside_the_net():
    """A grey image at 0.5 is a zero input: with zero biases the raw output is exactly 0."""
    net = build_network("tiny", output_offset_3=(1.0, 2.0, 3.0))
    with torch.no_grad():
        out = net(torch.full((1, 3, 16, 16), 0.5))
    torch.testing.assert_close(
        out, torch.tensor([1.0, 2.0, 3.0]).view(1, 3, 1, 1).expand(1, 3, 2, 2)
    )


def test_unknown_arch_lists_the_valid_ones():
    with pytest.raises(ConfigError) as info:
        build_network("resnet50")
    for name in ARCHS:
        assert name in str(info.value)


def test_bad_offsets_scales_and_image_sizes_are_refused():
    with pytest.raises(ConfigError):
        build_network("tiny", output_offset_3=(1.0, 2.0))
    with pytest.raises(ConfigError):
        build_network("tiny", output_offset_3=(1.0, float("nan"), 0.0))
    with pytest.raises(ConfigError):
        build_network("tiny", output_scale=0.0)
    net = build_network("tiny")
    with pytest.raises(ValueError, match="multiple of 8"):
        net(torch.rand(1, 3, 20, 24))
    with pytest.raises(ValueError, match="RGB"):
        net(torch.rand(1, 1, 16, 16))


def test_gradients_reach_every_parameter():
    net = build_network("tiny", generator=2)
    net(image()).square().mean().backward()
    for name, p in net.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name


@pytest.mark.parametrize("arch", ["tiny", "half"])
def test_last_layer_stays_float32_under_a_bfloat16_autocast(arch):
    net = build_network(arch, output_offset_3=(2.0, -1.0, 0.5), generator=0)
    x = image(48, 64)
    with torch.no_grad():
        full = net(x)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            mixed = net(x)
            head_out = net.body.head(torch.rand(1, net.body.head.in_channels, 2, 2))
    assert mixed.dtype == torch.float32 and head_out.dtype == torch.float32
    # the body ran in bfloat16 (the result differs) but within its precision
    assert not torch.equal(mixed, full)
    assert torch.allclose(mixed, full, atol=0.05)
